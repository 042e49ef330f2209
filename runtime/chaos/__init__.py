"""Fault injection: fault schedules and their injector, the chaos suite, network namespaces
standing in for hosts, and multi-host swarms in them."""
