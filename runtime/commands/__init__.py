"""The `poricov` subcommands whose work needs the numerics (the mapper, the World, the simulator,
the swarm): each module's `register(subparsers)` adds its parsers, and the work is imported only
when the command runs, so `poricov --help` stays fast. poricov.runtime.cli lists them."""
