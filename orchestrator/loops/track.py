"""The inner loop alone along a campaign (``track``): the MPC tracks each slot's product on the FMU.

Every sample step h (:class:`~orchestrator.loops.engine.ClosedLoop`): the reference is the current
campaign slot's product (its steady state), the controller chooses u, the FMU steps, the row is
recorded.  Once the state has reached the current product's band, a deviation above the
threshold is reported as an event (in ``run`` the outer loop re-plans on it).

Results are per campaign slot (a product may come back): the band is the scenario's quality
margin around the product (``[scheduling] quality_margin``; without one, 1 % of the steady
state and at least 0.001), and a slot's product counts as reached when the plant is in that
band at the slot's end; ``reached_h`` is the time from which it stayed in band to the end.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from plant_models import FmuPlant
from solvers.mpc.info import INFO_FALLBACK, INFO_PIECE, INFO_QP_FALLBACKS, INFO_SOLVE_TIME
from solvers.scheduling.realized import BAND_TOLERANCE, within_band

from ..config.scenario import Scenario
from .engine import ClosedLoop, LoopResult, PredictionLog, StepLog, controller_counts, deviation_weights

__all__ = ["TrackResult", "TrackColumns", "SlotTrack", "CampaignDriver", "track_campaign", "product_band",
           "BAND_FRACTION"]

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


@dataclass(kw_only=True)
class TrackResult(LoopResult):
    """What a tracked campaign did."""

    pieces: np.ndarray = field(default_factory=lambda: np.empty(0, int))
    """PWA piece of every step."""
    solve_time_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    """Controller solver time of every step."""
    slots: list[SlotTrack] = field(default_factory=list)
    """Per campaign slot, in order."""

    def to_dict(self) -> dict:
        """:meth:`LoopResult.to_dict` and the slots."""
        return {**super().to_dict(), "slots": [{**dataclasses.asdict(slot), "reached": slot.reached}
                                                for slot in self.slots]}


def product_band(scenario: Scenario, product) -> np.ndarray:
    """Half-widths of a product's band on its states and then its quality outputs: the quality margins (inf where
    its grade does not bound a variable), else 1 % of the steady state (0.001 at least) and the outputs free."""
    if scenario.scheduling is not None and scenario.scheduling.quality_margin:
        return scenario.scheduling.quality_margin[product.name]
    return np.concatenate([np.maximum(BAND_FRACTION * np.abs(product.x), 1e-3),
                           np.full(len(scenario.plant.outputs), np.inf)])


@dataclass
class TrackColumns:
    """The campaign's step log (:class:`~.engine.StepLog`), one row per sample step, in the order `_account` writes
    them: x and u, then the scalars."""

    x: np.ndarray
    """x(t_k+1), the plant's true state."""
    u: np.ndarray
    """The input over the step."""
    in_band: np.ndarray
    """1 where x(t_k+1) (and the FMU's quality outputs) lie in the slot's band."""
    piece: np.ndarray
    """The step's PWA piece."""
    solve_time: np.ndarray
    """The QP solver's time, s."""
    fallback: np.ndarray
    """1 where the controller fell back to the previous input."""
    qp_fallbacks: np.ndarray
    """QPs DAQP failed that PIQP solved again."""


