"""What every layer shares and no layer owns: a run's event records and blocks that signals cannot cut."""

from .events import Event, event_dicts
from .signals import signals_deferred

__all__ = ["Event", "event_dicts", "signals_deferred"]
