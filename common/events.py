"""A run's events: what happened when, at what level (the loops write them, the recording keeps them)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["EVENT_LEVELS", "Event", "event_dicts"]

#: The levels of an event, least severe first.
EVENT_LEVELS = ("INFO", "WARN", "ERROR")


@dataclass(frozen=True)
class Event:
    """One event of a run."""

    time: float
    """When, h from the run's start."""
    level: str
    """``"INFO"``, ``"WARN"`` or ``"ERROR"``."""
    text: str
    """What happened, in one line."""

    def to_dict(self) -> dict:
        """The event as a JSON object (``time_h``, ``level``, ``text``)."""
        return {"time_h": self.time, "level": self.level, "text": self.text}


def event_dicts(events) -> list[dict]:
    """`events` as JSON objects (:meth:`Event.to_dict`)."""
    return [event.to_dict() for event in events]
