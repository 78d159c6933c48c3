"""What the controller sees: the plant's instruments and the Kalman filter on their samples.

:class:`Instruments` samples the FMU's true state as the scenario's ``[measurements]`` say
(every `period`, with seeded Gaussian noise, each result arriving `dead_time` later);
:class:`Observer` feeds the results to an offset-free :class:`~solvers.estimation.PiecewiseKalman`
on the controller's PWA model, so that the loop works from the estimate x_hat and hands the
disturbance estimate B_d d_hat to the MPC as its d_hat.

Default tuning (:func:`default_tuning`), each from the noise or the model:

- measurement noise R: the instrument's own standard deviation, floored at 1e-6 of the state's
  range (an exact instrument is trusted, and H P H' + R stays invertible);
- process noise per state: the PWA model's error over one step, h times its RMS derivative error
  on the identification's held-out points (what the model gets wrong each step); a scenario may
  set it (``process_noise``);
- disturbance noise per instrument j: the random walk whose estimate settles in about
  `disturbance_time` tau_j.  A random walk of variance q per step, seen every p steps through an
  innovation of variance s = R_j + Q_jj, has a Kalman gain of about K = sqrt(q p / s) per sample,
  so a time constant of h sqrt(p s / q); hence q = p s (h / tau)^2 for the disturbance's steady
  effect on x_j, times (1 - a_jj)^2 for its per-step size (a_jj the state's own pole per step,
  the median over the pieces).  The default tau_j (:func:`disturbance_times`) is as fast as the
  instrument and the grades' bands allow: 3 of its sampling periods (faster, 1.5 periods, took
  in upsets sooner but carried each grade's model error into the next: over 4 undisturbed cycles
  4 of 15 noisy runs delivered every demand, against 13 of 15 at 3 periods), at least 20 control steps,
  and no faster than the noise allows: a gain K per sample passes about sigma_j sqrt(K / 2) of
  the noise into the estimate, held to a quarter of the narrowest band half-width m_j on what j
  reads (K <= 2 (m_j / (4 sigma_j))^2).  Where no grade bounds what j reads, the earlier rule:
  twice its period plus dead time, at least 20 control steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant_models import PlantSpec
from solvers.errors import SolverInputError
from solvers.estimation import FixedLagSmoother, KalmanTuning, PiecewiseKalman, Sensor, disturbance_directions
from solvers.pwa.model import DiscretePWA, PWAModel

from ..config.measurements import MeasurementSettings

__all__ = ["Instruments", "Observer", "Revision", "LateResult", "default_tuning", "measurement_rows", "observer_for",
           "disturbance_times", "narrowest_band",
           "MARGIN_FRACTION"]

#: Without the model's error, the process noise per step is this fraction of the state's range times the step (h).
MARGIN_FRACTION = 0.01
NOISE_BLOCK = 1024
#: The default disturbance time is at least this many control steps,
MIN_DISTURBANCE_STEPS = 20
#: and where the grades bound what the instrument reads, at least this many of its sampling periods,
SETTLING_PERIODS = 3.0
#: with the noise the estimate takes in at most this share of the narrowest band half-width.
NOISE_SHARE_OF_BAND = 0.25


class Instruments:
    """The plant's instruments: samples of the true state at their periods, noisy, arriving after their dead times.

    Parameters
    ----------
    settings : MeasurementSettings
    spec : PlantSpec
    sample_time : float
        h (hours).
    """

    def __init__(self, settings: MeasurementSettings, spec: PlantSpec, sample_time: float):
        self.settings = settings
        self.names = [i.name for i in settings.instruments]
        nx = len(spec.state_names)
        self.sources = np.array([spec.state_names.index(n) if n in spec.state_names else
                                 nx + spec.output_names.index(n) for n in self.names], int)
        """Per instrument: the index of what it reads in (x, y): a state, or n_x + a quality output's index."""
        self.reads_outputs = bool(np.any(self.sources >= nx))
        steps = [i.steps(sample_time) for i in settings.instruments]
        self.periods = np.array([p for p, _ in steps], int)
        self.delays = np.array([d for _, d in steps], int)
        self.noise = np.array([i.noise for i in settings.instruments], float)
        period = math.lcm(*self.periods.tolist())
        self._due = [[(j, int(self.sources[j]), int(self.delays[j])) for j in range(len(self.names))
                      if phase % self.periods[j] == 0] for phase in range(period)]
        """Per phase of the sampling period: (instrument, what it reads, delay) of those that take a sample."""
        self._nx = nx
        self.reset()

    def reset(self) -> None:
        """Back to step 0: the noise generators re-seeded, nothing in transit."""
        self._rngs = [np.random.default_rng([self.settings.seed, j]) for j in range(len(self.names))]
        self._draws = [np.empty(0) for _ in self.names]
        self._used = [0] * len(self.names)
        self._transit: list[tuple[int, int, int, float]] = []
        """(arrival step, instrument, step taken, value) of the samples on their way."""
        self._next = math.inf
        """The first arrival step in transit."""
        self.taken: list[tuple[int, int, float]] = []
        """Every sample taken so far: (instrument, step, value) (the recording draws them at their times)."""

    def _noise(self, j: int) -> float:
        if self.noise[j] == 0.0:
            return 0.0
        if self._used[j] == len(self._draws[j]):
            self._draws[j], self._used[j] = self._rngs[j].normal(0.0, self.noise[j], NOISE_BLOCK), 0
        self._used[j] += 1
        return float(self._draws[j][self._used[j] - 1])

    def sample(self, k: int, x, y=None) -> list[tuple[int, int, float]]:
        """Take the samples due at step k from the true state x(t_k) (and the quality outputs y the FMU computed
        there); return those that arrive at step k, each (instrument, step taken, value)."""
        arrived = []
        nx = self._nx
        for j, source, delay in self._due[k % len(self._due)]:
            value = float(x[source] if source < nx else y[source - nx]) + self._noise(j)
            self.taken.append((j, k, value))
            if delay:
                self._transit.append((k + delay, j, k, value))
                self._next = min(self._next, k + delay)
            else:
                arrived.append((j, k, value))
        if self._next <= k:
            arrived = [(j, taken, value) for at, j, taken, value in self._transit if at <= k] + arrived
            self._transit = [item for item in self._transit if item[0] > k]
            self._next = min((item[0] for item in self._transit), default=math.inf)
        return arrived


