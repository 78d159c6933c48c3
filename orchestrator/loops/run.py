"""The co-simulation master with both loops (paper Fig. 1, framework steps 1-6).

Every control step h: the FMU's state is measured, the inner loop (fast or explicit MPC on
the local PWA piece) tracks the current schedule's reference x_ref(t), u_ref(t), and the FMU
is stepped with its input.  The deviation |x - x_ref| (scaled per state by its range, in
the first state's unit) is compared with the threshold: above it the outer loop re-plans the
rest of the cycle from the measured state (remaining demands, remaining time) and the
references are replaced.  Market events (a product's price or demand rate changing at a
time) re-plan as well.  At the end of a cycle the next one starts: with the nominal schedule
when the plant is in its last product's band, otherwise re-planned from the measured state.
"""

from __future__ import annotations

import bisect
import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from plant_models import FmuPlant, PlantModelError
from solvers.errors import SolverFailure, SolverInputError
from solvers.pwa import PWAModel
from solvers.scheduling import (MILPSettings, PlanEconomics, Realized, Schedule, SchedulingProblem, realized_accounting,
                                replan)
from solvers.scheduling.realized import band_arrays, within_band

from ..config.scenario import RunEvents, Scenario
from ..errors import one_line
from .account import AccountChange, BelievedAccount
from .engine import (ClosedLoop, LoopResult, PredictionLog, StepLog, StepRecord, controller_counts, deviation_weights,
                     judged)
from .reference import PlanReference

__all__ = ["RunResult", "run_cycles", "Replanning", "TwoLoopDriver", "delivery_shortfall", "replay_shortfalls",
           "planned_shortfalls", "late_events", "RunColumns", "revision_text", "REVISION_EVENT_SHARE",
           "CONDEMN_SIGMAS", "ACCOUNT_MARGIN_STEPS", "REVISION_DEADBAND"]

#: A late result that moves a product's account by at least this share of its cycle's demand is an event.
REVISION_EVENT_SHARE = 0.01
#: A late result condemns the steps it speaks for when it is outside the band by more than this many of the
#: instrument's standard deviations (a result inside that margin could be an on-spec plant's noise).
CONDEMN_SIGMAS = 2.0
#: A smoothed estimate overturns a step's judgement only when it is this share of the band's half-width inside (or
#: outside) the band: the estimate's own noise is held to about a quarter of the half-width
#: (observer.disturbance_times).
REVISION_DEADBAND = 0.25
#: With an estimated loop a re-plan makes this many steps more of every product still due than the account says.
ACCOUNT_MARGIN_STEPS = 1


@dataclass(kw_only=True)
class RunResult(LoopResult):
    """What a two-loop run did."""

    reschedules: list[dict] = field(default_factory=list)
    """Each re-plan: time, cause, new sequence, solve time."""
    made: list[dict] = field(default_factory=list)
    """Per cycle: product -> amount the plant made on spec (in the band of its slot's product)."""
    product: np.ndarray = field(default_factory=lambda: np.empty(0, int))
    """Index of the slot's product over every step (into the plant spec's products)."""
    producing: np.ndarray = field(default_factory=lambda: np.empty(0, bool))
    """Whether the plan in force called every step production."""
    cycle: np.ndarray = field(default_factory=lambda: np.empty(0, int))
    """Cycle of every step."""
    y: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    """The quality outputs the FMU computed after every step, shape (K, n_y) (n_y = 0 without outputs)."""
    x_hat: np.ndarray | None = None
    """With measurements: the estimate of the state after every step, shape (K, n_x) (what the controller saw)."""
    realized: Realized | None = None
    """What the plant delivered (:func:`solvers.scheduling.realized_accounting`; None before the run ends)."""
    economics: PlanEconomics | None = None
    """The economics the realized figures use (those in force at the end of the run)."""
    max_deviation: float = 0.0
    """Largest deviation max_i |x_i - x_ref,i| w_i of the run."""
    error: str | None = None
    """Why the run stopped early (a plant fault), None when it ran to its end."""
    plan_time_s: float = 0.0
    """Wall time spent re-planning (the outer loop) inside the run."""
    commands: list[dict] = field(default_factory=list)
    """Each operator command taken (a live run's steering): time, step, the command."""
    operator_events: RunEvents = field(default_factory=RunEvents)
    """The scenario events those commands were (an events file replays them: :meth:`RunEvents.to_toml`)."""

    def to_dict(self) -> dict:
        """:meth:`~orchestrator.loops.engine.LoopResult.to_dict` and the re-plans, what was made, the realized
        figures, the largest deviation and the error."""
        return {**super().to_dict(), "replan_s": self.plan_time_s, "reschedules": self.reschedules, "made": self.made,
                "operator_commands": self.commands,
                "realized": self.realized.to_dict() if self.realized is not None else None,
                "max_deviation": self.max_deviation, "error": self.error}


