"""FastMPC: closed loop on the PWA model and on the FMU, bounds, an independent QP solver, bad input."""

import numpy as np
import pytest

from orchestrator import load_scenario
from orchestrator.pipeline.identification import identify_plant
from plant_models import open_plant
from solvers.errors import SolverInputError
from solvers.mpc import FastMPC, MPCSettings

TRANSITIONS = {"siso_paper": [("B", "E"), ("E", "D")], "mimo_paper": [("C", "A"), ("A", "B")]}


@pytest.fixture(scope="module", params=list(TRANSITIONS))
def case(request, tmp_path_factory):
    scenario = load_scenario(request.param)
    with open_plant(scenario.plant) as plant:
        model = identify_plant(scenario, plant, cache_dir=tmp_path_factory.mktemp("pwa")).model
    return scenario, model.discretize(scenario.control.sample_time)


def _controller(case, **settings):
    scenario, discrete = case
    spec = scenario.plant
    return FastMPC(discrete, np.column_stack([spec.x_min, spec.x_max]), np.column_stack([spec.u_min, spec.u_max]),
                   spec.du_max, MPCSettings(**settings))


#: How far the PWA model's own equilibria lie from the products (docs/scheduling.md), with some room.
MODEL_STEADY_STATE_ERROR = {"siso_paper": np.array([0.005]), "mimo_paper": np.array([0.02, 1.0])}


def _band(product):
    """Quality band used by these tests: 1 % of the target (0.001 at least)."""
    return np.maximum(0.01 * np.abs(product.x), 1e-3)


def _check_inputs(case, inputs, u0):
    spec = case[0].plant
    assert np.all(inputs >= spec.u_min - 1e-9) and np.all(inputs <= spec.u_max + 1e-9)
    moves = np.abs(np.diff(np.vstack([u0, inputs]), axis=0))
    assert np.all(moves <= spec.du_max + 1e-9)


def test_transitions_on_the_fmu_reach_the_band(case):
    scenario, _ = case
    spec, h = scenario.plant, scenario.control.sample_time
    with open_plant(spec) as plant:
        for start, target in (tuple(spec.product(p) for p in pair) for pair in TRANSITIONS[scenario.name]):
            mpc = _controller(case)
            plant.initialize(x0=start.x, u0=start.u)
            x, u, states, inputs = start.x.copy(), start.u.copy(), [], []
            for _ in range(150):  # 3 h
                u, info = mpc.control(x, u, target.x)
                assert info.status == "solved" and info.fallback is None
                x = plant.step(u, h).copy()
                states.append(x)
                inputs.append(u)
            states = np.array(states)
            assert np.all(np.abs(states[-20:] - target.x) <= _band(target)), (start.name, target.name, states[-1])
            _check_inputs(case, np.array(inputs), start.u)


def test_transitions_on_the_pwa_model_reach_the_band(case):
    scenario, discrete = case
    spec = scenario.plant
    for start, target in (tuple(spec.product(p) for p in pair) for pair in TRANSITIONS[scenario.name]):
        mpc = _controller(case, bias_gain=0.0)
        x, u = start.x.copy(), start.u.copy()
        for _ in range(150):
            u, _ = mpc.control(x, u, target.x)
            x = discrete.step(x, u)
        # on its own model (bias off) the controller converges to the model's equilibrium nearest the
        # target: within the PWA's steady-state error (docs/scheduling.md: SISO 0.004 mol/L, MIMO
        # 0.015 mol/L and 0.7 K), with a little room
        assert np.all(np.abs(x - target.x) <= MODEL_STEADY_STATE_ERROR[scenario.name]), (start.name, target.name, x)


