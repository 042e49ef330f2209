"""Looking at runs (docs/viewing.md): the scene of a round on S and Ξ (scene, centroids), a run
directory read back (history), the Foxglove channels (foxglove_log) of the live view (live) and
of run.mcap (recording, read back by mcap_read), the matplotlib animation (replay), and the
commands' hooks (hooks). Output only: nothing here feeds the swarm."""
