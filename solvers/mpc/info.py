"""What a controller reports: a step's info vector (its layout shared with the compiled step) and :class:`ControlInfo`,
and the explicit MPC's figures (:class:`ExplicitSummary`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

__all__ = ["INFO_FIELDS", "INFO_PIECE", "INFO_STATUS", "INFO_SOLVE_TIME", "INFO_ITERATIONS", "INFO_SLACK",
           "INFO_OUTSIDE", "INFO_FALLBACK", "INFO_FULL_QP", "INFO_QPS", "INFO_UPDATE_TIME", "INFO_STEP_TIME",
           "INFO_SOLVER", "INFO_QP_FALLBACKS", "QP_SOLVERS", "ControlInfo", "ExplicitSummary", "LoopCounts",
           "OfflineFigures"]

#: The compiled step's QP solvers (``MPCSettings.qp_solver``), in the order of their codes there.
QP_SOLVERS = ("piqp", "daqp")
#: The fields of a step's info vector (the compiled step's layout; ``ControlInfo.values``).
INFO_FIELDS = ("piece", "status", "solve_time", "iterations", "slack", "outside", "fallback", "full_qp", "qps",
               "update_time", "step_time", "solver", "qp_fallbacks")
#: The index of every field of the info vector (``info[INFO_PIECE]``), in the order of `INFO_FIELDS`.
(INFO_PIECE, INFO_STATUS, INFO_SOLVE_TIME, INFO_ITERATIONS, INFO_SLACK, INFO_OUTSIDE, INFO_FALLBACK, INFO_FULL_QP,
 INFO_QPS, INFO_UPDATE_TIME, INFO_STEP_TIME, INFO_SOLVER, INFO_QP_FALLBACKS) = range(len(INFO_FIELDS))


@dataclass(slots=True)
class ControlInfo:
    """What one control step did."""

    piece: int
    """PWA piece of the measured (x, u_prev)."""
    status: str
    """Solver status (``"solved"`` or the solver's word), or the fallback used."""
    solve_time_s: float
    """The QP solver's own time."""
    step_time_s: float
    """Wall time of the whole control step."""
    region: int | None = None
    """Region of the explicit solution (explicit MPC only)."""
    fallback: str | None = None
    """None, or the law used instead of the QP solution (``"previous input"``)."""
    outside_domain: bool = False
    """The measured point lay outside the PWA domain (it was located in the nearest boundary piece)."""
    slack: float = 0.0
    """Largest scaled state-bound violation the QP had to accept."""
    iterations: int = 0
    """Solver iterations."""
    full_qp: bool = False
    """The QP with the state bounds was solved (the screened QP's predicted states left them)."""
    qp_fallbacks: int = 0
    """QPs of this step that DAQP reported failed and PIQP solved instead (compiled step on DAQP)."""

    @property
    def values(self) -> np.ndarray:
        """These values as an info vector (fields `INFO_FIELDS`; status 1: solved, else 0; qps, update
        time and solver 0)."""
        return np.array([self.piece, 1.0 if self.status == "solved" else 0.0, self.solve_time_s, self.iterations,
                         self.slack, float(self.outside_domain), float(self.fallback is not None), float(self.full_qp),
                         0.0, 0.0, self.step_time_s, 0.0, self.qp_fallbacks])


@dataclass
class LoopCounts:
    """What the explicit MPC's online steps did."""

    steps: int = 0
    """Control steps."""
    fallbacks: int = 0
    """Steps whose parameter lay outside every region (the nearest region's law, clipped)."""
    law_solves_in_loop: int = 0
    """Laws solved inside the loop (an error: prepare them offline)."""


@dataclass
class OfflineFigures:
    """What :meth:`ExplicitMPC.prepare` did offline (its return value: the totals so far)."""

    solved: int = 0
    """Laws solved (PPOPT)."""
    loaded: int = 0
    """Laws read from the cache."""
    solve_s: float = 0.0
    """Seconds the solved laws took, summed over the processes."""
    wall_s: float = 0.0
    """Wall time of the preparations."""


@dataclass(frozen=True)
class ExplicitSummary:
    """The explicit MPC's figures (:meth:`ExplicitMPC.summary`; ``to_dict`` for JSON)."""

    laws: int
    """Laws (one per piece prepared)."""
    regions_total: int
    """Critical regions over every law."""
    regions_max: int
    """The most regions of one law."""
    trees: int
    """Laws with a search tree."""
    coverage_min: float
    """The smallest share of a law's box its regions cover."""
    memory_bytes: int
    """The laws' memory."""
    offline: OfflineFigures
    """What preparing them took."""
    steps: int
    """Control steps taken."""
    fallbacks: int
    """Steps whose parameter lay outside every region (the nearest region's law, clipped)."""
    law_solves_in_loop: int
    """Laws solved inside the loop (an error: prepare them offline)."""

    def to_dict(self) -> dict:
        """The summary as JSON-ready data."""
        return dataclasses.asdict(self)
