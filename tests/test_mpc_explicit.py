"""ExplicitMPC (PPOPT, open-source sub-solvers): same moves as FastMPC on the same QP, closed loop on the FMU."""

import numpy as np
import pytest

from orchestrator import load_scenario
from orchestrator.identification import identify_plant
from plant_models import open_plant
from solvers.mpc import ExplicitMPC, FastMPC, MPCSettings


@pytest.fixture(scope="module")
def mimo(tmp_path_factory):
    scenario = load_scenario("mimo_paper")
    with open_plant(scenario.plant) as plant:
        model = identify_plant(scenario, plant, cache_dir=tmp_path_factory.mktemp("pwa")).model
    return scenario, model.discretize(scenario.control.sample_time)


def _args(mimo):
    scenario, discrete = mimo
    spec = scenario.plant
    return (discrete, np.column_stack([spec.x_min, spec.x_max]), np.column_stack([spec.u_min, spec.u_max]),
            spec.du_max)


SETTINGS = MPCSettings(horizon=4, control_horizon=2, state_constraint_stride=1, bias_gain=0.0,
                       tolerance=3e-11, max_iter=500)


def test_explicit_moves_equal_fast_mpc_moves(mimo):
    scenario, discrete = mimo
    spec = scenario.plant
    explicit = ExplicitMPC(*_args(mimo), SETTINGS)
    fast = FastMPC(*_args(mimo), SETTINGS)
    target = spec.product("A").x
    rng = np.random.default_rng(7)
    box = np.concatenate([explicit.fast.x_bounds, explicit.fast.u_bounds])
    compared = 0
    for _ in range(400):
        theta = box[:, 0] + rng.random(4) * (box[:, 1] - box[:, 0])
        u_explicit, info = explicit.control(theta[:2], theta[2:], target)
        u_fast, fast_info = fast.control(theta[:2], theta[2:], target)
        assert info.region is not None and info.piece == fast_info.piece
        if info.status == "solved" and fast_info.status == "solved":
            assert np.all(np.abs(u_explicit - u_fast) <= 1e-6 * explicit.fast.u_scale), (theta, u_explicit, u_fast)
            compared += 1
    assert compared > 300
    assert all(law.n_regions >= 1 for law in explicit.laws.values())


def test_explicit_closed_loop_on_the_fmu(mimo):
    """The paper's MIMO transitions 3 -> 1 and 1 -> 2 (products C -> A, A -> B) reach their band."""
    scenario, _ = mimo
    spec, h = scenario.plant, scenario.control.sample_time
    controller = ExplicitMPC(*_args(mimo), MPCSettings(horizon=4, control_horizon=2))
    with open_plant(spec) as plant:
        for start, target in ((spec.product("C"), spec.product("A")), (spec.product("A"), spec.product("B"))):
            plant.initialize(x0=start.x, u0=start.u)
            x, u = start.x.copy(), start.u.copy()
            for _ in range(50):
                u, info = controller.control(x, u, target.x)
                assert np.all(u >= spec.u_min) and np.all(u <= spec.u_max)
                x = plant.step(u, h).copy()
            margin = np.array([scenario.scheduling.quality_margin[n] for n in spec.state_names])
            assert np.all(np.abs(x - target.x) <= margin), (target.name, x)  # in the product's quality band
    assert sum(law.n_regions for law in controller.laws.values()) >= 2


def test_compiled_point_location_equals_the_vectorized_one(mimo):
    """The numba kernel that applies a law finds the same region as ExplicitLaw.locate."""
    from solvers.mpc.explicit import _apply_law

    scenario, _ = mimo
    spec = scenario.plant
    explicit = ExplicitMPC(*_args(mimo), MPCSettings(horizon=4, control_horizon=4))
    fast = explicit.fast
    law = explicit.prepare(0, spec.product("A").x)
    assert law.n_regions > 3
    rng = np.random.default_rng(3)
    box = np.concatenate([fast.x_bounds, fast.u_bounds, np.column_stack([-explicit.bias_bound, explicit.bias_bound])])
    for _ in range(300):
        theta = box[:, 0] + rng.random(len(box)) * (box[:, 1] - box[:, 0])
        u = np.empty(fast.nu)
        region, violation = _apply_law(law.E, law.f, law.starts, law.gains, law.offsets, theta, theta[2:4],
                                       fast.du_max, explicit._u_min, explicit._u_max, u)
        reference_region, reference_violation = law.locate(theta)
        assert abs(violation - reference_violation) < 1e-12
        if violation <= 0:
            assert region == reference_region


@pytest.mark.parametrize("gain", [1.0, 0.5])
def test_bias_estimate_is_fast_mpc_s_clipped_to_its_bound(mimo, gain):
    """d_hat, updated inside the compiled step, equals the filtered last prediction error of the PWA model."""
    scenario, discrete = mimo
    spec = scenario.plant
    explicit = ExplicitMPC(*_args(mimo), MPCSettings(horizon=4, control_horizon=2, bias_gain=gain))
    fast = explicit.fast
    start, target = spec.product("C"), spec.product("A")
    x, u = start.x.copy(), start.u.copy()
    expected = np.zeros(fast.nx)
    with open_plant(spec, x0=start.x, u0=start.u) as plant:
        for step in range(8):
            last = fast._last
            u, _ = explicit.control(x, u, target.x)
            if last is not None:
                z, piece = last
                error = x - (discrete.A[piece] @ z[:fast.nx] + discrete.B[piece] @ z[fast.nx:] + discrete.C[piece])
                expected = (1 - gain) * expected + gain * error
            np.testing.assert_allclose(fast._bias, expected, rtol=1e-12, atol=1e-12)
            x = plant.step(u, scenario.control.sample_time).copy()
    assert np.any(expected != 0)
