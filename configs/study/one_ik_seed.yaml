# One IK solution per pose, started from the fixed start configuration (as a single call of a numerical
# IK toolbox would give), instead of three starts.
goal: {n_seeds: 1}
