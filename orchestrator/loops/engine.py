"""The one closed-loop engine on the plant: ``track``, the two-loop ``run`` and the plant check step through it.

Every sample step h the engine asks its driver for the step's reference (the driver's own
events first: a new slot, a market event, a re-plan), sets the FMU's disturbance inputs for the
step, lets the controller choose u from the measured state and steps the FMU with it (one
compiled call where the controller offers it: :class:`InnerLoop`), logs the MPC's prediction
every N-th step, and hands the driver the step's :class:`StepRecord`.  The driver keeps its
accounting and may end the loop; the engine sends the rows to the recorder (:class:`StepLog`) and
paces a live run.

Disturbances enter through the FMU's inputs: a pulse holds a state-disturbance input at size / h
for one step (the state moves by about `size`), a random sequence adds seeded noise per step, a
step changes an input's (or a tunable parameter's) value from its time on.
"""

from __future__ import annotations

import bisect
import dataclasses
import heapq
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from common import Event, event_dicts, signals_deferred
from plant_models import FmuPlant
from solvers.mpc.info import INFO_FALLBACK, INFO_PIECE, INFO_QP_FALLBACKS, INFO_SOLVE_TIME

from ..config.scenario import Disturbance
from .observer import Observer

__all__ = ["ClosedLoop", "Controller", "Driver", "StepRecord", "LoopResult", "InnerLoop", "StepLog", "PredictionLog",
           "Disturbances", "deviation_weights", "ControllerCounts", "controller_counts", "judged"]


def _empty() -> np.ndarray:
    return np.empty(0)


@dataclass(frozen=True)
class ControllerCounts:
    """What the controller did over a loop."""

    steps: int = 0
    """Control steps."""
    fallbacks: int = 0
    """Steps with the previous input applied (no QP solution)."""
    qp_fallbacks: int = 0
    """QPs DAQP reported failed that PIQP solved."""

    def to_dict(self) -> dict:
        """The counts as JSON-ready data."""
        return dataclasses.asdict(self)


@dataclass(kw_only=True)
class LoopResult:
    """What a closed loop on the plant did (``track`` and ``run``): the trajectory, the events, the controller."""

    time_h: np.ndarray = field(default_factory=_empty)
    """Times of the states, t_1 ... t_K."""
    x: np.ndarray = field(default_factory=_empty)
    """States after every step, shape (K, n_x)."""
    u: np.ndarray = field(default_factory=_empty)
    """Inputs applied over every step, shape (K, n_u)."""
    x_ref: np.ndarray = field(default_factory=_empty)
    """References at the step's end, shape (K, n_x)."""
    events: list[Event] = field(default_factory=list)
    """What happened during the loop, in time order."""
    interrupted: bool = False
    """True when Ctrl-C ended the run early (everything up to then is kept)."""
    wall_time_s: float = 0.0
    """Wall time of the loop."""
    controller: ControllerCounts = field(default_factory=ControllerCounts)
    """The controller's steps, fallbacks (the previous input applied) and QP fallbacks (DAQP failed, PIQP solved)."""

    @property
    def hours(self) -> float:
        """Simulated hours (0 before the first step)."""
        return float(self.time_h[-1]) if len(self.time_h) else 0.0

    def to_dict(self) -> dict:
        """The summary for JSON (the trajectory itself is in the recording): steps, hours, wall time,
        interruption, the events and the controller's counts."""
        return {"steps": len(self.time_h), "hours": self.hours, "wall_time_s": self.wall_time_s,
                "interrupted": self.interrupted, "events": event_dicts(self.events),
                "controller": self.controller.to_dict()}


def deviation_weights(spec) -> np.ndarray:
    """Weights w_i of the deviation max_i |x_i - x_ref,i| w_i that the threshold is compared with: the
    first state's range over each state's (the deviation is in units of the first state's range)."""
    scale = spec.x_max - spec.x_min
    return scale[0] / scale


def judged(plant: FmuPlant, x, n: int, y=None) -> np.ndarray:
    """What a band of `n` entries is judged on: the state x, followed by the quality outputs the FMU computed (`y`,
    else read from `plant` now) when the band bounds them (n > n_x)."""
    return x if n == len(x) else np.concatenate([x, plant.outputs() if y is None else y])