def test_moves_equal_an_independent_qp_solver(case):
    """The same condensed QP solved by qpOASES (through CasADi) gives the same first move."""
    import casadi as ca

    scenario, discrete = case
    spec = scenario.plant
    start, target = (spec.product(p) for p in TRANSITIONS[scenario.name][0])
    mpc = _controller(case, tolerance=3e-11, max_iter=500)
    u, info = mpc.control(start.x, start.u, target.x)
    data = mpc.piece_qp(info.piece)
    c, h_l, h_u = (v.copy() for v in mpc.python_step.qp_vectors(data, start.x, start.u, target.x, [info.piece] * mpc.N,
                                                                mpc.bias))
    x_l, x_u = (v.copy() for v in mpc.python_step.variable_bounds(start.u))
    big = 1e20
    solver = ca.conic("check", "qpoases",
                      {"h": ca.Sparsity.dense(*data.P.shape), "a": ca.Sparsity.dense(*data.G.shape)},
                      {"printLevel": "none"})
    solution = solver(h=data.P, g=c, a=data.G, lba=np.maximum(h_l, -big), uba=np.minimum(h_u, big),
                      lbx=x_l, ubx=np.minimum(x_u, big))
    reference_move = np.asarray(solution["x"]).ravel()[: mpc.nu] * mpc.u_scale
    assert np.all(np.abs((u - start.u) - reference_move) <= 1e-6 * mpc.u_scale), (u - start.u, reference_move)


def test_ltv_mode_runs_and_tracks(case):
    scenario, discrete = case
    spec = scenario.plant
    start, target = (spec.product(p) for p in TRANSITIONS[scenario.name][0])
    mpc = _controller(case, mode="ltv")
    x, u = start.x.copy(), start.u.copy()
    for _ in range(100):
        u, info = mpc.control(x, u, target.x, target.u)
        x = discrete.step(x, u)
    assert info.status == "solved"
    assert np.all(np.abs(x - target.x) <= MODEL_STEADY_STATE_ERROR[scenario.name])


def test_solver_failure_falls_back_to_the_previous_input(case):
    scenario, _ = case
    spec = scenario.plant
    start, target = (spec.product(p) for p in TRANSITIONS[scenario.name][0])
    for settings in (dict(qp_solver="piqp"), dict(backend="piqp")):
        mpc = _controller(case, max_iter=1, **settings)
        u, info = mpc.control(start.x, start.u, target.x)
        assert info.fallback == "previous input" and info.status.startswith("Status."), settings
        np.testing.assert_array_equal(u, start.u)


def test_short_reference_is_padded_with_its_last_row(case):
    scenario, _ = case
    spec = scenario.plant
    start, target = (spec.product(p) for p in TRANSITIONS[scenario.name][0])
    short = np.vstack([start.x, target.x])
    padded = np.vstack([start.x] + [target.x] * 19)
    u_short, _ = _controller(case).control(start.x, start.u, short)
    u_padded, _ = _controller(case).control(start.x, start.u, padded)
    np.testing.assert_allclose(u_short, u_padded, rtol=1e-9)


def test_state_outside_the_domain_is_clamped_and_reported(case):
    scenario, _ = case
    spec = scenario.plant
    target = spec.products[0]
    x = spec.x_max + 0.1 * (spec.x_max - spec.x_min)
    u, info = _controller(case).control(x, target.u, target.x)
    assert info.outside_domain and np.all(np.isfinite(u))
    assert np.all(u >= spec.u_min) and np.all(u <= spec.u_max)


@pytest.mark.parametrize("settings, message", [
    (dict(horizon=0), "horizon: expected N >= 1"),
    (dict(control_horizon=30), "control_horizon"),
    (dict(state_weight=(-1.0,)), "state_weight: weights must be positive semidefinite"),
    (dict(move_weight=(0.0,)), "move_weight: weights must be positive semidefinite"),
    (dict(mode="global"), "mode: expected"),
    (dict(backend="osqp"), "backend: expected"),
    (dict(qp_solver="osqp"), "qp_solver: expected one of piqp, daqp, got 'osqp'"),
    (dict(daqp_tolerance=0.0), "daqp_tolerance: expected a number in"),
    (dict(daqp_max_iter=0), "daqp_max_iter: expected an integer >= 1"),
])
@pytest.mark.hostile
def test_bad_settings(case, settings, message):
    scenario, _ = case
    if "weight" in next(iter(settings)):
        size = len(scenario.plant.states) if "state" in next(iter(settings)) else len(scenario.plant.inputs)
        settings = {k: v * size for k, v in settings.items()}
    with pytest.raises(SolverInputError, match=message):
        _controller(case, **settings)