class Observer:
    """Instruments and filter together: the estimate the loop works from (module docstring).

    Parameters
    ----------
    settings : MeasurementSettings
    spec : PlantSpec
    model : DiscretePWA
        The controller's discrete model.
    model_error : array_like, optional
        Per state, the model's RMS derivative error (state unit per hour) on held-out points.
    bands : array_like, optional
        The products' band half-widths on (x, y), shape (P, n_q): the default disturbance times follow the narrowest
        on what each instrument reads (None: as where no grade bounds it).
    """

    def __init__(self, settings: MeasurementSettings, spec: PlantSpec, model: DiscretePWA, *, model_error=None,
                 bands=None):
        self.instruments = Instruments(settings, spec, model.sample_time)
        self.model = model
        self.reads_outputs = self.instruments.reads_outputs
        """Whether an instrument reads a quality output (the loop then hands the FMU's outputs over every step)."""
        nx = len(spec.state_names)
        sensors = [Sensor(n, int(s) if s < nx else None, float(noise), int(p), int(d)) for n, s, noise, p, d in
                   zip(self.instruments.names, self.instruments.sources, self.instruments.noise,
                       self.instruments.periods, self.instruments.delays)]
        measurement = measurement_rows(model, self.instruments.sources, nx)
        band = None if bands is None else narrowest_band(self.instruments.sources, bands)
        tuning = default_tuning(settings, spec, model, sensors, measurement[0], model_error=model_error, band=band)
        self.filter = PiecewiseKalman(model, sensors, tuning, state_names=spec.state_names,
                                      scale=spec.x_max - spec.x_min, measurement=measurement)
        self.smoother = FixedLagSmoother(self.filter)
        """Revises the kept steps when a late result arrives (:meth:`revision`)."""

    @property
    def x(self) -> np.ndarray:
        """x_hat now (a view)."""
        return self.filter.x

    def notes(self) -> list[str]:
        """A line for every state no instrument sees in some mode (detectable, so accepted: the mode decays and the
        estimate follows the model there), with how fast it decays."""
        kf, h = self.filter, self.model.sample_time
        return [f"measurements: no instrument sees {kf.state_names[i]} in a mode that decays at {-np.log(lam) / h:.3g} "
                f"per h (|lambda| {lam:.3g} per step): its estimate follows the model there"
                for i, lam in kf.unobserved.items() if lam > 0]

    @property
    def bias(self) -> np.ndarray:
        """B_d d_hat now: the MPC's d_hat."""
        return self.filter.bias

    def new_samples(self) -> list[tuple[int, int, float]]:
        """The samples taken since the last call: (what was read: a state's index, or n_x + an output's, step taken,
        value) each."""
        taken = self.instruments.taken
        new, self._reported = taken[self._reported:], len(taken)
        sources = self.instruments.sources
        return [(int(sources[j]), k, value) for j, k, value in new]

    def start(self, x0, u0, y0=None) -> None:
        """A new loop from the known state x0 (input u0, quality outputs y0): the step-0 samples taken and corrected
        for."""
        self.instruments.reset()
        self._reported = 0
        self.filter.reset(np.asarray(x0, float), piece=int(self.model.locate(x0, u0)))
        self._arrived = self.instruments.sample(0, x0, y0)
        self.filter.correct(self._arrived)

    def after_step(self, u, piece: int, x_true, y_true=None) -> None:
        """The plant made a step with `u` (the controller on `piece`) and is at `x_true` (its quality outputs
        `y_true`, needed when an instrument reads one): predict and correct."""
        self.filter.advance(u, piece)
        arrived = self.instruments.sample(self.filter.k, x_true, y_true)
        self.filter.correct(arrived)
        self._arrived = arrived

    def revision(self) -> Revision | None:
        """What the last step's late results revised (None when none arrived): the smoothed estimates of the steps
        back to the filter's lag (:class:`~solvers.estimation.FixedLagSmoother`), from which the loop's account
        of those steps is judged again."""
        kf = self.filter
        if kf.refiltered_from is None:
            return None
        instruments = self.instruments
        late = tuple(LateResult(instruments.names[j], int(instruments.sources[j]), taken, value,
                                int(instruments.periods[j]), float(instruments.noise[j]))
                     for j, taken, value in self._arrived if taken < kf.k)
        first = max(kf.k - kf.lag, 0)
        return Revision(first, self.smoother.smoothed(first)[:, :kf.nx], late)


