"""The inner loop's QP against an independent formulation (not the project's condensed matrices).

The reference is written here from docs/mpc.md alone: the raw (A, B, C) of the measured piece,
the states x_1..x_N as variables with the dynamics as equalities (no condensing), the inputs held
after the control horizon, the stage weight on x - x_ref, the terminal weight from the DARE on the
incremental system solved by the doubling algorithm (scipy's Schur method in the project), the move weight on the scaled
moves, the input and move bounds; solved by CVXOPT's interior point method (PIQP in the project,
PPOPT's mpQP for the explicit law).  At points where the reference's predicted states respect the
state bounds (so that the soft state bounds are inactive in both), every controller's first move
must equal the reference's to 1e-6 of the input range: a wrong prediction, weight, horizon,
terminal cost or bound in the project's QP moves it by far more.
"""

import numpy as np
import pytest
import scipy.linalg
from cvxopt import matrix, solvers

from orchestrator import load_scenario
from orchestrator.pipeline.identification import default_cache_dir, identify_plant
from plant_models import open_plant
from solvers.mpc import ExplicitMPC, FastMPC, MPCSettings


def _setup(name):
    scenario = load_scenario(name)
    spec = scenario.plant
    with open_plant(spec) as plant:
        model = identify_plant(scenario, plant).model
    nx = len(spec.state_names)
    lo, hi = model.bounds[:, 0], model.bounds[:, 1]
    x_bounds = np.column_stack([np.maximum(spec.x_min, lo[:nx]), np.minimum(spec.x_max, hi[:nx])])
    u_bounds = np.column_stack([np.maximum(spec.u_min, lo[nx:]), np.minimum(spec.u_max, hi[nx:])])
    return scenario, model.discretize(scenario.control.sample_time), x_bounds, u_bounds, spec.du_max


def doubling_dare(A, B, Q, R, tol=1e-13, max_iter=100):
    """X = A'XA - A'XB (R + B'XB)^-1 B'XA + Q by the structure-preserving doubling algorithm (quadratic
    convergence): A_k+1 = A_k W A_k, G_k+1 = G_k + A_k W G_k A_k', H_k+1 = H_k + A_k' H_k W A_k with
    W = (I + G_k H_k)^-1, from A_0 = A, G_0 = B R^-1 B', H_0 = Q; H_k tends to X."""
    A_k, G_k, H_k = A, B @ np.linalg.solve(R, B.T), Q
    for _ in range(max_iter):
        W = np.linalg.inv(np.eye(len(A)) + G_k @ H_k)
        A_k, G_k, H_next = A_k @ W @ A_k, G_k + A_k @ W @ G_k @ A_k.T, H_k + A_k.T @ H_k @ W @ A_k
        if np.max(np.abs(H_next - H_k)) <= tol * np.max(np.abs(H_next)):
            return H_next
        H_k = H_next
    raise AssertionError(f"the doubling algorithm did not converge in {max_iter} iterations")


def test_the_doubling_dare_solves_the_riccati_equation():
    """The reference's DARE satisfies its equation on a lightly damped two-state system."""
    A, B = np.array([[1.0, 0.1], [-0.05, 0.98]]), np.array([[0.0], [0.1]])
    Q, R = np.diag([1.0, 0.1]), np.array([[0.01]])
    X = doubling_dare(A, B, Q, R)
    residual = A.T @ X @ A - A.T @ X @ B @ np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A) + Q - X
    assert np.max(np.abs(residual)) <= 1e-10 * np.max(np.abs(X))


