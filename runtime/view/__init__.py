"""Looking at runs: the scene of a round on S and Ξ (scene), a run directory read back (history),
the Foxglove channels of a live view and an MCAP recording (foxglove_log, live, recording), and
the matplotlib animation of a run (replay). Output only: nothing here feeds the swarm."""