@pytest.mark.parametrize("backend", ["native", "piqp"])
def test_state_bound_screening_is_exact(case, backend):
    """Screened steps equal the full QP's solution, also where the state bounds bind."""
    scenario, discrete = case
    spec = scenario.plant
    span = spec.x_max - spec.x_min
    narrow = np.column_stack([spec.x_min + 0.2 * span, spec.x_max - 0.2 * span])  # so that they bind
    u_bounds = np.column_stack([spec.u_min, spec.u_max])
    settings = dict(bias_gain=0.0, tolerance=1e-10, max_iter=300, backend=backend)
    screened = FastMPC(discrete, narrow, u_bounds, spec.du_max, MPCSettings(**settings))
    full = FastMPC(discrete, narrow, u_bounds, spec.du_max, MPCSettings(screen_state_bounds=False, **settings))
    rng = np.random.default_rng(11)
    needed_full = []
    for k in range(60):
        x = spec.x_min + rng.random(len(spec.states)) * span
        u = spec.u_min + rng.random(len(spec.inputs)) * (spec.u_max - spec.u_min)
        reference = spec.products[k % len(spec.products)].x
        u_screened, info = screened.control(x, u, reference)
        u_full, full_info = full.control(x, u, reference)
        assert np.all(np.abs(u_screened - u_full) <= 1e-5 * screened.u_scale), (x, u, u_screened, u_full)
        assert full_info.full_qp
        needed_full.append(info.full_qp)
    assert any(needed_full) and not all(needed_full)  # the screened QP sufficed on some steps only


def test_qpsolvers_backend_gives_the_same_moves(case):
    """The reference path through qpsolvers.solve_qp equals PIQP's set-up-once path."""
    scenario, _ = case
    spec = scenario.plant
    start, target = (spec.product(p) for p in TRANSITIONS[scenario.name][0])
    direct = _controller(case, tolerance=1e-10, max_iter=300, bias_gain=0.0)
    through = _controller(case, tolerance=1e-10, max_iter=300, bias_gain=0.0, backend="qpsolvers")
    x, u = start.x.copy(), start.u.copy()
    for _ in range(10):
        u_direct, _ = direct.control(x, u, target.x)
        u_through, info = through.control(x, u, target.x)
        assert info.status == "solved"
        assert np.all(np.abs(u_direct - u_through) <= 1e-5 * direct.u_scale)
        x, u = case[1].step(x, u_direct), u_direct