@dataclass
class RunColumns:
    """The run's step log (:class:`~.engine.StepLog`), one row per sample step k, every field a view of its rows."""

    x: np.ndarray
    """x(t_k+1), the plant's true state."""
    u: np.ndarray
    """The input over the step."""
    x_ref: np.ndarray
    """The plan's state reference at t_k+1."""
    u_ref: np.ndarray
    """The plan's input reference at t_k+1."""
    on_spec: np.ndarray
    """The cycle's cumulative on-spec amount per product."""
    planned: np.ndarray
    """The cycle's cumulative planned amount per product."""
    believed: np.ndarray
    """With measurements: the cycle's on-spec amount per product as the loop believed it at the step (its account,
    revised as late results arrive: :mod:`.account`; no columns with state feedback)."""
    y: np.ndarray
    """The quality outputs the FMU computed at t_k+1."""
    x_hat: np.ndarray
    """The estimate of x(t_k+1) (with measurements: what the controller saw; no columns with state feedback)."""
    piece: np.ndarray
    """The step's PWA piece."""
    solve_time: np.ndarray
    """The QP solver's time, s."""
    fallback: np.ndarray
    """1 where the controller fell back to the previous input."""
    qp_fallbacks: np.ndarray
    """QPs DAQP failed that PIQP solved again."""
    product: np.ndarray
    """The slot's product (index)."""
    producing: np.ndarray
    """1 where the plan calls the step production."""
    cycle: np.ndarray
    """The cycle (0-based)."""
    slot: np.ndarray
    """The slot (1-based)."""


def _bands(problem: SchedulingProblem, names) -> tuple[np.ndarray, np.ndarray]:
    """The band centres and half-widths of every product of `names`, on what its grade bounds: q = (x, y) with
    quality outputs in the bands, else x (:func:`~solvers.scheduling.realized.band_arrays`)."""
    return band_arrays(problem, [problem.products[problem.product_names.index(n)] for n in names])


def replay_shortfalls(checked_made: dict | None, remaining: dict, due: dict, tolerance: float) -> list[str]:
    """A line for each product that the plant check's replay of a re-plan (`checked_made`: product -> amount made in
    band while producing; None: not replayed) makes less of than `remaining` says is still due, beyond `tolerance`
    times its cycle's demand `due`, with by how much."""
    if checked_made is None:
        return []
    return [f"re-plan falls short: its replay on the plant makes {made:.4g} of the {amount:.4g} of {name} still due "
            f"({amount - made:.4g} short)" for name, amount, made in _short(checked_made, remaining, due, tolerance)]


def planned_shortfalls(planned: dict, remaining: dict, due: dict, tolerance: float, t: float,
                       cycle_end: float) -> list[str]:
    """A line for each product a re-plan at `t` plans less of than is still due (`planned`: product -> amount; a
    plan that could not make every demand by `cycle_end`, each missing unit at its shortfall cost)."""
    return [f"re-plan cannot make every demand in the {cycle_end - t:.3g} h left: it plans {made:.4g} of the "
            f"{amount:.4g} of {name} still due ({amount - made:.4g} short, at its shortfall price)"
            for name, amount, made in _short(planned, remaining, due, tolerance)]


def _short(made: dict, remaining: dict, due: dict, tolerance: float) -> list[tuple[str, float, float]]:
    """(product, amount still due, amount made) where `made` falls short of `remaining` beyond `tolerance` times the
    cycle's demand `due`."""
    return [(name, amount, made.get(name, 0.0)) for name, amount in remaining.items()
            if amount - made.get(name, 0.0) > max(tolerance, 1e-9) * due[name]]


def delivery_shortfall(made, planned_ahead, demand, tolerance: float):
    """The product whose projected on-spec amount falls furthest short of its demand, beyond `tolerance`.

    The projection of product p is what was made on spec so far in the cycle plus what the plan
    still calls production of p (G_p h per step): a band entered later than planned has cost
    the steps lost.  Returns (p, projected, demand) for the worst share short, or None when every
    product's shortfall is at most `tolerance` times its demand.
    """
    projected = np.asarray(made) + np.asarray(planned_ahead)
    short = (demand - projected) / np.maximum(demand, 1e-12)
    p = int(np.argmax(short))
    return (p, float(projected[p]), float(demand[p])) if short[p] > tolerance else None


