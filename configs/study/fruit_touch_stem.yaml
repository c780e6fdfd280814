# Every fruit touches its stem's wire (Bac 2015 Fig. 3 offset "if present" taken as never present).
row: {fruit_stem_offset_range_m: [0.0, 0.0]}