def test_the_qp_layout_is_where_the_step_s_qp_has_its_rows(case):
    """FastMPC.layout (what the compiled step and the explicit law read): the move rows' bounds and the state rows."""
    spec = case[0].plant
    mpc = _controller(case)
    layout, start, target = mpc.layout, spec.products[0], spec.products[-1]
    qp = mpc.step_qp(start.x, start.u, target.x)
    lower, upper = layout.move_row_bounds()
    assert layout.move_bounded == bool(np.all(np.isfinite(spec.du_max)))  # SISO bounded, MIMO not
    assert layout.n_move_rows == ((mpc.Nc - 1) * mpc.nu if layout.move_bounded else 0)
    assert layout.n_moves == mpc.Nc * mpc.nu
    np.testing.assert_array_equal(qp.h_l[:layout.n_move_rows], lower)
    np.testing.assert_array_equal(qp.h_u[:layout.n_move_rows], upper)
    n_bounded = len(layout.bounded_rows)
    assert qp.G.shape[0] == layout.n_move_rows + 2 * n_bounded
    assert np.all(np.isinf(qp.h_l[layout.n_move_rows:layout.n_move_rows + n_bounded]))
    np.testing.assert_array_equal(layout.x_max, np.tile(spec.x_max, n_bounded // mpc.nx))
    data = mpc.piece_qp(qp.piece)
    np.testing.assert_array_equal(qp.G[layout.n_move_rows:layout.n_move_rows + n_bounded, :layout.n_moves],
                                  data.S[layout.bounded_rows])


def test_the_prediction_is_the_qp_solution_rolled_out_on_the_piece(case):
    """After steps on the FMU (a bias estimate), the prediction is the piece's model run from x with the
    planned inputs, the planned inputs are qpOASES's solution of the same QP, and the compiled step's
    prediction is the Python backend's."""
    import casadi as ca

    scenario, discrete = case
    spec, h = scenario.plant, scenario.control.sample_time
    start, target = (spec.product(p) for p in TRANSITIONS[scenario.name][0])
    native, python = _controller(case, tolerance=3e-11, max_iter=500), _controller(case, backend="piqp",
                                                                                   tolerance=3e-11,
                                                                                    max_iter=500)
    assert native.prediction() is None
    with open_plant(spec) as plant:
        plant.initialize(x0=start.x, u0=start.u)
        x, u_prev = start.x.copy(), start.u.copy()
        for _ in range(6):
            u, info = native.control(x, u_prev, target.x)
            python.control(x, u_prev, target.x)
            predicted = native.prediction()
            x_now, u_before = x.copy(), u_prev.copy()
            x, u_prev = plant.step(u, h).copy(), u
    bias = native.bias
    assert np.any(bias != 0.0)
    i = predicted.piece
    assert i == info.piece and predicted.x.shape == (native.N, native.nx) and predicted.u.shape == (native.N, native.nu)
    state, rolled = x_now, []
    for k in range(native.N):
        state = discrete.A[i] @ state + discrete.B[i] @ predicted.u[k] + discrete.C[i] + bias
        rolled.append(state)
    assert np.allclose(predicted.x, rolled, rtol=0, atol=1e-9 * native.x_scale.max())
    assert np.allclose(predicted.u[0], u, rtol=0, atol=1e-9 * native.u_scale.max())
    data = native.piece_qp(i)
    c, h_l, h_u = (v.copy() for v in native.python_step.qp_vectors(data, x_now, u_before, target.x, [i] * native.N,
                                                                   native.bias))
    x_l, x_u = (v.copy() for v in native.python_step.variable_bounds(u_before))
    big = 1e20
    solver = ca.conic("check", "qpoases",
                      {"h": ca.Sparsity.dense(*data.P.shape), "a": ca.Sparsity.dense(*data.G.shape)},
                      {"printLevel": "none"})
    z = np.asarray(solver(h=data.P, g=c, a=data.G, lba=np.maximum(h_l, -big), uba=np.minimum(h_u, big), lbx=x_l,
                          ubx=np.minimum(x_u, big))["x"]).ravel()
    held = [min(k, native.Nc - 1) for k in range(native.N)]
    assert np.allclose(predicted.u, u_before + z[: native.Nc * native.nu].reshape(native.Nc, native.nu)[held]
                       * native.u_scale, rtol=0, atol=1e-6 * native.u_scale.max())
    reference = python.prediction()
    assert np.allclose(reference.x, predicted.x, rtol=0, atol=1e-6 * native.x_scale.max())
    assert np.allclose(reference.u, predicted.u, rtol=0, atol=1e-6 * native.u_scale.max())
    native.reset()
    assert native.prediction() is None


@pytest.mark.parametrize("backend", ["native", "piqp"])
@pytest.mark.parametrize("gain", [1.0, 0.4])
def test_the_pending_bias_is_the_one_the_next_step_uses(case, backend, gain):
    """pending_bias(x) before a step is the d_hat that step computes from x (what a plant check starts a re-plan
    with); before any step, and with gain 0, d_hat itself."""
    scenario, discrete = case
    mpc = _controller(case, backend=backend, bias_gain=gain)
    product = scenario.plant.products[0]
    x, u = np.array(product.x, float), np.array(product.u, float)
    np.testing.assert_array_equal(mpc.pending_bias(x), np.zeros(len(x)))
    for k in range(4):
        x_next = x + 0.01 * (k + 1) * (scenario.plant.x_max - scenario.plant.x_min)  # the plant away from the model
        u, _ = mpc.control(x, u, product.x)
        pending = mpc.pending_bias(x_next)
        mpc.control(x_next, u, product.x)
        np.testing.assert_allclose(mpc.bias, pending, rtol=1e-12, atol=1e-12)
        x = x_next
