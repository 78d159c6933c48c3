"""Offset-free Kalman filtering on a PWA model, with multi-rate and delayed measurements.

On piece i the model is augmented with integrating disturbances (Muske & Badgwell 2002,
Pannocchia & Rawlings 2003), one per measured state, entering that state's equation:

    x_{k+1} = A_i x_k + B_i u_k + C_i + B_d d_k + w_k        d_{k+1} = d_k + w_d,k
    y_j(t_k) = x_{s_j}(t_k) + v_j,k                          (sensor j measures state s_j)

so that a persistent upset or model error is estimated as d and handed to the MPC, whose
prediction then carries C_i + B_d d_hat: the steady state it steers to is offset-free in the
measured states.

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

__all__ = ["Sensor", "KalmanTuning", "PiecewiseKalman", "unobserved"]

#: A step's correction without samples.
NO_CORRECTION = (None, None)
#: The periodic Riccati recursion stops once a period changes P by less than this (relative).
SETTLED = 1e-13
MAX_PERIODS = 20000


@dataclass(frozen=True)
class Sensor:
    """One measured state as the filter sees it."""

    name: str
    """The state's name."""
    state: int
    """Index of the state it measures."""
    noise: float
    """Standard deviation of the measurement noise (the state's unit)."""
    period: int = 1
    """Steps between two samples (a sample at every step k with k mod period = 0)."""
    delay: int = 0
    """Steps from taking a sample to its arrival (the dead time)."""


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
        Each state's range: the observability test runs in scaled units.

    Raises
    ------
    SolverInputError
        When no sensor is given, a sensor's period or delay is not a positive (non-negative)
        integer, the tuning's sizes are wrong, or the sensors leave a state or disturbance
        unobservable (named).
    """

    def __init__(self, model: DiscretePWA, sensors, tuning: KalmanTuning, *, state_names, scale):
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
        self.rows = np.array([s.state for s in self.sensors])
        self.B_d = np.zeros((nx, self.n_d))
        if self.n_d:
            self.B_d[self.rows, np.arange(self.n_d)] = 1.0
        floor = np.asarray(tuning.measurement_floor or np.zeros(len(self.sensors)), float)
        self.R = np.maximum(np.array([s.noise for s in self.sensors], float), floor) ** 2
        self.Q = np.diag(np.concatenate([np.asarray(tuning.process_noise, float),
                                         np.asarray(tuning.disturbance_noise, float)]) ** 2)
        n_pieces = len(model.A)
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
        missing = unobserved(self.transition[:, :, :self.n_a], self.rows, np.asarray(scale, float), self.n_d)
        if missing:
            raise SolverInputError(f"measurements: {_describe(missing, self.state_names, self.sensors)}")
        self.prior = np.zeros((n_pieces, self.period, self.n_a, self.n_a))
        """P_phi per piece: the prior covariance at each phase of the period (the periodic Riccati fixed point)."""
        self._gains: list[dict] = [{} for _ in range(n_pieces)]
        self._now: dict = {}
        """(piece, phase, sensors) -> (K, sensors, their rows) of the present step's samples (:meth:`_correct_now`)."""
        self._propagators: dict = {}
        self._propagator_gains: list = []
        for piece in range(n_pieces):
            self.prior[piece] = self._periodic_prior(self.transition[piece, :, :self.n_a])
        self._bias = np.zeros(nx)
        self._d_rows = self.rows[:self.n_d]
        self._z = np.zeros(self.n_a + self.nu + 1)
        self._z[-1] = 1.0
        self.reset(np.zeros(nx))

    # ------------------------------------------------------------------ offline design

    def _measurement(self, sensors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        H = np.zeros((len(sensors), self.n_a))
        H[np.arange(len(sensors)), self.rows[sensors]] = 1.0
        return H, np.diag(self.R[sensors])

    def _periodic_prior(self, A: np.ndarray) -> np.ndarray:
        """P_phi, phi = 0..T-1, for the piece's augmented A (module docstring)."""
        if self.period == 1:
            H, R = self._measurement(self.sampling[0])
            return scipy.linalg.solve_discrete_are(A.T, H.T, self.Q, R)[None]
        H, R = self._measurement(np.arange(len(self.sensors)))  # start: every sensor at every step
        P = scipy.linalg.solve_discrete_are(A.T, H.T, self.Q, R)
        parts = [self._measurement(self.sampling[phase]) for phase in range(self.period)]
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

    def gain(self, piece: int, phase: int, sensors: tuple[int, ...]) -> np.ndarray:
        """K = P H' (H P H' + R)^-1 of `sensors` (indices) at `phase` of `piece`'s period (designed once, kept)."""
        key = (phase, sensors)
        K = self._gains[piece].get(key)
        if K is None:
            P = self.prior[piece, phase]
            H, R = self._measurement(np.array(sensors, int))
            K = self._gains[piece][key] = np.linalg.solve(H @ P @ H.T + R, H @ P).T
        return K

    # ------------------------------------------------------------------ online

    def reset(self, x0, d0=None, piece: int = 0) -> None:
        """Start at state x0 (and disturbance d0, default 0) at step 0 on `piece`, before its samples are taken."""
        W, n_a = self.window, self.n_a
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
        """Per step in the window, its correction: (K, the sensors it used), (None, None) without samples."""
        self._priors[0] = self.xi
        self._bias[:] = 0.0
        self._bias[self._d_rows] = self.xi[self.nx:]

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

    def posterior(self, step: int) -> np.ndarray:
        """The estimate [x_hat; d_hat] at `step`, given every sample in hand now (within the last `window` steps)."""
        if not self.k - self.window < step <= self.k:
            raise SolverInputError(f"step: expected one of the last {self.window} steps up to {self.k}, got {step}")
        return self._posterior(step % self.window)

    def _posterior(self, slot: int) -> np.ndarray:
        """The estimate of the step in `slot`: its prior corrected with the samples its correction used."""
        xi = self._priors[slot].copy()
        K, used = self._corrections[slot][:2]
        if K is not None:
            xi += K @ (self._samples[slot, used] - xi[self.rows[used]])
        return xi

    def correct(self, samples) -> None:
        """The samples arrived at the present step: ``(sensor index, step taken, value)`` each; correct the estimate
        (filtering again from the earliest step a delayed sample was taken)."""
        k, W = self.k, self.window
        start = k
        for j, taken, value in samples:
            if not k - W < taken <= k:
                raise SolverInputError(f"{self.sensors[j].name}: a sample taken at step {taken} arrived at step {k}, "
                                       f"beyond the filter's window of {W} steps")
            self._samples[taken % W, j] = value
            start = min(start, taken)
        if start == k:  # nothing late: one correction, with the samples of this step
            self._correct_now(k, samples)
            self._bias[self._d_rows] = self.xi[self.nx:]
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
        self._bias[self._d_rows] = self.xi[self.nx:]

    def _propagator(self, slot: int) -> np.ndarray:
        """A_bar (I - K H) of the step in `slot`: how a change of its prior reaches the next step's prior (kept with
        the step's correction)."""
        correction, piece = self._corrections[slot], int(self._pieces[slot])
        if len(correction) == 3 and correction[2][0] == piece:
            return correction[2][1]
        K, used = correction[:2]
        A = self.transition[piece, :, :self.n_a]
        if K is None:
            M = A
        else:
            key = (piece, id(K))
            M = self._propagators.get(key)
            if M is None:
                H = np.zeros((len(used), self.n_a))
                H[np.arange(len(used)), self.rows[used]] = 1.0
                M = self._propagators[key] = A @ (np.eye(self.n_a) - K @ H)
                self._propagator_gains.append(K)  # kept alive: its id stays its own
        self._corrections[slot] = (K, used, (piece, M))
        return M

    def _correct_now(self, k: int, samples) -> None:
        """:meth:`_correct_at` for the present step when every sample in hand is of this step (the usual case)."""
        slot = k % self.window
        if not samples:
            self._corrections[slot] = NO_CORRECTION
            return
        piece = self._pieces[(k - 1) % self.window] if k > 0 else self._piece0
        here = tuple(j for j, _, _ in samples)
        key = (piece, k % self.period, here)
        now = self._now.get(key)
        if now is None:
            used = np.array(here, int)
            now = self._now[key] = (self.gain(piece, k % self.period, here), used, self.rows[used])
        K, used, rows = now
        xi = self.xi
        xi += K @ (np.array([value for _, _, value in samples]) - xi[rows])
        self._corrections[slot] = (K, used)

    def _correct_at(self, t: int) -> np.ndarray:
        """The estimate of step t from its prior and every sample of step t in hand (kept for the step)."""
        slot = t % self.window
        used = np.flatnonzero(np.isfinite(self._samples[slot]))
        K = None
        if used.size:
            piece = self._pieces[(t - 1) % self.window] if t > 0 else self._piece0
            K = self.gain(piece, t % self.period, tuple(used.tolist()))
        self._corrections[slot] = (K, used)
        return self._posterior(slot)

    def advance(self, u, piece: int) -> None:
        """Input `u` was applied over the present step with the controller on `piece`: predict the next step."""
        slot = self.k % self.window
        self._inputs[slot], self._pieces[slot] = u, piece
        self.k += 1
        nxt = self.k % self.window
        self.xi[:] = self._priors[nxt] = self._predict(self.xi, u, piece)
        self._samples[nxt] = np.nan
        self._corrections[nxt] = NO_CORRECTION

    def _predict(self, xi: np.ndarray, u, piece: int) -> np.ndarray:
        z = self._z
        z[:self.n_a], z[self.n_a:-1] = xi, u
        return self.transition[piece] @ z


def unobserved(A: np.ndarray, rows: np.ndarray, scale: np.ndarray, n_d: int) -> dict[int, int]:
    """Augmented coordinates (states 0..n_x-1, then disturbances) that the measured rows do not observe, with the
    number of pieces where they do not: the null space of every piece's observability matrix, in scaled units."""
    n_a = A.shape[1]
    scales = np.concatenate([scale, scale[rows][:n_d]])
    H = np.zeros((len(rows), n_a))
    H[np.arange(len(rows)), rows] = 1.0
    missing: dict[int, int] = {}
    for Ai in A:
        As = Ai * scales[None, :] / scales[:, None]  # D^-1 A D: coordinates in units of their ranges
        blocks, M = [], H * scales[None, :] / scales[rows][:, None]
        for _ in range(n_a):
            blocks.append(M)
            M = M @ As
        _, s, vt = np.linalg.svd(np.vstack(blocks))
        rank = int(np.sum(s > 1e-9 * max(s[0], 1e-300)))
        for v in vt[rank:]:
            for i in np.flatnonzero(np.abs(v) > 0.1):
                missing[int(i)] = missing.get(int(i), 0) + 1
    return {i: missing[i] for i in sorted(missing)}


def _describe(missing: dict[int, int], names, sensors) -> str:
    nx = len(names)
    states = [names[i] for i in missing if i < nx]
    disturbances = [sensors[i - nx].name for i in missing if i >= nx]
    parts = []
    if states:
        parts.append(f"no measurement reaches {', '.join(states)} (measure {'it' if len(states) == 1 else 'them'} "
                     "or a state it acts on)")
    if disturbances:
        parts.append(f"the disturbances on {', '.join(disturbances)} cannot be told apart from the measurements "
                     "(measure more states, or set disturbance_model = \"none\")")
    return "; ".join(parts)
