"""One transition p -> q on the PWA dynamics (the decomposition's pair problem), solved by HiGHS."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..pwa.model import PWAModel
from .integrated import IntegratedMILP
from .level import TransitionLevel
from .problem import MILPSettings, ProductData, SchedulingProblem, TransitionGrid
from .transitions import earliest_entry, reachable_boxes

__all__ = ["TransitionMILP"]


class TransitionMILP(IntegratedMILP):
    """One transition p -> q on the PWA dynamics, minimizing its time's value and its input cost.

    The slot builder of :class:`IntegratedMILP` with one slot, its start fixed at p's steady state,
    its states within the reachable boxes from there (:func:`~.transitions.reachable_boxes`) and q's
    band not entered before the boxes allow (``time_bound``, ``first_entry``).

    Parameters
    ----------
    problem : SchedulingProblem
    model : PWAModel
    pair : tuple of int
        (p, q), indices into the problem's products.
    settings : MILPSettings, optional
    time_value : float
        mu, the value of an hour of transition (:func:`~.decomposition.time_value`).
    build : bool
        False: only the reachable-set bound ``time_bound``; no rows, nothing to solve.
    """

    level_type = TransitionLevel

    def __init__(self, problem: SchedulingProblem, model: PWAModel, pair: tuple[int, int],
                 settings: MILPSettings | None = None, *, time_value: float = 0.0, build: bool = True):
        self.pair, self.time_value = pair, time_value
        super().__init__(problem, model, settings, build=build)

    def _transition_bounds(self, given) -> None:
        """No cuts; instead the reachable boxes from p and the earliest entry into q's band."""
        problem, (a, b) = self.problem, self.pair
        self._pair_boxes = reachable_boxes(problem, self.discrete, self.piece_lo, self.piece_hi,
                                           problem.products[a].x_ss, problem.products[a].u_ss)
        L, U, _, _ = self._pair_boxes
        self.first_entry = earliest_entry(problem, L, U, problem.products[b])
        self.time_bound = np.inf if self.first_entry is None else float(problem.grid.times[self.first_entry])
        return None

    def unreachable_reason(self) -> str:
        """Why a pair problem's target band is out of reach, with names and numbers: when the model's reachable
        states first meet it (:meth:`_fastest_entry`), the state whose reachable interval stays farthest from the
        band at the grid's last point, and whether the model's own steady state at the target's inputs lies
        outside the band (by how much, in which variable)."""
        p = self.problem
        a, b = self.pair
        target = p.products[b]
        L, U, _, _ = self._pair_boxes
        margin = p.state_margin(target)
        gap = np.maximum(np.maximum(target.x_ss - margin - U[-1], L[-1] - (target.x_ss + margin)), 0.0)
        i = int(np.argmax(gap))
        fastest = self._fastest_entry()
        reason = (f"cannot end in {target.name}'s band within max_transition_time {p.grid.max_time:g} h ("
                  + (f"the model's reachable states first meet it at {fastest:.3g} h" if fastest is not None
                     else f"not within {16 * p.grid.max_time:g} h on the model either")
                  + (f"; {p.state_names[i]} stays {gap[i]:.3g} outside the band" if gap[i] > 0 else "") + ")")
        off = self._model_offset(target)
        return reason if off is None else f"{reason}; {off}"

    def _fastest_entry(self) -> float | None:
        """A lower bound on the transition's time when the grid is too short: the first time the reachable boxes
        from p meet q's band on grids 2, 4, 8 and 16 times as long (of 40 steps at least; None: not even then)."""
        p, (a, b) = self.problem, self.pair
        start = p.products[a]
        for factor in (2, 4, 8, 16):
            grid = TransitionGrid(p.grid.sample_time, max(p.grid.steps, 40), p.grid.max_time * factor)
            discrete = [self.model.discretize(float(h)) for h in grid.step_lengths]  # kept per h by the model
            L, U, _, _ = reachable_boxes(dataclasses.replace(p, grid=grid), discrete, self.piece_lo, self.piece_hi,
                                         start.x_ss, start.u_ss)
            k = earliest_entry(p, L, U, p.products[b])
            if k is not None:
                return float(grid.times[k])
        return None

    def _model_offset(self, target: ProductData) -> str | None:
        """Where the model's own steady state at the target's inputs leaves its band (None: inside, or singular)."""
        p = self.problem
        nx = len(p.state_names)
        W = self.model.coefficients[int(self.model.locate(np.concatenate([target.x_ss, target.u_ss])))]
        try:
            x_model = np.linalg.solve(W[:, :nx], -(W[:, nx:-1] @ target.u_ss + W[:, -1]))
        except np.linalg.LinAlgError:
            return None
        off = list(zip(p.state_names, np.abs(x_model - target.x_ss) - p.state_margin(target)))
        H, lo, hi = p.output_rows(target)
        if len(H):
            names = [n for n, m in zip(p.output_names, target.band.y_margin) if np.isfinite(m)]
            off += [(n, max(lo[r] - v, v - hi[r])) for r, (n, v) in enumerate(zip(names, H @ x_model))]
        name, excess = max(off, key=lambda item: item[1])
        if excess <= 0:
            return None
        return (f"the model's steady state at {target.name}'s inputs has {name} {excess:.3g} outside the band "
                f"(refine the PWA model near {target.name})")

    def _fix_slots(self):
        """One transition p -> q: fixed assignment, the reachable boxes as state bounds."""
        lm = self.lm
        prev, nxt = self.pair
        lm.fix(self.y, 0.0)
        lm.fix(self.y[nxt, 0], 1.0)
        slot = self.slots[0]
        L, U, uL, uU = self._pair_boxes
        lm.tighten(slot.x, L, U)
        lm.tighten(slot.u, uL, uU)
        first = self.first_entry
        if first is not None and first > 1:
            lm.fix(slot.y4[: first - 1], 0.0)

    def _linking_rows(self, index, slot):
        """The slot starts at p's steady state, its first move within the bound."""
        lm, p = self.lm, self.problem
        start = p.products[self.pair[0]]
        for j in range(len(p.state_names)):
            lm.fix(slot.x[0, j], start.x_ss[j])
        for i, limit in enumerate(self._first_moves()):
            lm.row([slot.u[0, i]], 1.0, start.u_ss[i] - limit, start.u_ss[i] + limit, "linking")

    def _objective(self):
        """The transition's time at mu per hour and its input cost (minimized: their negative maximized)."""
        p = self.problem
        cost = np.zeros(self.lm.n_cols)
        cost[self.slots[0].theta] = -self.time_value
        prices = p.input_price_vector
        for i in np.flatnonzero(prices > 0):
            cost[self.slots[0].w[:, i]] -= prices[i] * p.grid.step_lengths
        self.profit_cost = cost

    def _start_assignment(self, values, products, production) -> None:
        """Nothing: the product is fixed."""

    def _economics(self, plans, T) -> None:
        return None
