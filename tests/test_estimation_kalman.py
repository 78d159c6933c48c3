"""The offset-free Kalman filter on a PWA piece (solvers.estimation.kalman) against Kalman filters written out here:
a time-varying filter with its own covariance recursion, every sample at its own time."""

import numpy as np
import pytest
import scipy.linalg

from solvers.errors import SolverInputError
from solvers.estimation import KalmanTuning, PiecewiseKalman, Sensor
from solvers.pwa.model import DiscretePWA

NAMES = ["C", "T"]


def _piece(coupled: bool = True) -> DiscretePWA:
    """One piece of a two-state CSTR-like model, discretized exactly (the temperature sees the concentration)."""
    Ac = np.array([[-20.0, 0.0], [-300.0 if coupled else 0.0, -25.0]])
    Bc = np.array([[-0.002, 0.0], [0.01, -0.05]])
    h = 0.02
    M = scipy.linalg.expm(np.block([[Ac, Bc], [np.zeros((2, 4))]]) * h)
    A, B = M[:2, :2], M[:2, 2:]
    return DiscretePWA(A=A[None], B=B[None], C=np.array([[0.03, -0.4]]), sample_time=h, model=None)


#: The disturbances' noise per step, by the state the sensor measures.
DISTURBANCE = {"C": 0.001, "T": 0.02}


def _filter(sensors, coupled=True):
    tuning = KalmanTuning(process_noise=(0.002, 0.3), disturbance_noise=tuple(DISTURBANCE[s.name] for s in sensors))
    return PiecewiseKalman(_piece(coupled), sensors, tuning, state_names=NAMES, scale=np.array([2.0, 70.0]))


def _reference_filter(kf: PiecewiseKalman, x0, inputs, samples, warm_periods=4000):
    """The textbook filter on the augmented piece: P propagated by its own Riccati recursion (started after a long
    run of the same sampling pattern from a diagonal P, so at the periodic steady state), each sample used at the
    step it was taken.  Returns the estimates after every step's correction."""
    A_bar = kf.transition[0, :, :kf.n_a]
    B_bar = kf.transition[0, :, kf.n_a:kf.n_a + kf.nu]
    c_bar = kf.transition[0, :, -1]
    Q = kf.Q
    rows = [s.state for s in kf.sensors]
    R = np.array([s.noise for s in kf.sensors]) ** 2

    def pattern(k):
        return [j for j, s in enumerate(kf.sensors) if k % s.period == 0]

    def update(xi, P, k, values):
        js = [j for j in pattern(k) if (j, k) in values]
        if not js:
            return xi, P
        H = np.zeros((len(js), kf.n_a))
        for i, j in enumerate(js):
            H[i, rows[j]] = 1.0
        S = H @ P @ H.T + np.diag(R[js])
        K = P @ H.T @ np.linalg.inv(S)
        y = np.array([values[(j, k)] for j in js])
        xi = xi + K @ (y - H @ xi)
        I_KH = np.eye(kf.n_a) - K @ H
        P = I_KH @ P @ I_KH.T + K @ np.diag(R[js]) @ K.T  # Joseph form
        return xi, P

    P = np.eye(kf.n_a)
    everything = {(j, k): 0.0 for k in range(warm_periods * kf.period) for j in pattern(k)}
    for k in range(warm_periods * kf.period):  # the covariance only: the pattern repeats every period
        _, P = update(np.zeros(kf.n_a), P, k, everything)
        P = A_bar @ P @ A_bar.T + Q
    xi = np.concatenate([x0, np.zeros(kf.n_d)])
    estimates = []
    for k in range(len(inputs) + 1):
        xi, P = update(xi, P, k, samples)
        estimates.append(xi.copy())
        if k < len(inputs):
            xi = A_bar @ xi + B_bar @ inputs[k] + c_bar
            P = A_bar @ P @ A_bar.T + Q
    return np.array(estimates)


def _plant_samples(kf, steps, seed=4):
    """A plant (the piece with an unmodelled offset), its inputs and every sensor's noisy sample at its times."""
    rng = np.random.default_rng(seed)
    piece = kf.transition[0]
    x = np.array([1.3, 310.0])
    inputs = 1000 + 200 * rng.standard_normal((steps, 2))
    samples, states = {}, [x]
    for k in range(steps + 1):
        for j, s in enumerate(kf.sensors):
            if k % s.period == 0:
                samples[(j, k)] = x[s.state] + s.noise * rng.standard_normal()
        if k < steps:
            x = piece[:2, :2] @ x + piece[:2, kf.n_a:kf.n_a + 2] @ inputs[k] + piece[:2, -1] + np.array([0.004, 0.3])
            states.append(x)
    return inputs, samples, np.array(states)


def _run(kf, x0, inputs, samples):
    """The filter stepped as the loop steps it: correct with what arrived, then predict; the estimates after every
    correction, and the filter (its window holds the re-filtered estimates)."""
    kf.reset(x0)
    arrivals: dict[int, list] = {}
    for (j, taken), value in samples.items():
        arrivals.setdefault(taken + kf.sensors[j].delay, []).append((j, taken, value))
    current = []
    for k in range(len(inputs) + 1):
        kf.correct(arrivals.get(k, []))
        current.append(kf.xi.copy())
        if k < len(inputs):
            kf.advance(inputs[k], 0)
    return np.array(current)


