"""The orchestrator: scenarios, the co-simulation master and the command-line interface."""

from .errors import UserError
from .config.scenario import Scenario, load_scenario, resolve_scenario

__all__ = ["UserError", "Scenario", "load_scenario", "resolve_scenario"]
