"""Co-simulation master for the inner loop: the FMU plant, the MPC, disturbances, the recording.

Every sample step h: measure x from the FMU, take the reference of the current campaign step
(a product's steady state), let the controller choose u, step the FMU with it, record.
Disturbances enter through the FMU's inputs: a pulse holds a state-disturbance input at
size / h for one step (the state moves by about `size`), a step changes an input's value from
its time on.  Once the state has reached the current product's band, a deviation above the
threshold is reported as an event (in ``run`` the outer loop re-plans on it).

Results are per campaign slot (a product may come back): the band is the scenario's quality
margin around the product (``[scheduling] quality_margin``; without one, 1 % of the steady
state and at least 0.001), and a slot's product counts as reached when the plant is in that
band at the slot's end; ``reached_h`` is the time from which it stayed in band to the end.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from plant_models import FmuPlant
from solvers.mpc.fast import INFO_FALLBACK, INFO_PIECE, INFO_QP_FALLBACKS, INFO_SOLVE_TIME
from solvers.scheduling.realized import BAND_TOLERANCE

from ..config.scenario import Disturbance, Scenario

__all__ = ["LoopResult", "TrackResult", "SlotTrack", "InnerLoop", "StepLog", "PredictionLog", "track_campaign", "apply_disturbances", "pending_steps",
           "deviation_weights", "event_dicts", "BAND_FRACTION"]

BAND_FRACTION = 0.01
"""Without a quality margin, the band is 1 % of the steady state (0.001 at least)."""


@dataclass
class SlotTrack:
    """What one campaign slot did."""

    product: str
    """The slot's product."""
    start_h: float
    """Start of the slot."""
    end_h: float
    """End of the slot (earlier when the run was interrupted)."""
    band: list[float]
    """Half-width of the band around the product, per state."""
    reached_h: float | None = None
    """Time from which the plant stayed in band to the slot's end (None: not in band at its end)."""
    in_band_h: float = 0.0
    """Hours of the slot the plant spent in band."""

    @property
    def reached(self) -> bool:
        """The plant was in band when the slot ended."""
        return self.reached_h is not None


def _empty() -> np.ndarray:
    return np.empty(0)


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
    events: list[tuple[float, str, str]] = field(default_factory=list)
    """(time h, level, text)."""
    interrupted: bool = False
    """True when Ctrl-C ended the run early (everything up to then is kept)."""
    wall_time_s: float = 0.0
    """Wall time of the loop."""
    controller: dict = field(default_factory=dict)
    """The controller's steps, fallbacks (the previous input applied) and QP fallbacks (DAQP failed, PIQP solved)."""

    @property
    def hours(self) -> float:
        """Simulated hours (0 before the first step)."""
        return float(self.time_h[-1]) if len(self.time_h) else 0.0

    def to_dict(self) -> dict:
        """The summary for JSON (the trajectory itself is in the recording): steps, hours, wall time,
        interruption, the events and the controller's counts."""
        return {"steps": len(self.time_h), "hours": self.hours, "wall_time_s": self.wall_time_s,
                "interrupted": self.interrupted, "events": event_dicts(self.events), "controller": self.controller}


@dataclass(kw_only=True)
class TrackResult(LoopResult):
    """What a tracked campaign did."""

    pieces: np.ndarray = field(default_factory=_empty)
    """PWA piece of every step."""
    solve_time_s: np.ndarray = field(default_factory=_empty)
    """Controller solver time of every step."""
    slots: list[SlotTrack] = field(default_factory=list)
    """Per campaign slot, in order."""

    def to_dict(self) -> dict:
        """:meth:`LoopResult.to_dict` and the slots."""
        return {**super().to_dict(), "slots": [{**dataclasses.asdict(slot), "reached": slot.reached}
                                                for slot in self.slots]}


def event_dicts(events) -> list[dict]:
    """(time h, level, text) events as JSON objects."""
    return [{"time_h": t, "level": level, "text": text} for t, level, text in events]


def deviation_weights(spec) -> np.ndarray:
    """Weights w_i of the deviation max_i |x_i - x_ref,i| w_i that the threshold is compared with: the
    first state's range over each state's (the deviation is in units of the first state's range)."""
    scale = spec.x_max - spec.x_min
    return scale[0] / scale


