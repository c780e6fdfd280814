# All fruit in a 0.2 m band round 0.9 m instead of 0.55-1.25 m.
row: {fruit_z_range_m: [0.8, 1.0]}
