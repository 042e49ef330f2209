"""The agent as a sans-I/O state machine (poricov.agent.machine.shell), split by phase:

  shell.py  AgentMachine — start(), handle(), state, counters, report(); what the agent knows
  table.py  the transition table (phase, event type, timer name) → handler, validated at import
  config.py AgentConfig
  inbox.py  round values and their window rules
  ring.py   ring membership: failures, admissions, views (Appendix F, both ways)
  phases/   discover, map, centre, plan, join, cover, converged/stopped — each owns its data
"""
from poricov.agent.events import EVENT_TYPES
from poricov.agent.machine.config import AgentConfig
from poricov.agent.machine.inbox import FINAL_SLACK
from poricov.agent.machine.phases.centre import C_STAR
from poricov.agent.machine.shell import AgentMachine, machine_from_scenario
from poricov.agent.machine.table import (
    INITIAL_PHASE, PHASE_CLASSES, PHASES, REQUIRED_EVERYWHERE, TERMINAL_PHASES, TRANSITIONS, IllegalEventError,
    Transition, TransitionTableError, validate_table,
)

__all__ = [
    "AgentConfig", "AgentMachine", "C_STAR", "EVENT_TYPES", "FINAL_SLACK", "INITIAL_PHASE", "IllegalEventError",
    "PHASES", "PHASE_CLASSES", "REQUIRED_EVERYWHERE", "TERMINAL_PHASES", "TRANSITIONS", "Transition",
    "TransitionTableError", "machine_from_scenario", "validate_table",
]