def controller_counts(fallbacks, qp_fallbacks) -> ControllerCounts:
    """The counts of a loop from its step log's fallback and QP-fallback columns."""
    return ControllerCounts(steps=int(len(fallbacks)), fallbacks=int(np.count_nonzero(fallbacks)),
                            qp_fallbacks=int(np.sum(qp_fallbacks)))


class InnerLoop:
    """The inner loop's sample step on the FMU: the controller's move from the plant's state, then the plant's step.

    Where the controller offers a compiled cycle for this plant (``controller.link(plant, sample_time)``:
    FastMPC's compiled step on an FMI 2.0 Co-Simulation FMU), one compiled call does both;
    otherwise ``controller.step`` and ``plant.step`` are called in turn.  The trajectory is the
    same, bit for bit.  With an `observer` the controller works from its estimate (the compiled
    cycle reads it in place) and the observer takes the plant's samples after every step.  After
    :meth:`step`, :attr:`x`, :attr:`u` and :attr:`info` are the plant's true states, the input
    applied over the step and the controller's report (buffers that the next step may overwrite:
    copy them to keep them).

    Parameters
    ----------
    controller : Controller
        FastMPC or ExplicitMPC; reset here, so that a controller can serve one loop after another.
    plant : FmuPlant
        At its initial state (link after any ``initialize`` or ``set_state``).
    sample_time : float
        The sample step, hours.
    u0 : array_like
        The input before the first step (the first move is from it).
    compiled_cycle : bool
        Use the compiled cycle where offered (False: always the two calls).
    observer : Observer, optional
        The plant's instruments and the state estimator (started here at the plant's state).
    bias : array_like, optional
        The controller's d_hat for its first step (default: none, as after ``reset()``).
    """

    def __init__(self, controller: Controller, plant: FmuPlant, sample_time: float, u0, *,
                 compiled_cycle: bool = True, observer: Observer | None = None, bias=None):
        controller.reset()  # a new closed loop: no bias estimate or prediction from an earlier one
        if bias is not None:  # or the one given: a loop that goes on from another's state
            controller.set_bias(bias)
        self.sample_time = float(sample_time)
        self._controller_step, self._plant_step = controller.step, plant.step
        self.observer = observer
        if observer is not None:
            observer.start(plant.x.copy(), u0, plant.outputs() if observer.reads_outputs else None)
        self._outputs = plant.outputs if observer is not None and observer.reads_outputs else None
        # the estimator's d_hat and x_hat, or none (a loop without one)
        controller.follow_bias(observer.bias if observer is not None else None)
        controller.follow_state(observer.x if observer is not None else None)
        self.cycle = controller.link(plant, sample_time) if compiled_cycle else None
        u0 = np.array(u0, dtype=float)
        if self.cycle is not None:
            plant.set_inputs(u0)
            self.x, self.u, self.info = self.cycle.x, self.cycle.u, self.cycle.info
            self.u[:] = u0  # the step's output buffer holds u0 until the first step
        else:
            self.x, self.u, self.info = plant.x, u0, None

    def step(self, reference, u_ref=None) -> None:
        """One sample step towards `reference` (one row of x_ref, or rows for the prediction steps)."""
        observer = self.observer
        if self.cycle is not None:
            self.cycle(reference)  # with an observer the compiled step controls from its estimate
        elif observer is None:
            self.u, self.info = self._controller_step(self.x, self.u, reference, u_ref)
            self.x = self._plant_step(self.u, self.sample_time)
        else:
            self.u, self.info = self._controller_step(observer.x, self.u, reference, u_ref)
            self.x = self._plant_step(self.u, self.sample_time)
        if observer is not None:
            observer.after_step(self.u, int(self.info.values[INFO_PIECE]), self.x,
                                self._outputs() if self._outputs is not None else None)

    @property
    def x_hat(self) -> np.ndarray:
        """What the controller sees: the plant's state, or with an observer its estimate."""
        return self.x if self.observer is None else self.observer.x


