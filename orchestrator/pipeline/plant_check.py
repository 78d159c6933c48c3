"""Plans checked on the plant before they are accepted (the outer loop's plant check).

The PWA model's transitions can be faster than the plant allows (MIMO: the model's one-step
B -> A).  :class:`PlantCheck` runs them on a second instance of the FMU, closed loop with the
configured inner controller (built the same way as the run's), and measures when the plant
is in the target's band to stay (for `check_dwell` hours).  It implements
:class:`solvers.scheduling.TransitionCheck`:

- :meth:`PlantCheck.transition`: one p -> q transition from p's steady state: its reference
  is the planned trajectory, then q's steady state; its time becomes the measured one (on the
  control grid) and its input cost the inputs actually applied;
- :meth:`PlantCheck.cycle`: the whole schedule replayed as the run will track it
  (:class:`~orchestrator.loops.reference.PlanReference`); a slot whose plant is not in band from its
  planned transition time to its end gets the transition measured again from the state the
  replay reached at the slot's start.  With the scenario's ``[measurements]`` the replay is the
  estimated loop's: instruments and a filter of its own (seeded as the run's), the controller
  working from the estimate, a re-plan's replay starting from the run's disturbance estimate; its
  trajectory as the loop sees it (the estimate) is the deviation reference, the plant's true state
  what is judged in band.  The transitions are still measured with the state read exactly.

The scheduling side (:func:`solvers.scheduling.realizable_schedule`) re-solves the sequencing
MILP over the corrected table until the replay confirms every time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math

import numpy as np

from plant_models import FmuPlant, open_plant
from solvers.scheduling import START, Schedule, SchedulingProblem, time_value
from solvers.scheduling.realized import band_arrays, within_band
from solvers.scheduling.schedule import rate_limited, transition_reference
from solvers.scheduling.transitions import TransitionMeasurement, TransitionResult

from ..loops.engine import ClosedLoop, judged
from ..loops.observer import observer_for
from ..loops.reference import PlanReference
from ..config.scenario import Scenario
from .planning import scheduling_problem

__all__ = ["PlantCheck", "plant_check"]


class PlantCheck:
    """Transitions and schedules run closed loop on an FMU instance of their own.

    Parameters
    ----------
    plant : FmuPlant
        An instance used only by the check (it is re-initialized for every transition).
    controller : FastMPC or ExplicitMPC
        The inner controller, a separate instance from the run's (it is reset per check).
    sample_time : float
        Control step (h).
    horizon : int
        Steps of state reference handed to the controller.
    dwell : float
        Hours the plant must stay in the band for a transition to count as ended.
    rounds : int
        Most sequencing rounds (:class:`solvers.scheduling.TransitionCheck`).
    observer : Observer, optional
        With ``[measurements]``: instruments and a filter of the check's own (not the run's), for the cycle's replay.
    estimated_controller : FastMPC or ExplicitMPC, optional
        With `observer`: the inner controller built to work from an estimate (the run's kind, ``bias_gain`` 0).
    """

    def __init__(self, plant: FmuPlant, controller, sample_time: float, horizon: int, *, dwell: float = 0.5,
                 rounds: int = 5, observer=None, estimated_controller=None):
        self.plant = plant
        self.controller = controller
        self.sample_time = float(sample_time)
        self.horizon = int(horizon)
        self.dwell_steps = max(1, math.ceil(dwell / sample_time - 1e-9))
        self.rounds = int(rounds)
        self.feeds: dict[str, float] = {}
        self.parameters: dict[str, float] = {}
        self.start_bias: np.ndarray | None = None
        """The run's controller's d_hat for its next step (:meth:`follow`): a re-plan's replay from the measured state
        starts with it, as the run will go on."""
        self.steps = 0
        """Plant steps simulated by the check so far."""
        self.observer, self.estimated_controller = observer, estimated_controller
        self.start_disturbance: np.ndarray | None = None
        """The run's filter's disturbance estimate (:meth:`follow`): an estimated replay from a measured state starts
        with it."""

    def follow(self, plant: FmuPlant, bias=None, disturbance=None) -> None:
        """Take the feed inputs and tunable parameters (persistent upsets included) of the run's plant for
        later checks, `bias`, the d_hat the run's controller will use next (None: none), and `disturbance`, the
        run's filter's d_hat (with measurements)."""
        self.start_bias = None if bias is None else np.array(bias, dtype=float)
        self.start_disturbance = None if disturbance is None else np.array(disturbance, dtype=float)
        names = [f.name for f in plant.spec.feeds]
        self.feeds = dict(zip(names, plant.values(names).tolist())) if names else {}
        tunable = plant.tunable_parameters()
        self.parameters = dict(zip(tunable, plant.values(tunable).tolist())) if tunable else {}

    def _start(self, x0, u0, *, measured: bool = False):
        """The check's plant at x0 (input u0) with the run's feeds and parameters, its controller reset; returns the
        controller's d_hat for the first step: from the `measured` state of a re-plan the run's pending one, else
        None."""
        self.plant.initialize(x0=x0, u0=u0)
        for name, value in self.feeds.items():
            self.plant.set_input(name, value)
        for name, value in self.parameters.items():
            self.plant.set_parameter(name, value)
        self.controller.reset()
        return self.start_bias if measured else None

    # ------------------------------------------------------------------ TransitionCheck

    def transition(self, problem: SchedulingProblem, result: TransitionResult) -> TransitionResult:
        """`result` run on the plant from its first product's steady state (see the module docstring)."""
        start = problem.products[result.prev]
        bias = self._start(start.x_ss, start.u_ss, measured=start.name == START)
        return self._measure(problem, result, start.u_ss, bias=bias)

    def cycle(self, problem: SchedulingProblem, schedule: Schedule, table: dict) -> dict:
        """Replay `schedule` on the plant; (a, b) -> the re-measured transition of every late slot."""
        h, names = self.sample_time, problem.product_names
        reference = PlanReference(schedule, 0, h, names)
        lengths = [s.transition_time + s.production_time for s in schedule.slots]
        first = next((s for s, length in enumerate(lengths) if length > 1e-9), 0)
        begin = schedule.slots[first - 1].product
        start = problem.products[names.index(begin)]
        bias = self._start(start.x_ss, start.u_ss, measured=begin == START)
        replay = _Replay(self.plant, reference, self.horizon, *band_arrays(problem))
        self._replay_loop(start.u_ss, bias, measured=begin == START).run(replay, reference.length)
        schedule.checked_x = replay.seen
        states, inside = replay.states, replay.inside
        made = inside & reference.producing
        rates = np.array([p.production_rate for p in problem.products]) * h
        amounts = np.bincount(reference.product_index[made], weights=rates[reference.product_index[made]],
                              minlength=len(names))
        schedule.checked_made = {n: float(a) for n, a in zip(names, amounts)}
        self.steps += reference.length
        late = {}
        for s, slot in enumerate(schedule.slots):
            steps = np.flatnonzero(reference.slot == s)
            if not steps.size or s not in states:
                continue
            outside = np.flatnonzero(~inside[steps])
            measured = (outside[-1] + 1) * h if outside.size else 0.0
            if measured <= slot.transition_time + 1e-9:
                continue
            pair = (names.index(schedule.slots[s - 1].product), names.index(slot.product))
            state, u_start = states[s]
            self.plant.set_state(state)
            self.controller.reset()
            again = self._measure(problem, table[pair], u_start)
            if again.check.reached and again.transition_time < measured:  # the slot showed it takes longer
                use = again.input_use + problem.products[pair[1]].u_ss * (measured - again.transition_time)
                again = self._corrected(problem, again, measured, use, table[pair])
            late[pair] = again
        return late

    def _replay_loop(self, u0, bias, *, measured: bool) -> ClosedLoop:
        """The closed loop a schedule is replayed in: through the check's own instruments and filter where the run
        has them (from a `measured` state with the run's disturbance estimate), else on the plant's state."""
        if self.observer is None:
            return ClosedLoop(self.controller, self.plant, self.sample_time, u0, bias=bias)
        loop = ClosedLoop(self.estimated_controller, self.plant, self.sample_time, u0, observer=self.observer)
        if measured and self.start_disturbance is not None:
            self.observer.filter.set_disturbance(self.start_disturbance)
        return loop

    # ------------------------------------------------------------------ measurement

    def _measure(self, problem: SchedulingProblem, result: TransitionResult, u0, *, bias=None) -> TransitionResult:
        """Run `result`'s reference from the plant's current state until it stays in the target's band (the
        controller's first d_hat `bias`, default none)."""
        h, target = self.sample_time, problem.products[result.nxt]
        reference_end = float(result.grid_times[result.end_index])
        limit = max(problem.grid.max_time, 2 * reference_end) + self.dwell_steps * h
        n = math.ceil(limit / h)
        local = np.arange(n + self.horizon + 1) * h
        x_ref, u_ref = transition_reference(result.grid_times, result.x, result.u, result.end_index, target.x_ss,
                                            target.u_ss, local, h)
        u_ref = rate_limited(u_ref, problem.du_max)
        end_steps = math.ceil(reference_end / h - 1e-9)
        targets, margins = band_arrays(problem, [target])
        settling = _Settling(self.plant, x_ref, u_ref, self.horizon, targets[0], margins[0], end_steps,
                             self.dwell_steps, n, len(u0))
        loop = ClosedLoop(self.controller, self.plant, h, u0, bias=bias)
        loop.run(settling, n)
        self.steps += loop.k
        j, last_out, excess, used = loop.k - 1, settling.last_out, settling.excess, settling.used
        planned = result.check.planned_h if result.check is not None else result.transition_time
        if j - last_out < self.dwell_steps:
            check = TransitionMeasurement(planned_h=planned, reached=False, limit_h=n * h,
                                          excess=tuple(float(f"{e:.4g}") for e in excess))
            return dataclasses.replace(result, status="not completed on the plant", x=None, transition_time=np.inf,
                                       input_cost=np.inf, time_bound=np.inf, objective_bound=np.inf, check=check)
        steps = max(last_out + 1, 1)
        return self._corrected(problem, result, steps * h, used[:steps].sum(axis=0) * h, result)

    def _corrected(self, problem, result, theta: float, use, original) -> TransitionResult:
        """`result` with the measured time and input use; its bounds are these values (the table's data)."""
        cost = float(problem.input_price_vector @ use)
        planned = original.check.planned_h if original.check is not None else original.transition_time
        check = TransitionMeasurement(planned_h=planned, reached=True, measured_h=theta)
        return dataclasses.replace(result, status=f"{original.status.split(';')[0]}; plant-checked",
                                   transition_time=theta, input_cost=cost, input_use=np.asarray(use, float),
                                   time_bound=theta, objective_bound=time_value(problem) * theta + cost, check=check)


class _Replay:
    """The plant check's replay of a schedule (a driver of the closed loop): the plan's references, the plant's
    state saved at every slot's start, and whether each step ended in its product's band."""

    def __init__(self, plant: FmuPlant, reference: PlanReference, horizon: int, targets, margins):
        self.plant, self.reference, self.horizon = plant, reference, horizon
        self.targets, self.margins = targets, margins
        self.states: dict[int, tuple] = {}
        """Slot -> (the plant's state, the input before) at the slot's first step."""
        self.inside = np.zeros(reference.length, bool)
        self.x = np.zeros((reference.length, len(plant.spec.states)))
        """The plant's state after every step."""
        self.seen = np.zeros_like(self.x)
        """What the loop saw of it: the estimate where the replay is the estimated loop's, else the state."""

    def start(self, j: int, loop: ClosedLoop):
        reference = self.reference
        if j == 0 or reference.slot[j] != reference.slot[j - 1]:
            self.states[int(reference.slot[j])] = (self.plant.get_state(), loop.u.copy())
        _, window = reference.at(j, self.horizon)
        return window, reference.u_ref[j]

    def end(self, record, loop: ClosedLoop) -> bool:
        j = record.step
        p = self.reference.product_index[j]
        self.x[j], self.seen[j] = record.x, record.x_hat
        self.inside[j] = within_band(judged(self.plant, record.x, self.targets.shape[1]), self.targets[p],
                                     self.margins[p])
        return False


class _Settling:
    """One transition on the plant (a driver of the closed loop): its reference, until the plant has stayed in the
    target's band for the dwell after the reference's end."""

    def __init__(self, plant: FmuPlant, x_ref, u_ref, horizon: int, target, margin, end_steps: int, dwell_steps: int,
                 n: int, nu: int):
        self.plant, self.x_ref, self.u_ref, self.horizon = plant, x_ref, u_ref, horizon
        self.target, self.margin = target, margin
        self.end_steps, self.dwell_steps = end_steps, dwell_steps
        self.used = np.empty((n, nu))
        """The inputs applied."""
        self.last_out, self.excess = -1, np.zeros(len(target))
        """The last step that ended out of band, and by how much per state (and bounded output)."""

    def start(self, j: int, loop: ClosedLoop):
        return self.x_ref[j + 1:j + 1 + self.horizon], self.u_ref[j]

    def end(self, record, loop: ClosedLoop) -> bool:
        j, x = record.step, judged(self.plant, record.x, len(self.target))
        self.used[j] = record.u
        if not within_band(x, self.target, self.margin):
            self.last_out, self.excess = j, np.maximum(np.abs(x - self.target) - self.margin, 0.0)
        return j + 1 >= self.end_steps and j - self.last_out >= self.dwell_steps


class _OwnedCheck(PlantCheck):
    """A PlantCheck that closes its FMU instance (see :func:`plant_check`)."""

    def __enter__(self) -> "_OwnedCheck":
        return self

    def __exit__(self, *exc) -> None:
        self.plant.close()


def plant_check(scenario: Scenario, model, controller_kind: str = "fast", *, cache_dir=None):
    """The scenario's plant check: a second FMU instance and inner controller (use it as a context manager; the
    explicit law's cache in `cache_dir`, default the PWA cache's).

    With ``[scheduling] plant_check = false`` the context gives None (plans are accepted unchecked).
    """
    from .controllers import inner_controller

    config = scenario.scheduling
    if not config.plant_check:
        return contextlib.nullcontext(None)
    plant = open_plant(scenario.plant)
    try:
        controller = inner_controller(controller_kind, scenario, model, cache_dir=cache_dir)
        observer, estimated = None, None
        if not scenario.measurements.state_feedback:  # the run's instruments and filter, an instance of its own
            observer = observer_for(scenario, model, band_arrays(scheduling_problem(scenario, model))[1])
            estimated = inner_controller(controller_kind, scenario, model, cache_dir=cache_dir, estimator=True)
    except BaseException:
        plant.close()
        raise
    return _OwnedCheck(plant, controller, scenario.control.sample_time, scenario.control.mpc.horizon,
                       dwell=config.check_dwell, rounds=config.check_rounds, observer=observer,
                       estimated_controller=estimated)