class Replanning:
    """The outer loop inside a run (framework step 5): the plan in force, the economics, and re-planning.

    :meth:`replace` re-plans the rest of the cycle from the measured state (the demands left, the
    time left) and puts the new plan in force from the present step; :meth:`market` applies a
    market event to the economics.  Every re-plan is checked on the plant first when the run has a
    plant check.

    Parameters
    ----------
    scenario : Scenario
        The run's scenario (sample time, products, re-planning policy).
    model : PWAModel
        The model the re-plans use.
    nominal : Schedule
        The cycle's plan (in force from step 0).
    problem : SchedulingProblem
        Its problem (a market event replaces it).
    settings : MILPSettings
        The re-plans' MILP settings.
    check : PlantCheck, optional
        Checks every re-plan on the plant.
    known_transitions : dict, optional
        Transitions solved before (the nominal plan's), reused by the re-plans.
    recorder : viz.recording.RunRecorder, optional
        Gets every new plan's table and the economics after a market event.
    result : RunResult
        Where the re-plans and their wall time are written.
    estimated : bool
        The loop works from an estimate: a re-plan asks for ACCOUNT_MARGIN_STEPS more steps of every product still
        due than its account says (the account is judged step by step on an estimate, so it can be a step wrong).
    """

    def __init__(self, scenario: Scenario, model: PWAModel, nominal: Schedule, problem: SchedulingProblem,
                 settings: MILPSettings, *, check, known_transitions, recorder, result: RunResult,
                 estimated: bool = False):
        self.model, self.nominal, self.problem, self.settings = model, nominal, problem, settings
        self.check, self.known, self.recorder, self.result = check, known_transitions, recorder, result
        self.h = scenario.control.sample_time
        self.names = [p.name for p in scenario.plant.products]
        self.cycle_time = nominal.cycle_time
        self.last = nominal.slots[-1].product
        self.economics = {p.name: p for p in problem.products}
        config = scenario.scheduling
        self.delivery_tolerance = config.delivery_tolerance if config is not None else 0.0
        self.allow_shortfall = config is not None and config.replan_shortfall
        """Whether a re-plan may plan less than is due (``scheduling.replan_shortfall``)."""
        policy = config.replan if config is not None else "threshold"
        self.on_deviation, self.on_delivery = policy in ("threshold", "both"), policy in ("delivery", "both")
        """Whether a deviation above the threshold, and a projected shortfall, re-plan (``scheduling.replan``)."""
        # a product whose demand is met to this share is done (in-band accounting misses the band's edges)
        self.done_share = self.delivery_tolerance if self.on_delivery else 0.01
        self.plan = PlanReference(nominal, 0, self.h, self.names)
        """The plan in force (its references from the step it was made)."""
        self.margin_steps = ACCOUNT_MARGIN_STEPS if estimated else 0

    @property
    def due(self) -> np.ndarray:
        """D_p of the cycle per product (a market event changes it)."""
        return np.array([self.economics[n].demand_rate * self.cycle_time for n in self.names])

    def restart(self, k: int) -> None:
        """The nominal plan again, from step `k` (a new cycle that starts in its last product's band)."""
        self.plan = PlanReference(self.nominal, k, self.h, self.names)

    def pending_bias(self, loop: ClosedLoop) -> np.ndarray:
        """The d_hat the run's controller will use at its next step."""
        return loop.controller.pending_bias(loop.x_hat)

    def market(self, loop: ClosedLoop, change, t: float) -> None:
        """A market event at `t`: the product's price or demand rate changed (the re-plan is the caller's)."""
        self.economics[change.product] = dataclasses.replace(
            self.economics[change.product],
            **{key: value for key, value in (("price", change.price), ("demand_rate", change.demand_rate))
               if value is not None})
        self.problem = dataclasses.replace(self.problem, products=tuple(self.economics[n] for n in self.names))
        loop.event(t, "WARN", f"market event: {change.describe()}")
        if self.recorder is not None:
            self.recorder.log_economics(PlanEconomics.from_problem(self.problem, self.cycle_time).to_dict(), time_h=t)

    def replace(self, loop: ClosedLoop, plant: FmuPlant, made: np.ndarray, cause: str, t: float,
                cycle_end: float) -> None:
        """Re-plan the rest of the cycle from the plant's state now (`made`: on spec so far per product).

        A failed re-plan is an event; the plan in force stays."""
        due = self.due
        remaining = {n: max(0.0, due[i] - made[i]) for i, n in enumerate(self.names)}
        remaining = {n: a + self.margin_steps * self.economics[n].production_rate * self.h
                     for i, (n, a) in enumerate(remaining.items()) if a > self.done_share * due[i] + 1e-9}
        begun = time.perf_counter()
        if self.check is not None:
            self.check.follow(plant, bias=self.pending_bias(loop),
                              disturbance=loop.observer.filter.d.copy() if loop.observer is not None else None)
        try:
            new = replan(self.problem, self.model, loop.x_hat.copy(), loop.u.copy(), remaining, cycle_end - t,
                         self.settings, known=self.known, last_product=self.last, realize=self.check,
                         allow_shortfall=self.allow_shortfall)
        except (SolverFailure, SolverInputError, PlantModelError) as error:
            loop.event(t, "ERROR", f"reschedule failed ({cause}): {one_line(error)}; keeping the current schedule")
            return
        spent = time.perf_counter() - begun
        self.result.plan_time_s += spent
        self.plan = PlanReference(new, loop.k, self.h, self.names)
        checked = new.solver.plant_check
        self.result.reschedules.append({"time_h": t, "cause": cause, "sequence": new.sequence, "solve_s": spent,
                                        "profit": new.profit,
                                        "plant_check": checked.to_dict() if checked is not None else None})
        loop.event(t, "WARN", f"reschedule ({cause}): remaining sequence {'-'.join(new.sequence)}, "
                              f"profit {new.profit:.2f} $/h, solved in {spent:.2f} s")
        if checked is not None and not checked.confirmed:
            loop.event(t, "WARN", "re-plan not confirmed on the plant after "
                                  f"{checked.rounds} round(s): {'; '.join(checked.still_late)}")
        due_by_name = dict(zip(self.names, due))
        for text in planned_shortfalls(new.economics.amounts, remaining, due_by_name, self.delivery_tolerance, t,
                                       cycle_end):
            loop.event(t, "WARN", text)
        for text in replay_shortfalls(new.checked_made, remaining, due_by_name, self.delivery_tolerance):
            loop.event(t, "WARN", text)
        if self.recorder is not None:
            self.recorder.log_schedule(new.to_markdown(f"re-plan at {t:.3f} h ({cause})"), time_h=t)


