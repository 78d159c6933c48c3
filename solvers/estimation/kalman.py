"""Offset-free Kalman filtering on a PWA model, with multi-rate and delayed measurements.

On piece i the model is augmented with integrating disturbances (Muske & Badgwell 2002,
Pannocchia & Rawlings 2003), one per sensor:

    x_{k+1} = A_i x_k + B_i u_k + C_i + B_d,i d_k + w_k        d_{k+1} = d_k + w_d,k
    y_j(t_k) = h_ij x(t_k) + c_ij + v_j,k

A sensor of state s has h = e_s (and c = 0); a sensor of a quality output y = g(x) has the
affine piece m of the output map nearest the estimate (its "mode": y ~= C_m x + d_m around a
product), so the gains are designed per (PWA piece, mode).  Disturbance j enters along
b_j = S^2 h_j' / (h_j S^2 h_j') (S the states' ranges, h_j the sensor's row averaged over the
modes): the state's own equation for a state sensor, and for an output the range-weighted
direction that moves it by one of its units.  A persistent upset or
model error is then estimated as d and handed to the MPC, whose prediction carries
C_i + B_d d_hat: the steady state it steers to is offset-free in what is measured.

Sensor j samples every `period_j` steps (at the steps k with k mod period_j = 0) and its
sample arrives `delay_j` steps after it was taken.  The measurement pattern then repeats with
the period T = lcm(period_j).  For every piece the filter's prior covariances P_phi over one
period (the periodic Riccati recursion's fixed point for the sensors sampling at each phase phi,
every sample used at its own time; T = 1: scipy's DARE) are designed offline, and from them the
filtered gains K = P H' (H P H' + R)^-1 of every set of sensors a phase can have in hand.  Online
the filter predicts with the piece the controller used, corrects with the samples that arrived,
and when a delayed sample arrives it filters again from the step the sample was taken, with the
inputs, pieces and samples kept since: from then on its estimates are those of the filter that
had the sample in time.  Between a sample's time and its arrival the correction uses the
sensors in hand with gains from the same prior (the exact filter's covariance is larger there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..errors import SolverInputError
from ..pwa.model import DiscretePWA

__all__ = ["Sensor", "KalmanTuning", "KeptSteps", "PiecewiseKalman", "disturbance_directions", "undetectable",
           "unseen_modes"]

#: A step's correction without samples: (K, the sensors it used, the design of its gains).
NO_CORRECTION = (None, None, 0)
#: A mode is taken as not decaying (it must be seen) when |lambda| per step is at least 1 minus this.
DETECTABLE_MARGIN = 1e-6
#: The periodic Riccati recursion stops once a period changes P by less than this (relative).
SETTLED = 1e-13
MAX_PERIODS = 20000


@dataclass(frozen=True)
class Sensor:
    """One measured state or quality output as the filter sees it."""

    name: str
    """What it measures."""
    state: int | None
    """Index of the state it measures (None for a quality output: its rows come with the filter's `measurement`)."""
    noise: float
    """Standard deviation of the measurement noise (the state's unit)."""
    period: int = 1
    """Steps between two samples (a sample at every step k with k mod period = 0)."""
    delay: int = 0
    """Steps from taking a sample to its arrival (the dead time)."""


@dataclass(frozen=True)
class KeptSteps:
    """The filter's record of consecutive steps (:meth:`PiecewiseKalman.kept`)."""

    steps: np.ndarray
    """The steps, oldest first."""
    priors: np.ndarray
    """x_t|t-1 of each, shape (n, n_a)."""
    posteriors: np.ndarray
    """x_t|t of each (its prior corrected with the samples of step t in hand now), shape (n, n_a)."""
    corrections: list
    """(K, the sensors it used, the design of its gains) of each (K None: no sample)."""
    pieces: np.ndarray
    """The piece each step's prediction used (the last one's: not yet known)."""


@dataclass(frozen=True)
class KalmanTuning:
    """The filter's noise model (see :func:`orchestrator.loops.observer` for the defaults' derivation)."""

    process_noise: tuple[float, ...]
    """Standard deviation of w per state and step (the model's one-step error)."""
    disturbance_noise: tuple[float, ...] = ()
    """Standard deviation of w_d per disturbance and step (one per sensor; empty: no disturbance model)."""
    measurement_floor: tuple[float, ...] = ()
    """Smallest standard deviation used for each sensor's noise (keeps H P H' + R invertible for exact sensors)."""


class PiecewiseKalman:
    """The filter of the module docstring: gains per piece designed offline, corrections online.

    Parameters
    ----------
    model : DiscretePWA
        The discrete PWA model (the controller's).
    sensors : sequence of Sensor
    tuning : KalmanTuning
    state_names : sequence of str
        Names of the states (for the messages).
    scale : array_like
        Each state's range: the observability test and the disturbances' directions use it.
    measurement : tuple of array_like, optional
        (h, c, anchors) of every sensor in every mode, shapes (modes, sensors, n_x), (modes, sensors)
        and (modes, n_x): y_j = h_mj x + c_mj in mode m, the mode of a state being the anchor
        nearest it (range-scaled); needed for a sensor without a state, default one mode from the
        sensors' states.

    Raises
    ------
    SolverInputError
        When no sensor is given, a sensor's period or delay is not a positive (non-negative)
        integer, the tuning's sizes are wrong, or the sensors leave a state or disturbance
        unobservable (named).
    """

    def __init__(self, model: DiscretePWA, sensors, tuning: KalmanTuning, *, state_names, scale, measurement=None):
        self.sensors = tuple(sensors)
        if not self.sensors:
            raise SolverInputError("sensors: expected at least one measured state")
        nx = model.A.shape[1]
        self.nx, self.nu = nx, model.B.shape[2]
        self.n_d = len(tuning.disturbance_noise)
        if self.n_d not in (0, len(self.sensors)):
            raise SolverInputError(f"disturbance_noise: expected {len(self.sensors)} value(s) (one per sensor) or "
                                   f"none, got {self.n_d}")
        if len(tuning.process_noise) != nx:
            raise SolverInputError(f"process_noise: expected {nx} value(s), got {len(tuning.process_noise)}")
        for s in self.sensors:
            if int(s.period) != s.period or s.period < 1 or int(s.delay) != s.delay or s.delay < 0:
                raise SolverInputError(f"{s.name}: expected a period of at least 1 step and a delay of 0 or more "
                                       f"whole steps, got {s.period} and {s.delay}")
        self.state_names = list(state_names)
        self.n_a = nx + self.n_d
        self.period = math.lcm(*(int(s.period) for s in self.sensors))
        self.window = max(int(s.delay) for s in self.sensors) + 1
        """How old a sample may be when it arrives: the longest dead time plus one step."""
        self.lag = max(int(s.delay) + int(s.period) for s in self.sensors)
        """How far back the steps are kept for smoothing (:class:`~.smoother.FixedLagSmoother`): the longest dead time
        plus its instrument's period (the steps between the sample before a late one and its arrival)."""
        self._length = max(self.window, self.lag + 1)
        """The steps kept (priors, inputs, pieces, samples, corrections)."""
        n_pieces, n_s = len(model.A), len(self.sensors)
        scale = np.asarray(scale, float)
        self.scale = scale
        self.h, self.c, self.anchors = self._rows(measurement, nx)
        self.n_modes = len(self.h)
        self.B_d = disturbance_directions(self.h, scale)[:, :self.n_d]
        """B_d, shape (n_x, n_d): the disturbances' directions (:func:`disturbance_directions`)."""
        self.H = np.concatenate([self.h, np.zeros((self.n_modes, n_s, self.n_d))], axis=2)
        """[h_m 0] over the augmented state in every mode, shape (modes, sensors, n_a)."""
        states = [s.state for s in self.sensors]
        self._state_rows = None if None in states else np.array(states)
        """With state sensors only: the states they read (the corrections index instead of multiplying)."""
        floor = np.asarray(tuning.measurement_floor or np.zeros(len(self.sensors)), float)
        self.R = np.maximum(np.array([s.noise for s in self.sensors], float), floor) ** 2
        self.Q = np.diag(np.concatenate([np.asarray(tuning.process_noise, float),
                                         np.asarray(tuning.disturbance_noise, float)]) ** 2)
        self.transition = np.zeros((n_pieces, self.n_a, self.n_a + self.nu + 1))
        """[A_bar B_bar c_bar] of every piece: xi_{k+1} = A_bar xi_k + B_bar u_k + c_bar."""
        self.transition[:, :nx, :nx] = model.A
        self.transition[:, :nx, nx:self.n_a] = self.B_d
        self.transition[:, nx:self.n_a, nx:self.n_a] = np.eye(self.n_d)
        self.transition[:, :nx, self.n_a:self.n_a + self.nu] = model.B
        self.transition[:, :nx, -1] = model.C
        self.sampling = [np.array([j for j, s in enumerate(self.sensors) if phase % s.period == 0], int)
                         for phase in range(self.period)]
        """The sensors that take a sample at each phase of the period."""
        designs = [(piece, mode) for piece in range(n_pieces) for mode in range(self.n_modes)]
        """Every (PWA piece, mode) with gains of its own: design g = piece * modes + mode."""
        unseen = unseen_modes(np.array([self.transition[p, :, :self.n_a] for p, _ in designs]),
                              np.array([self.H[m] for _, m in designs]), scale, self.n_d)
        missing = undetected(unseen)
        if missing:
            raise SolverInputError(f"measurements: {_describe(missing, self.state_names, self.sensors)}")
        self.unobserved = {i: value for i, value in unseen.items() if i < nx}
        """States in a mode no sensor sees, each with its slowest |lambda| per step (< 1: it decays, the estimate
        follows the model there)."""
        self.prior = np.zeros((len(designs), self.period, self.n_a, self.n_a))
        """P_phi per design (piece, mode): the prior covariance at each phase of the period (the periodic Riccati
        fixed point)."""
        self._gains: list[dict] = [{} for _ in designs]
        self._now: dict = {}
        """(piece, phase, sensors) -> (K, sensors, their rows) of the present step's samples (:meth:`_correct_now`)."""
        self._propagators: dict = {}
        for g in range(len(designs)):
            self.prior[g] = self._periodic_prior(g)
        self._bias = np.zeros(nx)
        self._z = np.zeros(self.n_a + self.nu + 1)
        self._z[-1] = 1.0
        self.reset(np.zeros(nx))

    # ------------------------------------------------------------------ offline design

    def _rows(self, measurement, nx: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(h, c, anchors) of every sensor in every mode: the given `measurement`, or one mode of the unit rows of
        the sensors' states."""
        n_s = len(self.sensors)
        if measurement is not None:
            h, c, anchors = (np.asarray(a, float) for a in measurement)
            modes = len(h)
            if h.shape != (modes, n_s, nx) or c.shape != (modes, n_s) or anchors.shape != (modes, nx):
                raise SolverInputError(f"measurement: expected h ({modes}, {n_s}, {nx}), c ({modes}, {n_s}) and "
                                       f"anchors ({modes}, {nx}), got {h.shape}, {c.shape} and {anchors.shape}")
            return h, c, anchors
        missing = [s.name for s in self.sensors if s.state is None]
        if missing:
            raise SolverInputError(f"measurement: the rows of {', '.join(missing)} (no state) are needed")
        h = np.zeros((1, n_s, nx))
        h[0, np.arange(n_s), [s.state for s in self.sensors]] = 1.0
        return h, np.zeros((1, n_s)), np.zeros((1, nx))

    def mode(self, x) -> int:
        """The measurement mode of state `x`: the anchor nearest it, range-scaled (0 with one mode)."""
        if self.n_modes == 1:
            return 0
        return int(np.argmin(np.sum(((np.asarray(x)[:self.nx] - self.anchors) / self.scale) ** 2, axis=1)))

    def design(self, piece: int, x) -> int:
        """The gains' design of `piece` at state `x`: piece * modes + mode (the piece itself with one mode)."""
        return int(piece) if self.n_modes == 1 else int(piece) * self.n_modes + self.mode(x)

    def _measurement(self, g: int, sensors) -> tuple[np.ndarray, np.ndarray]:
        sensors = np.asarray(sensors, int)
        return self.H[g % self.n_modes][sensors], np.diag(self.R[sensors])

    def _periodic_prior(self, g: int) -> np.ndarray:
        """P_phi, phi = 0..T-1, for design `g` (module docstring)."""
        piece = g // self.n_modes
        A = self.transition[piece, :, :self.n_a]
        if self.period == 1:
            H, R = self._measurement(g, self.sampling[0])
            return scipy.linalg.solve_discrete_are(A.T, H.T, self.Q, R)[None]
        H, R = self._measurement(g, np.arange(len(self.sensors)))  # start: every sensor at every step
        P = scipy.linalg.solve_discrete_are(A.T, H.T, self.Q, R)
        parts = [self._measurement(g, self.sampling[phase]) for phase in range(self.period)]
        priors = np.zeros((self.period, self.n_a, self.n_a))
        for _ in range(MAX_PERIODS):
            start = P
            for phase, (H, R) in enumerate(parts):
                priors[phase] = P
                if len(H):
                    S = H @ P @ H.T + R
                    K = np.linalg.solve(S, H @ P).T
                    P = P - K @ S @ K.T
                P = A @ P @ A.T + self.Q
                P = 0.5 * (P + P.T)
            if np.max(np.abs(P - start)) <= SETTLED * np.max(np.abs(P)):
                return priors
        raise SolverInputError(f"measurements: the filter's covariance did not settle over {MAX_PERIODS} periods of "
                               f"{self.period} steps (the samples are too sparse for the disturbances to be observed)")

    def gain(self, g: int, phase: int, sensors: tuple[int, ...]) -> np.ndarray:
        """K = P H' (H P H' + R)^-1 of `sensors` (indices) at `phase` of design `g`'s period (designed once, kept;
        with one mode the design is the piece)."""
        key = (phase, sensors)
        K = self._gains[g].get(key)
        if K is None:
            P = self.prior[g, phase]
            H, R = self._measurement(g, sensors)
            K = self._gains[g][key] = np.linalg.solve(H @ P @ H.T + R, H @ P).T
        return K

    def predicted_measurement(self, g: int, sensors, xi) -> np.ndarray:
        """h x + c of `sensors` in design `g`'s mode at the augmented state `xi`."""
        sensors = np.asarray(sensors, int)
        m = g % self.n_modes
        return self.H[m][sensors] @ xi + self.c[m][sensors]

    # ------------------------------------------------------------------ online

    def reset(self, x0, d0=None, piece: int = 0) -> None:
        """Start at state x0 (and disturbance d0, default 0) at step 0 on `piece`, before its samples are taken."""
        W, n_a = self._length, self.n_a
        self._piece0 = int(piece)
        self.k = 0
        """The present step (its samples are corrected for once :meth:`correct` ran)."""
        if not hasattr(self, "xi"):
            self.xi = np.zeros(n_a)
            """[x_hat; d_hat] at the present step: the prior, and after :meth:`correct` the estimate (one buffer for
            the filter's life: a controller may read it in place)."""
        self.xi[:] = 0.0
        self.xi[:self.nx] = x0
        if d0 is not None:
            self.xi[self.nx:] = d0
        self._priors = np.zeros((W, n_a))
        self._inputs = np.zeros((W, self.nu))
        self._pieces = np.zeros(W, int)
        self._samples = np.full((W, len(self.sensors)), np.nan)
        self._corrections: list[tuple] = [NO_CORRECTION] * W
        """Per step in the window, its correction: (K, the sensors it used, the design of its gains)."""
        self._priors[0] = self.xi
        self.refiltered_from: int | None = None
        """The earliest step the last :meth:`correct` filtered again (a late sample's step; None: no late sample)."""
        self._update_bias()

    def set_disturbance(self, d) -> None:
        """d_hat at the present step set to `d` (a loop that goes on from another filter's estimate), in its prior
        too, so that a late sample filtered again from here keeps it."""
        self.xi[self.nx:] = d
        self._priors[self.k % self._length, self.nx:] = d
        self._update_bias()

    @property
    def x(self) -> np.ndarray:
        """x_hat at the present step (a view)."""
        return self.xi[:self.nx]

    @property
    def d(self) -> np.ndarray:
        """d_hat at the present step (a view)."""
        return self.xi[self.nx:]

    @property
    def bias(self) -> np.ndarray:
        """B_d d_hat: the disturbance's effect on one step of the states (the MPC's d_hat), a buffer kept up to date
        by every correction."""
        return self._bias

    def _update_bias(self) -> None:
        """B_d d_hat, into the buffer a controller reads."""
        if self._state_rows is not None:  # unit directions: the disturbances are the states' own
            self._bias[self._state_rows[:self.n_d]] = self.xi[self.nx:]
        else:
            np.dot(self.B_d, self.xi[self.nx:], out=self._bias)

    def posterior(self, step: int) -> np.ndarray:
        """The filtered estimate [x_hat; d_hat] at `step`, given every sample in hand now that was taken at or before
        it (within the steps kept: the last ``max(window, lag + 1)``)."""
        self._check_kept(step)
        return self._posterior(step % self._length)

    def kept(self, first: int) -> KeptSteps:
        """The filter's record of the steps `first`..k (within the steps kept), as every sample in hand now left
        them: what a smoother over them needs (:class:`~.smoother.FixedLagSmoother`)."""
        self._check_kept(first)
        L = self._length
        steps = np.arange(first, self.k + 1)
        slots = steps % L
        corrections = []
        for step, slot in zip(steps, slots):
            K, used, g = self._corrections[slot]
            if K is None:  # no correction: its design was not needed then
                g = self.design(self._pieces[(step - 1) % L] if step > 0 else self._piece0, self._priors[slot])
            corrections.append((K, used, g))
        return KeptSteps(steps=steps, priors=self._priors[slots].copy(), posteriors=self._posteriors(slots),
                         corrections=corrections, pieces=self._pieces[slots].copy())

    def _posteriors(self, slots: np.ndarray) -> np.ndarray:
        """:meth:`_posterior` of many slots at once, grouped by the gain their corrections used."""
        out = self._priors[slots].copy()
        groups: dict[int, list] = {}
        for i, slot in enumerate(slots):
            K = self._corrections[slot][0]
            if K is not None:
                groups.setdefault(id(K), []).append(i)
        for members in groups.values():
            K, used, g = self._corrections[slots[members[0]]]
            rows = slots[members]
            predicted = (self._priors[rows][:, self._state_rows[used]] if self._state_rows is not None
                         else self._priors[rows] @ self.H[g % self.n_modes][used].T + self.c[g % self.n_modes][used])
            out[members] += (self._samples[rows][:, used] - predicted) @ K.T
        return out

    def _check_kept(self, step: int) -> None:
        if not (self.k - self._length < step <= self.k and step >= 0):
            raise SolverInputError(f"step: expected one of the last {self._length} steps up to {self.k}, got {step}")

    def _posterior(self, slot: int) -> np.ndarray:
        """The estimate of the step in `slot`: its prior corrected with the samples its correction used."""
        xi = self._priors[slot].copy()
        K, used, g = self._corrections[slot]
        if K is not None:
            predicted = (xi[self._state_rows[used]] if self._state_rows is not None
                         else self.predicted_measurement(g, used, xi))
            xi += K @ (self._samples[slot, used] - predicted)
        return xi

    def correct(self, samples) -> None:
        """The samples arrived at the present step: ``(sensor index, step taken, value)`` each; correct the estimate
        (filtering again from the earliest step a delayed sample was taken)."""
        k, W = self.k, self._length
        start = k
        for j, taken, value in samples:
            if not k - self.window < taken <= k:
                raise SolverInputError(f"{self.sensors[j].name}: a sample taken at step {taken} arrived at step {k}, "
                                       f"beyond the filter's window of {self.window} steps")
            self._samples[taken % W, j] = value
            start = min(start, taken)
        self.refiltered_from = start if start < k else None
        if start == k:  # nothing late: one correction, with the samples of this step
            self._correct_now(k, samples)
            self._update_bias()
            return
        changed = {taken for _, taken, _ in samples}
        priors, n_a = self._priors, self.n_a
        change = np.zeros(n_a)  # what the late samples changed in the prior of step t (already in it)
        for t in range(start, k + 1):
            slot = t % W
            if t in changed:  # its correction again, with every sample of step t in hand
                prior = priors[slot]
                prior -= change
                before = self._posterior(slot)
                prior += change
                after = self._correct_at(t) - before
                if t == k:
                    break
                change = self.transition[self._pieces[slot], :, :n_a] @ after
            elif t < k:  # the same gain: the change goes through A_bar (I - K H) to the next prior
                change = self._propagator(slot) @ change
            priors[(t + 1) % W] += change
        self.xi[:] = self._posterior(k % W)
        self._update_bias()

    def _propagator(self, slot: int) -> np.ndarray:
        """A_bar (I - K H) of the step in `slot`: how a change of its prior reaches the next step's prior (designed
        once per piece and gain: the gains live in :meth:`gain`'s cache, so their ids stay theirs)."""
        (K, used, corrected), piece = self._corrections[slot], int(self._pieces[slot])
        A = self.transition[piece, :, :self.n_a]
        if K is None:
            return A
        key = (piece, id(K))
        M = self._propagators.get(key)
        if M is None:
            H, _ = self._measurement(corrected, used)
            M = self._propagators[key] = A @ (np.eye(self.n_a) - K @ H)
        return M

    def _correct_now(self, k: int, samples) -> None:
        """:meth:`_correct_at` for the present step when every sample in hand is of this step (the usual case)."""
        slot = k % self._length
        if not samples:
            self._corrections[slot] = NO_CORRECTION
            return
        piece = self._pieces[(k - 1) % self._length] if k > 0 else self._piece0
        g = self.design(piece, self.xi)
        here = tuple(j for j, _, _ in samples)
        key = (g, k % self.period, here)
        now = self._now.get(key)
        if now is None:
            used = np.array(here, int)
            rows = self._state_rows[used] if self._state_rows is not None else None
            m = g % self.n_modes
            now = self._now[key] = (self.gain(g, k % self.period, here), used, rows, self.H[m][used],
                                    self.c[m][used])
        K, used, rows, H, c = now
        xi = self.xi
        predicted = xi[rows] if rows is not None else H @ xi + c
        xi += K @ (np.array([value for _, _, value in samples]) - predicted)
        self._corrections[slot] = (K, used, g)

    def _correct_at(self, t: int) -> np.ndarray:
        """The estimate of step t from its prior and every sample of step t in hand (kept for the step)."""
        slot = t % self._length
        used = np.flatnonzero(np.isfinite(self._samples[slot]))
        K = None
        piece = self._pieces[(t - 1) % self._length] if t > 0 else self._piece0
        g = self.design(piece, self._priors[slot])
        if used.size:
            K = self.gain(g, t % self.period, tuple(used.tolist()))
        self._corrections[slot] = (K, used, g)
        return self._posterior(slot)

    def advance(self, u, piece: int) -> None:
        """Input `u` was applied over the present step with the controller on `piece`: predict the next step."""
        slot = self.k % self._length
        self._inputs[slot], self._pieces[slot] = u, piece
        self.k += 1
        nxt = self.k % self._length
        self.xi[:] = self._priors[nxt] = self._predict(self.xi, u, piece)
        self._samples[nxt] = np.nan
        self._corrections[nxt] = NO_CORRECTION

    def _predict(self, xi: np.ndarray, u, piece: int) -> np.ndarray:
        z = self._z
        z[:self.n_a], z[self.n_a:-1] = xi, u
        return self.transition[piece] @ z


def disturbance_directions(h: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """b_j = S^2 h_j' / (h_j S^2 h_j') for every sensor j, h_j its row averaged over the modes `h` (modes, sensors,
    n_x) and S the states' ranges: a unit of disturbance j moves what sensor j reads by one of its units (a state
    sensor's: its own state).  Shape (n_x, sensors)."""
    mean = np.mean(np.asarray(h, float), axis=0)
    weighted = mean * np.asarray(scale, float) ** 2
    return (weighted / np.sum(weighted * mean, axis=1, keepdims=True)).T


def undetectable(A: np.ndarray, H: np.ndarray, scale: np.ndarray, n_d: int) -> dict[int, float]:
    """Augmented coordinates (states 0..n_x-1, then disturbances) in a mode that the measurements H do not see and
    that does not decay (|lambda| >= 1 - DETECTABLE_MARGIN per step) on some piece, with the slowest such |lambda|:
    the Popov-Belevitch-Hautus test of detectability, piece by piece, the states in units of their ranges (a
    disturbance in those of its direction).  A mode that nothing sees but that decays is left to the model: a Kalman
    filter needs the pair (A, H) detectable, not observable."""
    return undetected(unseen_modes(A, H, scale, n_d))


def undetected(unseen: dict[int, float]) -> dict[int, float]:
    """The coordinates of :func:`unseen_modes`' answer whose slowest unseen mode does not decay."""
    return {i: value for i, value in unseen.items() if value >= 1.0 - DETECTABLE_MARGIN}


def unseen_modes(A: np.ndarray, H: np.ndarray, scale: np.ndarray, n_d: int) -> dict[int, float]:
    """Augmented coordinates in an eigenmode that H does not see on some piece (the PBH test: [lambda I - A; H] v =
    0), with the largest such |lambda| per step (:func:`undetectable`)."""
    n_a = A.shape[1]
    nx = n_a - n_d
    missing: dict[int, float] = {}
    for Ai, Hi in zip(A, H):
        scales = np.concatenate([scale, np.ones(n_d)])
        if n_d:  # a disturbance's unit: the size whose one-step effect is one range unit
            scales[nx:] = 1.0 / np.maximum(np.linalg.norm(Ai[:nx, nx:] / scale[:, None], axis=0), 1e-300)
        As = Ai * scales[None, :] / scales[:, None]  # D^-1 A D
        M = Hi * scales[None, :]
        M = M / np.maximum(np.linalg.norm(M, axis=1, keepdims=True), 1e-300)
        eigenvalues = np.linalg.eigvals(As)
        for value in {complex(round(v.real, 9), round(v.imag, 9)) for v in eigenvalues}:
            pencil = np.vstack([value * np.eye(n_a) - As, M.astype(complex)])
            _, sv, vt = np.linalg.svd(pencil)
            for v, sigma in zip(vt.conj()[::-1], sv[::-1]):  # the pencil's null space: unseen modes at lambda
                if sigma > 1e-9 * max(sv[0], 1e-300):
                    break
                for i in np.flatnonzero(np.abs(v) > 0.1):
                    missing[int(i)] = max(missing.get(int(i), 0.0), abs(value))
    return {i: missing[i] for i in sorted(missing)}


def _describe(missing: dict[int, float], names, sensors) -> str:
    nx = len(names)
    states = [names[i] for i in missing if i < nx]
    disturbances = [sensors[i - nx].name for i in missing if i >= nx]
    parts = []
    if states:
        slowest = max(missing[i] for i in missing if i < nx)
        parts.append(f"no measurement reaches {', '.join(states)} in a mode that does not decay (|lambda| "
                     f"{slowest:.4g} per step; measure {'it' if len(states) == 1 else 'them'} or a state it acts on)")
    if disturbances:
        parts.append(f"the disturbances on {', '.join(disturbances)} cannot be told apart from the measurements "
                     "(measure more states, or set disturbance_model = \"none\")")
    return "; ".join(parts)
