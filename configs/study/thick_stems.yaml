# 20 mm stems instead of 12 mm.
row: {stem_radius_m: 0.01}