class StepRecord:
    """The step a :class:`ClosedLoop` just took, read from its buffers (valid until the next step: copy to keep).

    ``step`` is its index k (the step [t_k, t_k + h)), ``x`` the plant's true state x(t_k + h), ``x_hat`` what the
    controller sees of it (x itself, or with an observer its estimate), ``u`` the input
    applied over it, ``info`` the controller's info vector (fields ``INFO_FIELDS``), and ``piece``,
    ``solve_time_s``, ``fallback`` and ``qp_fallbacks`` read from it.
    """

    __slots__ = ("step", "x", "x_hat", "u", "info")

    def __init__(self):
        self.step, self.x, self.x_hat, self.u, self.info = -1, None, None, None, None

    @property
    def piece(self) -> int:
        return int(self.info[INFO_PIECE])

    @property
    def solve_time_s(self) -> float:
        return float(self.info[INFO_SOLVE_TIME])

    @property
    def fallback(self) -> bool:
        return bool(self.info[INFO_FALLBACK])

    @property
    def qp_fallbacks(self) -> int:
        return int(self.info[INFO_QP_FALLBACKS])


class Controller(Protocol):
    """What a closed loop asks of its controller (:class:`~solvers.mpc.FastMPC`, :class:`~solvers.mpc.ExplicitMPC`)."""

    @property
    def horizon(self) -> int:
        """N, the steps a prediction covers."""

    def reset(self) -> None:
        """Forget the bias estimate and the last prediction: a new loop starts."""

    def set_bias(self, value) -> None:
        """The bias estimate d_hat for the next step."""

    def follow_bias(self, source: np.ndarray | None) -> None:
        """Read d_hat from `source` (an estimator's buffer) at every step (None: the controller's own)."""

    def follow_state(self, source: np.ndarray | None) -> None:
        """A compiled plant cycle controls from `source` (an estimator's buffer; None: the plant's state)."""

    def step(self, x, u_prev, x_ref, u_ref=None):
        """One control step: ``(u, info)``, info with the info vector ``values``."""

    def prediction(self):
        """What the last step predicted over the horizon (None before a step)."""

    def pending_bias(self, x) -> np.ndarray:
        """The d_hat the next step will use when it measures `x`."""

    def link(self, plant: FmuPlant, sample_time: float):
        """One compiled call per step for controller and plant together (None: not offered)."""


class Driver(Protocol):
    """What a closed loop asks of the job it runs (a campaign, a two-loop run, a plant check)."""

    def start(self, k: int, loop: "ClosedLoop"):
        """The start of step k: the driver's events, then the step's reference ``(x_ref rows, u_ref)``."""

    def x_ref_at(self, steps: np.ndarray) -> np.ndarray:
        """The state reference at the loop's steps `steps` (the rows a prediction made now ran towards)."""

    def end(self, record: StepRecord, loop: "ClosedLoop") -> bool:
        """The step is done (`record`): the driver's accounting; True ends the loop after it."""