class TwoLoopDriver:
    """``run``'s side of the :class:`~orchestrator.loops.engine.ClosedLoop`: the schedule's references, the
    events that re-plan, the on-spec accounting and the re-planning triggers (see the module docstring).

    At a step's start: a new cycle (the nominal plan, or a re-plan away from its last product), an
    operator's commands, the market events and re-plan requests due.  At its end: the step's row, the
    amounts on spec and planned, and the triggers: a deviation above the threshold (once, re-armed
    below it) and a projected shortfall (re-armed once back in band with the shortfall gone or grown).
    """

    def __init__(self, scenario: Scenario, plant: FmuPlant, replanning: Replanning, result: RunResult, *,
                 cycles: int, recorder=None, progress=None, steering=None, pacer=None, estimated: bool = False):
        spec, h = scenario.plant, scenario.control.sample_time
        self.plant, self.replanning, self.result = plant, replanning, result
        self.h, self.names = h, replanning.names
        self.steps_per_cycle = int(round(replanning.cycle_time / h))
        self.n_steps = cycles * self.steps_per_cycle
        self.horizon = scenario.control.mpc.horizon
        self.weights = deviation_weights(spec)
        self.threshold = scenario.control.threshold
        self.checked_reference = scenario.control.deviation_reference == "checked"
        self.targets, self.margins = _bands(replanning.problem, self.names)
        self.ny, self.nx = len(spec.outputs), len(spec.state_names)
        output_map = replanning.model.output_map
        self.y_refs = (output_map.evaluate(self.targets[:, :self.nx]) if output_map is not None
                       else np.full((len(self.names), self.ny), np.nan))
        """The outputs' reference per product: their values at its steady state (the grade it makes)."""
        self.market_events = sorted(scenario.market_events, key=lambda e: e.time)
        self.requests = sorted(scenario.replans)  # re-plans on request
        self.taken = {"market": 0, "requests": 0}  # how many of each list have acted (read by index: O(1) a step)
        self.amounts = np.zeros((2, len(self.names)))  # on-spec and planned amounts per product so far in the cycle
        self.seen = self.amounts[0]
        """The on-spec amounts as the loop sees them (from the estimate: the triggers' and re-plans'; with state
        feedback the plant's own, the same array)."""
        self.estimated = estimated
        self.account = BelievedAccount(self.n_steps, len(self.names)) if estimated else None
        """With measurements: the loop's own account, revised as late results arrive."""
        if estimated:
            self.seen = self.account.amounts
        self.output_map = output_map
        self.recorder, self.progress, self.steering = recorder, progress, steering
        self.log = StepLog(self.n_steps, RunColumns, {"x": len(spec.state_names), "u": len(spec.input_names),
                                          "x_ref": len(spec.state_names), "u_ref": len(spec.input_names),
                                          "on_spec": len(self.names), "planned": len(self.names),
                                          "believed": len(self.names) if estimated else 0, "y": self.ny,
                                          "x_hat": len(spec.state_names) if self.estimated else 0},
                           recorder, self._emit, pacer)
        self.rates = np.array([replanning.economics[n].production_rate for n in self.names])
        self.cycle, self.cycle_end = 0, replanning.cycle_time
        self.j = 0  # the plan step of the present step
        self.armed = True  # a deviation triggers one re-plan; the trigger re-arms once it is back below the threshold
        self.delivery_armed, self.fired = True, 0.0  # likewise a projected shortfall (`fired`: its share then)

    def _emit(self, rows: slice) -> None:
        steps, k = self.log.columns, np.arange(rows.start + 1, rows.stop + 1)
        product = steps.product[rows].astype(int)
        low, high = _band_columns(self.targets[product], self.margins[product], self.nx + self.ny)
        outputs = {}
        if self.ny:
            outputs = {"y": steps.y[rows], "y_band": (low[:, self.nx:], high[:, self.nx:]),
                       "y_ref": self.y_refs[product]}
        if self.estimated:
            outputs["x_hat"] = steps.x_hat[rows]
            if self.ny:  # what the model maps the estimate to
                outputs["y_hat"] = self.output_map.evaluate(steps.x_hat[rows])
        self.recorder.log_steps(k, self.h * k, steps.x[rows], steps.x_ref[rows], steps.u[rows], steps.u_ref[rows],
                                piece=steps.piece[rows], slot=steps.slot[rows], product=product,
                                solve_time_s=steps.solve_time[rows], producing=steps.producing[rows],
                                cycle=steps.cycle[rows], band=(low[:, :self.nx], high[:, :self.nx]),
                                amounts=np.stack([steps.on_spec[rows], steps.planned[rows]]
                                                 + ([steps.believed[rows]] if self.estimated else []), axis=1),
                                **outputs)

    def start(self, k: int, loop: ClosedLoop):
        t, replanning = k * self.h, self.replanning
        if k % self.steps_per_cycle == 0:
            self._new_cycle(k, loop)
        if self.steering is not None and self.steering.waiting:
            for command in self.steering.take():
                loop.event(t, "INFO", f"operator: {command.text}")
                self.result.commands.append({"time_h": t, "step": k, "command": command.text})
                added = command.events(t)
                self.result.operator_events += added
                self._add_events(added, loop)
        while self._due(self.market_events, "market", t, lambda e: e.time):
            change = self.market_events[self.taken["market"] - 1]
            replanning.market(loop, change, t)
            self._replace(loop, f"market event on {change.product}", t)
        while self._due(self.requests, "requests", t, float):
            self._replace(loop, "re-plan on request", t)
        plan = replanning.plan
        self.j, window = plan.at(k, self.horizon)
        return window, plan.u_ref[self.j]

    def _new_cycle(self, k: int, loop: ClosedLoop) -> None:
        self.cycle = k // self.steps_per_cycle
        self.amounts[:] = 0.0
        if self.account is not None:
            self.account.new_cycle(k)
        self.cycle_end = (self.cycle + 1) * self.replanning.cycle_time
        if self.cycle == 0:
            return
        nominal, last = self.replanning.nominal, self.replanning.last
        index = self.names.index(last)
        if within_band(self._seen(loop.x_hat), self.targets[index], self.margins[index]):
            self.replanning.restart(k)
            loop.event(k * self.h, "INFO", f"cycle {self.cycle + 1}: nominal schedule {'-'.join(nominal.sequence)}")
        else:
            self._replace(loop, f"cycle {self.cycle + 1} starts away from {last}", k * self.h)

    def _replace(self, loop: ClosedLoop, cause: str, t: float) -> None:
        self.replanning.replace(loop, self.plant, self.seen, cause, t, self.cycle_end)

    def _seen(self, x_hat) -> np.ndarray:
        """What a band is judged on as the loop sees it: x_hat, and the outputs the model maps it to (with state
        feedback: the plant's state and the outputs the FMU computed)."""
        n = self.targets.shape[1]
        if not self.estimated:
            return judged(self.plant, x_hat, n)
        return x_hat if n == self.nx else np.concatenate([x_hat, self.output_map.evaluate(x_hat)], axis=-1)

    def _due(self, events: list, kind: str, t: float, time_of) -> bool:
        """Whether the next of `events` not taken yet is due at t (then it counts as taken)."""
        index = self.taken[kind]
        if index < len(events) and time_of(events[index]) <= t + 1e-9:
            self.taken[kind] = index + 1
            return True
        return False

    def _add_events(self, added: RunEvents, loop: ClosedLoop) -> None:
        """Put an operator's events where the run's own wait: the disturbances after the scenario's, the market
        events and re-plan requests in time order (after those of the same time, as a stable sort puts an
        events file's)."""
        for d in added.disturbances:
            loop.disturbances.add(d)
        for change in added.market_events:
            bisect.insort(self.market_events, change, lo=self.taken["market"], key=lambda e: e.time)
        for time_h in added.replans:
            bisect.insort(self.requests, time_h, lo=self.taken["requests"])

    def _deviation_reference(self, plan: PlanReference, k: int) -> np.ndarray:
        """What the state after run step k is compared with: the plant check's replay of the plan there
        (``deviation_reference = "checked"``, where the plan was replayed), else the plan's own reference."""
        if self.checked_reference and plan.x_checked is not None:
            return plan.x_checked[min(k - plan.first, plan.length - 1)]
        return self.log.columns.x_ref[k]

    def x_ref_at(self, steps: np.ndarray) -> np.ndarray:
        plan = self.replanning.plan
        return plan.x_ref[np.minimum(steps - plan.first, plan.length - 1)]

    def end(self, record: StepRecord, loop: ClosedLoop) -> bool:
        k, steps, plan, j, amounts = record.step, self.log.columns, self.replanning.plan, self.j, self.amounts
        x = record.x
        steps.x[k], steps.u[k] = x, record.u
        if self.ny:
            steps.y[k] = self.plant.outputs()
        steps.piece[k], steps.solve_time[k], steps.fallback[k], steps.qp_fallbacks[k] = (
            record.piece, record.solve_time_s, record.fallback, record.qp_fallbacks)
        # the step [t, t + h) belongs to the plan's slot at t; it is on spec when x(t + h) is in that band
        p_index, producing = int(plan.product_index[j]), bool(plan.producing[j])
        rate = self.replanning.economics[self.names[p_index]].production_rate * self.h
        q = judged(self.plant, x, self.targets.shape[1], steps.y[k])
        in_band_now = bool(within_band(q, self.targets[p_index], self.margins[p_index]))
        if in_band_now:
            amounts[0, p_index] += rate
        found = []  # what late results found: events once the row is complete (an event sends the rows before it)
        if self.estimated:  # the triggers and re-plans judge what the loop sees
            steps.x_hat[k] = record.x_hat
            revision = loop.observer.revision()
            if revision is not None:
                found = self._revise(k, revision)
            in_band_now = self._believed_in_band(record.x_hat, p_index)
            self.account.credit(k, p_index, rate, in_band_now)
            steps.believed[k] = self.seen
        if producing:
            amounts[1, p_index] += rate
        steps.on_spec[k], steps.planned[k] = amounts
        steps.product[k], steps.producing[k], steps.cycle[k], steps.slot[k] = (p_index, producing, self.cycle,
                                                                                   plan.slot[j] + 1)
        j_next = min(k + 1 - plan.first, plan.length - 1)
        steps.x_ref[k], steps.u_ref[k] = plan.x_ref[j_next], plan.u_ref[j_next]
        t = loop.k * self.h
        for level, text in found:
            loop.event(t, level, text)
        deviation = float(np.max(np.abs(record.x_hat - self._deviation_reference(plan, k)) * self.weights))
        self.result.max_deviation = max(self.result.max_deviation, deviation)
        replanned = self.replanning.on_deviation and deviation > self.threshold and self.armed
        if replanned:
            self.armed = False
            loop.event(t, "WARN", f"deviation {deviation:.3g} exceeds the threshold {self.threshold:g}")
            self._replace(loop, f"deviation {deviation:.3g} > threshold {self.threshold:g}", t)
        elif deviation <= self.threshold:
            self.armed = True
        if self.replanning.on_delivery and not replanned:  # a re-plan this step is judged on the next
            self._delivery_trigger(loop, j, in_band_now, t)
        if self.progress is not None and loop.k % 500 == 0:
            self.progress(loop.k, self.n_steps)
        if loop.k % self.steps_per_cycle == 0:
            self.result.made.append({n: float(a) for n, a in zip(self.names, amounts[0]) if a > 0})
        return False

    def _believed_in_band(self, x_hat, product: int) -> bool:
        return bool(within_band(self._seen(x_hat), self.targets[product], self.margins[product]))

    def _revised_in_band(self, x_hat: np.ndarray, products: np.ndarray) -> np.ndarray:
        """Smoothed estimates' judgements, one per row of `x_hat` against its product's band: 1 when inside by
        REVISION_DEADBAND of the band's half-widths, 0 when outside by as much, -1 between (too near the edge to
        overturn the judgement made at the step)."""
        q, target, margin = self._seen(x_hat), self.targets[products], self.margins[products]
        inside = within_band(q, target, margin * (1.0 - REVISION_DEADBAND))
        return np.where(inside, 1, np.where(within_band(q, target, margin * (1.0 + REVISION_DEADBAND)), -1, 0))

    def _off_spec(self, source: int, value: float, product: int, noise: float) -> bool:
        """Whether a result of what `source` reads (a state's index, or n_x + an output's) is outside `product`'s
        band beyond what the instrument's `noise` explains (CONDEMN_SIGMAS of it; False where the grade does not
        bound it)."""
        if source >= self.targets.shape[1]:
            return False
        return bool(abs(value - self.targets[product, source]) > self.margins[product, source] + CONDEMN_SIGMAS * noise)

    def _revise(self, k: int, revision) -> list[tuple[str, str]]:
        """Late results arrived after step k: judge again the steps they were estimated again for (the filter's step
        s is the state after row s - 1); returns the events (level, text) saying where a product's account moved."""
        first, x, account = revision.first_step, revision.x, self.account
        for result in revision.results:  # a result out of its product's band condemns that product's steps it
            product = account.product(result.taken - 1)  # speaks for (since the sample before it)
            if result.taken >= 1 and self._off_spec(result.source, result.value, product, result.noise):
                for row in range(max(result.taken - result.period, first - 1, 0), result.taken):
                    if account.product(row) == product:
                        account.condemn(row)
        start = max(first - 1, 0)
        changes = account.revise(start, self._revised_in_band(x[start + 1 - first:k + 1 - first],
                                                              account.products(slice(start, k))))
        due, t = self.replanning.due, (k + 1) * self.h
        return [("WARN" if change.amount < 0 else "INFO",
                 revision_text(change, self.names[change.product], revision.sensors, t, self.h))
                for change in changes if abs(change.amount) >= REVISION_EVENT_SHARE * due[change.product]]

    def _delivery_trigger(self, loop: ClosedLoop, j: int, in_band_now: bool, t: float) -> None:
        """Re-plan when the projected on-spec amount of a product falls short of its demand (policy "delivery")."""
        tolerance, plan = self.replanning.delivery_tolerance, self.replanning.plan
        shortfall = delivery_shortfall(self.seen, self.rates * self.h * plan.production_after(j),
                                       self.replanning.due, tolerance)
        short = 0.0 if shortfall is None else 1.0 - shortfall[1] / shortfall[2]
        # re-armed once the plant is back in its slot's band and the shortfall is gone or has grown since the last
        # re-plan (the steps the plant lags a re-plan's transition are no new loss)
        self.delivery_armed = self.delivery_armed or (in_band_now and (short == 0.0 or short > self.fired + tolerance))
        if shortfall is not None and self.delivery_armed:
            self.delivery_armed, self.fired = False, short
            p, projected, demand = shortfall
            cause = f"delivery: {self.names[p]} projected {projected:.4g} of its demand {demand:.4g} on spec"
            loop.event(t, "WARN", cause)
            self._replace(loop, cause, t)

    def finish(self, loop: ClosedLoop) -> RunResult:
        """The result, from the rows of the `loop` it drove (the realized figures from the measured trajectory)."""
        result, steps, n, h = self.result, self.log.columns, loop.k, self.h
        result.wall_time_s, result.interrupted, result.events = loop.wall_time_s, loop.interrupted, self.log.events
        result.controller = controller_counts(steps.fallback[:n], steps.qp_fallbacks[:n])
        result.time_h = h * np.arange(1, n + 1)
        result.x, result.u, result.x_ref = steps.x[:n].copy(), steps.u[:n].copy(), steps.x_ref[:n].copy()
        result.product, result.producing = steps.product[:n].astype(int), steps.producing[:n].astype(bool)
        result.cycle = steps.cycle[:n].astype(int)
        result.y = steps.y[:n].copy()
        result.x_hat = steps.x_hat[:n].copy() if self.estimated else None
        result.economics = PlanEconomics.from_problem(self.replanning.problem, self.replanning.cycle_time)
        q = np.hstack([result.x, result.y])[:, :result.economics.targets.shape[1]]
        result.realized = realized_accounting(result.economics, h, q, result.u, result.product,
                                              result.producing, result.cycle)
        return result


