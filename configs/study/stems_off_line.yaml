# Stems not in one line: each shifted up to 6 cm towards or away from the aisle.
row: {stem_depth_offset_max_m: 0.06}
