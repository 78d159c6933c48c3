"""Solving problem (43) by its structure: transitions per product pair, then the sequence.

Every slot's transition starts at the previous product's steady state and ends in the next
product's band (eqs. 31-38), so its trajectory depends on the pair (p, q) alone; the slots are
coupled only through the time they take (eqs. 15-18) and what they cost (eq. 41).  Hence:

1. every p -> q transition is planned by the slot block of (43) alone (the same rows:
   dynamics 19-23, bounds 24-26, end of transition 27-30, linking, cost), minimizing
   mu theta + input cost, where mu is the value of an hour of production (the largest
   production margin: spare time goes to the most profitable product);
2. the sequencing MILP (assignment, production, demand, timing, inventory, profit) selects
   one planned transition per slot through z_pqs = y_p,s-1 y_q,s.

The plan is feasible for (43) by construction.  A valid upper bound comes from the same
sequencing MILP with every transition replaced by its bounds (theta >= tau_pq from the
reachable sets, mu theta + cost >= the pair MILP's dual bound): the gap reported is
(bound - profit) / profit.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from concurrent.futures import as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from ..errors import SolverFailure, SolverInputError
from ..parallel import process_pool
from ..pwa.model import PWAModel
from .linear import INF, LinearModel
from .economics import cycle_economics
from .highs import HighsRun
from .level import SchedulingLevel
from .transition_milp import TransitionMILP
from .problem import MILPSettings, ProductData, SchedulingProblem, TransitionGrid
from .progress import TransitionProgress
from .report import PairReport, PlantCheckReport
from .schedule import Schedule, SlotPlan
from .transition_cache import load_table, save_table, table_file
from .transitions import TransitionResult, first_entry, heuristic_transition, simulate

__all__ = ["START", "replan", "plan_transitions", "plan_transition", "SequencingMILP", "solve_schedule", "time_value",
           "sequence_schedule", "realizable_schedule", "TransitionCheck"]


def time_value(problem: SchedulingProblem) -> float:
    """mu: the largest production margin P_p G_p - c . u_ss,p (value of one more hour of production)."""
    prices = problem.input_price_vector
    return max(q.price * q.production_rate - prices @ q.u_ss for q in problem.products)


def plan_transitions(problem: SchedulingProblem, model: PWAModel, settings: MILPSettings | None = None, *,
                     progress=None) -> dict[tuple[int, int], TransitionResult]:
    """Plan every ordered pair's transition on the PWA model (one small MILP each).

    Each MILP starts from the simulated :func:`heuristic_transition` and stops at an absolute
    gap of ``1e-4 mu T_c`` (negligible against the cycle's value) or its time limit.  With
    ``settings.workers > 1`` the pairs are solved in that many processes (one HiGHS thread each).
    """
    settings = (settings or MILPSettings()).check().for_model(model)
    P = len(problem.products)
    pairs = list(itertools.permutations(range(P), 2))
    results = {}
    started = time.perf_counter()

    def done(result):
        results[(result.prev, result.nxt)] = result
        if progress is not None:
            progress(TransitionProgress(done=len(results), total=len(pairs),
                                        pair=(problem.products[result.prev].name, problem.products[result.nxt].name),
                                        time=time.perf_counter() - started))

    if settings.workers > 1 and len(pairs) > 1:
        single = dataclasses.replace(settings, threads=1)
        with process_pool(settings.workers) as pool:
            futures = [pool.submit(plan_transition, problem, model, single, a, b) for a, b in pairs]
            for future in as_completed(futures):
                done(future.result())
    else:
        for a, b in pairs:
            done(plan_transition(problem, model, settings, a, b))
    return {pair: results[pair] for pair in pairs}


def _pair_table(problem, model, settings, progress, cache_dir) -> tuple[dict, Path | None]:
    """(the pair table, the cache file it was read from or None): read from `cache_dir` when it holds the
    table of this problem, model, settings and code (:mod:`.transition_cache`), else planned and written there."""
    cache_file = table_file(cache_dir, problem, model, settings) if cache_dir is not None else None
    cached = load_table(cache_file) if cache_file is not None else None
    pairs = list(itertools.permutations(range(len(problem.products)), 2))
    if cached is not None and set(cached) == set(pairs):
        return {pair: cached[pair] for pair in pairs}, cache_file
    table = plan_transitions(problem, model, settings, progress=progress)
    if cache_file is not None:
        save_table(cache_file, table)
    return table, None


#: Parts the last step of a planned transition is cut into for the second pass (at most; each
#: part at least one control step).
END_REFINEMENT_PARTS = 8


def plan_transition(problem: SchedulingProblem, model: PWAModel, settings: MILPSettings, a: int,
                    b: int) -> TransitionResult:
    """The a -> b transition minimizing mu theta + input cost (see :func:`plan_transitions`).

    The pair MILP on the problem's grid; with ``settings.refine_transition_ends`` (and where
    the step the transition ended in spans two control steps or more) a second pass on that
    grid with the step cut into parts, so that a transition ending between two coarse grid
    points is not rounded up to the later one.  The bounds returned are valid for both grids.
    """
    started = time.perf_counter()
    mu = time_value(problem)
    probe = TransitionMILP(problem, model, (a, b), settings, time_value=mu, build=False)
    if not np.isfinite(probe.time_bound):
        return _no_transition(a, b, f"Unreachable: {probe.unreachable_reason()}", np.inf, np.inf, started)
    guess = heuristic_transition(problem, probe.discrete, a, b)
    first = _solve_pair(problem, model, settings, (a, b), mu, guess)
    if first.x is None:
        return _no_transition(a, b, first.status, first.tau, first.bound, started)
    second = _refine_end(problem, model, settings, (a, b), mu, first) if settings.refine_transition_ends else None
    best = second if second is not None and second.x is not None and second.objective <= first.objective else first
    tau = first.tau if second is None else min(first.tau, second.tau)
    bound = first.bound if second is None else min(first.bound, second.bound)
    return TransitionResult(prev=a, nxt=b, status=best.status, x=best.x, u=best.u, end_index=best.end,
                            transition_time=best.theta, input_cost=best.cost, time_bound=tau,
                            objective_bound=min(bound, best.objective), solve_time=time.perf_counter() - started,
                            grid_times=best.grid.times[: best.end + 1])


def _no_transition(a: int, b: int, status: str, time_bound: float, objective_bound: float,
                   started: float) -> TransitionResult:
    """A transition a -> b without a plan (unreachable, or no solution found), with its bounds."""
    return TransitionResult(prev=a, nxt=b, status=status, x=None, u=None, end_index=None, transition_time=np.inf,
                            input_cost=np.inf, time_bound=time_bound, objective_bound=objective_bound,
                            solve_time=time.perf_counter() - started)


@dataclass
class _PairSolution:
    """One pass of a pair MILP: its grid, its plan (None when it found none) and its valid bounds."""

    grid: TransitionGrid
    status: str
    x: np.ndarray | None
    u: np.ndarray | None
    end: int | None
    theta: float
    cost: float
    tau: float
    """Lower bound on theta on this grid."""
    bound: float
    """Lower bound on mu theta + cost on this grid."""
    objective: float


def _solve_pair(problem, model, settings, pair, mu, guess) -> _PairSolution:
    """The pair MILP on `problem`'s grid, truncated by and started from `guess` when there is one."""
    milp = _truncated(problem, model, settings, guess, pair, mu)
    grid = milp.problem.grid
    if guess is not None:
        guess = (guess[0][: grid.steps + 1], guess[1][: grid.steps], guess[2])
    start = milp.start_vector([(pair[1], *guess)]) if guess is not None else None
    run = milp.level.optimize(milp.profit_cost, start=start, gap=settings.mip_gap / 10,
                              abs_gap=1e-4 * mu * problem.max_cycle_time,
                    time_limit=settings.transition_time_limit, node_limit=settings.transition_node_limit)
    # mu theta + cost >= mu tau (cost >= 0) and >= HiGHS's dual bound: both valid
    dual = -run.bound if run.bound is not None and np.isfinite(run.bound) else -np.inf
    tau = milp.time_bound
    bound = max(mu * tau, dual)
    values = run.values
    if values is None and guess is None:
        return _PairSolution(grid, run.status, None, None, None, np.inf, np.inf, tau, bound, np.inf)
    if values is None:  # HiGHS found nothing better in time: the simulated plan is feasible for the slot block
        x, u, end = guess
        status = f"{run.status} (simulated plan)"
    else:
        slot = milp.slots[0]
        end = int(np.argmax(values[slot.y4])) + 1
        x = np.clip(values[slot.x], problem.x_min, problem.x_max)  # within HiGHS's feasibility tolerance
        u = np.clip(values[slot.u], problem.u_min, problem.u_max)
        status = run.status
    theta = float(grid.times[end])
    cost = _input_cost(grid, problem.input_price_vector, u, end)
    return _PairSolution(grid, status, x, u, end, theta, cost, tau, bound, mu * theta + cost)


