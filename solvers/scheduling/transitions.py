"""Transitions on the PWA model: reachable sets, a feasible first guess, and the one-slot MILP.

- :func:`reachable_boxes`: interval over-approximation of the states reachable k grid steps
  after leaving a steady state (every piece the box touches, every input the move bounds
  allow).  The first grid point whose box meets the target band is a valid lower bound on
  the transition time; the boxes are valid bounds on the planned states.
- :func:`heuristic_transition`: a feasible transition found by simulation (hold an extreme
  input, then move to the target's steady input), used as HiGHS's starting solution.
- the one-slot MILP itself is :class:`~.transition_milp.TransitionMILP`: the slot block of problem (43) alone, from
  p's steady state into q's band, minimizing mu theta + transition input cost (mu: the value of an
  hour of production), with the reachable boxes as state bounds and the heuristic as a start.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .problem import ProductData, SchedulingProblem

__all__ = ["reachable_boxes", "earliest_entry", "first_entry", "simulate", "heuristic_transition", "TransitionResult",
           "TransitionMeasurement", "move_limits"]


def move_limits(problem: SchedulingProblem) -> np.ndarray:
    """Largest move into each grid step k (k = 0: from the previous steady input), shape (K, nu)."""
    h = problem.grid.step_lengths
    h0 = problem.grid.sample_time
    scale = np.concatenate([[h[0]], 0.5 * (h[:-1] + h[1:])]) / h0
    return scale[:, None] * problem.du_max[None, :]


def reachable_boxes(problem: SchedulingProblem, discrete: list, piece_lo: np.ndarray, piece_hi: np.ndarray,
                    x0: np.ndarray, u0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """[L_k, U_k] containing every state reachable at grid point k from (x0, u0), k = 0..K,
    and [uL_k, uU_k] every input the move bounds allow on step k, k = 0..K-1."""
    K, nx = problem.grid.steps, len(x0)
    L, U = np.empty((K + 1, nx)), np.empty((K + 1, nx))
    uL, uU = np.empty((K, len(u0))), np.empty((K, len(u0)))
    L[0] = U[0] = x0
    u_lo, u_hi = np.array(u0, float), np.array(u0, float)
    moves = move_limits(problem)
    for k, disc in enumerate(discrete):
        u_lo = np.maximum(problem.u_min, u_lo - moves[k])
        u_hi = np.minimum(problem.u_max, u_hi + moves[k])
        uL[k], uU[k] = u_lo, u_hi
        z_lo = np.concatenate([L[k], u_lo])
        z_hi = np.concatenate([U[k], u_hi])
        lo = np.maximum(piece_lo, z_lo)
        hi = np.minimum(piece_hi, z_hi)
        touched = np.all(lo <= hi, axis=1)
        G = np.concatenate([disc.A, disc.B], axis=2)[touched]        # (m, nx, n)
        c = disc.C[touched]
        lo, hi = lo[touched][:, None, :], hi[touched][:, None, :]
        low = c + np.minimum(G * lo, G * hi).sum(axis=2)
        high = c + np.maximum(G * lo, G * hi).sum(axis=2)
        L[k + 1] = np.maximum(problem.x_min, low.min(axis=0))
        U[k + 1] = np.minimum(problem.x_max, high.max(axis=0))
    return L, U, uL, uU


def earliest_entry(problem: SchedulingProblem, L: np.ndarray, U: np.ndarray, target: ProductData) -> int | None:
    """First grid point k >= 1 whose reachable box meets the `target` product's band (None: never)."""
    hits = np.flatnonzero(problem.box_meets_band(target, L[1:], U[1:]))
    return int(hits[0]) + 1 if hits.size else None


