"""The integrated scheduling and control MILP on a PWA model (paper problem 43), solved by HiGHS.

Built once from a :class:`SchedulingProblem` and a continuous-time :class:`PWAModel`; every
transition uses the problem's :class:`TransitionGrid`, on which each piece is discretized
exactly (zero-order hold) for every step length.

Variables per slot s: the assignment y_ps (eqs. 8-9), production times Theta_ps (12-14), the
transition time theta_s (30), states x_s,k on the grid points k = 0..K and inputs u_s,k on the
steps k = 0..K-1 (19, 24-26), the end-of-transition binaries y4_s,k (27-28) and y5_s (29), the
piece selection (20-23) and, for priced inputs, w_s,k = u_s,k while the transition lasts (the
transition term of eq. 41).  The linking rows (31-36) start every transition from the previous
slot's product (slot 1 from the last: the cycle repeats); the targets (37-38) are the product's
steady state.

Objective: the cycle's revenue minus input costs (transition and production) minus inventory
(Table 6's term, with Theta_p^2 as a PWL); divided by T_c it is the profit per unit time (39).
With T_c free, Dinkelbach's iterations maximize the ratio exactly.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import itertools
import time
from dataclasses import dataclass

import highspy
import numpy as np

from ..errors import SolverFailure, SolverInputError
from ..pwa.model import PWAModel
from ..quiet import native_stdout_silenced
from .linear import INF, LinearModel
from .problem import MILPSettings, ProductData, SchedulingProblem, TransitionGrid, row_range
from .report import CycleEconomics, SolverReport
from .schedule import Schedule, SlotPlan
from .transitions import first_entry, earliest_entry, reachable_boxes, simulate

__all__ = ["IntegratedMILP", "SchedulingLevel", "cycle_economics", "GROUPS", "HIGHS_VERSION"]

try:
    HIGHS_VERSION = importlib.metadata.version("highspy")
except importlib.metadata.PackageNotFoundError:  # pragma: no cover
    HIGHS_VERSION = "?"

GROUPS = {
    "assignment": "product assignment (eqs. 8-9)",
    "demand": "production and demand (eqs. 10-11)",
    "production": "production time (eqs. 12-14)",
    "timing": "timing (eqs. 15-18)",
    "dynamics": "PWA dynamics and piece selection (eqs. 19-23)",
    "moves": "input moves (eq. 26)",
    "end": "end of transition (eqs. 27-30)",
    "linking": "linking (eqs. 31-38)",
    "cost": "transition input cost (eqs. 41-42)",
    "inventory": "inventory cost",
    "cuts": "transition-time bounds",
}


@dataclass
class _SlotVariables:
    x: np.ndarray       # (K + 1, nx)
    u: np.ndarray       # (K, nu)
    y4: np.ndarray      # (K,) end at grid point k + 1
    y5: np.ndarray      # (nx, 2) which state left which side of the band last
    theta: int
    w: np.ndarray       # (K, nu) or empty
    selection: list = None  # per step: (lam, xi) for "hull", list of interval binaries for "bigm"
    y5_out: list = None  # per product, (rows, 2): which of its output rows left which side of its band last


@dataclass
class _SquarePWL:
    """v^2 ~ start^2 + slopes @ delta for v = start + width sum(delta) = cols @ vals, delta in [0, 1]
    (incremental form; `order` binaries fill the segments in order, needed where v^2 is rewarded)."""

    cols: np.ndarray
    vals: np.ndarray
    start: float
    width: float
    delta: np.ndarray
    slopes: np.ndarray
    order: np.ndarray

    @classmethod
    def build(cls, lm: LinearModel, cols, vals, lo: float, hi: float, segments: int, *, ordered: bool = True):
        width = (hi - lo) / segments
        delta = lm.variables(segments, 0.0, 1.0)
        order = lm.binaries(segments - 1) if ordered else np.empty(0, int)
        for j in range(len(order)):
            lm.row([delta[j + 1], order[j]], [1.0, -1.0], -INF, 0.0, "inventory")
            lm.row([order[j], delta[j]], [1.0, -1.0], -INF, 0.0, "inventory")
        cols, vals = np.asarray(cols), np.asarray(vals, float)
        lm.row(np.append(cols, delta), np.append(vals, -width * np.ones(segments)), lo, lo, "inventory")
        points = lo + width * np.arange(segments + 1)
        return cls(cols=cols, vals=vals, start=lo, width=width, delta=delta, slopes=np.diff(points ** 2), order=order)

    def fill(self, values: np.ndarray) -> None:
        filled = np.clip((values[self.cols] @ self.vals - self.start) / self.width - np.arange(len(self.delta)), 0, 1)
        values[self.delta] = filled
        values[self.order] = (filled[1:] > 0).astype(float)


class SchedulingLevel:
    """The scheduling level of problem (43) on a :class:`LinearModel`, and its HiGHS solve.

    :class:`IntegratedMILP` (with the PWA transition dynamics) and the decomposition's
    sequencing MILP (over planned transitions) each hold one (``level``, composition): it owns
    the cycle time T, the assignment binaries y and the production times Theta, and builds the
    assignment, production, pair-flow and inventory rows and the objective's production and
    inventory terms; it solves the built model on HiGHS (Dinkelbach's iterations for a free
    cycle time), reports the result and names the infeasible constraint groups.

    Parameters
    ----------
    problem : SchedulingProblem
    settings : MILPSettings
    lm : LinearModel
        The model it adds its variables (first) and rows to.
    """

    schedules_cycle = True
    """A whole cycle (assignment, production, inventory, Dinkelbach for a free T_c); False: one transition."""

    def __init__(self, problem: SchedulingProblem, settings: MILPSettings, lm: LinearModel):
        self.problem, self.settings, self.lm = problem, settings, lm
        P = len(problem.products)
        self.n_slots = S = self.slot_count()
        self.T = self.cycle_time_column()
        self.y = lm.binaries((P, S))
        self.Th = lm.variables((P, S), 0.0, problem.max_cycle_time)
        self.inventory = None
        """Per product with an inventory cost its square's :class:`_SquarePWL` (free T_c: also ``"cycle"``,
        T_c^2, and ``"one"``, a column fixed at 1 for the constant), from :meth:`inventory_rows`."""
        self._csc = None

    def slot_count(self) -> int:
        """S, the slots of the cycle."""
        return self.problem.n_slots

    def cycle_time_column(self) -> int:
        """T_c's column: fixed to the problem's cycle time, or free within its bounds."""
        p = self.problem
        if p.cycle_time is not None:
            return self.lm.variables((), p.cycle_time, p.cycle_time)
        return self.lm.variables((), *p.cycle_time_bounds)

    # ------------------------------------------------------------------ rows and objective terms

    def assignment_rows(self) -> None:
        """Every product in a slot at least once, one product per slot (eqs. 8-9), the fixed first and last."""
        lm, p, P, S = self.lm, self.problem, len(self.problem.products), self.n_slots
        for prod in range(P):
            if S == P:
                lm.row(self.y[prod], 1.0, 1.0, 1.0, "assignment")
            else:
                lm.row(self.y[prod], 1.0, 1.0, INF, "assignment")
                for s in range(S):
                    lm.row([self.y[prod, s], self.y[prod, s - 1]], 1.0, -INF, 1.0, "assignment")
        for s in range(S):
            lm.row(self.y[:, s], 1.0, 1.0, 1.0, "assignment")
        if p.first_product is not None:
            lm.fix(self.y[p.product_names.index(p.first_product), 0], 1.0)
        if p.last_product is not None:
            lm.fix(self.y[p.product_names.index(p.last_product), S - 1], 1.0)

    def production_rows(self, thetas) -> None:
        """Production only in assigned slots, the demands (eqs. 10-11), and the cycle's timing over the
        slots' transition times `thetas` (columns)."""
        lm, p, P, S = self.lm, self.problem, len(self.problem.products), self.n_slots
        T_max = p.max_cycle_time
        for prod in range(P):
            if not p.products[prod].makeable:
                lm.fix(self.Th[prod], 0.0)
            for s in range(S):
                lm.row([self.Th[prod, s], self.y[prod, s]], [1.0, -T_max], -INF, 0.0, "production")
            G, d = p.products[prod].production_rate, p.products[prod].demand_rate
            lm.row(np.append(self.Th[prod], self.T), np.append(np.full(S, G), -d), 0.0, INF, "demand")
        cols = np.concatenate([list(thetas), self.Th.ravel(), [self.T]])
        vals = np.concatenate([np.ones(S), np.ones(P * S), [-1.0]])
        lm.row(cols, vals, -INF, 0.0, "timing")

    def pair_flow(self, possible: np.ndarray) -> np.ndarray:
        """z_pqs = y_p,s-1 y_q,s (exact for binary y through the two flow rows); impossible pairs fixed to 0."""
        lm, P, S = self.lm, len(self.problem.products), self.n_slots
        z = lm.variables((P, P, S), 0.0, 1.0)
        lm.fix(z[~possible | np.eye(P, dtype=bool)], 0.0)
        for s in range(S):
            for prod in range(P):
                lm.row(np.append(z[prod, :, s], self.y[prod, s - 1]), np.append(np.ones(P), -1.0), 0.0, 0.0,
                       "assignment")
                lm.row(np.append(z[:, prod, s], self.y[prod, s]), np.append(np.ones(P), -1.0), 0.0, 0.0, "assignment")
        return z

    def inventory_rows(self) -> None:
        """The inventory term's squares as PWLs, for products with an inventory cost.

        Fixed T_c: Theta_p^2 on [0, T_c].  Free T_c: the cycle's inventory c_p G_p (Theta_p T_c - Theta_p^2) / 2
        holds the product Theta_p T_c; written as c_p G_p (T_c^2 - (2 Theta_p - T_c)^2) / 8 (the difference of
        squares), it needs T_c^2 on [0, T_max] (convex in a cost: no binaries) and (2 Theta_p - T_c)^2 on
        [-T_max, T_max] (ordered segments, twice as many), so that Dinkelbach's iterations stay MILPs.
        """
        lm, p, S = self.lm, self.problem, self.n_slots
        if not any(prod.inventory_cost > 0 for prod in p.products):
            return
        n = self.settings.inventory_segments
        self.inventory = {}
        if p.cycle_time is not None:
            for prod in self._stocked():
                self.inventory[prod] = _SquarePWL.build(lm, self.Th[prod], np.ones(S), 0.0, p.cycle_time, n)
            return
        T_max = p.max_cycle_time
        self.inventory["cycle"] = _SquarePWL.build(lm, [self.T], [1.0], 0.0, T_max, 4 * n, ordered=False)
        self.inventory["one"] = lm.variables((), 1.0, 1.0)
        for prod in self._stocked():
            self.inventory[prod] = _SquarePWL.build(lm, np.append(self.Th[prod], self.T),
                                                    np.append(np.full(S, 2.0), -1.0), -T_max, T_max, 2 * n)

    def _stocked(self) -> list[int]:
        return [prod for prod, q in enumerate(self.problem.products) if q.inventory_cost > 0]

    def production_objective(self, cost: np.ndarray) -> None:
        """Revenue minus the steady input cost of every hour of production (eqs. 40-41)."""
        p = self.problem
        prices = p.input_price_vector
        for prod_index, prod in enumerate(p.products):
            cost[self.Th[prod_index]] += prod.price * prod.production_rate - prices @ prod.u_ss

    def inventory_objective(self, cost: np.ndarray) -> None:
        """- sum_p c_p G_p (Theta_p T_c - Theta_p^2) / 2 per cycle through the PWLs of :meth:`inventory_rows`."""
        p = self.problem
        if not self.inventory:
            return
        for prod in self._stocked():
            q, square = p.products[prod], self.inventory[prod]
            factor = q.inventory_cost * q.production_rate / 2
            if p.cycle_time is not None:
                cost[self.Th[prod]] -= factor * p.cycle_time
                cost[square.delta] += factor * square.slopes
            else:
                cycle = self.inventory["cycle"]
                cost[cycle.delta] -= factor / 4 * cycle.slopes
                cost[square.delta] += factor / 4 * square.slopes
                cost[self.inventory["one"]] += factor / 4 * square.start ** 2

    def inventory_start(self, values: np.ndarray) -> None:
        """The PWL columns of `values` (a complete solution's) from its T_c and Theta (exact filling)."""
        for square in (self.inventory or {}).values():
            if isinstance(square, _SquarePWL):
                square.fill(values)

    # ------------------------------------------------------------------ solving

    def size(self) -> dict:
        """Variables, binaries, constraints and nonzeros of the model."""
        return self.lm.size()

    def report(self, result: dict, method: str, **extra) -> SolverReport:
        """The typed report of a HiGHS `result` (as :meth:`optimize` returns it)."""
        return SolverReport(name=f"HiGHS {HIGHS_VERSION}", status=result["status"], method=method,
                            objective=result["objective"], solve_time=result["time"], model_size=self.size(),
                            time_limited=result["status"] != "Optimal", mip_gap=result["gap"], bound=result["bound"],
                            nodes=result["nodes"], **extra)

    def _highs(self, cost: np.ndarray, relaxed_groups=(), time_limit=None, gap=None, abs_gap=None, progress=None,
               node_limit=None):
        lm = self.lm
        h = _new_highs()
        h.setOptionValue("output_flag", bool(self.settings.verbose))
        h.setOptionValue("time_limit", float(time_limit if time_limit is not None else self.settings.time_limit))
        if node_limit is not None:
            h.setOptionValue("mip_max_nodes", int(node_limit))
        h.setOptionValue("mip_rel_gap", float(gap if gap is not None else self.settings.mip_gap))
        h.setOptionValue("threads", int(self.settings.threads))
        if abs_gap is not None:
            h.setOptionValue("mip_abs_gap", float(abs_gap))
        h.setOptionValue("random_seed", 0)
        lp = highspy.HighsLp()
        lp.num_col_ = lm.n_cols
        lp.num_row_ = lm.n_rows
        lb, ub = lm.bounds()
        lp.col_cost_ = -cost  # HiGHS minimizes
        lp.col_lower_ = lb
        lp.col_upper_ = ub
        row_lo = np.array(lm.row_lo)
        row_hi = np.array(lm.row_hi)
        if relaxed_groups:
            mask = np.isin(np.array(lm.row_group), list(relaxed_groups))
            row_lo[mask], row_hi[mask] = -INF, INF
        lp.row_lower_ = row_lo
        lp.row_upper_ = row_hi
        if self._csc is None:
            self._csc = lm.matrix()
        A = self._csc
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = A.indptr
        lp.a_matrix_.index_ = A.indices
        lp.a_matrix_.value_ = A.data
        lp.integrality_ = [highspy.HighsVarType.kInteger if flag else highspy.HighsVarType.kContinuous
                           for flag in lm.integrality]
        h.passModel(lp)
        if progress is not None:
            _subscribe_progress(h, progress)
        return h

    def optimize(self, cost, start: np.ndarray | None = None, **options):
        """Solve the built model with the objective `cost` (from `start`, a full column vector, if given) on
        HiGHS with `options` over the settings: a dict of status, values (the columns), time, gap, objective
        (the profit), bound and nodes."""
        h = self._highs(cost, **options)
        if start is not None:
            solution = highspy.HighsSolution()
            solution.col_value = list(start)
            solution.value_valid = True
            h.setSolution(solution)
        started = time.perf_counter()
        if h.run() == highspy.HighsStatus.kError:
            raise SolverFailure("HiGHS refused to run (status Error): for instance a `threads` setting other than "
                                "the first solve's in this process (HiGHS keeps one thread pool per process)", "Error")
        elapsed = time.perf_counter() - started
        status = h.modelStatusToString(h.getModelStatus())
        info = h.getInfo()
        has_solution = info.primal_solution_status == 2
        values = np.array(h.getSolution().col_value) if has_solution else None
        return {"status": status, "values": values, "time": elapsed, "gap": info.mip_gap,
                "objective": -info.objective_function_value if has_solution else None,
                "bound": -info.mip_dual_bound, "nodes": info.mip_node_count}

    def solve(self, profit_cost: np.ndarray, read, build_time: float, *, progress=None) -> Schedule:
        """Solve with HiGHS; a free cycle time runs Dinkelbach's iterations (each a MILP).

        Parameters
        ----------
        profit_cost : ndarray
            The cycle's profit N per column (maximized; over T_c with a free cycle time).
        read : callable
            ``read(result) -> Schedule``: the owner's reading of a solution.
        build_time : float
            Seconds the owner took to build the model (reported).
        progress : callable, optional
            Called with a dict (time, objective, bound, gap[, nodes]) while HiGHS works.

        Returns
        -------
        Schedule
            With ``solver.status`` HiGHS's model status (``"Optimal"``, or ``"Time limit
            reached"`` for a best-found schedule with its gap).

        Raises
        ------
        SolverFailure
            No schedule was found (infeasible data: the message names the constraint groups
            whose relaxation makes the model feasible; or the time limit without a schedule).
        """
        started = time.perf_counter()
        iterations = []
        if self.problem.cycle_time is None and self.schedules_cycle:
            result, _, iterations = self.dinkelbach(profit_cost, progress=progress)
        else:
            result = self.checked(self.optimize(profit_cost, progress=progress))
        schedule = read(result)
        schedule.solver.wall_time = time.perf_counter() - started
        schedule.solver.build_time, schedule.solver.dinkelbach = build_time, iterations
        return schedule

    def dinkelbach(self, profit_cost: np.ndarray, *, progress=None, max_iterations: int = 20, tolerance: float = 1e-6):
        """Dinkelbach's iterations for the largest profit per hour N / T_c with T_c free (N: `profit_cost`).

        Each iteration solves max N - lambda T_c (a MILP) and sets lambda to the N / T_c it found,
        until N - lambda T_c <= `tolerance` max(1, |N|): lambda is then the optimal ratio (to the
        MILP's gap).  The ratios increase strictly until then.

        Returns
        -------
        (result, ratio, iterations)
            The last solve (``optimize``'s dict), the lambda it was solved with, and per iteration
            lambda, T_c, N / T_c, status and time.

        Raises
        ------
        SolverFailure
            Not converged in `max_iterations` (status ``"not converged"``), or a MILP without a solution.
        """
        ratio, iterations = 0.0, []
        for _ in range(max_iterations):
            cost = profit_cost.copy()
            cost[self.T] -= ratio
            result = self.checked(self.optimize(cost, progress=progress))
            values = result["values"]
            numerator, T = float(profit_cost @ values), float(values[self.T])
            iterations.append({"lambda": ratio, "cycle_time": T, "profit_rate": numerator / T,
                               "status": result["status"], "time": result["time"]})
            if numerator - ratio * T <= tolerance * max(1.0, abs(numerator)):
                return result, ratio, iterations
            ratio = numerator / T
        raise SolverFailure(f"Dinkelbach: not converged in {max_iterations} iterations (profit per hour "
                            f"{ratio:.6g}, still rising)", "not converged")

    def checked(self, result: dict) -> dict:
        """`result` when it holds a solution; else SolverFailure with HiGHS's status (and, infeasible,
        the constraint groups whose relaxation makes the model feasible)."""
        if result["values"] is not None:
            return result
        status = result["status"]
        if status == "Infeasible":
            raise SolverFailure(f"HiGHS: the integrated MILP is infeasible; {self.diagnose()}", status)
        raise SolverFailure(f"HiGHS: no schedule found (status: {status}, {result['time']:.1f} s)", status)

    def diagnose(self) -> str:
        """Which constraint groups, each relaxed alone, make the model feasible."""
        culprits = []
        present = sorted(set(self.lm.row_group))
        for group in present:
            result = self.optimize(np.zeros(self.lm.n_cols), relaxed_groups=(group,), time_limit=10.0, gap=1.0)
            if result["values"] is not None:
                culprits.append(GROUPS.get(group, group))
        if not culprits:
            return "no single constraint group explains it (bounds or several groups together)" + self.data_causes()
        return "relaxing any one of these makes it feasible: " + "; ".join(culprits) + self.data_causes()

    def data_causes(self) -> str:
        """What in the data makes it infeasible, by product: the production hours the demands need
        against the cycle, and products whose steady state lies outside the problem's bounds."""
        p = self.problem
        causes = []
        for prod in p.products:
            z = np.concatenate([prod.x_ss, prod.u_ss])
            lo, hi = np.concatenate([p.x_min, p.u_min]), np.concatenate([p.x_max, p.u_max])
            outside = np.flatnonzero((z < lo - 1e-9) | (z > hi + 1e-9))
            if outside.size:
                names = list(p.state_names) + list(p.input_names)
                d = outside[0]
                causes.append(f"product {prod.name}: its steady state {names[d]} = {z[d]:g} lies outside "
                              f"[{lo[d]:g}, {hi[d]:g}]")
        longest = p.cycle_time if p.cycle_time is not None else (p.cycle_time_bounds or (0.0, np.inf))[1]
        if np.isfinite(longest) and self.schedules_cycle:
            hours = {prod.name: prod.demand_rate * longest / prod.production_rate for prod in p.products
                     if prod.production_rate > 0}
            if sum(hours.values()) > longest:
                needed = ", ".join(f"{name} {h:.3g} h" for name, h in hours.items())
                causes.append(f"the demands need {sum(hours.values()):.3g} h of production ({needed}) in a "
                              f"{longest:.3g} h cycle")
        return "".join(f"; {cause}" for cause in causes)