class InnerLoop:
    """The inner loop's sample step on the FMU: the controller's move from the plant's state, then the plant's step.

    Where the controller offers a compiled cycle for this plant (``controller.link(plant, sample_time)``:
    FastMPC's compiled step on an FMI 2.0 Co-Simulation FMU), one compiled call does both;
    otherwise ``controller.step`` and ``plant.step`` are called in turn.  The trajectory is the
    same, bit for bit.  After :meth:`step`, :attr:`x`, :attr:`u` and :attr:`info` are the plant's
    states, the input applied over the step and the controller's report (buffers that the next
    step may overwrite: copy them to keep them).  Both ``run`` and ``track`` step through it.

    Parameters
    ----------
    controller : FastMPC or ExplicitMPC
        Anything with ``step(x, u_prev, x_ref, u_ref)`` and ``reset()`` (and, optionally, ``link``);
        reset here, so that a controller can serve one loop after another.
    plant : FmuPlant
        At its initial state (link after any ``initialize``).
    sample_time : float
        The sample step, hours.
    u0 : array_like
        The input before the first step (the first move is from it).
    compiled_cycle : bool
        Use the compiled cycle where offered (False: always the two calls).
    """

    def __init__(self, controller, plant: FmuPlant, sample_time: float, u0, *, compiled_cycle: bool = True):
        controller.reset()  # a new closed loop: no bias estimate or prediction from an earlier one
        self.sample_time = float(sample_time)
        self._controller_step, self._plant_step = controller.step, plant.step
        self.cycle = controller.link(plant, sample_time) if compiled_cycle and hasattr(controller, "link") else None
        u0 = np.array(u0, dtype=float)
        if self.cycle is not None:
            plant.set_inputs(u0)
            self.x, self.u, self.info = self.cycle.x, self.cycle.u, self.cycle.info
        else:
            self.x, self.u, self.info = plant.x, u0, None

    def step(self, reference, u_ref=None) -> None:
        """One sample step towards `reference` (one row of x_ref, or rows for the prediction steps)."""
        if self.cycle is not None:
            self.cycle(reference)
        else:
            self.u, self.info = self._controller_step(self.x, self.u, reference, u_ref)
            self.x = self._plant_step(self.u, self.sample_time)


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

    def __init__(self, controller, recorder, sample_time: float):
        self.every = int(controller.horizon)
        """Steps between two predictions logged (the horizon)."""
        self._prediction, self._recorder, self._h = controller.prediction, recorder, float(sample_time)
        self.ahead = np.arange(1, self.every + 1)
        """Offsets 1..N of the steps a prediction is for."""

    @classmethod
    def of(cls, controller, recorder, sample_time: float) -> "PredictionLog | None":
        """The log for a loop (None without a recorder, or for a controller without predictions)."""
        if recorder is None or not hasattr(controller, "prediction"):
            return None
        return cls(controller, recorder, sample_time)

    def log(self, step: int, x_ref) -> None:
        """The prediction of the step made at `step` with the reference `x_ref` (N rows) it ran towards."""
        prediction = self._prediction()
        if prediction is not None:
            self._recorder.log_prediction(step, self._h, prediction.x, prediction.u, x_ref)


