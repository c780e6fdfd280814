# The end-effector box reaches 2 cm past the fruit surface (the lip cutter closes round the fruit).
goal: {standoff: -0.02}