class TransitionLevel(SchedulingLevel):
    """The scheduling level of one transition p -> q (:class:`TransitionMILP`): one slot, T = 0, no production,
    no assignment rows (the transition MILP fixes the products)."""

    schedules_cycle = False

    def slot_count(self) -> int:
        return 1

    def cycle_time_column(self) -> int:
        return self.lm.variables((), 0.0, 0.0)

    def assignment_rows(self) -> None:
        """None: the products are fixed."""

    def production_rows(self, thetas) -> None:
        """No production: every Theta fixed to 0."""
        self.lm.fix(self.Th, 0.0)

    def inventory_rows(self) -> None:
        """None: nothing is produced."""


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
        self.piece_lo, self.piece_hi = self._piece_boxes()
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

    def _piece_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """[lo, hi] of every piece in every dimension of z, intersected with the problem's bounds."""
        m = self.model
        lo = np.tile(self.z_lo, (m.n_pieces, 1))
        hi = np.tile(self.z_hi, (m.n_pieces, 1))
        for piece, cell in enumerate(np.ndindex(*m.cells_shape)):
            for axis, d in enumerate(m.partitioned):
                lo[piece, d] = max(lo[piece, d], m.breakpoints[axis][cell[axis]])
                hi[piece, d] = min(hi[piece, d], m.breakpoints[axis][cell[axis] + 1])
        return lo, hi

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
            self.slots.append(_SlotVariables(x=x, u=u, y4=y4, y5=y5, theta=theta, w=w, selection=[], y5_out=y5_out))
        self._fix_slots()
        level.assignment_rows()
        level.production_rows([slot.theta for slot in self.slots])
        for index, slot in enumerate(self.slots):
            self._dynamics_rows(slot)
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

    def _dynamics_rows(self, slot: _SlotVariables):
        if self.settings.encoding == "hull":
            self._hull_rows(slot)
        else:
            self._bigm_rows(slot)

    def _hull_rows(self, slot):
        lm, nx = self.lm, len(self.problem.state_names)
        lo, hi = self.piece_lo, self.piece_hi
        valid = np.all(lo <= hi, axis=1)
        pieces = np.flatnonzero(valid)
        n = self.model.n_inputs
        for k, disc in enumerate(self.discrete):
            lam = lm.binaries(len(pieces))
            xi = lm.variables((len(pieces), n), np.minimum(lo[pieces], 0.0), np.maximum(hi[pieces], 0.0))
            slot.selection.append((lam, xi, pieces))
            lm.row(lam, 1.0, 1.0, 1.0, "dynamics")
            z = np.concatenate([slot.x[k], slot.u[k]])
            J = len(pieces)
            # per piece j, in this order: lam_j lo_j <= xi_j,d (>= 0) and xi_j,d <= lam_j hi_j (<= 0)
            box_lo = np.tile([0.0, -INF], J)
            box_hi = np.tile([INF, 0.0], J)
            for d in range(n):
                lm.row(np.append(xi[:, d], z[d]), np.append(-np.ones(J), 1.0), 0.0, 0.0, "dynamics")
                cols = np.repeat(np.column_stack([xi[:, d], lam]), 2, axis=0)
                vals = np.column_stack([np.ones(2 * J), -np.column_stack([lo[pieces, d], hi[pieces, d]]).ravel()])
                lm.rows(cols, vals, box_lo, box_hi, "dynamics")
            blocks = np.column_stack([xi, lam])  # per piece j: xi_j (n columns), lam_j
            for i in range(nx):
                coefficients = np.column_stack([disc.A[pieces, i], disc.B[pieces, i], disc.C[pieces, i]])
                lm.row(np.append(slot.x[k + 1, i], blocks.ravel()), np.append(1.0, -coefficients.ravel()),
                       0.0, 0.0, "dynamics")

    def _bigm_rows(self, slot):
        lm, m = self.lm, self.model
        p = self.problem
        nx = len(p.state_names)
        n_part = len(m.partitioned)
        z_lo, z_hi = self.z_lo, self.z_hi
        for k, disc in enumerate(self.discrete):
            z = np.concatenate([slot.x[k], slot.u[k]])
            intervals = []
            for axis, d in enumerate(m.partitioned):
                bp = m.breakpoints[axis]
                b = lm.binaries(len(bp) - 1)
                intervals.append(b)
                lm.row(b, 1.0, 1.0, 1.0, "dynamics")
                lm.row(np.append(b, z[d]), np.append(-bp[:-1], 1.0), 0.0, INF, "dynamics")
                lm.row(np.append(b, z[d]), np.append(-bp[1:], 1.0), -INF, 0.0, "dynamics")
            slot.selection.append(intervals)
            for piece, cell in enumerate(np.ndindex(*m.cells_shape)):
                if np.any(self.piece_lo[piece] > self.piece_hi[piece]):
                    lm.row([intervals[a][cell[a]] for a in range(n_part)], 1.0, -INF, n_part - 1, "dynamics")
                    continue
                selectors = [intervals[a][cell[a]] for a in range(n_part)]
                for i in range(nx):
                    a = np.concatenate([disc.A[piece, i], disc.B[piece, i]])
                    c = disc.C[piece, i]
                    low = c + np.minimum(a * z_lo, a * z_hi).sum()
                    high = c + np.maximum(a * z_lo, a * z_hi).sum()
                    m_up = p.x_max[i] - low      # max of x' - a z - c
                    m_down = high - p.x_min[i]   # max of a z + c - x'
                    cols = np.concatenate([[slot.x[k + 1, i]], z, selectors])
                    lm.row(cols, np.concatenate([[1.0], -a, np.full(n_part, m_up)]), -INF, c + n_part * m_up,
                           "dynamics")
                    lm.row(cols, np.concatenate([[1.0], -a, np.full(n_part, -m_down)]), c - n_part * m_down, INF,
                           "dynamics")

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
        p, m = self.problem, self.model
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
        for k, selection in enumerate(slot.selection):
            z = np.concatenate([x[k], u[k]])
            if self.settings.encoding == "hull":
                lam, xi, pieces = selection
                values[lam] = 0.0
                values[xi] = 0.0
                j = int(np.searchsorted(pieces, m.locate(z)))
                values[lam[j]] = 1.0
                values[xi[j]] = z
            else:
                index = m.interval_indices(z)[0]
                for axis, binaries in enumerate(selection):
                    values[binaries] = 0.0
                    values[binaries[index[axis]]] = 1.0

    # ------------------------------------------------------------------ reading the solution

    def _schedule(self, result: dict) -> Schedule:
        p = self.problem
        v = result["values"]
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


