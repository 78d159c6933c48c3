"""The fixed-lag smoother (solvers.estimation.smoother) against the Rauch-Tung-Striebel smoother written out here, on
the filter of tests/test_estimation_kalman.py: its own covariance recursion, every sample at its own time."""

import numpy as np
import pytest

from solvers.errors import SolverInputError
from solvers.estimation import FixedLagSmoother, PiecewiseKalman, Sensor

from test_estimation_kalman import _filter, _plant_samples, _run


def _reference_smoother(kf: PiecewiseKalman, x0, inputs, samples, first: int, warm_periods=4000):
    """The textbook Rauch-Tung-Striebel smoother over the written-out filter of :func:`_reference_filter`: its own
    covariance recursion forward (from the periodic steady state), x_t|N = x_t|t + P_t|t A' P_t+1|t^-1 (x_t+1|N -
    x_t+1|t) backward to step `first`."""
    A = kf.transition[0, :, :kf.n_a]
    B = kf.transition[0, :, kf.n_a:kf.n_a + kf.nu]
    c = kf.transition[0, :, -1]
    R = np.array([s.noise for s in kf.sensors]) ** 2
    rows = [s.state for s in kf.sensors]

    def update(xi, P, k, values):
        js = [j for j, s in enumerate(kf.sensors) if k % s.period == 0 and (j, k) in values]
        if not js:
            return xi, P
        H = np.zeros((len(js), kf.n_a))
        H[np.arange(len(js)), [rows[j] for j in js]] = 1.0
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + np.diag(R[js]))
        I_KH = np.eye(kf.n_a) - K @ H
        return xi + K @ (np.array([values[(j, k)] for j in js]) - H @ xi), I_KH @ P @ I_KH.T + K @ np.diag(R[js]) @ K.T

    P = np.eye(kf.n_a)
    everything = {(j, k): 0.0 for k in range(warm_periods * kf.period) for j in range(len(kf.sensors))}
    for k in range(warm_periods * kf.period):
        P = A @ update(np.zeros(kf.n_a), P, k, everything)[1] @ A.T + kf.Q
    xi = np.concatenate([x0, np.zeros(kf.n_d)])
    filtered, covariances, predicted, predicted_cov = [], [], [None], [None]
    for k in range(len(inputs) + 1):
        xi, P = update(xi, P, k, samples)
        filtered.append(xi.copy())
        covariances.append(P.copy())
        if k < len(inputs):
            xi, P = A @ xi + B @ inputs[k] + c, A @ P @ A.T + kf.Q
            predicted.append(xi.copy())
            predicted_cov.append(P.copy())
    smoothed = [filtered[-1]]
    for t in range(len(inputs) - 1, first - 1, -1):
        G = covariances[t] @ A.T @ np.linalg.inv(predicted_cov[t + 1])
        smoothed.append(filtered[t] + G @ (smoothed[-1] - predicted[t + 1]))
    return np.array(smoothed[::-1])


def test_the_smoothed_estimates_equal_the_rts_smoother_written_out():
    """T every step and C every 5th (on time): the smoother over the filter's lag gives the textbook RTS
    smoother's estimates (its own covariance recursion), and on the plant they are closer than the filter's."""
    kf = _filter([Sensor("T", 1, 0.2), Sensor("C", 0, 0.01, period=5)])
    assert kf.lag == 5
    smoother = FixedLagSmoother(kf)
    inputs, samples, states = _plant_samples(kf, 200)
    x0 = np.array([1.3, 310.0])
    filtered = _run(kf, x0, inputs, samples)
    first = 200 - kf.lag
    np.testing.assert_allclose(smoother.smoothed(first), _reference_smoother(kf, x0, inputs, samples, first),
                               rtol=0, atol=1e-9)
    kf.reset(x0)
    errors = []
    for k in range(len(inputs) + 1):
        kf.correct([(j, k, samples[(j, k)]) for j in range(2) if (j, k) in samples])
        if k >= 20 and k % 5 == 0:  # a C sample just came: the steps since the last are smoothed with it
            errors.append(np.abs(smoother.smoothed(k - 4)[:, 0] - states[k - 4:k + 1, 0]).mean()
                          - np.abs(filtered[k - 4:k + 1, 0] - states[k - 4:k + 1, 0]).mean())
        if k < len(inputs):
            kf.advance(inputs[k], 0)
    assert np.mean(errors) < 0, np.mean(errors)
    with pytest.raises(SolverInputError, match="expected one of the last 6 steps"):
        smoother.smoothed(200 - 6)