def reference_move(discrete, piece, x, u_prev, target, x_bounds, u_bounds, du_max, N, Nc, q=1.0, r=1e-3):
    """First input of the tracking QP written from its definition, and the predicted states."""
    A, B, C = discrete.A[piece], discrete.B[piece], discrete.C[piece]
    nx, nu = B.shape
    x_range, u_range = np.diff(x_bounds, axis=1)[:, 0], np.diff(u_bounds, axis=1)[:, 0]
    Q = np.diag(np.full(nx, q) / x_range**2)
    R = np.diag(np.full(nu, r))
    Bs = B * u_range  # input in scaled units
    A_aug = np.block([[A, Bs], [np.zeros((nu, nx)), np.eye(nu)]])
    B_aug = np.vstack([Bs, np.eye(nu)])
    Q_aug = scipy.linalg.block_diag(Q, 1e-6 * np.eye(nu))
    Q_N = doubling_dare(A_aug, B_aug, Q_aug, R)[:nx, :nx]
    # variables z = (w_0 .. w_Nc-1, x_1 .. x_N), u_k = u_prev + range * w_min(k, Nc-1)
    n_w, n = Nc * nu, Nc * nu + N * nx
    w = lambda j: slice(j * nu, (j + 1) * nu)  # noqa: E731
    xs = lambda k: slice(n_w + (k - 1) * nx, n_w + k * nx)  # noqa: E731
    P, c = np.zeros((n, n)), np.zeros(n)
    for k in range(1, N + 1):
        weight = Q_N if k == N else Q
        P[xs(k), xs(k)] += 2 * weight
        c[xs(k)] -= 2 * weight @ target
    for j in range(Nc):  # moves of the scaled inputs, w_-1 = 0
        P[w(j), w(j)] += 2 * R
        if j > 0:
            P[w(j - 1), w(j - 1)] += 2 * R
            P[w(j), w(j - 1)] -= 2 * R
            P[w(j - 1), w(j)] -= 2 * R
    E, f = np.zeros((N * nx, n)), np.zeros(N * nx)
    for k in range(N):  # x_k+1 - A x_k - B range w = A.. (x_0 = x) + B u_prev + C
        rows = slice(k * nx, (k + 1) * nx)
        E[rows, xs(k + 1)] = np.eye(nx)
        if k > 0:
            E[rows, xs(k)] = -A
        else:
            f[rows] += A @ x
        E[rows, w(min(k, Nc - 1))] = -Bs
        f[rows] += B @ u_prev + C
    G, h = [], []
    for j in range(Nc):
        for sign in (1.0, -1.0):
            row = np.zeros((nu, n))
            row[:, w(j)] = sign * np.diag(u_range)
            G.append(row)
            h.append(sign * (u_bounds[:, 1] if sign > 0 else u_bounds[:, 0]) - sign * u_prev)
            if np.all(np.isfinite(du_max)):
                move = np.zeros((nu, n))
                move[:, w(j)] = sign * np.diag(u_range)
                if j > 0:
                    move[:, w(j - 1)] = -sign * np.diag(u_range)
                G.append(move)
                h.append(np.asarray(du_max, float))
    options = {"show_progress": False, "abstol": 1e-13, "reltol": 1e-13, "feastol": 1e-13, "maxiters": 200}
    solution = solvers.qp(matrix(P), matrix(c), matrix(np.vstack(G)), matrix(np.concatenate(h)), matrix(E),
                          matrix(f), options=options)
    assert solution["status"] == "optimal"
    z = np.array(solution["x"]).ravel()
    return u_prev + u_range * z[w(0)], z[n_w:].reshape(N, nx)


def _points(discrete, x_bounds, u_bounds, targets, seed, count):
    rng = np.random.default_rng(seed)
    box = discrete.model.bounds
    nx = x_bounds.shape[0]
    for _ in range(count):
        x = rng.uniform(box[:nx, 0] + 0.1 * np.diff(box[:nx])[:, 0], box[:nx, 1] - 0.1 * np.diff(box[:nx])[:, 0])
        u = rng.uniform(u_bounds[:, 0], u_bounds[:, 1])
        yield x, u, targets[rng.integers(len(targets))]


@pytest.mark.parametrize("name", ["siso_paper", "mimo_paper"])
@pytest.mark.parametrize("backend", ["native", "piqp", "qpsolvers"])
def test_fast_mpc_first_move_equals_the_reference(name, backend):
    scenario, discrete, x_bounds, u_bounds, du_max = _setup(name)
    targets = [p.x for p in scenario.plant.products]
    settings = MPCSettings(backend=backend, tolerance=1e-11, max_iter=200)
    checked = 0
    for x, u_prev, target in _points(discrete, x_bounds, u_bounds, targets, seed=1, count=40):
        mpc = FastMPC(discrete, x_bounds, u_bounds, du_max, settings)  # fresh: no bias estimate yet
        u, info = mpc.control(x, u_prev, target)
        expected, states = reference_move(discrete, info.piece, x, u_prev, target, x_bounds, u_bounds, du_max,
                                          settings.horizon, settings.control_horizon)
        if np.any(states < x_bounds[:, 0]) or np.any(states > x_bounds[:, 1]):
            continue  # soft state bounds active: the reference leaves them out
        checked += 1
        scale = np.diff(u_bounds, axis=1)[:, 0]
        assert np.max(np.abs(u - expected) / scale) <= 1e-6, (x, u_prev, target, u, expected)
    assert checked >= 15


@pytest.mark.parametrize("name", ["siso_paper", "mimo_paper"])
def test_explicit_mpc_first_move_equals_the_reference(name):
    scenario, discrete, x_bounds, u_bounds, du_max = _setup(name)
    targets = [p.x for p in scenario.plant.products]
    settings = MPCSettings(horizon=4, control_horizon=2)  # the run's explicit controller
    explicit = ExplicitMPC(discrete, x_bounds, u_bounds, du_max, settings)
    explicit.prepare(cache_dir=default_cache_dir() / "explicit", workers=2)
    checked = 0
    for x, u_prev, target in _points(discrete, x_bounds, u_bounds, targets[:2], seed=2, count=12):
        explicit.reset()
        u, info = explicit.control(x, u_prev, target)
        expected, states = reference_move(discrete, info.piece, x, u_prev, target, x_bounds, u_bounds, du_max, 4, 2)
        assert info.fallback is None
        if np.any(states < x_bounds[:, 0]) or np.any(states > x_bounds[:, 1]):
            continue
        checked += 1
        scale = np.diff(u_bounds, axis=1)[:, 0]
        assert np.max(np.abs(u - expected) / scale) <= 1e-6, (x, u_prev, target, u, expected)
    assert checked >= 5 and explicit.counts.law_solves_in_loop == 0