_BANNER_SHOWN = [False]


def _new_highs() -> highspy.Highs:
    """A HiGHS instance; the first one of the process prints a banner on stdout before any
    option applies, so it is created with the C-level stdout sent to /dev/null."""
    if _BANNER_SHOWN[0]:
        return highspy.Highs()
    _BANNER_SHOWN[0] = True
    with native_stdout_silenced():
        return highspy.Highs()


def _subscribe_progress(h, progress, every: float = 0.5) -> None:
    """Report improving solutions at once and the search state at most every `every` seconds."""
    last = [-every]

    def report(out, force=False):
        if force or out.running_time - last[0] >= every:
            last[0] = out.running_time
            progress({"time": out.running_time, "objective": -out.mip_primal_bound, "bound": -out.mip_dual_bound,
                      "gap": out.mip_gap, "nodes": out.mip_node_count})

    h.cbMipImprovingSolution.subscribe(lambda event: report(event.data_out, force=True))
    h.cbMipInterrupt.subscribe(lambda event: report(event.data_out))


def cycle_economics(problem: SchedulingProblem, plans: list[SlotPlan], T: float) -> CycleEconomics:
    """Revenue, costs by category, inventory and profit per hour of cycle (and per cycle) of a plan.

    Transition input costs integrate the planned inputs over the transition (eq. 42), or use
    the measured integral of a plant-checked transition (``SlotPlan.transition_use``);
    production costs use the product's steady input; inventory is
    sum_p c_p (G_p - W_p / T_c) Theta_p / 2 evaluated exactly; a demand D_p = d_p T_c the plan does not
    make costs its shortfall price per unit missing.
    """
    products = {q.name: q for q in problem.products}
    prices = problem.input_price_vector
    revenue = 0.0
    costs: dict[str, float] = {}
    inventory = shortfall = 0.0
    produced = {name: 0.0 for name in products}
    for plan in plans:
        q = products[plan.product]
        produced[plan.product] += plan.production_time
        if plan.transition_use is not None:
            transition_use = plan.transition_use
        else:
            h = np.diff(plan.grid_times)[: plan.end_index]
            transition_use = (plan.u[: plan.end_index] * h[:, None]).sum(axis=0)
        for i, name in enumerate(problem.input_names):
            if prices[i] > 0:
                label = problem.input_prices[name].label
                spent = prices[i] * (transition_use[i] + q.u_ss[i] * plan.production_time)
                costs[label] = costs.get(label, 0.0) + spent
    for name, theta in produced.items():
        q = products[name]
        revenue += q.price * q.production_rate * theta
        amount = q.production_rate * theta
        inventory += q.inventory_cost * (q.production_rate - amount / T) * theta / 2
        missing = q.demand_rate * T - amount
        if missing > 1e-6 * q.demand_rate * T:  # beyond the solver's tolerance on the demand rows
            shortfall += q.shortfall_cost * missing / T
    per_hour = {label: value / T for label, value in costs.items()}
    profit = (revenue - sum(costs.values())) / T - inventory - shortfall
    return CycleEconomics(revenue=revenue / T, costs=per_hour, inventory=inventory, profit=profit, cycle_time=T,
                          shortfall=shortfall,
                          amounts={name: products[name].production_rate * theta for name, theta in produced.items()},
                          demands={name: q.demand_rate * T for name, q in products.items()})