def _refine_end(problem, model, settings, pair, mu, first: _PairSolution) -> _PairSolution | None:
    """The second pass: `first`'s grid with the step its transition ended in cut into parts.

    Started from `first`'s inputs held over the parts (simulated on the finer grid); None
    where that step is already no longer than about two control steps.
    """
    k = first.end
    h = first.grid.step_lengths[k - 1]
    parts = min(END_REFINEMENT_PARTS, int(h / problem.grid.sample_time + 1e-9))
    if parts < 2:
        return None
    fine = dataclasses.replace(problem, grid=first.grid.split(k - 1, parts))
    probe = TransitionMILP(fine, model, pair, settings, time_value=mu, build=False)
    steps = np.concatenate([np.arange(k - 1), np.full(parts, k - 1), np.arange(k, first.grid.steps)])
    u = first.u[np.minimum(steps, len(first.u) - 1)]
    x = simulate(probe.discrete, problem.products[pair[0]].x_ss, u)
    end = int(first_entry(problem, x[None], problem.products[pair[1]])[0])
    return _solve_pair(fine, model, settings, pair, mu, (x, u, end) if end > 0 else None)


def _truncated(problem, model, settings, guess, pair, mu) -> TransitionMILP:
    """The pair's MILP on the grid points a better plan than the guess could end at (mu theta <= its
    objective); on the whole grid without a guess."""
    grid = problem.grid
    if guess is not None:
        x, u, end = guess
        value = mu * grid.times[end] + _input_cost(grid, problem.input_price_vector, u, end)
        last = max(int(np.searchsorted(grid.times, value / mu * (1 + 1e-9), side="right")) - 1, end)
        if last < grid.steps:
            lengths = tuple(float(h) for h in grid.step_lengths[:last])
            problem = dataclasses.replace(problem,
                                          grid=TransitionGrid(grid.sample_time, last, float(sum(lengths)), lengths))
    return TransitionMILP(problem, model, pair, settings, time_value=mu)


