# The end-effector box reaches 3 cm past the fruit surface (the lip closes round the fruit up to its
# peduncle; Bac 2015 does not say how deep). Measured with `harvest study sensitivity --config` on seeds
# 101, 4343, 777 and 8484: left+right fruit fall to 63–78 % (paper 59 %) and their contrasts with front
# become significant after Bonferroni on three of the four seeds (p 0.0003–0.066), but back fruit fall to
# 6–17 % (paper 41 %), since the box must now pass the stem; front stays at 98–100 % (paper 93 %).
goal: {standoff: -0.03}
