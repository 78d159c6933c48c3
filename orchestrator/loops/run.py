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
from solvers.mpc.fast import INFO_FALLBACK, INFO_PIECE, INFO_QP_FALLBACKS, INFO_SOLVE_TIME
from solvers.pwa import PWAModel
from solvers.scheduling import (MILPSettings, PlanEconomics, Realized, Schedule, SchedulingProblem, realized_accounting,
                                replan)
from solvers.scheduling.realized import within_band

from ..config.scenario import RunEvents, Scenario
from ..errors import one_line
from .reference import PlanReference
from .track import (InnerLoop, LoopResult, PredictionLog, StepLog, apply_disturbances, controller_counts,
                    deviation_weights, pending_steps)

__all__ = ["RunResult", "run_cycles", "delivery_shortfall"]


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
        """:meth:`~orchestrator.loops.track.LoopResult.to_dict` and the re-plans, what was made, the realized
        figures, the largest deviation and the error."""
        return {**super().to_dict(), "replan_s": self.plan_time_s, "reschedules": self.reschedules, "made": self.made,
                "operator_commands": self.commands,
                "realized": self.realized.to_dict() if self.realized is not None else None, "max_deviation": self.max_deviation, "error": self.error}


RUN_COLUMNS = ("x", "u", "x_ref", "u_ref", "on_spec", "planned", "piece", "solve_time", "fallback", "qp_fallbacks",
               "product", "producing", "cycle", "slot")
"""The run's step log: x(t_k+1), u over the step, x_ref and u_ref at t_k+1, the cycle's cumulative on-spec and
planned amounts per product; then the piece, solve time, fallback, QP fallbacks, the slot's product, whether the
plan calls the step production, the cycle and the slot (1-based)."""


def _run_log(n_steps, nx, nu, P, recorder, h, targets, margin, pacer=None) -> StepLog:
    """The run's :class:`~orchestrator.loops.track.StepLog` (columns `RUN_COLUMNS`), sent to `recorder` with the bands."""
    def emit(rows: slice) -> None:
        k = np.arange(rows.start + 1, rows.stop + 1)
        product = log["product"][rows].astype(int)
        recorder.log_steps(k, h * k, log["x"][rows], log["x_ref"][rows], log["u"][rows], log["u_ref"][rows],
                           piece=log["piece"][rows], slot=log["slot"][rows], product=product,
                           solve_time_s=log["solve_time"][rows], producing=log["producing"][rows],
                           cycle=log["cycle"][rows], band=(targets[product] - margin, targets[product] + margin),
                           amounts=np.stack([log["on_spec"][rows], log["planned"][rows]], axis=1))

    widths = {"x": nx, "u": nu, "x_ref": nx, "u_ref": nu, "on_spec": P, "planned": P}
    log = StepLog(n_steps, widths, RUN_COLUMNS[len(widths):], recorder, emit, pacer)
    return log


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


def _add_events(added: RunEvents, disturbances: list, feed_steps: dict, market: list, requests: list) -> None:
    """Put `added` where the run's own events wait: after the scenario's disturbances (a step also among the
    pending steps, keyed by its index, as :func:`~orchestrator.loops.track.pending_steps` keys them), the market
    events and the re-plan requests in time order (after those of the same time, as a stable sort puts an
    events file's)."""
    for d in added.disturbances:
        disturbances.append(d)
        if d.kind == "step":
            feed_steps[len(disturbances) - 1] = d
    for change in added.market_events:
        bisect.insort(market, change, key=lambda e: e.time)
    for time_h in added.replans:
        bisect.insort(requests, time_h)