def _input_cost(grid: TransitionGrid, prices: np.ndarray, u: np.ndarray, end: int) -> float:
    """Priced inputs over the transition's first `end` steps of `grid` (eq. 42)."""
    h = grid.step_lengths[:end]
    return float((prices * u[:end] * h[:, None]).sum())


@dataclass
class _SequencedSlot:
    theta: int
    cost: int


class SequencingMILP:
    """The scheduling level of (43) over planned transitions (``relaxation``: over their bounds).

    Its scheduling level is a :class:`~.level.SchedulingLevel` (``level``); this class adds each
    slot's transition time and cost from the pair table.
    """

    def __init__(self, problem: SchedulingProblem, transitions: dict, settings: MILPSettings | None = None, *,
                 relaxation: bool = False):
        self.problem = problem
        self.settings = (settings or MILPSettings()).check()
        self.transitions = transitions
        self.relaxation = relaxation
        self.time_value = time_value(problem)
        started = time.perf_counter()
        self._build()
        self.build_time = time.perf_counter() - started

    def _build(self):
        p = self.problem
        lm = self.lm = LinearModel()
        level = self.level = SchedulingLevel(p, self.settings, lm)
        P, S = len(p.products), level.n_slots
        self.n_slots, self.T, self.y, self.Th = S, level.T, level.y, level.Th
        T_max = p.max_cycle_time
        if p.production_step is not None:  # Theta_ps = n_ps h: slots start on the control grid
            steps = lm.variables((P, S), 0.0, np.floor(T_max / p.production_step + 1e-9), integer=True)
            lm.rows(np.column_stack([self.Th.ravel(), steps.ravel()]), [1.0, -p.production_step], 0.0, 0.0,
                    "production")
        self.slots = [_SequencedSlot(theta=int(lm.variables((), 0.0, INF)), cost=int(lm.variables((), 0.0, INF)))
                      for _ in range(S)]
        theta = np.full((P, P), np.inf)
        cost = np.zeros((P, P))
        for (a, b), result in self.transitions.items():
            if self.relaxation:
                theta[a, b], cost[a, b] = result.time_bound, result.objective_bound
            else:
                theta[a, b], cost[a, b] = result.transition_time, result.input_cost
        possible = np.isfinite(theta) & np.isfinite(cost)
        theta, cost = np.where(possible, theta, 0.0), np.where(possible, cost, 0.0)
        level.assignment_rows()
        level.production_rows([slot.theta for slot in self.slots])
        self.z = level.pair_flow(possible)
        mu = self.time_value
        for s, slot in enumerate(self.slots):
            z = self.z[:, :, s].ravel()
            if self.relaxation:
                lm.row(np.append(slot.theta, z), np.append(1.0, -theta.ravel()), 0.0, INF, "cuts")
                lm.row(np.concatenate([[slot.theta, slot.cost], z]), np.concatenate([[mu, 1.0], -cost.ravel()]),
                       0.0, INF, "cuts")
            else:
                lm.row(np.append(slot.theta, z), np.append(1.0, -theta.ravel()), 0.0, 0.0, "end")
                lm.row(np.append(slot.cost, z), np.append(1.0, -cost.ravel()), 0.0, 0.0, "cost")
        level.inventory_rows()
        objective = np.zeros(lm.n_cols)
        level.production_objective(objective)
        for slot in self.slots:
            objective[slot.cost] -= 1.0
        level.inventory_objective(objective)
        self.profit_cost = objective

    def solve(self, *, progress=None) -> Schedule:
        """Solve on HiGHS (:meth:`~.level.SchedulingLevel.solve`)."""
        return self.level.solve(self.profit_cost, self._schedule, self.build_time, progress=progress)

    def profit_bound(self) -> float:
        """An upper bound on the profit per hour (valid when the model is the relaxation).

        Fixed T_c: HiGHS's dual bound over T_c.  Free T_c: after Dinkelbach's iterations
        converge at lambda*, N - lambda* T <= B for every plan, so N / T <= lambda* + max(B, 0) / T_min.
        """
        p = self.problem
        if p.cycle_time is not None:
            result = self.level.checked(self.level.optimize(self.profit_cost))
            return float(result.bound) / p.cycle_time
        result, ratio, _ = self.level.dinkelbach(self.profit_cost)
        return ratio + max(float(result.bound), 0.0) / p.cycle_time_bounds[0]

    def _schedule(self, result: HighsRun) -> Schedule:
        p = self.problem
        v = result.values
        T = float(v[self.T])
        sequence = [int(np.argmax(v[self.y[:, s]])) for s in range(self.n_slots)]
        plans, start = [], 0.0
        for s, prod in enumerate(sequence):
            planned = self.transitions[(sequence[s - 1], prod)]
            production = float(v[self.Th[:, s]].sum())
            if p.production_step is not None:  # exact multiples (HiGHS's integrality tolerance)
                production = round(production / p.production_step) * p.production_step
            plans.append(SlotPlan(product=p.products[prod].name, start=start, transition_time=planned.transition_time,
                                  production_time=production, amount=production * p.products[prod].production_rate,
                                  grid_times=planned.grid_times.copy(), x=planned.x[: planned.end_index + 1],
                                  u=planned.u[: max(planned.end_index, 1)], end_index=planned.end_index,
                                  transition_use=planned.input_use))
            start += planned.transition_time + production
        solver = self.level.report(result, "sequencing MILP")
        return Schedule(products=p.product_names, state_names=list(p.state_names), input_names=list(p.input_names),
                        slots=plans, cycle_time=T, economics=cycle_economics(p, plans, T), solver=solver,
                        x_ss={q.name: q.x_ss for q in p.products}, u_ss={q.name: q.u_ss for q in p.products},
                        du_max=np.asarray(p.du_max, float))