class StepLog:
    """A loop's trajectory, one row per sample step in named columns, handed to the recorder in blocks.

    The rows go to the recorder through `emit` (a slice of rows: the loop turns its columns into
    :meth:`viz.recording.RunRecorder.log_steps`'s) when a batch of them is waiting (:meth:`advance`),
    up to the present before every event (:meth:`event`), and at the end (:meth:`send`).  Both
    ``run`` and ``track`` keep their trajectories in one.

    Parameters
    ----------
    n_steps : int
        Rows (the most steps the loop takes).
    vectors : dict
        Name -> width of the vector columns (each a 2-D view), in row order.
    scalars : sequence of str
        Names of the scalar columns (each a 1-D view), after the vectors.
    recorder : viz.recording.RunRecorder or None
        Where the rows and events go (None: kept here only).
    emit : callable
        ``emit(rows)`` hands the rows `rows` (a slice) to the recorder.
    pacer : orchestrator.app.live.Pacer, optional
        Holds the loop to its pace (:meth:`advance` sleeps) and sends the rows, flushed to the viewer,
        every few tenths of a second instead of in batches.
    """

    def __init__(self, n_steps: int, vectors: dict[str, int], scalars, recorder, emit, pacer=None):
        start = sum(vectors.values())
        self.rows = np.zeros((n_steps, start + len(scalars)))
        self.columns = {name: self.rows[:, start + i] for i, name in enumerate(scalars)}
        start = 0
        for name, width in vectors.items():
            self.columns[name] = self.rows[:, start:start + width]
            start += width
        self.recorder, self._emit, self.pacer = recorder, emit, pacer
        self.batch = recorder.batch if recorder is not None else n_steps + 1
        self.events: list[tuple[float, str, str]] = []
        self.sent = 0

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def send(self, upto: int) -> None:
        """Hand rows up to `upto` (exclusive) to the recorder."""
        if self.recorder is not None and upto > self.sent:
            self._emit(slice(self.sent, upto))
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
        self.events.append((t, level, text))
        if self.recorder is not None:
            self.send(done)
            self.recorder.log_event(t, text, level)


def product_band(scenario: Scenario, x_ss: np.ndarray) -> np.ndarray:
    """Half-width of a product's band: the quality margin, else 1 % of the steady state (0.001 at least)."""
    if scenario.scheduling is not None and scenario.scheduling.quality_margin:
        return np.array([scenario.scheduling.quality_margin[n] for n in scenario.plant.state_names])
    return np.maximum(BAND_FRACTION * np.abs(x_ss), 1e-3)


def _disturbance_inputs(disturbances: tuple[Disturbance, ...], t: float, h: float, step: int) -> dict[str, float]:
    """Values to set on the FMU's inputs over the step starting at t (only the ones that change)."""
    values = {}
    for d in disturbances:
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


def apply_disturbances(plant: FmuPlant, disturbances: tuple[Disturbance, ...], pending_steps: dict, t: float, sample_time: float,
                       step: int, event) -> None:
    """Set the FMU's disturbance inputs for the step starting at t, reporting each through `event`.

    `pending_steps` (from :func:`pending_steps`) holds the step disturbances not applied yet (emptied as
    they fire).
    """
    for name, value in _disturbance_inputs(disturbances, t, sample_time, step).items():
        plant.set_input(name, value)
    for d in disturbances:
        if d.kind == "pulse" and d.time <= t + 1e-9 < d.time + sample_time:
            event(t, "WARN", f"disturbance on {d.input}: {d.size:+g} over one step")
        elif d.kind == "random" and d.time <= t + 1e-9 < d.time + sample_time:
            event(t, "WARN", f"random disturbance on {d.input}: std {d.size:g} per step until {d.end:g} h (seed {d.seed})")
    for key, d in list(pending_steps.items()):
        if t + 1e-9 >= d.time:
            value = plant.values([d.input])[0] + d.size
            if d.parameter:
                plant.set_parameter(d.input, value)
            else:
                plant.set_input(d.input, value)
            event(t, "WARN", f"step disturbance on {'parameter ' if d.parameter else ''}{d.input}: {d.size:+g}")
            del pending_steps[key]


def pending_steps(scenario: Scenario, plant: FmuPlant) -> dict:
    """The scenario's step disturbances, not applied yet, for :func:`apply_disturbances` (parameters checked
    tunable on the FMU now, before the run)."""
    steps = {}
    for index, d in enumerate(scenario.disturbances):
        if d.kind == "step":
            if d.parameter:
                plant.check_tunable(d.input)
            steps[index] = d
    return steps