def run_cycles(scenario: Scenario, plant: FmuPlant, model: PWAModel, controller, nominal: Schedule,
               problem: SchedulingProblem, settings: MILPSettings, *, cycles: int = 1, recorder=None,
               progress=None, known_transitions: dict | None = None, check=None,
               compiled_cycle: bool = True, pacer=None, steering=None) -> RunResult:
    """Run `cycles` cycles of the two loops against the FMU (see the module docstring).

    `plant` is initialized here at the steady state of the nominal schedule's last product
    (where a cyclic schedule starts).  `check` (a :class:`~orchestrator.pipeline.plant_check.PlantCheck`)
    checks every re-plan on the plant before it is accepted.  Ctrl-C ends the run cleanly: the
    result holds every step until then and ``interrupted`` is set.  The realized figures
    (``result.realized``) are computed from the measured states and applied inputs.  The controller
    and the plant step through :class:`~orchestrator.loops.track.InnerLoop` (one compiled call per step
    where the controller offers it; `compiled_cycle` False: always the two calls).  `pacer` (an
    :class:`orchestrator.app.live.Pacer`) paces simulated time for a live viewer; `steering` (an
    :class:`orchestrator.app.steering.Steering`) hands over an operator's commands, each applied at the
    start of the next step as the scenario event it is (disturbance, market event, re-plan request).
    """
    spec, h = scenario.plant, scenario.control.sample_time
    names = [p.name for p in spec.products]
    weights = deviation_weights(spec)
    threshold = scenario.control.threshold
    T = nominal.cycle_time
    steps_per_cycle = int(round(T / h))
    horizon = scenario.control.mpc.horizon
    last = nominal.slots[-1].product
    margin = problem.quality_margin
    targets = np.array([nominal.x_ss[n] for n in names])
    plant.initialize(x0=nominal.x_ss[last], u0=nominal.u_ss[last])
    loop = InnerLoop(controller, plant, h, nominal.u_ss[last], compiled_cycle=compiled_cycle)
    x, u = loop.x.copy(), loop.u.copy()
    result = RunResult()
    economics = {p.name: p for p in problem.products}
    market = sorted(scenario.market_events, key=lambda e: e.time)
    requests = sorted(scenario.replans)  # re-plans on request
    disturbances = list(scenario.disturbances)  # an operator's pulses and steps are added
    feed_steps = pending_steps(scenario, plant)
    amounts = np.zeros((2, len(names)))  # on-spec and planned amounts per product so far in the cycle
    log = _run_log(cycles * steps_per_cycle, len(x), len(u), len(names), recorder, h, targets, margin, pacer)
    X, U, XR, UR, ON, PL, piece, solve_time, fallback, qp_fallbacks, product_of, producing_of, cycle_of, slot_of = (
        log[name] for name in RUN_COLUMNS)
    started = time.perf_counter()

    def event(t, level, text):
        log.event(k, t, level, text)

    def replace_plan(k, cause, t, cycle_end):
        nonlocal plan, problem
        demand = {n: economics[n].demand_rate * T for n in names}
        remaining = {n: max(0.0, demand[n] - amounts[0, i]) for i, n in enumerate(names)}
        # a product whose demand is met to 1 % (the delivery trigger: to its tolerance) is done (in-band
        # accounting misses the band's edges)
        remaining = {n: a for n, a in remaining.items() if a > done_share * demand[n] + 1e-9}
        begun = time.perf_counter()
        if check is not None:
            check.follow(plant)
        try:
            new = replan(problem, model, x, u, remaining, cycle_end - t, settings, known=known_transitions,
                         last_product=last, realize=check)
        except (SolverFailure, SolverInputError, PlantModelError) as error:
            event(t, "ERROR", f"reschedule failed ({cause}): {one_line(error)}; keeping the current schedule")
            return
        spent = time.perf_counter() - begun
        result.plan_time_s += spent
        plan = PlanReference(new, k, h, names)
        checked = new.solver.plant_check
        result.reschedules.append({"time_h": t, "cause": cause, "sequence": new.sequence, "solve_s": spent,
                                   "profit": new.profit,
                                   "plant_check": checked.to_dict() if checked is not None else None})
        event(t, "WARN", f"reschedule ({cause}): remaining sequence {'-'.join(new.sequence)}, "
                         f"profit {new.profit:.2f} $/h, solved in {spent:.2f} s")
        if checked is not None and not checked.confirmed:
            event(t, "WARN", "re-plan not confirmed on the plant after "
                             f"{checked.rounds} round(s): {'; '.join(checked.still_late)}")
        if recorder is not None:
            recorder.log_schedule(new.to_markdown(f"re-plan at {t:.3f} h ({cause})"), time_h=t)

    policy = scenario.scheduling.replan if scenario.scheduling is not None else "threshold"
    on_deviation, on_delivery = policy in ("threshold", "both"), policy in ("delivery", "both")
    tolerance = scenario.scheduling.delivery_tolerance if scenario.scheduling is not None else 0.0
    rates = np.array([economics[n].production_rate for n in names])
    due = np.array([economics[n].demand_rate * T for n in names])  # D_p of the cycle (market events change it)
    done_share = tolerance if on_delivery else 0.01
    plan = PlanReference(nominal, 0, h, names)
    predictions = PredictionLog.of(controller, recorder, h)
    k = 0
    armed = True  # a deviation triggers one re-plan; the trigger re-arms once it is back below the threshold
    delivery_armed, fired = True, 0.0  # likewise a projected shortfall (re-armed as below; `fired`: its share then)
    try:
        for cycle in range(cycles):
            amounts[:] = 0.0
            cycle_end = (cycle + 1) * T
            if cycle > 0:
                at_last = within_band(x, nominal.x_ss[last], problem.quality_margin)
                if at_last:
                    plan = PlanReference(nominal, k, h, names)
                    event(k * h, "INFO", f"cycle {cycle + 1}: nominal schedule {'-'.join(nominal.sequence)}")
                else:
                    replace_plan(k, f"cycle {cycle + 1} starts away from {last}", k * h, cycle_end)
            for _ in range(steps_per_cycle):
                t = k * h
                if steering is not None and steering.waiting:
                    for command in steering.take():
                        event(t, "INFO", f"operator: {command.text}")
                        result.commands.append({"time_h": t, "step": k, "command": command.text})
                        added = command.events(t)
                        result.operator_events += added
                        _add_events(added, disturbances, feed_steps, market, requests)
                while market and market[0].time <= t + 1e-9:
                    change = market.pop(0)
                    economics[change.product] = dataclasses.replace(
                        economics[change.product],
                        **{key: value for key, value in (("price", change.price), ("demand_rate", change.demand_rate))
                           if value is not None})
                    problem = dataclasses.replace(problem, products=tuple(economics[n] for n in names))
                    due = np.array([economics[n].demand_rate * T for n in names])
                    event(t, "WARN", f"market event: {change.describe()}")
                    if recorder is not None:
                        recorder.log_economics(PlanEconomics.from_problem(problem, T).to_dict(), time_h=t)
                    replace_plan(k, f"market event on {change.product}", t, cycle_end)
                while requests and requests[0] <= t + 1e-9:
                    requests.pop(0)
                    replace_plan(k, "re-plan on request", t, cycle_end)
                apply_disturbances(plant, disturbances, feed_steps, t, h, k, event)
                j, window = plan.at(k, horizon)
                loop.step(window, plan.u_ref[j])
                if predictions is not None and k % predictions.every == 0:
                    predictions.log(k, plan.x_ref[np.minimum(j + predictions.ahead, plan.length - 1)])
                X[k], U[k] = loop.x, loop.u
                x, u, info = X[k], U[k], loop.info.values
                piece[k], solve_time[k], fallback[k], qp_fallbacks[k] = (info[INFO_PIECE], info[INFO_SOLVE_TIME],
                                                                   info[INFO_FALLBACK], info[INFO_QP_FALLBACKS])
                # the step [t, t + h) belongs to the plan's slot at t; it is on spec when x(t + h) is in that band
                p_index, producing = int(plan.product_index[j]), bool(plan.producing[j])
                rate = economics[names[p_index]].production_rate * h
                in_band_now = bool(within_band(x, targets[p_index], margin))
                if in_band_now:
                    amounts[0, p_index] += rate
                if producing:
                    amounts[1, p_index] += rate
                ON[k], PL[k] = amounts
                product_of[k], producing_of[k], cycle_of[k], slot_of[k] = p_index, producing, cycle, plan.slot[j] + 1
                j_next = min(k + 1 - plan.first, plan.length - 1)
                XR[k], UR[k] = plan.x_ref[j_next], plan.u_ref[j_next]
                deviation = float(np.max(np.abs(x - XR[k]) * weights))
                result.max_deviation = max(result.max_deviation, deviation)
                k += 1
                log.advance(k)
                replanned = on_deviation and deviation > threshold and armed
                if replanned:
                    armed = False
                    event(k * h, "WARN", f"deviation {deviation:.3g} exceeds the threshold {threshold:g}")
                    replace_plan(k, f"deviation {deviation:.3g} > threshold {threshold:g}", k * h, cycle_end)
                elif deviation <= threshold:
                    armed = True
                if on_delivery and not replanned:  # a re-plan this step is judged on the next
                    shortfall = delivery_shortfall(amounts[0], rates * h * plan.production_after(j), due, tolerance)
                    short = 0.0 if shortfall is None else 1.0 - shortfall[1] / shortfall[2]
                    # re-armed once the plant is back in its slot's band and the shortfall is gone or has grown
                    # since the last re-plan (the steps the plant lags a re-plan's transition are no new loss)
                    delivery_armed = delivery_armed or (in_band_now and (short == 0.0 or short > fired + tolerance))
                    if shortfall is not None and delivery_armed:
                        delivery_armed, fired = False, short
                        p, projected, demand = shortfall
                        cause = f"delivery: {names[p]} projected {projected:.4g} of its demand {demand:.4g} on spec"
                        event(k * h, "WARN", cause)
                        replace_plan(k, cause, k * h, cycle_end)
                if progress is not None and k % 500 == 0:
                    progress(k, cycles * steps_per_cycle)
            result.made.append({n: float(a) for n, a in zip(names, amounts[0]) if a > 0})
    except KeyboardInterrupt:
        result.interrupted = True
        event(k * h, "ERROR", "interrupted")
    except PlantModelError as error:  # the plant failed: stop, keep every step until then
        result.error = one_line(error)
        event(k * h, "ERROR", f"run stopped: {result.error}")
    result.wall_time_s = time.perf_counter() - started
    n = k
    log.send(n)
    result.events = log.events
    result.controller = controller_counts(fallback[:n], qp_fallbacks[:n])
    result.time_h = h * np.arange(1, n + 1)
    result.x, result.u, result.x_ref = X[:n].copy(), U[:n].copy(), XR[:n].copy()
    result.product, result.producing = product_of[:n].astype(int), producing_of[:n].astype(bool)
    result.cycle = cycle_of[:n].astype(int)
    result.economics = PlanEconomics.from_problem(problem, T)
    result.realized = realized_accounting(result.economics, h, result.x, result.u, result.product, result.producing,
                                          result.cycle)
    return result