def solve_schedule(problem: SchedulingProblem, model: PWAModel, settings: MILPSettings | None = None, *,
                   progress=None, realize=None, cache_dir: Path | None = None) -> Schedule:
    """Plan the cycle: transitions per pair, the sequencing MILP, and the bound that certifies the gap.

    Parameters
    ----------
    realize : TransitionCheck, optional
        Checks the transitions on the plant before the plan is accepted (see
        :func:`realizable_schedule`); None accepts the model's plan.
    cache_dir : Path, optional
        Folder of planned pair tables (:mod:`.transition_cache`): the table is read from there when
        it holds it, and written there when planned; None: planned here.

    Returns
    -------
    Schedule
        ``solver.mip_gap`` is the certified gap of the integrated problem (bound from the
        relaxed sequencing MILP; with `realize`, over the plant-checked pair table),
        ``solver.sequencing_gap`` the sequencing MILP's own gap, ``solver.transitions`` each
        pair's status, times and bounds, ``solver.plant_check`` what the check did.
    """
    settings = (settings or MILPSettings()).check()
    started = time.perf_counter()
    transitions, read_from = _pair_table(problem, model, settings, progress, cache_dir)
    transition_time = time.perf_counter() - started
    if not any(t.x is not None for t in transitions.values()):
        raise SolverFailure("no product-to-product transition reaches its target band on the PWA model "
                            "(check the quality margins and the transition grid's max_time)", "infeasible")
    schedule, transitions = _sequenced(problem, transitions, settings, realize, progress)
    names = problem.product_names
    schedule.transitions = {(names[a], names[b]): result for (a, b), result in transitions.items()}
    report = schedule.solver
    report.method, report.transition_time, report.time_value = "decomposition", transition_time, time_value(problem)
    report.transition_cache = str(read_from) if read_from is not None else None
    report.wall_time = time.perf_counter() - started
    report.transitions = [PairReport(source=names[t.prev], target=names[t.nxt], status=t.status,
                                     theta=t.transition_time,
                                     theta_bound=t.time_bound, input_cost=t.input_cost, solve_time=t.solve_time,
                                     plant_check=t.check.to_dict() if t.check is not None else None)
                          for t in transitions.values()]
    return schedule