@dataclass(frozen=True)
class Revision:
    """Late results that arrived at the present step and what they filtered again."""

    first_step: int
    """The earliest filter step estimated again."""
    x: np.ndarray
    """x_hat of the filter steps `first_step`..k given every result in hand now (smoothed), shape (n, n_x)."""
    results: tuple[LateResult, ...]
    """The late results that arrived."""

    @property
    def sensors(self) -> tuple[str, ...]:
        """The instruments whose results arrived late."""
        return tuple(sorted({r.sensor for r in self.results}))


@dataclass(frozen=True)
class LateResult:
    """One sample's result that arrived after its dead time."""

    sensor: str
    """The instrument."""
    source: int
    """What it read: a state's index, or n_x + a quality output's."""
    taken: int
    """The filter step the sample was taken at (the state after run step taken - 1)."""
    value: float
    """The result."""
    period: int
    """Steps between the instrument's samples: the result speaks for the steps since the one before it."""
    noise: float
    """The instrument's noise (standard deviation)."""


def measurement_rows(model: DiscretePWA, sources, nx: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(h, c, anchors) of every instrument in every measurement mode: a state's unit row in every mode; for a
    quality output the affine pieces of the model's output map, one mode per product (y ~= C_p x + d_p around
    its steady state, the anchor).  One mode when only states are read.

    Raises
    ------
    SolverInputError
        When an instrument reads an output and the model has no output map.
    """
    output_map = model.model.output_map
    reads_outputs = any(source >= nx for source in sources)
    if reads_outputs and output_map is None:
        raise SolverInputError("measurements: the model has no output map to read a quality output through "
                               "(identify it with the plant spec's [[outputs]])")
    anchors = output_map.anchors if reads_outputs else np.zeros((1, nx))
    modes = len(anchors)
    h, c = np.zeros((modes, len(sources), nx)), np.zeros((modes, len(sources)))
    for j, source in enumerate(sources):
        if source < nx:
            h[:, j, source] = 1.0
        else:
            h[:, j], c[:, j] = output_map.C[:, source - nx], output_map.d[:, source - nx]
    return h, c, anchors


def default_tuning(settings: MeasurementSettings, spec: PlantSpec, model: DiscretePWA, sensors, h_rows, *,
                   model_error=None, band=None) -> KalmanTuning:
    """The filter's noise model from the instruments' noise and the model (module docstring); `h_rows` the
    instruments' rows per piece (:func:`measurement_rows`), `band` the narrowest band half-width on what each
    instrument reads (inf, or None for all: no grade bounds it)."""
    h = model.sample_time
    scale = spec.x_max - spec.x_min
    if settings.process_noise is not None:
        process = np.asarray(settings.process_noise, float)
    elif model_error is not None:
        process = h * np.asarray(model_error, float)
    else:
        process = h * MARGIN_FRACTION * scale
    process = np.maximum(process, 1e-9 * scale)
    floor = np.array([1e-6 * _reading_scale(row, scale) for row in h_rows[0]])
    disturbance = ()
    if settings.disturbance_model == "states":
        band = np.full(len(sensors), np.inf) if band is None else np.asarray(band, float)
        taus = ([settings.disturbance_time] * len(sensors) if settings.disturbance_time
                else disturbance_times(sensors, h, band))
        directions = disturbance_directions(h_rows, scale)
        disturbance = tuple(_disturbance_noise(s, h_rows[:, j], directions[:, j], model.A, process, f, h, tau)
                            for j, (s, f, tau) in enumerate(zip(sensors, floor, taus)))
    return KalmanTuning(process_noise=tuple(process.tolist()), disturbance_noise=disturbance,
                        measurement_floor=tuple(floor.tolist()))


def _reading_scale(row: np.ndarray, scale: np.ndarray) -> float:
    """The range of what a row reads: a state's range, or an output's change over the states' ranges."""
    return float(np.sqrt(np.sum((row * scale) ** 2)))