class Disturbances:
    """A loop's disturbances, set on the FMU's inputs at their times (see the module docstring).

    Parameters
    ----------
    disturbances : sequence of Disturbance
        The scenario's (more may be added during the run: :meth:`add`).
    plant : FmuPlant
        The plant they act on (a step's tunable parameter is checked here, before the run).
    """

    def __init__(self, disturbances, plant: FmuPlant):
        self.plant = plant
        self.items: list[Disturbance] = []
        self._pulse_times: list[float] = []
        """The pulses' times, sorted (a step finds its pulses by bisection), and their indexes in :attr:`items`."""
        self._pulse_index: list[int] = []
        self._random: list[int] = []
        self._steps: list[tuple[float, int]] = []
        """A heap of (time, index) of the step disturbances not applied yet."""
        for d in disturbances:
            self.add(d)

    def add(self, d: Disturbance) -> None:
        """One more disturbance (an operator's pulse or step), after those there are."""
        if d.kind == "step" and d.parameter:
            self.plant.check_tunable(d.input)
        index = len(self.items)
        self.items.append(d)
        if d.kind == "step":
            heapq.heappush(self._steps, (d.time, index))
        elif d.kind == "pulse":
            at = bisect.bisect_right(self._pulse_times, d.time)  # after those of its time: in the order added
            self._pulse_times.insert(at, d.time)
            self._pulse_index.insert(at, index)
        else:
            self._random.append(index)

    def _near(self, t: float, h: float):
        """The pulses and random sequences that may act on the step from t (every other is before or after it), in
        the order they were added: O(log n) for the pulses, whatever their number."""
        times = self._pulse_times
        lo = bisect.bisect_left(times, t + 1e-9 - 2 * h - 1e-6 * h)
        hi = bisect.bisect_right(times, t + 1e-9 + 1e-12)
        if lo == hi:
            return self._random
        return sorted(self._pulse_index[lo:hi] + self._random)

    def __bool__(self) -> bool:
        return bool(self.items)

    def apply(self, t: float, sample_time: float, step: int, event) -> None:
        """Set the FMU's disturbance inputs for the step `step` starting at `t`, reporting each through `event`."""
        near = self._near(t, sample_time)
        if near:  # most steps have none: nothing more to do for them
            self._apply_near(near, t, sample_time, step, event)
        if self._steps and self._steps[0][0] <= t + 1e-9:
            self._apply_steps(t, event)

    def _apply_near(self, near: list[int], t: float, sample_time: float, step: int, event) -> None:
        for name, value in self._inputs(near, t, sample_time, step).items():
            self.plant.set_input(name, value)
        for d in (self.items[i] for i in near):
            if d.kind == "pulse" and d.time <= t + 1e-9 < d.time + sample_time:
                event(t, "WARN", f"disturbance on {d.input}: {d.size:+g} over one step")
            elif d.kind == "random" and d.time <= t + 1e-9 < d.time + sample_time:
                event(t, "WARN", f"random disturbance on {d.input}: std {d.size:g} per step until {d.end:g} h "
                                 f"(seed {d.seed})")

    def _apply_steps(self, t: float, event) -> None:
        """The step disturbances due at t, in the order they were added."""
        due = []
        while self._steps and self._steps[0][0] <= t + 1e-9:
            due.append(heapq.heappop(self._steps)[1])
        for d in (self.items[i] for i in sorted(due)):
            value = self.plant.values([d.input])[0] + d.size
            if d.parameter:
                self.plant.set_parameter(d.input, value)
            else:
                self.plant.set_input(d.input, value)
            event(t, "WARN", f"step disturbance on {'parameter ' if d.parameter else ''}{d.input}: {d.size:+g}")

    def inputs(self, t: float, h: float, step: int) -> dict[str, float]:
        """Values to set on the FMU's inputs over the step starting at t (only the ones that change)."""
        return self._inputs(self._near(t, h), t, h, step)

    def _inputs(self, near: list[int], t: float, h: float, step: int) -> dict[str, float]:
        values = {}
        for d in (self.items[i] for i in near):
            if d.kind == "pulse":
                if d.time <= t + 1e-9 < d.time + h:
                    values[d.input] = values.get(d.input, 0.0) + d.size / h
                elif d.time + h <= t + 1e-9 < d.time + 2 * h:
                    values.setdefault(d.input, 0.0)  # the pulse ends: back to zero
            elif d.kind == "random":
                if d.time <= t + 1e-9 < d.end:
                    noise = np.random.default_rng([d.seed, step]).normal(0.0, d.size)  # reproducible per step
                    values[d.input] = values.get(d.input, 0.0) + noise / h
                elif d.end <= t + 1e-9 < d.end + h:
                    values.setdefault(d.input, 0.0)
        return values


class PredictionLog:
    """The MPC's prediction at every N-th step (N its horizon: the windows tile the time axis), to the recorder.

    Parameters
    ----------
    controller : FastMPC or ExplicitMPC
        Anything with ``horizon`` and ``prediction()`` (a :class:`~solvers.mpc.Prediction` or None).
    recorder : viz.recording.RunRecorder
        Where the predictions go (:meth:`~viz.recording.RunRecorder.log_prediction`).
    sample_time : float
        h (hours).
    """

    def __init__(self, controller: Controller, recorder, sample_time: float):
        self.every = int(controller.horizon)
        """Steps between two predictions logged (the horizon)."""
        self._prediction, self._recorder, self._h = controller.prediction, recorder, float(sample_time)
        self.ahead = np.arange(1, self.every + 1)
        """Offsets 1..N of the steps a prediction is for."""

    @classmethod
    def of(cls, controller: Controller, recorder, sample_time: float) -> "PredictionLog | None":
        """The log for a loop (None without a recorder, or for a controller without predictions)."""
        if recorder is None:
            return None
        return cls(controller, recorder, sample_time)

    def log(self, step: int, x_ref) -> None:
        """The prediction of the step made at `step` with the reference `x_ref` (N rows) it ran towards."""
        prediction = self._prediction()
        if prediction is not None:
            self._recorder.log_prediction(step, self._h, prediction.x, prediction.u, x_ref)