def sequence_schedule(problem: SchedulingProblem, transitions: dict, settings: MILPSettings | None = None, *,
                      progress=None) -> Schedule:
    """The sequencing MILP over a pair table, with its certified gap.

    The bound is the same sequencing MILP with every transition replaced by its bounds
    (``time_bound``, ``objective_bound``): for planned transitions, valid for every plan on the
    model; for plant-checked ones (whose bounds are their measured values), exact.
    """
    settings = (settings or MILPSettings()).check()
    try:
        schedule = SequencingMILP(problem, transitions, settings).solve(progress=progress)
    except SolverFailure as error:
        unplanned = [f"{problem.product_names[a]} -> {problem.product_names[b]} ({result.status})"
                     for (a, b), result in transitions.items() if result.x is None]
        budget = time_budget(problem, transitions)
        if not unplanned and budget is None:
            raise
        causes = ([budget] if budget else []) + ([
            f"transitions without a plan on the PWA model within the transition grid's {problem.grid.max_time:g} h: "
            f"{', '.join(unplanned)}"] if unplanned else [])
        raise SolverFailure(f"{error}; {'; '.join(causes)}", error.status) from None
    upper = SequencingMILP(problem, transitions, settings, relaxation=True).profit_bound()
    gap = max(0.0, upper - schedule.profit) / max(abs(schedule.profit), 1e-9)
    report = schedule.solver
    report.sequencing_gap, report.mip_gap, report.profit_bound = report.mip_gap, gap, upper
    return schedule


