"""tandem-sim: the truth plant (rigid quads, point-mass payload, unilateral cables); owns the clock."""