class StepLog:
    """A loop's trajectory, one row per sample step in named columns, handed to the recorder in blocks.

    The rows go to the recorder through `emit` (a slice of rows: the driver turns its columns into
    :meth:`viz.recording.RunRecorder.log_steps`'s) when a batch of them is waiting (:meth:`advance`),
    up to the present before every event (:meth:`event`), and at the end (:meth:`send`).

    Parameters
    ----------
    n_steps : int
        Rows (the most steps the loop takes).
    columns : type
        A dataclass of the columns (its fields, in row order, get views of the rows).
    widths : dict
        Name -> width of the vector columns (each a 2-D view); the other fields are scalars (1-D views),
        after the vectors.
    recorder : viz.recording.RunRecorder or None
        Where the rows and events go (None: kept here only).
    emit : callable
        ``emit(rows)`` hands the rows `rows` (a slice) to the recorder.
    pacer : orchestrator.app.live.Pacer, optional
        Holds the loop to its pace (:meth:`advance` sleeps) and sends the rows, flushed to the viewer,
        every few tenths of a second instead of in batches.
    """

    def __init__(self, n_steps: int, columns: type, widths: dict[str, int], recorder, emit, pacer=None):
        names = [f.name for f in dataclasses.fields(columns)]
        unknown = sorted(set(widths) - set(names))
        if unknown:
            raise ValueError(f"widths: {', '.join(unknown)} not a column of {columns.__name__}")
        vectors, scalars = [n for n in names if n in widths], [n for n in names if n not in widths]
        start = sum(widths[name] for name in vectors)
        self.rows = np.zeros((n_steps, start + len(scalars)))
        """Every column side by side: the vectors (in the columns' order), then the scalars."""
        views = {name: self.rows[:, start + i] for i, name in enumerate(scalars)}
        start = 0
        for name in vectors:
            views[name] = self.rows[:, start:start + widths[name]]
            start += widths[name]
        self.columns = columns(**views)
        """The columns by name (an instance of `columns`, its fields views of :attr:`rows`)."""
        self.recorder, self._emit, self.pacer = recorder, emit, pacer
        self.batch = recorder.batch if recorder is not None else n_steps + 1
        self.events: list[Event] = []
        self.sent = 0
        self.samples = None
        """With an observer: ``samples()`` gives its instruments' samples taken since the last call, each (state
        index, step, value), sent with the rows (:meth:`~viz.recording.RunRecorder.log_samples`)."""
        self.sample_time = 0.0

    def send(self, upto: int) -> None:
        """Hand rows up to `upto` (exclusive) to the recorder, as one piece: a Ctrl-C or SIGTERM meanwhile
        is taken after the rows are counted as sent (else the run's last send would hand them over again)."""
        if self.recorder is not None and upto > self.sent:
            with signals_deferred():
                self._emit(slice(self.sent, upto))
                if self.samples is not None:
                    self.recorder.log_samples(self.samples(), self.sample_time)
                self.sent = upto

    def advance(self, done: int) -> None:
        """`done` rows are filled: send them when a batch is waiting (paced: when the pacer says so)."""
        if self.pacer is not None:
            if self.pacer.wait(done) and self.recorder is not None:
                self.send(done)
                self.recorder.flush()
        elif done - self.sent >= self.batch:
            self.send(done)

    def event(self, done: int, t: float, level: str, text: str) -> None:
        """An event at time `t` (h) after `done` rows: kept, and recorded after those rows."""
        self.events.append(Event(t, level, text))
        if self.recorder is not None:
            self.send(done)
            self.recorder.log_event(t, text, level)