def time_budget(problem: SchedulingProblem, transitions: dict) -> str | None:
    """Why a cycle cannot hold its demands, with the numbers: the production hours every product's demand needs
    (D_p / G_p) and the transitions, against the cycle (None when they fit).

    With one slot per product (each made once, as in every re-plan) the transitions are those of the fastest order
    the sequence can take (:func:`fastest_order`, up to 7 products); otherwise the shortest planned transition
    into every product."""
    names, cycle = problem.product_names, problem.max_cycle_time
    production = {p.name: p.demand_rate * cycle / p.production_rate for p in problem.products if p.makeable}
    order = fastest_order(problem, transitions) if problem.n_slots == len(names) else None
    if order is not None:
        hours, path = order
        needed = sum(production.values()) + hours
        steps = ", ".join(f"{names[a]} -> {names[b]} {transitions[(a, b)].transition_time:.3g} h"
                          for a, b in zip(path, path[1:]) if transitions[(a, b)].transition_time > 0)
        made = ", ".join(f"{n} {h:.3g} h" for n, h in production.items())
        if needed <= cycle * (1 + 1e-9):
            return None
        return (f"the demands need {sum(production.values()):.4g} h of production ({made}) and the fastest order, "
                f"{' -> '.join(names[i] for i in path)}, {hours:.3g} h of transitions ({steps or 'none'}): "
                f"{needed:.4g} h in the {cycle:.4g} h of the cycle")
    entry = {}
    for b, product in enumerate(problem.products):
        into = [(r.transition_time, names[a]) for (a, c), r in transitions.items() if c == b and r.x is not None]
        if product.makeable and into:
            entry[product.name] = min(into)
    needed = sum(production.values()) + sum(t for t, _ in entry.values())
    if needed <= cycle * (1 + 1e-9):
        return None
    parts = ", ".join(f"{n} {production[n]:.3g} h" + (f" + {entry[n][0]:.3g} h from {entry[n][1]}" if n in entry
                                                       else "") for n in production)
    return (f"the demands need {needed:.4g} h of production and shortest transitions ({parts}) in the "
            f"{cycle:.4g} h of the cycle")


#: :func:`fastest_order` enumerates the orders of up to this many products.
MAX_ORDERED_PRODUCTS = 7


def fastest_order(problem: SchedulingProblem, transitions: dict) -> tuple[float, list[int]] | None:
    """The order of the products, each once, with the least transition time around the cycle (from the first
    product, ending with the last one where the problem fixes them; back to the first), and that time: (hours,
    product indices from the first back to it).  None for more than MAX_ORDERED_PRODUCTS products or no order
    whose transitions are all planned."""
    names = problem.product_names
    n = len(names)
    if n > MAX_ORDERED_PRODUCTS:
        return None
    first = names.index(problem.first_product) if problem.first_product in names else 0
    last = names.index(problem.last_product) if problem.last_product in names else None

    def time(a, b):
        result = transitions.get((a, b))
        return result.transition_time if result is not None and result.x is not None else np.inf

    best = (np.inf, None)
    for rest in itertools.permutations([i for i in range(n) if i != first]):
        if last is not None and last != first and rest and rest[-1] != last:
            continue
        path = [first, *rest, first]
        hours = sum(time(a, b) for a, b in zip(path, path[1:]))
        if hours < best[0]:
            best = (hours, path)
    return best if best[1] is not None and np.isfinite(best[0]) else None


class TransitionCheck(Protocol):
    """What checks plans on the plant (the orchestrator's closed loop on the FMU implements it).

    Indices are those of the problem's products.
    """

    rounds: int
    """Most sequencing rounds."""

    def transition(self, problem: SchedulingProblem, result: TransitionResult) -> TransitionResult:
        """`result` run on the plant from its first product's steady state, its time and cost measured."""

    def cycle(self, problem: SchedulingProblem, schedule: Schedule, table: dict) -> dict:
        """The whole schedule (built from `table`) replayed on the plant: (a, b) -> corrected
        result for every transition that ended later than the schedule says (empty: it keeps
        its times)."""


