"""The whole method in one process (the lockstep reference of the distributed runtime), the
Voronoi baseline of Fig. 9, and the paper's figures."""