def simulate(discrete: list, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """States of the PWA grid model under the inputs u, from x0.

    u of shape (K, nu) gives (K + 1, nx); a batch (m, K, nu) gives (m, K + 1, nx), all
    trajectories stepped together (one vectorized piece location per step).
    """
    u = np.asarray(u, float)
    batch = u[None] if u.ndim == 2 else u
    m, K, _ = batch.shape
    x = np.empty((m, K + 1, len(x0)))
    x[:, 0] = x0
    for k, disc in zip(range(K), discrete):
        i = disc.locate(x[:, k], batch[:, k])
        x[:, k + 1] = (np.einsum("mij,mj->mi", disc.A[i], x[:, k]) + np.einsum("mij,mj->mi", disc.B[i], batch[:, k])
                       + disc.C[i])
    return x[0] if u.ndim == 2 else x


def first_entry(problem, x: np.ndarray, target: ProductData) -> np.ndarray:
    """First k >= 1 with x_k in the `target` product's band and x_k-1 outside, per trajectory of x (m, K + 1, nx);
    -1: none."""
    inside = problem.in_model_band(target, x, shrink=1e-6)
    entering = inside[:, 1:] & ~inside[:, :-1]
    return np.where(entering.any(axis=1), entering.argmax(axis=1) + 1, -1)


def _ramp(u0, goals, moves, u_min, u_max) -> np.ndarray:
    """Inputs that move from u0 toward goals[:, k] by at most moves[k] per step, goals (m, K, nu)."""
    u = np.empty_like(goals)
    current = np.broadcast_to(np.asarray(u0, float), goals[:, 0].shape).copy()
    for k in range(goals.shape[1]):
        current = np.clip(current + np.clip(goals[:, k] - current, -moves[k], moves[k]), u_min, u_max)
        u[:, k] = current
    return u


def heuristic_transition(problem: SchedulingProblem, discrete: list, prev: int, nxt: int):
    """A feasible p -> q transition by simulation, or None.

    Candidates: hold one corner of the input box for j steps, then head for q's steady input
    (j = 0 is the plain move to u_ss,q); the one that enters q's band first wins (ties: the
    cheaper in priced input, then the shorter hold).  All candidates are simulated together.
    """
    p, q = problem.products[prev], problem.products[nxt]
    K = problem.grid.steps
    h = problem.grid.step_lengths
    corners = np.array(list(itertools.product(*zip(problem.u_min, problem.u_max))))
    holds = np.arange(K + 1)
    goals = np.tile(q.u_ss, (len(corners), K + 1, K, 1))  # (corner, hold, step, nu)
    held = np.arange(K)[None, :] < holds[:, None]  # (hold, step)
    goals[:, held] = np.repeat(corners[:, None, :], held.sum(), axis=1)
    goals = goals.reshape(-1, K, len(q.u_ss))
    u = _ramp(p.u_ss, goals, move_limits(problem), problem.u_min, problem.u_max)
    x = simulate(discrete, p.x_ss, u)
    end = first_entry(problem, x, q)
    found = np.flatnonzero(end > 0)
    if not found.size:
        return None
    spent = problem.input_price_vector * u * h[None, :, None]  # (m, K, nu)
    before_end = np.arange(K)[None, :] < end[:, None]
    cost = (spent.sum(axis=2) * before_end).sum(axis=1)
    best = found[np.lexsort((found, cost[found], end[found]))[0]]
    return x[best], u[best], int(end[best])


@dataclass(frozen=True)
class TransitionMeasurement:
    """What a plant check measured of one transition (:attr:`TransitionResult.check`)."""

    planned_h: float
    """The transition time the model planned (h)."""
    reached: bool
    """Whether the plant came into the target's band to stay."""
    measured_h: float | None = None
    """The measured transition time (h), when reached."""
    limit_h: float | None = None
    """How long the transition was run (h), when not reached."""
    excess: tuple[float, ...] = ()
    """Per state, how far outside the band the plant was the last time it left it (when not reached)."""

    def to_dict(self) -> dict:
        """The fields that apply, for JSON: planned, measured and reached; or planned, reached, limit, excess."""
        if self.reached:
            return {"planned_h": self.planned_h, "measured_h": self.measured_h, "reached": True}
        return {"planned_h": self.planned_h, "reached": False, "limit_h": self.limit_h, "excess": list(self.excess)}


@dataclass
class TransitionResult:
    """A p -> q transition planned on the PWA model."""

    prev: int
    nxt: int
    status: str
    """HiGHS model status of the one-slot MILP (or ``"Heuristic"``/``"Unreachable"``)."""
    x: np.ndarray | None
    u: np.ndarray | None
    end_index: int | None
    transition_time: float
    """theta (inf when unreachable)."""
    input_cost: float
    """Priced inputs used during the transition."""
    time_bound: float
    """Valid lower bound on theta (earliest grid point the reachable boxes meet the band)."""
    objective_bound: float
    """Valid lower bound on mu theta + input cost."""
    solve_time: float
    grid_times: np.ndarray | None = None
    """t_k of the transition's own grid, k = 0..end_index (the problem's grid, refined near the end)."""
    input_use: np.ndarray | None = None
    """Integral of every input over the transition, as measured by a plant check (None: the plan's)."""
    check: "TransitionMeasurement | None" = None
    """What the plant check measured; None: not checked."""
