"""The scheduling level of problem (43): the cycle time, assignment and production times, their rows, and the solve.

:class:`SchedulingLevel` owns the cycle time T_c, the assignment binaries y_ps (eqs. 8-9) and the production
times Theta_ps (12-14), the demand, timing and inventory rows, and the objective's production and inventory
terms (Table 6's term, with Theta_p^2 as a PWL: :class:`~.encoding.SquarePWL`); it solves the model on HiGHS
(Dinkelbach's iterations for a free T_c, so that N / T_c is maximized exactly) and names the infeasible
constraint groups.  The integrated MILP, the pair MILPs (:class:`TransitionLevel`) and the sequencing MILP
each compose one.
"""

from __future__ import annotations

import time
import numpy as np

from ..errors import SolverFailure
from .encoding import SquarePWL
from .highs import HIGHS_VERSION, HighsRun, run_highs
from .linear import INF, LinearModel
from .problem import MILPSettings, SchedulingProblem
from .report import SolverReport
from .schedule import Schedule

__all__ = ["GROUPS", "SchedulingLevel", "TransitionLevel"]

#: The constraint groups of the MILPs (the rows' tags), as the infeasibility diagnosis names them.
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
        self.shortfall = lm.variables(P, 0.0, INF) if problem.soft_demands else None
        """sigma_p, the amount of each demand missed (``soft_demands``; None: the demands are hard)."""
        self.inventory = None
        """Per product with an inventory cost its square's :class:`SquarePWL` (free T_c: also ``"cycle"``,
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
            cols, vals = np.append(self.Th[prod], self.T), np.append(np.full(S, G), -d)
            if self.shortfall is not None:  # G sum_s Theta_ps + sigma_p >= d_p T_c
                cols, vals = np.append(cols, self.shortfall[prod]), np.append(vals, 1.0)
            lm.row(cols, vals, 0.0, INF, "demand")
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
                self.inventory[prod] = SquarePWL.build(lm, self.Th[prod], np.ones(S), 0.0, p.cycle_time, n)
            return
        T_max = p.max_cycle_time
        self.inventory["cycle"] = SquarePWL.build(lm, [self.T], [1.0], 0.0, T_max, 4 * n, ordered=False)
        self.inventory["one"] = lm.variables((), 1.0, 1.0)
        for prod in self._stocked():
            self.inventory[prod] = SquarePWL.build(lm, np.append(self.Th[prod], self.T),
                                                    np.append(np.full(S, 2.0), -1.0), -T_max, T_max, 2 * n)

    def _stocked(self) -> list[int]:
        return [prod for prod, q in enumerate(self.problem.products) if q.inventory_cost > 0]

    def production_objective(self, cost: np.ndarray) -> None:
        """Revenue minus the steady input cost of every hour of production (eqs. 40-41)."""
        p = self.problem
        prices = p.input_price_vector
        for prod_index, prod in enumerate(p.products):
            cost[self.Th[prod_index]] += prod.price * prod.production_rate - prices @ prod.u_ss
            if self.shortfall is not None:
                cost[self.shortfall[prod_index]] -= prod.shortfall_cost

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
            if isinstance(square, SquarePWL):
                square.fill(values)

    # ------------------------------------------------------------------ solving

    def size(self) -> dict:
        """Variables, binaries, constraints and nonzeros of the model."""
        return self.lm.size()

    def report(self, result: HighsRun, method: str, **extra) -> SolverReport:
        """The typed report of a HiGHS `result` (as :meth:`optimize` returns it)."""
        return SolverReport(name=f"HiGHS {HIGHS_VERSION}", status=result.status, method=method,
                            objective=result.objective, solve_time=result.time, model_size=self.size(),
                            time_limited=result.status != "Optimal", mip_gap=result.gap, bound=result.bound,
                            nodes=result.nodes, **extra)

    def optimize(self, cost, start: np.ndarray | None = None, **options) -> HighsRun:
        """Solve the built model with the objective `cost` (maximized; from `start`, a full column vector, if
        given) on HiGHS with `options` over the settings (:func:`~.highs.run_highs`)."""
        if self._csc is None:
            self._csc = self.lm.matrix()
        return run_highs(self.lm, cost, self.settings, matrix=self._csc, start=start, **options)

    def solve(self, profit_cost: np.ndarray, read, build_time: float, *, progress=None) -> Schedule:
        """Solve with HiGHS; a free cycle time runs Dinkelbach's iterations (each a MILP).

        Parameters
        ----------
        profit_cost : ndarray
            The cycle's profit N per column (maximized; over T_c with a free cycle time).
        read : callable
            ``read(result: HighsRun) -> Schedule``: the owner's reading of a solution.
        build_time : float
            Seconds the owner took to build the model (reported).
        progress : callable, optional
            Called with a :class:`~.progress.MipProgress` while HiGHS works.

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
            The last solve (a :class:`~.highs.HighsRun`), the lambda it was solved with, and per iteration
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
            values = result.values
            numerator, T = float(profit_cost @ values), float(values[self.T])
            iterations.append({"lambda": ratio, "cycle_time": T, "profit_rate": numerator / T,
                               "status": result.status, "time": result.time})
            if numerator - ratio * T <= tolerance * max(1.0, abs(numerator)):
                return result, ratio, iterations
            ratio = numerator / T
        raise SolverFailure(f"Dinkelbach: not converged in {max_iterations} iterations (profit per hour "
                            f"{ratio:.6g}, still rising)", "not converged")

    def checked(self, result: HighsRun) -> HighsRun:
        """`result` when it holds a solution; else SolverFailure with HiGHS's status (and, infeasible,
        the constraint groups whose relaxation makes the model feasible)."""
        if result.values is not None:
            return result
        status = result.status
        if status == "Infeasible":
            raise SolverFailure(f"HiGHS: the integrated MILP is infeasible; {self.diagnose()}", status)
        raise SolverFailure(f"HiGHS: no schedule found (status: {status}, {result.time:.1f} s)", status)

    def diagnose(self) -> str:
        """Which constraint groups, each relaxed alone, make the model feasible."""
        culprits = []
        present = sorted(set(self.lm.row_group))
        for group in present:
            result = self.optimize(np.zeros(self.lm.n_cols), relaxed_groups=(group,), time_limit=10.0, gap=1.0)
            if result.values is not None:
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