def test_multi_rate_estimates_equal_the_kalman_filter_written_out():
    """T every step and C every 5th: the periodic gains designed offline give the time-varying filter's estimates."""
    kf = _filter([Sensor("T", 1, 0.2), Sensor("C", 0, 0.01, period=5)])
    assert kf.period == 5
    inputs, samples, _ = _plant_samples(kf, 200)
    x0 = np.array([1.3, 310.0])
    np.testing.assert_allclose(_run(kf, x0, inputs, samples), _reference_filter(kf, x0, inputs, samples),
                               rtol=0, atol=1e-9)


def test_a_delayed_sample_filters_again_to_the_estimates_of_the_filter_that_had_it_in_time():
    """C from an analyzer every 5 steps, 8 steps late: once a sample is in hand, every estimate from its time on is
    the on-time filter's (read back from the filter's window); before, the estimate works without it."""
    kf = _filter([Sensor("T", 1, 0.2), Sensor("C", 0, 0.01, period=5, delay=8)])
    inputs, samples, states = _plant_samples(kf, 120)
    x0 = np.array([1.3, 310.0])
    reference = _reference_filter(kf, x0, inputs, samples)
    kf.reset(x0)
    arrivals: dict[int, list] = {}
    for (j, taken), value in samples.items():
        arrivals.setdefault(taken + kf.sensors[j].delay, []).append((j, taken, value))
    for k in range(len(inputs) + 1):
        kf.correct(arrivals.get(k, []))
        if k >= 8:  # the samples taken up to k - 8 are all in hand: those steps are the on-time filter's
            np.testing.assert_allclose(kf.posterior(k - 8), reference[k - 8], rtol=0, atol=1e-9)
        if k < len(inputs):
            kf.advance(inputs[k], 0)
    current = _run(kf, x0, inputs, samples)
    late = np.abs(current[40:, 0] - states[40:, 0]).max()
    assert late < 0.05 and not np.allclose(current[40:], reference[40:], atol=1e-9)  # in between it works without it


def test_the_single_rate_prior_is_the_dare_solution_python_control_finds():
    """Every sensor every step: P is the DARE's, and the predictor gain A P H' (H P H' + R)^-1 is dlqe's."""
    control = pytest.importorskip("control")
    kf = _filter([Sensor("T", 1, 0.2), Sensor("C", 0, 0.01)])
    A = kf.transition[0, :, :kf.n_a]
    H = np.zeros((2, kf.n_a))
    H[0, 1] = H[1, 0] = 1.0
    R = np.diag(kf.R)
    L, P, _ = control.dlqe(A, np.eye(kf.n_a), H, kf.Q, R)
    np.testing.assert_allclose(kf.prior[0, 0], P, rtol=1e-9, atol=1e-12)
    filtered = kf.gain(0, 0, (0, 1))
    np.testing.assert_allclose(A @ filtered, L, rtol=1e-8, atol=1e-12)


def test_the_disturbance_estimate_removes_a_persistent_offset():
    """An unmodelled constant offset in both equations: with the disturbance model the estimates are unbiased (their
    mean error over the last half under 0.3 of the model-only filter's); without it, they stay off."""
    with_d = _filter([Sensor("T", 1, 0.2), Sensor("C", 0, 0.01, period=5)])
    without = PiecewiseKalman(_piece(), [Sensor("T", 1, 0.2), Sensor("C", 0, 0.01, period=5)],
                              KalmanTuning(process_noise=(0.002, 0.3)), state_names=NAMES, scale=np.array([2.0, 70.0]))
    inputs, samples, states = _plant_samples(with_d, 400)
    x0 = np.array([1.3, 310.0])
    bias_with = np.abs((_run(with_d, x0, inputs, samples)[200:, :2] - states[200:]).mean(axis=0))
    bias_without = np.abs((_run(without, x0, inputs, samples)[200:, :2] - states[200:]).mean(axis=0))
    assert np.all(bias_with < 0.3 * bias_without), (bias_with, bias_without)


def test_an_undetectable_choice_names_the_state_and_a_detectable_one_is_accepted():
    """C alone, where C does not see T: T's mode decays (|lambda| = e^(-25 h)), so the pair is detectable and the
    filter is built, T named as unobserved; with T an integrator nothing sees, it is refused, T named."""
    kf = _filter([Sensor("C", 0, 0.01)], coupled=False)
    assert list(kf.unobserved) == [1] and kf.unobserved[1] == pytest.approx(np.exp(-25.0 * 0.02))
    assert _filter([Sensor("T", 1, 0.2)]).unobserved == {}  # T sees C: observable
    integrating = _piece(coupled=False)
    integrating.A[0, 1, 1], integrating.B[0, 1] = 1.0, [0.0002, -0.001]  # dT/dt = B u: T never forgets
    with pytest.raises(SolverInputError, match=r"^measurements: no measurement reaches T in a mode that does not "
                                               r"decay \(\|lambda\| 1 per step; measure it"):
        PiecewiseKalman(integrating, [Sensor("C", 0, 0.01)], KalmanTuning(process_noise=(0.002, 0.3)),
                        state_names=NAMES, scale=np.array([2.0, 70.0]))
    with pytest.raises(SolverInputError, match="period of at least 1 step"):
        _filter([Sensor("T", 1, 0.2, period=0)])


def test_a_sample_older_than_the_window_is_refused():
    kf = _filter([Sensor("T", 1, 0.2), Sensor("C", 0, 0.01, period=5, delay=3)])
    kf.reset(np.array([1.3, 310.0]))
    for _ in range(10):
        kf.advance(np.array([1000.0, 300.0]), 0)
    with pytest.raises(SolverInputError, match="beyond the filter's window of 4 steps"):
        kf.correct([(1, 2, 1.3)])