def _disturbance_noise(sensor, rows, b, A, process, floor: float, h: float, tau: float) -> float:
    """sigma_d of one sensor's disturbance (module docstring): `rows` its rows in every mode (modes, n_x), `b` its
    direction (the filter's); its pole h A b and the process noise it sees, the medians over the modes and pieces."""
    pole = float(np.median(np.abs(np.einsum("mi,pij,j->pm", rows, A, b))))
    seen = float(np.median(np.sqrt(np.sum((rows * process) ** 2, axis=1))))  # the process noise the sensor sees
    return float(np.sqrt(sensor.period * (max(sensor.noise, floor) ** 2 + seen ** 2)) * h / tau * max(1.0 - pole, 1e-3))


def disturbance_times(sensors, sample_time: float, band) -> list[float]:
    """The default tau_j (hours) per instrument (module docstring), `band` the narrowest half-width on what each
    reads (inf: no grade bounds it)."""
    h = sample_time
    taus = []
    for s, m in zip(sensors, band):
        if not np.isfinite(m):
            taus.append(max(2 * (s.period + s.delay) * h, MIN_DISTURBANCE_STEPS * h))
            continue
        allowed = NOISE_SHARE_OF_BAND * m  # the noise the estimate may take in
        gain = 1.0 if s.noise * np.sqrt(0.5) <= allowed else 2.0 * (allowed / s.noise) ** 2
        taus.append(max(MIN_DISTURBANCE_STEPS * h, SETTLING_PERIODS * s.period * h, s.period * h / gain))
    return taus


def narrowest_band(sources, bands) -> np.ndarray:
    """Per instrument, the narrowest band half-width over the products on what it reads (`sources`: a state's index
    or n_x + an output's; `bands` the products' half-widths on (x, y), shape (P, n_q)); inf where none bounds it."""
    margins = np.asarray(bands, float)
    return np.array([float(np.min(margins[:, q])) if q < margins.shape[1] else np.inf for q in sources])


def observer_for(scenario, model: PWAModel, bands=None) -> Observer | None:
    """The observer of `scenario`'s ``[measurements]`` on `model` (None without them: state feedback), its model
    error the identification's held-out derivative error; `bands` the products' band half-widths on (x, y), shape
    (P, n_q) (:func:`solvers.scheduling.realized.band_arrays`; None: no band known).

    Raises
    ------
    UserError
        Naming the scenario when the instruments leave a state or disturbance unobservable.
    """
    from ..errors import UserError

    settings = scenario.measurements
    if settings.state_feedback:
        return None
    error = model.metrics.get("rms") if isinstance(model.metrics, dict) else None
    if error is not None and len(error) != len(scenario.plant.state_names):
        error = None
    try:
        return Observer(settings, scenario.plant, model.discretize(scenario.control.sample_time), model_error=error,
                        bands=bands)
    except SolverInputError as failure:
        raise UserError(f"{scenario.path}: {failure}") from None