def track_campaign(scenario: Scenario, plant: FmuPlant, controller, *, recorder=None,
                   compiled_cycle: bool = True, pacer=None) -> TrackResult:
    """Run the inner loop against the FMU along the scenario's campaign.

    Parameters
    ----------
    scenario : Scenario
        Supplies the campaign, disturbances, sample time and threshold.
    plant : FmuPlant
        Initialized at the first campaign product's steady state.
    controller : FastMPC or ExplicitMPC
        Anything with ``step(x, u_prev, x_ref, u_ref) -> (u, info)`` (the lean step: `u` and
        `info` may be buffers the next step overwrites), stepped with the plant through
        :class:`InnerLoop` (one compiled call where the controller offers it).
    recorder : viz.recording.RunRecorder, optional
        Where the run is streamed (a sink: it changes nothing): the trajectory goes in blocks of
        the recorder's batch, and up to the present before every event.
    compiled_cycle : bool
        Step the controller and the plant in one compiled call where ``controller.link`` allows
        (the same trajectory, bit for bit; False: always the two calls).
    pacer : orchestrator.app.live.Pacer, optional
        Simulated time paced for a live viewer (:class:`StepLog`).

    Notes
    -----
    The loop does only what must happen every step (the controller, the plant, the trajectory,
    the threshold check); the per-slot bookkeeping is done on the trajectory afterwards.
    """
    spec, h = scenario.plant, scenario.control.sample_time
    products = [spec.product(step.product) for step in scenario.campaign]
    ends = np.cumsum([step.hours for step in scenario.campaign])
    n_steps = int(round(ends[-1] / h))
    slot_of = np.searchsorted(ends[:-1] - 1e-9, np.arange(n_steps) * h, side="right")  # the slot of step [t_k, t_k+1)
    bands = np.array([product_band(scenario, p.x) for p in products])
    x_refs, u_refs = np.array([p.x for p in products]), np.array([p.u for p in products])
    product_index = np.array([spec.products.index(p) for p in products])
    weight = deviation_weights(spec)
    nx, nu = len(weight), len(u_refs[0])

    def emit(rows: slice) -> None:
        slots, k = slot_of[rows], np.arange(rows.start + 1, rows.stop + 1)
        recorder.log_steps(k, h * k, X[rows], x_refs[slots], U[rows], u_refs[slots], piece=log["piece"][rows],
                           slot=slots + 1, product=product_index[slots], solve_time_s=log["solve_time"][rows])

    # per step: x(t_k+1), u over the step, in band (1/0), piece, solve time, fallback (1/0), QP fallbacks (the
    # order _account writes them in)
    log = StepLog(n_steps, {"x": nx, "u": nu}, ("in_band", "piece", "solve_time", "fallback", "qp_fallbacks"),
                  recorder, emit, pacer)
    X, U, trajectory = log["x"], log["u"], log.rows
    result = TrackResult()
    feed_steps = pending_steps(scenario, plant)
    disturbed = bool(scenario.disturbances)
    event = log.event
    threshold = scenario.control.threshold
    loop = InnerLoop(controller, plant, h, products[0].u, compiled_cycle=compiled_cycle)
    step = loop.step
    changes = [int(k) for k in np.flatnonzero(np.diff(slot_of)) + 1] + [n_steps]  # steps where a new slot starts
    slot, next_change, done = 0, 0, 0
    predictions = PredictionLog.of(controller, recorder, h)
    every = predictions.every if predictions is not None else 0
    started = time.perf_counter()
    try:
        for k in range(n_steps):
            if k == next_change:
                slot, next_change = int(slot_of[k]), changes.pop(0)
                x_ref, u_ref = x_refs[slot], u_refs[slot]
                reference = np.zeros((4, max(len(x_ref), 4)))  # x_ref, band, weight; the watch (see _account)
                reference[:3, :len(x_ref)] = x_ref, bands[slot], weight
                reference[3, 3] = threshold
                if k:
                    event(k, k * h, "INFO", f"slot {slot + 1}: reference is now product {products[slot].name}")
            if disturbed:
                apply_disturbances(plant, scenario.disturbances, feed_steps, k * h, h, k,
                                   lambda t, level, text, k=k: event(k, t, level, text))
            step(x_ref, u_ref)
            if every and k % every == 0:
                predictions.log(k, x_refs[slot_of[np.minimum(k + predictions.ahead, n_steps - 1)]])
            if _account(k, loop.x, loop.u, loop.info.values, reference, trajectory):
                event(k + 1, (k + 1) * h, "WARN", f"deviation {reference[3, 2]:.3g} exceeds the threshold "
                                                  f"{threshold:g} while making {products[slot].name}")
            done = k + 1
            log.advance(done)
    except KeyboardInterrupt:
        result.interrupted = True
        event(done, done * h, "ERROR", "interrupted")
    result.wall_time_s = time.perf_counter() - started
    log.send(done)
    result.events = log.events
    result.time_h = h * np.arange(1, done + 1)
    result.x, result.u, result.x_ref = X[:done].copy(), U[:done].copy(), x_refs[slot_of[:done]]
    result.pieces, result.solve_time_s = log["piece"][:done].astype(int), log["solve_time"][:done].copy()
    inside = log["in_band"][:done] == 1.0
    result.controller = controller_counts(log["fallback"][:done], log["qp_fallbacks"][:done])
    result.slots = _slot_records(products, ends, bands, slot_of[:done], inside, h, result.interrupted)
    return result