def _sequenced(problem, transitions, settings, realize, progress) -> tuple[Schedule, dict]:
    """The sequencing MILP on the model's pair table, then (with `realize`) on the plant-checked one."""
    schedule = sequence_schedule(problem, transitions, settings, progress=progress)
    if realize is None:
        return schedule, transitions
    return realizable_schedule(problem, transitions, settings, realize, schedule, progress=progress)


def realizable_schedule(problem: SchedulingProblem, transitions: dict, settings: MILPSettings, realize: TransitionCheck,
                        planned: Schedule, *, progress=None) -> tuple[Schedule, dict]:
    """A plan whose transitions the plant follows in their planned times (the plant check).

    1. Every transition of the table is checked (``realize.transition``): its time becomes the
       measured one and its bounds its measured values; one the plant cannot complete is
       removed from the table.
    2. Rounds of: the sequencing MILP over the table, then the plan replayed on the plant
       (``realize.cycle``); a transition that ends later in the cycle than in the table gets
       the time measured there.  The rounds stop when the replay confirms every time (a fixed
       point) or after ``realize.rounds``; the last plan is returned either way, and
       ``solver.plant_check`` says whether it was confirmed and what is still late.

    `planned` is the model's (unchecked) plan: its profit, gap and bound are reported beside
    the accepted plan's.  The accepted plan's ``mip_gap`` is certified for the checked table:
    no plan built from these measured transitions makes more profit (by more than the gap).

    Raises
    ------
    SolverFailure
        When no sequence can be built from the transitions the plant completes (the message
        names the transitions that failed and how far from their band the plant stayed).
    """
    started = time.perf_counter()
    checking = 0.0
    table = {}
    for pair, result in transitions.items():
        begun = time.perf_counter()
        table[pair] = result if result.x is None or result.check is not None or result.end_index < 1 else \
            realize.transition(problem, result)
        checking += time.perf_counter() - begun
    names = problem.product_names
    failed = [_describe(names, r) for r in table.values() if r.check is not None and not r.check.reached]
    rounds, late = [], {}
    schedule = None
    for _ in range(realize.rounds):
        try:
            schedule = sequence_schedule(problem, table, settings, progress=progress)
        except SolverFailure as error:
            raise SolverFailure(f"no plan the plant can follow ({error}); transitions the plant does not complete: "
                                + ("; ".join(failed) or "none"), error.status) from None
        begun = time.perf_counter()
        late = realize.cycle(problem, schedule, table)
        checking += time.perf_counter() - begun
        rounds.append({"sequence": schedule.sequence, "profit": schedule.profit,
                       "late": [_describe(names, r) for r in late.values()]})
        if not late:
            break
        table.update(late)
    schedule.solver.plant_check = PlantCheckReport(
        rounds=len(rounds), confirmed=not late, check_time_s=checking, time_s=time.perf_counter() - started,
        planned_profit=planned.profit, planned_gap=planned.solver.mip_gap, planned_bound=planned.solver.profit_bound,
        planned_sequence=planned.sequence, not_completed=failed, still_late=rounds[-1]["late"], history=rounds,
        certifies="profit within mip_gap of the best plan built from the plant-checked transitions "
                  "(each measured closed loop on the plant); planned_bound bounds every plan on the PWA model")
    return schedule, table


def _describe(names, result: TransitionResult) -> str:
    check = result.check
    text = f"{names[result.prev]} -> {names[result.nxt]}"
    if check is not None and not check.reached:
        return text + f" not in its band within {check.limit_h:.3g} h (still {list(check.excess)} outside)"
    planned = check.planned_h if check is not None else result.transition_time
    return text + f" planned {planned:.4g} h, measured {result.transition_time:.4g} h"


START = "start"
"""Name of the virtual first product of a re-plan: the measured state."""


