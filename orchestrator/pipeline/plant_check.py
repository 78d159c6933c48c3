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
  replay reached at the slot's start.

The scheduling side (:func:`solvers.scheduling.realizable_schedule`) re-solves the sequencing
MILP over the corrected table until the replay confirms every time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math

import numpy as np

from plant_models import FmuPlant, open_plant
from solvers.scheduling import Schedule, SchedulingProblem, time_value
from solvers.scheduling.realized import within_band
from solvers.scheduling.schedule import rate_limited, transition_reference
from solvers.scheduling.transitions import TransitionMeasurement, TransitionResult

from ..loops.reference import PlanReference
from ..config.scenario import Scenario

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
    """

    def __init__(self, plant: FmuPlant, controller, sample_time: float, horizon: int, *, dwell: float = 0.5, rounds: int = 5):
        self.plant = plant
        self.controller = controller
        self.sample_time = float(sample_time)
        self.horizon = int(horizon)
        self.dwell_steps = max(1, math.ceil(dwell / sample_time - 1e-9))
        self.rounds = int(rounds)
        self.feeds: dict[str, float] = {}
        self.parameters: dict[str, float] = {}
        self.steps = 0
        """Plant steps simulated by the check so far."""

    def follow(self, plant: FmuPlant) -> None:
        """Take the feed inputs and tunable parameters (persistent upsets included) of the run's plant for
        later checks."""
        names = [f.name for f in plant.spec.feeds]
        self.feeds = dict(zip(names, plant.values(names).tolist())) if names else {}
        tunable = plant.tunable_parameters()
        self.parameters = dict(zip(tunable, plant.values(tunable).tolist())) if tunable else {}

    def _start(self, x0, u0) -> None:
        self.plant.initialize(x0=x0, u0=u0)
        for name, value in self.feeds.items():
            self.plant.set_input(name, value)
        for name, value in self.parameters.items():
            self.plant.set_parameter(name, value)
        self.controller.reset()

    # ------------------------------------------------------------------ TransitionCheck

    def transition(self, problem: SchedulingProblem, result: TransitionResult) -> TransitionResult:
        """`result` run on the plant from its first product's steady state (see the module docstring)."""
        start = problem.products[result.prev]
        self._start(start.x_ss, start.u_ss)
        return self._measure(problem, result, start.u_ss)

    def cycle(self, problem: SchedulingProblem, schedule: Schedule, table: dict) -> dict:
        """Replay `schedule` on the plant; (a, b) -> the re-measured transition of every late slot."""
        h, names = self.sample_time, problem.product_names
        reference = PlanReference(schedule, 0, h, names)
        lengths = [s.transition_time + s.production_time for s in schedule.slots]
        first = next((s for s, length in enumerate(lengths) if length > 1e-9), 0)
        begin = schedule.slots[first - 1].product
        start = problem.products[names.index(begin)]
        self._start(start.x_ss, start.u_ss)
        x, u = self.plant.x, np.asarray(start.u_ss, float)
        states, inside = {}, np.zeros(reference.length, bool)
        targets = np.array([q.x_ss for q in problem.products])
        for j in range(reference.length):
            if j == 0 or reference.slot[j] != reference.slot[j - 1]:
                states[int(reference.slot[j])] = (self.plant.get_state(), u.copy())
            _, window = reference.at(j, self.horizon)
            u, _ = self.controller.control(x, u, window, reference.u_ref[j])
            x = self.plant.step(u, h).copy()
            inside[j] = within_band(x, targets[reference.product_index[j]], problem.quality_margin)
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

    # ------------------------------------------------------------------ measurement

    def _measure(self, problem: SchedulingProblem, result: TransitionResult, u0) -> TransitionResult:
        """Run `result`'s reference from the plant's current state until it stays in the target's band."""
        h, target = self.sample_time, problem.products[result.nxt]
        reference_end = float(result.grid_times[result.end_index])
        limit = max(problem.grid.max_time, 2 * reference_end) + self.dwell_steps * h
        n = math.ceil(limit / h)
        local = np.arange(n + self.horizon + 1) * h
        x_ref, u_ref = transition_reference(result.grid_times, result.x, result.u, result.end_index, target.x_ss,
                                            target.u_ss, local, h)
        u_ref = rate_limited(u_ref, problem.du_max)
        end_steps = math.ceil(reference_end / h - 1e-9)
        x, u = self.plant.x, np.asarray(u0, float)
        used = np.empty((n, len(u)))
        last_out, excess, j = -1, np.zeros(len(x)), 0
        for j in range(n):
            u, _ = self.controller.control(x, u, x_ref[j + 1:j + 1 + self.horizon], u_ref[j])
            x = self.plant.step(u, h)
            used[j] = u
            outside = np.maximum(np.abs(x - target.x_ss) - problem.quality_margin, 0.0)
            if np.any(outside > 0):
                last_out, excess = j, outside
            if j + 1 >= end_steps and j - last_out >= self.dwell_steps:
                break
        self.steps += j + 1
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


class _OwnedCheck(PlantCheck):
    """A PlantCheck that closes its FMU instance (see :func:`plant_check`)."""

    def __enter__(self) -> "_OwnedCheck":
        return self

    def __exit__(self, *exc) -> None:
        self.plant.close()


def plant_check(scenario: Scenario, model, controller_kind: str = "fast"):
    """The scenario's plant check: a second FMU instance and inner controller (use it as a context manager).

    With ``[scheduling] plant_check = false`` the context gives None (plans are accepted unchecked).
    """
    from .controllers import inner_controller

    config = scenario.scheduling
    if not config.plant_check:
        return contextlib.nullcontext(None)
    plant = open_plant(scenario.plant)
    try:
        controller = inner_controller(controller_kind, scenario, model)
    except BaseException:
        plant.close()
        raise
    return _OwnedCheck(plant, controller, scenario.control.sample_time, scenario.control.mpc.horizon,
                       dwell=config.check_dwell, rounds=config.check_rounds)