class ClosedLoop:
    """The controller and the plant stepped together, every sample step, for a :class:`Driver` (module docstring).

    Parameters
    ----------
    controller : FastMPC or ExplicitMPC
        The inner controller (reset here: :class:`InnerLoop`).
    plant : FmuPlant
        At the loop's initial state.
    sample_time : float
        h (hours).
    u0 : array_like
        The input before the first step.
    disturbances : sequence of Disturbance
        Set on the FMU's inputs at their times (:class:`Disturbances`; :attr:`disturbances` takes more).
    log : StepLog, optional
        The trajectory's rows and the events (None: events are kept in :attr:`events` only).
    predictions : PredictionLog, optional
        Where the MPC's prediction goes every N-th step.
    compiled_cycle : bool
        One compiled call per step where the controller offers it (:class:`InnerLoop`).
    observer : Observer, optional
        The plant's instruments and the state estimator: the controller works from the estimate
        (None: from the plant's state, exactly).
    bias : array_like, optional
        The controller's d_hat for its first step (:class:`InnerLoop`).
    """

    def __init__(self, controller: Controller, plant: FmuPlant, sample_time: float, u0, *, disturbances=(), log=None,
                 predictions: PredictionLog | None = None, compiled_cycle: bool = True,
                 observer: Observer | None = None, bias=None):
        self.sample_time = float(sample_time)
        self.disturbances = Disturbances(disturbances, plant)
        self.inner = InnerLoop(controller, plant, sample_time, u0, compiled_cycle=compiled_cycle, observer=observer,
                               bias=bias)
        self.controller = controller
        self.observer = observer
        if observer is not None and log is not None:
            log.samples, log.sample_time = observer.new_samples, self.sample_time
        self.log, self.predictions = log, predictions
        self.record = StepRecord()
        self.k = 0
        """Steps done."""
        self.events: list[Event] = log.events if log is not None else []
        self.interrupted = False
        """Whether one of the exceptions :meth:`run` stops on ended it (`stopped_by` holds it)."""
        self.stopped_by: BaseException | None = None
        self.wall_time_s = 0.0

    @property
    def x(self) -> np.ndarray:
        """The plant's true state now (the loop's buffer)."""
        return self.inner.x

    @property
    def x_hat(self) -> np.ndarray:
        """What the controller sees of the state now: the state itself, or with an observer its estimate."""
        return self.inner.x_hat

    @property
    def u(self) -> np.ndarray:
        """The input applied over the last step (before the first: u0)."""
        return self.inner.u

    def event(self, t: float, level: str, text: str) -> None:
        """An event at time `t` (h), recorded after the steps done."""
        if self.log is not None:
            self.log.event(self.k, t, level, text)
        else:
            self.events.append(Event(t, level, text))

    def run(self, driver: Driver, n_steps: int, *, stop_on: tuple[type[BaseException], ...] = ()) -> int:
        """Up to `n_steps` steps for `driver`; returns the steps done (:attr:`k`).

        An exception of a type in `stop_on` (Ctrl-C, a plant fault) ends the loop where it happened,
        kept in :attr:`stopped_by`; the rows up to then are sent to the recorder.
        """
        h, inner, record, disturbances, predictions = (self.sample_time, self.inner, self.record, self.disturbances,
                                                       self.predictions)
        advance = self.log.advance if self.log is not None else None
        every = predictions.every if predictions is not None else 0
        started = time.perf_counter()
        try:
            for k in range(self.k, self.k + n_steps):
                reference, u_ref = driver.start(k, self)
                if disturbances:
                    disturbances.apply(k * h, h, k, self.event)
                inner.step(reference, u_ref)
                if every and k % every == 0:
                    predictions.log(k, driver.x_ref_at(k + predictions.ahead))
                record.step, record.x, record.u, record.info = k, inner.x, inner.u, inner.info.values
                record.x_hat = inner.x_hat
                self.k = k + 1
                stop = driver.end(record, self)
                if advance is not None:
                    advance(self.k)
                if stop:
                    break
        except stop_on as error:
            self.stopped_by = error
            self.interrupted = isinstance(error, KeyboardInterrupt)
        self.wall_time_s += time.perf_counter() - started
        if self.log is not None:
            self.log.send(self.k)
        return self.k