class CampaignDriver:
    """``track``'s side of the loop: the campaign's slots as references, their accounting (see the module docstring).

    The step's row (x, u, in band, piece, solve time, fallback, QP fallbacks) is written by one
    compiled call (`_account`), which also watches the deviation once the plant reached the band.
    """

    def __init__(self, scenario: Scenario, plant: FmuPlant, recorder=None, pacer=None, estimated: bool = False):
        spec, h = scenario.plant, scenario.control.sample_time
        self.plant, self.nx, self.ny = plant, len(spec.states), len(spec.outputs)
        self.h, self.threshold = h, scenario.control.threshold
        self.products = [spec.product(step.product) for step in scenario.campaign]
        self.ends = np.cumsum([step.hours for step in scenario.campaign])
        self.n_steps = int(round(self.ends[-1] / h))
        # the slot of step [t_k, t_k+1)
        self.slot_of = np.searchsorted(self.ends[:-1] - 1e-9, np.arange(self.n_steps) * h, side="right")
        self.bands = np.array([product_band(scenario, p) for p in self.products])
        self.y_targets = np.array([np.where(np.isfinite(b[self.nx:]), p.y, 0.0) for p, b in zip(self.products,
                                                                                               self.bands)])
        self.x_refs, self.u_refs = np.array([p.x for p in self.products]), np.array([p.u for p in self.products])
        self.product_index = np.array([spec.products.index(p) for p in self.products])
        self.weight = deviation_weights(spec)
        nx, nu = len(self.weight), len(self.u_refs[0])
        self.log = StepLog(self.n_steps, TrackColumns, {"x": nx, "u": nu}, recorder, self._emit, pacer)
        self.y = np.zeros((self.n_steps, self.ny))
        """The quality outputs the FMU computed after every step (apart from the rows `_account` writes)."""
        self.x_hat = np.zeros((self.n_steps, nx)) if estimated else None
        """With measurements: the estimate the controller worked from after every step."""
        self.recorder = recorder
        # steps where a new slot starts
        self.changes = [int(k) for k in np.flatnonzero(np.diff(self.slot_of)) + 1] + [self.n_steps]
        self.slot, self.next_change = 0, 0
        self.x_ref = self.u_ref = self.reference = None

    def _emit(self, rows: slice) -> None:
        slots, k, steps = self.slot_of[rows], np.arange(rows.start + 1, rows.stop + 1), self.log.columns
        outputs = {"y": self.y[rows], "y_ref": self.y_targets[slots]} if self.ny else {}
        if self.x_hat is not None:
            outputs["x_hat"] = self.x_hat[rows]
        self.recorder.log_steps(k, self.h * k, steps.x[rows], self.x_refs[slots], steps.u[rows], self.u_refs[slots],
                                piece=steps.piece[rows], slot=slots + 1, product=self.product_index[slots],
                                solve_time_s=steps.solve_time[rows], **outputs)

    def start(self, k: int, loop: ClosedLoop):
        """At a slot's first step: its product's steady state becomes the reference (and the watch starts again)."""
        if k == self.next_change:
            self.slot, self.next_change = int(self.slot_of[k]), self.changes.pop(0)
            self.x_ref, self.u_ref = self.x_refs[self.slot], self.u_refs[self.slot]
            nx = len(self.x_ref)
            self.reference = np.zeros((4, max(nx, 4)))  # x_ref, band, weight; the watch (see _account)
            self.reference[:3, :nx] = self.x_ref, self.bands[self.slot][:nx], self.weight
            self.reference[3, 3] = self.threshold
            if k:
                loop.event(k * self.h, "INFO", f"slot {self.slot + 1}: reference is now product "
                                               f"{self.products[self.slot].name}")
        return self.x_ref, self.u_ref

    def x_ref_at(self, steps: np.ndarray) -> np.ndarray:
        return self.x_refs[self.slot_of[np.minimum(steps, self.n_steps - 1)]]

    def end(self, record, loop: ClosedLoop) -> bool:
        k = record.step
        warned = _account(k, record.x, record.u, record.info, self.reference, self.log.rows)
        if self.x_hat is not None:
            self.x_hat[k] = record.x_hat
        if self.ny:  # the grade's outputs, as the FMU computed them, in band too
            y = self.y[k] = self.plant.outputs()
            band = self.bands[self.slot]
            if not within_band(y, self.y_targets[self.slot], band[self.nx:]):
                self.log.columns.in_band[k] = 0.0
        if warned:
            loop.event((k + 1) * self.h, "WARN", f"deviation {self.reference[3, 2]:.3g} exceeds the threshold "
                                                 f"{self.threshold:g} while making {self.products[self.slot].name}")
        return False

    def result(self, loop: ClosedLoop) -> TrackResult:
        """What the campaign did, from the rows of the `loop` it drove."""
        done, steps, h = loop.k, self.log.columns, self.h
        result = TrackResult(interrupted=loop.interrupted, wall_time_s=loop.wall_time_s, events=self.log.events)
        result.time_h = h * np.arange(1, done + 1)
        result.x, result.u = steps.x[:done].copy(), steps.u[:done].copy()
        result.x_ref = self.x_refs[self.slot_of[:done]]
        result.pieces, result.solve_time_s = steps.piece[:done].astype(int), steps.solve_time[:done].copy()
        inside = steps.in_band[:done] == 1.0
        result.controller = controller_counts(steps.fallback[:done], steps.qp_fallbacks[:done])
        result.slots = _slot_records(self.products, self.ends, self.bands, self.slot_of[:done], inside, h,
                                     result.interrupted)
        return result


def track_campaign(scenario: Scenario, plant: FmuPlant, controller, *, recorder=None,
                   compiled_cycle: bool = True, pacer=None, observer=None) -> TrackResult:
    """Run the inner loop against the FMU along the scenario's campaign (a :class:`CampaignDriver` of the
    :class:`~orchestrator.loops.engine.ClosedLoop`).

    Parameters
    ----------
    scenario : Scenario
        Supplies the campaign, disturbances, sample time and threshold.
    plant : FmuPlant
        Initialized at the first campaign product's steady state.
    controller : FastMPC or ExplicitMPC
        Anything with ``step(x, u_prev, x_ref, u_ref) -> (u, info)``, stepped with the plant through
        :class:`~orchestrator.loops.engine.InnerLoop` (one compiled call where the controller offers it).
    recorder : viz.recording.RunRecorder, optional
        Where the run is streamed (a sink: it changes nothing): the trajectory goes in blocks of
        the recorder's batch, and up to the present before every event.
    compiled_cycle : bool
        Step the controller and the plant in one compiled call where ``controller.link`` allows
        (the same trajectory, bit for bit; False: always the two calls).
    pacer : orchestrator.app.live.Pacer, optional
        Simulated time paced for a live viewer (:class:`~orchestrator.loops.engine.StepLog`).
    observer : orchestrator.loops.observer.Observer, optional
        The plant's instruments and the state estimator: the controller works from the estimate.

    Notes
    -----
    The loop does only what must happen every step (the controller, the plant, the trajectory,
    the threshold check); the per-slot bookkeeping is done on the trajectory afterwards.  Ctrl-C
    ends it cleanly (``interrupted``, every step until then kept).
    """
    driver = CampaignDriver(scenario, plant, recorder, pacer, estimated=observer is not None)
    h = scenario.control.sample_time
    loop = ClosedLoop(controller, plant, h, driver.products[0].u, disturbances=scenario.disturbances, log=driver.log,
                      predictions=PredictionLog.of(controller, recorder, h), compiled_cycle=compiled_cycle,
                      observer=observer)
    loop.run(driver, driver.n_steps, stop_on=(KeyboardInterrupt,))
    if loop.interrupted:
        loop.event(loop.k * h, "ERROR", "interrupted")
    return driver.result(loop)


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