def _slot_records(products, ends, bands, slot_of, inside, h, interrupted) -> list[SlotTrack]:
    """Per slot: hours in band, and the time from which the plant stayed in band to the slot's end.

    An interrupted run keeps the slots begun before it stopped, the last one ending then.
    """
    elapsed = len(slot_of) * h
    records = []
    for slot, (product, start, end) in enumerate(zip(products, np.r_[0.0, ends[:-1]], ends)):
        if interrupted and start >= elapsed:
            break
        record = SlotTrack(product.name, float(start), float(min(end, elapsed) if interrupted else end),
                           bands[slot].tolist())
        steps = np.flatnonzero(slot_of == slot)
        record.in_band_h = h * float(np.count_nonzero(inside[steps]))
        if steps.size and inside[steps[-1]]:  # in band at the end: since the first step of the last run in band
            outside = steps[~inside[steps]]
            record.reached_h = float((outside[-1] + 2 if outside.size else steps[0] + 1) * h)
        records.append(record)
    return records


def controller_counts(fallbacks, qp_fallbacks) -> dict:
    """Steps, fallbacks (the previous input applied) and QP fallbacks (DAQP failed, PIQP solved) of a run."""
    return {"steps": int(len(fallbacks)), "fallbacks": int(np.count_nonzero(fallbacks)),
            "qp_fallbacks": int(np.sum(qp_fallbacks))}


def _account_python(k, x, u, info, reference, trajectory) -> bool:
    """Row k of the trajectory: x, u, whether x is in the band, and from the step's info vector
    (``info.values``, fields ``INFO_FIELDS``) the piece, solve time, fallback and QP fallbacks;
    True once per slot when, after the plant reached the band, the deviation
    max_i |x_i - x_ref,i| weight_i exceeds the threshold.

    `reference` holds the slot's x_ref, band and weight as rows, and in its fourth row the watch:
    (reached, warned, the deviation when warned, the threshold).  Few arguments: a compiled call
    costs about 0.1 us for each.
    """
    watch = reference[3]
    nx = x.shape[0]
    deviation = 0.0
    inside = True
    for i in range(nx):
        trajectory[k, i] = x[i]
        error = abs(x[i] - reference[0, i])
        deviation = max(deviation, error * reference[2, i])
        inside = inside and error <= reference[1, i] * (1 + BAND_TOLERANCE)  # realized.within_band's test
    for j in range(u.shape[0]):
        trajectory[k, nx + j] = u[j]
    trajectory[k, nx + u.shape[0]] = 1.0 if inside else 0.0
    trajectory[k, nx + u.shape[0] + 1] = info[INFO_PIECE]
    trajectory[k, nx + u.shape[0] + 2] = info[INFO_SOLVE_TIME]
    trajectory[k, nx + u.shape[0] + 3] = info[INFO_FALLBACK]
    trajectory[k, nx + u.shape[0] + 4] = info[INFO_QP_FALLBACKS]
    if watch[0] == 0.0:
        watch[0] = 1.0 if inside else 0.0
        return False
    if watch[1] == 0.0 and deviation > watch[3]:
        watch[1] = 1.0
        watch[2] = deviation
        return True
    return False


try:
    import numba

    _account = numba.njit(cache=True)(_account_python)
except ImportError:  # numba comes with PPOPT; without it the same loop runs in Python
    _account = _account_python
