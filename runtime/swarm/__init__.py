"""A swarm of agent processes on one host: the supervisor that starts and watches them, the
Zenoh router for several hosts, and the run's report."""
