"""One agent process: the Zenoh session, the driver that feeds the clock-free core, the fault
layer on its transport, telemetry and the record it leaves, and embedding in a robot's program.

Imports nothing from poricov.runtime.sim, .chaos or .bench (tests/test_layout.py)."""
