"""The integrated scheduling and control MILP on a PWA model (paper problem 43), solved by HiGHS.

Built once from a :class:`SchedulingProblem` and a continuous-time :class:`PWAModel`; every
transition uses the problem's :class:`TransitionGrid`, on which each piece is discretized
exactly (zero-order hold) for every step length.

Variables per slot s: the assignment y_ps (eqs. 8-9), production times Theta_ps (12-14), the
transition time theta_s (30), states x_s,k on the grid points k = 0..K and inputs u_s,k on the
steps k = 0..K-1 (19, 24-26), the end-of-transition binaries y4_s,k (27-28) and y5_s (29), the
piece selection (20-23, :mod:`.encoding`) and, for priced inputs, w_s,k = u_s,k while the transition
lasts (the transition term of eq. 41).  The linking rows (31-36) start every transition from the
previous slot's product (slot 1 from the last: the cycle repeats); the targets (37-38) are the
product's steady state.  The cycle's own variables and rows are its :class:`~.level.SchedulingLevel`.

Objective: the cycle's revenue minus input costs (transition and production) minus inventory;
divided by T_c it is the profit per unit time (39).
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from ..errors import SolverInputError
from ..pwa.model import PWAModel
from .economics import cycle_economics
from .encoding import PiecewiseDynamics, SlotVariables
from .highs import HighsRun
from .level import SchedulingLevel
from .linear import INF, LinearModel
from .problem import MILPSettings, SchedulingProblem, row_range
from .report import CycleEconomics
from .schedule import Schedule, SlotPlan
from .transitions import earliest_entry, first_entry, reachable_boxes, simulate

__all__ = ["IntegratedMILP"]


class IntegratedMILP:
    """Problem (43) with the PWA dynamics, built once; :meth:`solve` runs HiGHS.

    Parameters
    ----------
    problem : SchedulingProblem
        Products, economics, bounds, grid.
    model : PWAModel
        Rectangular PWA right-hand side dx/dt = f(x, u) (``n_states`` set).
    settings : MILPSettings, optional
    transition_bounds : ndarray, shape (P, P), optional
        tau_pq, lower bounds on the transition times (see :func:`minimum_transition_times`);
        computed when ``settings.transition_cuts`` and not given.
    build : bool
        False: only the grid's discretization and the piece boxes; no rows, nothing to solve.

    Its scheduling level (T, y, Theta, their rows, the HiGHS solve) is a :class:`SchedulingLevel`
    (``level``); this class adds the slots' transition dynamics and their costs.  One transition
    alone is a :class:`TransitionMILP`, built by the same slot builder.
    """

    level_type = SchedulingLevel
    """The scheduling level this MILP builds."""

    def __init__(self, problem: SchedulingProblem, model: PWAModel, settings: MILPSettings | None = None, *,
                 transition_bounds: np.ndarray | None = None, build: bool = True):
        self.problem = problem
        self.settings = (settings or MILPSettings()).check().for_model(model)
        self.model = model
        self._check_model()
        started = time.perf_counter()
        self.discrete = self._discretize()
        """The PWA model discretized at every step length of the transition grid."""
        self.dynamics = PiecewiseDynamics(model, self.discrete, self.z_lo, self.z_hi, problem.x_min, problem.x_max,
                                          self.settings.encoding)
        """The slots' PWA dynamics in the settings' encoding."""
        self.piece_lo, self.piece_hi = self.dynamics.piece_lo, self.dynamics.piece_hi
        self.transition_bounds = self._transition_bounds(transition_bounds)
        if build:
            self._build()
        self.build_time = time.perf_counter() - started

    def _transition_bounds(self, given: np.ndarray | None) -> np.ndarray | None:
        """The cuts' tau_pq: `given`, else computed when ``settings.transition_cuts``."""
        if given is None and self.settings.transition_cuts:
            return self.minimum_transition_times()
        return given

    def solve(self, *, progress=None) -> Schedule:
        """Solve on HiGHS (:meth:`SchedulingLevel.solve`; `progress` gets HiGHS's reports).

        Raises
        ------
        SolverFailure
            No schedule was found (the message names HiGHS's status, and for infeasible data the
            constraint groups whose relaxation makes the model feasible).
        """
        return self.level.solve(self.profit_cost, self._schedule, self.build_time, progress=progress)

    def minimum_transition_times(self) -> np.ndarray:
        """tau_pq from the reachable boxes (+inf where q's band is out of reach from p)."""
        p = self.problem
        P = len(p.products)
        tau = np.zeros((P, P))
        for a, b in itertools.permutations(range(P), 2):
            L, U, _, _ = reachable_boxes(p, self.discrete, self.piece_lo, self.piece_hi, p.products[a].x_ss,
                                         p.products[a].u_ss)
            k = earliest_entry(p, L, U, p.products[b])
            tau[a, b] = np.inf if k is None else p.grid.times[k]
        return tau

    # ------------------------------------------------------------------ model checks

    def _check_model(self):
        m, p = self.model, self.problem
        nx, nu = len(p.state_names), len(p.input_names)
        if m.partition != "rectangular":
            raise SolverInputError(f"model: the MILP encodes rectangular partitions, got '{m.partition}'")
        if m.n_states != nx or m.n_inputs != nx + nu:
            raise SolverInputError(f"model: expected a right-hand side of {nx} states and {nu} inputs, "
                                   f"got {m.n_states} states and {m.n_inputs} inputs")
        lo, hi = m.within_domain(np.concatenate([p.x_min, p.u_min]), np.concatenate([p.x_max, p.u_max]))
        if np.any(lo > hi):
            raise SolverInputError("model: its domain does not overlap the problem's bounds")
        self.z_lo, self.z_hi = lo, hi
        for prod in p.products:
            z = np.concatenate([prod.x_ss, prod.u_ss])
            if np.any(z < lo - 1e-9) or np.any(z > hi + 1e-9):
                raise SolverInputError(f"products.{prod.name}: its steady state lies outside the PWA model's domain "
                                       f"{m.bounds.tolist()}")

    def _discretize(self) -> list:
        steps = self.problem.grid.step_lengths
        cache = {}
        for h in steps:
            key = round(float(h), 12)
            if key not in cache:
                cache[key] = self.model.discretize(float(h))
        return [cache[round(float(h), 12)] for h in steps]

    # ------------------------------------------------------------------ building

    def _build(self):
        p = self.problem
        lm = self.lm = LinearModel()
        level = self.level = self.level_type(p, self.settings, lm)
        P, S = len(p.products), level.n_slots
        self.n_slots, self.T, self.y, self.Th = S, level.T, level.y, level.Th
        K = p.grid.steps
        nx, nu = len(p.state_names), len(p.input_names)
        t_grid = p.grid.times
        self.slots = []
        prices = p.input_price_vector
        for _ in range(S):
            x = lm.variables((K + 1, nx), p.x_min, p.x_max)
            u = lm.variables((K, nu), p.u_min, p.u_max)
            y4 = lm.binaries(K)
            y5 = lm.binaries((nx, 2))
            theta = int(lm.variables((), 0.0, t_grid[-1]))
            w = lm.variables((K, nu), 0.0, p.u_max) if np.any(prices > 0) else np.empty((K, 0), int)
            y5_out = [lm.binaries((len(p.output_rows(prod)[0]), 2)) for prod in p.products]
            self.slots.append(SlotVariables(x=x, u=u, y4=y4, y5=y5, theta=theta, w=w, selection=[], y5_out=y5_out))
        self._fix_slots()
        level.assignment_rows()
        level.production_rows([slot.theta for slot in self.slots])
        for index, slot in enumerate(self.slots):
            self.dynamics.rows(lm, slot)
            self._move_rows(slot)
            self._end_rows(index, slot)
            self._linking_rows(index, slot)
            self._cost_rows(slot)
        self._cuts = None
        if self.transition_bounds is not None:
            self._cuts = self._cut_rows(P, S)
        level.inventory_rows()
        self._objective()

    def _fix_slots(self) -> None:
        """Bounds or fixings of the slots' columns before the rows (none for a cycle)."""

    def _previous(self, slot_index: int) -> np.ndarray:
        """y_p,s-1 columns (the last slot for slot 1)."""
        return self.y[:, (slot_index - 1) % self.n_slots]

    def _move_rows(self, slot):
        lm, p = self.lm, self.problem
        h = p.grid.step_lengths
        h0 = p.grid.sample_time
        for k in range(len(h) - 1):
            limit = p.du_max * (h[k] + h[k + 1]) / (2 * h0)
            for i in range(len(p.input_names)):
                if np.isfinite(limit[i]):
                    lm.row([slot.u[k + 1, i], slot.u[k, i]], [1.0, -1.0], -limit[i], limit[i], "moves")

    def _end_rows(self, index, slot):
        lm, p = self.lm, self.problem
        K = p.grid.steps
        t = p.grid.times
        lm.row(slot.y4, 1.0, 1.0, 1.0, "end")
        lm.row(np.append(slot.y4, slot.theta), np.append(-t[1:], 1.0), 0.0, 0.0, "end")
        lm.row(np.concatenate([slot.y5.ravel(), *[b.ravel() for b in slot.y5_out]]), 1.0, 1.0, 1.0, "end")
        y = self.y[:, index]
        span = p.x_max - p.x_min
        margin = np.minimum(np.array([p.state_margin(prod) for prod in p.products]), span)  # (P, nx); free: the span
        x_ss = np.array([prod.x_ss for prod in p.products])  # (P, nx)
        for j in range(len(p.state_names)):
            M = span[j] + margin[:, j].max()
            for k in range(1, K + 1):
                e = slot.y4[k - 1]
                # (27): x_k within the band of the slot's product when the transition ends at k
                lm.row(np.concatenate([[slot.x[k, j]], y, [e]]),
                       np.concatenate([[1.0], -(x_ss[:, j] - margin[:, j]), [-M]]),
                       -M, INF, "end")
                lm.row(np.concatenate([[slot.x[k, j]], y, [e]]),
                       np.concatenate([[1.0], -(x_ss[:, j] + margin[:, j]), [M]]),
                       -INF, M, "end")
                # (29): x_k-1 above (y5 = 1) or below (y5 = 0) the band
                lm.row(np.concatenate([[slot.x[k - 1, j]], y, [e, slot.y5[j, 1]]]),
                       np.concatenate([[1.0], -(x_ss[:, j] + margin[:, j]), [-M, -M]]), -2 * M, INF, "end")
                lm.row(np.concatenate([[slot.x[k - 1, j]], y, [e, slot.y5[j, 0]]]),
                       np.concatenate([[1.0], -(x_ss[:, j] - margin[:, j]), [M, M]]), -INF, 2 * M, "end")
        for prod_index, prod in enumerate(p.products):
            self._output_end_rows(slot, y[prod_index], p.output_rows(prod), slot.y5_out[prod_index])

    def _output_end_rows(self, slot, assigned: int, rows, outside: np.ndarray) -> None:
        """(27) and (29) on a product's output band lo <= H x <= hi, when the slot makes it (`assigned` = 1):
        big-M rows in the end binaries, the assignment and the output rows' own y5."""
        lm, p = self.lm, self.problem
        H, lo, hi = rows
        bottoms, tops = row_range(H, p.x_min, p.x_max)
        for r in range(len(H)):
            M = max(tops[r] - lo[r], hi[r] - bottoms[r], 0.0) + (hi[r] - lo[r])
            cols = np.flatnonzero(H[r])
            lm.row([outside[r, 0], assigned], [1.0, -1.0], -INF, 0.0, "end")
            lm.row([outside[r, 1], assigned], [1.0, -1.0], -INF, 0.0, "end")
            for k in range(1, p.grid.steps + 1):
                e = slot.y4[k - 1]
                x_now, x_before = slot.x[k, cols], slot.x[k - 1, cols]
                lm.row(np.concatenate([x_now, [e, assigned]]), np.concatenate([H[r, cols], [-M, -M]]),
                       lo[r] - 2 * M, INF, "end")
                lm.row(np.concatenate([x_now, [e, assigned]]), np.concatenate([H[r, cols], [M, M]]),
                       -INF, hi[r] + 2 * M, "end")
                lm.row(np.concatenate([x_before, [e, outside[r, 1]]]), np.concatenate([H[r, cols], [-M, -M]]),
                       hi[r] - 2 * M, INF, "end")
                lm.row(np.concatenate([x_before, [e, outside[r, 0]]]), np.concatenate([H[r, cols], [M, M]]),
                       -INF, lo[r] + 2 * M, "end")

    def _linking_rows(self, index, slot):
        """The slot starts at the previous slot's product's steady state, its first move within the bound."""
        lm, p = self.lm, self.problem
        prev = self._previous(index)
        x_ss = np.array([prod.x_ss for prod in p.products])
        u_ss = np.array([prod.u_ss for prod in p.products])
        for j in range(len(p.state_names)):
            lm.row(np.append(slot.x[0, j], prev), np.append(1.0, -x_ss[:, j]), 0.0, 0.0, "linking")
        for i, limit in enumerate(self._first_moves()):
            lm.row(np.append(slot.u[0, i], prev), np.append(1.0, -u_ss[:, i]), -limit, limit, "linking")

    def _first_moves(self) -> np.ndarray:
        """The largest first move of every input (eq. 26 over the grid's first step; INF without a bound)."""
        p = self.problem
        move0 = p.du_max * p.grid.step_lengths[0] / p.grid.sample_time
        return np.where(np.isfinite(move0), move0, INF)

    def _cost_rows(self, slot):
        lm, p = self.lm, self.problem
        K = p.grid.steps
        if slot.w.shape[1] == 0:
            return
        prices = p.input_price_vector
        _, u_upper = self.lm.bounds()
        for k in range(K):
            later = slot.y4[k:]  # the transition still runs on step k when it ends at point k + 1 or later
            for i in np.flatnonzero(prices > 0):
                U = u_upper[slot.u[k, i]]
                lm.row(np.concatenate([[slot.w[k, i], slot.u[k, i]], later]),
                       np.concatenate([[1.0, -1.0], np.full(len(later), -U)]), -U, INF, "cost")

    def _cut_rows(self, P, S):
        tau = np.asarray(self.transition_bounds, float)
        possible = np.isfinite(tau)
        z = self.level.pair_flow(possible)
        tau = np.where(possible, tau, 0.0)
        for s in range(S):
            self.lm.row(np.append(self.slots[s].theta, z[:, :, s].ravel()), np.append(1.0, -tau.ravel()), 0.0, INF,
                        "cuts")
        return z

    def _objective(self):
        """Cost vector of the cycle's profit N (to be maximized); the Dinkelbach term is added in solve."""
        lm, p = self.lm, self.problem
        cost = np.zeros(lm.n_cols)
        prices = p.input_price_vector
        self.level.production_objective(cost)
        h = p.grid.step_lengths
        for slot in self.slots:
            for i in np.flatnonzero(prices > 0):
                cost[slot.w[:, i]] -= prices[i] * h
        self.level.inventory_objective(cost)
        self.profit_cost = cost

    # ------------------------------------------------------------------ starting solutions

    def start_vector(self, transitions: list, production: np.ndarray | None = None) -> np.ndarray:
        """Column values of a complete solution from one (product, x, u, end_index) per slot.

        A fifth element, the plan's grid times, marks a plan on another grid (a refined one):
        its inputs are then sampled at this grid's steps and the states simulated on it.
        `production` (P, S) gives the production times (full model only).  Binaries are exact;
        HiGHS checks the vector and uses it as its first incumbent when it is feasible.
        """
        lower, upper = self.lm.bounds()
        values = np.clip(np.zeros(self.lm.n_cols), lower, upper)
        products = [t[0] for t in transitions]
        for s, (prod, x, u, end, *grid_times) in enumerate(transitions):
            target = self.problem.products[prod]
            if grid_times:
                x, u, end = self._on_this_grid(x, u, end, np.asarray(grid_times[0]), target)
            self._slot_start(values, self.slots[s], x, u, end, target)
        self._start_assignment(values, products, production)
        return values

    def _start_assignment(self, values: np.ndarray, products: list, production) -> None:
        """The start vector's assignment, production times, cut flows and inventory squares."""
        values[self.y] = 0.0
        values[self.y[products, np.arange(self.n_slots)]] = 1.0
        values[self.Th] = production
        if self._cuts is not None:
            values[self._cuts] = 0.0
            for s, prod in enumerate(products):
                values[self._cuts[products[s - 1], prod, s]] = 1.0
        self.level.inventory_start(values)

    def _on_this_grid(self, x, u, end, grid_times, target):
        """A plan on `grid_times` resampled to this problem's grid (inputs held, states simulated)."""
        times = self.problem.grid.times
        if len(grid_times) <= len(times) and np.allclose(grid_times, times[: len(grid_times)]):
            return x, u, end
        K = self.problem.grid.steps
        index = np.clip(np.searchsorted(grid_times, times[:K], side="right") - 1, 0, max(end, 1) - 1)
        u = u[index]
        x = simulate(self.discrete, x[0], u)
        entry = int(first_entry(self.problem, x[None], target)[0])
        return x, u, entry if entry > 0 else min(end, K)

    def _start_outside(self, values, slot, before, target) -> None:
        """The start's y5: the first state, else output row, of the target's band that `before` lies outside."""
        p = self.problem
        values[slot.y5] = 0.0
        for block in slot.y5_out:
            values[block] = 0.0
        outside = np.flatnonzero(np.abs(before - target.x_ss) > p.state_margin(target))
        H, lo, hi = p.output_rows(target)
        rows = np.flatnonzero((H @ before > hi) | (H @ before < lo)) if len(H) else np.empty(0, int)
        if rows.size and not outside.size:
            r = int(rows[0])
            index = next(i for i, q in enumerate(p.products) if q is target)
            values[slot.y5_out[index][r, 1 if H[r] @ before > hi[r] else 0]] = 1.0
            return
        j = int(outside[0]) if outside.size else 0
        values[slot.y5[j, 1 if before[j] > target.x_ss[j] else 0]] = 1.0

    def _slot_start(self, values, slot, x, u, end, target):
        p = self.problem
        K = p.grid.steps
        if len(u) < K:  # a plan on a shorter grid: hold its last input, follow the PWA model
            u = np.vstack([u, np.repeat(u[-1:], K - len(u), axis=0)])
            x = simulate(self.discrete, x[0], u)
        values[slot.x] = x
        values[slot.u] = u
        values[slot.y4] = 0.0
        values[slot.y4[end - 1]] = 1.0
        values[slot.theta] = p.grid.times[end]
        self._start_outside(values, slot, x[end - 1], target)
        if slot.w.size:
            w = u.copy()
            w[end:] = 0.0
            values[slot.w] = w
        self.dynamics.start(values, slot, x, u)

    # ------------------------------------------------------------------ reading the solution

    def _schedule(self, result: HighsRun) -> Schedule:
        p = self.problem
        v = result.values
        T = float(v[self.T])
        y = v[self.y] > 0.5
        Th = v[self.Th]
        grid_t = p.grid.times
        plans, start = [], 0.0
        for s, slot in enumerate(self.slots):
            prod = int(np.argmax(y[:, s]))
            end_index = int(np.argmax(v[slot.y4])) + 1
            theta = float(grid_t[end_index])
            production = float(Th[:, s].sum())
            plans.append(SlotPlan(product=p.products[prod].name, start=start, transition_time=theta,
                                  production_time=production, amount=production * p.products[prod].production_rate,
                                  grid_times=grid_t.copy(), x=np.clip(v[slot.x], p.x_min, p.x_max),
                                  u=np.clip(v[slot.u], p.u_min, p.u_max), end_index=end_index))
            start += theta + production
        economics = self._economics(plans, T)
        solver = self.level.report(result, "integrated MILP", encoding=self.settings.encoding)
        return Schedule(products=p.product_names, state_names=list(p.state_names), input_names=list(p.input_names),
                        slots=plans, cycle_time=T, economics=economics, solver=solver,
                        x_ss={q.name: q.x_ss for q in p.products}, u_ss={q.name: q.u_ss for q in p.products})

    def _economics(self, plans, T) -> CycleEconomics | None:
        return cycle_economics(self.problem, plans, T)