def revision_text(change: AccountChange, product: str, sensors, t: float, h: float) -> str:
    """The event of a revised account: "C: 114.4 found off spec by the C_b result at 1.5 h (steps of 1.0-1.2 h)"."""
    found = "off" if change.amount < 0 else "on"
    return (f"{product}: {abs(change.amount):.4g} found {found} spec by the {', '.join(sensors)} result(s) at "
            f"{t:.3g} h (made {change.first_row * h:.3g}-{(change.last_row + 1) * h:.3g} h); the loop's account of "
            f"{product} revised")


def late_events(scenario: Scenario, end_h: float) -> list[str]:
    """A line for the disturbances, market events and re-plan requests at or after the run's end (none of them acts):
    each one named, or past three, their number and the first."""
    timed = ([(f"disturbance on {d.input}", d.time) for d in scenario.disturbances]
             + [(f"market event on {m.product}", m.time) for m in scenario.market_events]
             + [("re-plan request", t) for t in scenario.replans])
    late = [(what, t) for what, t in timed if t >= end_h - 1e-9]
    if len(late) > 3:
        what, t = min(late, key=lambda item: item[1])
        return [f"{len(late)} events are at or after the run's end ({end_h:g} h), the first a {what} at {t:g} h: "
                f"they do not act"]
    return [f"{what} at {t:g} h is at or after the run's end ({end_h:g} h): it does not act" for what, t in late]


