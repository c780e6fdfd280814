# Fruit set in flushes: the fruit of a stem hang round one height (sd 0.1 m) instead of uniformly
# over the working band.
row: {fruit_cluster_sd_m: 0.1}