def replan(problem: SchedulingProblem, model: PWAModel, x0, u0, remaining: dict[str, float], horizon: float,
           settings: MILPSettings | None = None, *, known: dict | None = None, last_product: str | None = None,
           progress=None, realize=None, allow_shortfall: bool = False) -> Schedule:
    """The rest of a cycle from a measured state (the outer loop's re-planning).

    Every amount still due is a hard demand; when no plan makes them all in the hours left (HiGHS: infeasible)
    and `allow_shortfall`, the plan is the most profitable one with each missing unit at its product's shortfall
    cost (``SchedulingProblem.soft_demands``): as much as the time allows instead of no plan.

    Parameters
    ----------
    problem : SchedulingProblem
        The cycle's data (products, economics, bounds, grid).
    x0, u0 : array_like
        Measured state and the input applied last; the plan starts there (clipped to the bounds).
    remaining : dict
        Product name -> amount still due in this cycle; only these products are planned.
    horizon : float
        Hours left in the cycle (the re-plan's T_c).
    known : dict, optional
        Transitions already planned between products, keyed by (from name, to name); the
        others are planned here.
    last_product : str, optional
        The product the plan must end with (where the next cycle starts); it is planned even
        when nothing of it is due.
    realize : TransitionCheck, optional
        Checks the re-plan on the plant from the measured state (:func:`realizable_schedule`);
        `known` transitions already checked are not checked again.
    allow_shortfall : bool
        Plan what the time allows when the demands cannot all be made (False: the hard demands' failure is
        raised).

    Returns
    -------
    Schedule
        Slots from t = 0 (the re-plan's start), the measured state's slot removed.
    """
    settings = (settings or MILPSettings()).check()
    if not remaining:
        raise SolverInputError("remaining: no product left to plan")
    if not horizon > 0:
        raise SolverInputError(f"horizon: expected a positive time, got {horizon}")
    if last_product is not None:
        remaining = {**remaining, last_product: remaining.get(last_product, 0.0)}
    x0 = np.clip(np.asarray(x0, float), problem.x_min, problem.x_max)
    u0 = np.clip(np.asarray(u0, float), problem.u_min, problem.u_max)
    start = ProductData(START, x0, u0, production_rate=1.0, demand_rate=0.0, price=0.0, makeable=False)
    chosen = [dataclasses.replace(q, demand_rate=remaining[q.name] / horizon)
              for q in problem.products if q.name in remaining]
    sub = dataclasses.replace(problem, products=(start, *chosen), n_slots=len(chosen) + 1, cycle_time=horizon,
                              cycle_time_bounds=None, first_product=START,
                              last_product=last_product if len(chosen) > 1 else None)
    names = sub.product_names
    transitions = {}
    for a, b in itertools.permutations(range(len(names)), 2):
        if b == 0:  # back to the start: the cycle's end, no transition
            last = sub.products[a]
            transitions[(a, b)] = TransitionResult(prev=a, nxt=b, status="virtual", x=last.x_ss[None, :],
                                                   u=np.zeros((0, len(u0))), end_index=0, transition_time=0.0,
                                                   input_cost=0.0, time_bound=0.0, objective_bound=0.0,
                                                   solve_time=0.0, grid_times=np.zeros(1))
        elif known and a > 0 and (names[a], names[b]) in known:
            transitions[(a, b)] = dataclasses.replace(known[(names[a], names[b])], prev=a, nxt=b)
        else:
            transitions[(a, b)] = plan_transition(sub, model, settings, a, b)
    try:
        schedule, _ = _sequenced(sub, transitions, settings, realize, progress)
    except SolverFailure as error:
        if not allow_shortfall or error.status != "Infeasible":
            raise
        try:
            schedule, _ = _sequenced(dataclasses.replace(sub, soft_demands=True), transitions, settings, realize,
                                     progress)
        except SolverFailure:
            raise error from None
    schedule.slots = schedule.slots[1:]
    schedule.economics = schedule.economics.without(START)
    schedule.products = [n for n in schedule.products if n != START]
    schedule.solver.method, schedule.solver.start_state = "re-plan", x0.tolist()
    return schedule
