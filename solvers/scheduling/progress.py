"""What a long solve reports while it works (a progress display reads them): pair MILPs done, HiGHS's incumbent and
bound, Bonmin's time."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BonminProgress", "MipProgress", "TransitionProgress"]


@dataclass(frozen=True)
class TransitionProgress:
    """A pair MILP finished."""

    done: int
    """Pairs finished so far."""
    total: int
    """Pairs to plan."""
    pair: tuple[str, str]
    """The products of the pair just finished (from, to)."""
    time: float
    """Seconds since the pairs started."""


@dataclass(frozen=True)
class MipProgress:
    """HiGHS's state during a MILP (a maximization: the profit)."""

    time: float
    """Seconds of the solve."""
    objective: float
    """The incumbent's objective."""
    bound: float
    """The bound on it."""
    gap: float
    """The relative gap."""
    nodes: int
    """Branch-and-bound nodes so far."""


@dataclass(frozen=True)
class BonminProgress:
    """Bonmin still working on the original MINLP."""

    time: float
    """Seconds of the solve."""