def _band_columns(targets: np.ndarray, margins: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The band's (low, high) per row for the recording, n columns (the states, then the outputs; NaN where the
    grade does not bound a variable: nothing drawn)."""
    low, high = np.full((len(targets), n), np.nan), np.full((len(targets), n), np.nan)
    bounded = np.isfinite(margins)
    m = targets.shape[1]
    low[:, :m] = np.where(bounded, targets - margins, np.nan)
    high[:, :m] = np.where(bounded, targets + margins, np.nan)
    return low, high


def run_cycles(scenario: Scenario, plant: FmuPlant, model: PWAModel, controller, nominal: Schedule,
               problem: SchedulingProblem, settings: MILPSettings, *, cycles: int = 1, recorder=None,
               progress=None, known_transitions: dict | None = None, check=None,
               compiled_cycle: bool = True, pacer=None, steering=None, observer=None) -> RunResult:
    """Run `cycles` cycles of the two loops against the FMU (see the module docstring).

    `plant` is initialized here at the steady state of the nominal schedule's last product
    (where a cyclic schedule starts).  `check` (a :class:`~orchestrator.pipeline.plant_check.PlantCheck`)
    checks every re-plan on the plant before it is accepted.  Ctrl-C ends the run cleanly: the
    result holds every step until then and ``interrupted`` is set; a plant fault ends it too
    (``error``).  The realized figures (``result.realized``) are computed from the measured states
    and applied inputs.  The loop is a :class:`~orchestrator.loops.engine.ClosedLoop` driven by a
    :class:`TwoLoopDriver` (`compiled_cycle` False: the controller and the plant always in two calls).
    `pacer` (an :class:`orchestrator.app.live.Pacer`) paces simulated time for a live viewer; `steering`
    (an :class:`orchestrator.app.steering.Steering`) hands over an operator's commands, each applied at
    the start of the next step as the scenario event it is (disturbance, market event, re-plan request).
    `observer` (an :class:`~orchestrator.loops.observer.Observer`) measures the plant as its instruments do:
    the controller, the triggers and the re-plans then work from its estimate, the judge from the plant.
    """
    h, last = scenario.control.sample_time, nominal.slots[-1].product
    plant.initialize(x0=nominal.x_ss[last], u0=nominal.u_ss[last])
    result = RunResult()
    replanning = Replanning(scenario, model, nominal, problem, settings, check=check,
                            known_transitions=known_transitions, recorder=recorder, result=result,
                            estimated=observer is not None)
    driver = TwoLoopDriver(scenario, plant, replanning, result, cycles=cycles, recorder=recorder, progress=progress,
                           steering=steering, pacer=pacer, estimated=observer is not None)
    loop = ClosedLoop(controller, plant, h, nominal.u_ss[last], disturbances=scenario.disturbances, log=driver.log,
                      predictions=PredictionLog.of(controller, recorder, h), compiled_cycle=compiled_cycle,
                      observer=observer)
    for text in late_events(scenario, driver.n_steps * h) + (observer.notes() if observer is not None else []):
        loop.event(0.0, "WARN", text)
    loop.run(driver, driver.n_steps, stop_on=(KeyboardInterrupt, PlantModelError))
    if loop.interrupted:
        loop.event(loop.k * h, "ERROR", "interrupted")
    elif loop.stopped_by is not None:  # the plant failed: stop, keep every step until then
        result.error = one_line(loop.stopped_by)
        loop.event(loop.k * h, "ERROR", f"run stopped: {result.error}")
    return driver.finish(loop)
