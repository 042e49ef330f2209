"""runtime — processes, Zenoh sessions, supervisor, recorder and the `poricov` CLI.

The only package that imports zenoh (lazily, in the commands that need it)."""
