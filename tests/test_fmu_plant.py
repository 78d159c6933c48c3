"""FmuPlant against independent references: scipy's Radau on the same equations, steady states."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from plant_models import FmuPlant, ensure_fmu
from reference_models import mimo_rhs, siso_rhs

H = 0.02


def _reference(rhs, x0, u, n_steps):
    t = H * np.arange(n_steps + 1)
    solution = solve_ivp(lambda _, x: rhs(x, u), (0, t[-1]), x0, method="Radau", rtol=1e-9, atol=1e-12, t_eval=t)
    assert solution.success
    return solution.y.T


def _transitions(spec):
    products = spec.products
    return [(a, b) for a in products for b in products if a is not b]


@pytest.mark.parametrize("plant_name, rhs, n_steps", [("siso", siso_rhs, 150), ("mimo", mimo_rhs, 25)])
def test_open_loop_matches_radau(request, plant_name, rhs, n_steps):
    """Input steps from every product's steady state to every other one, 1e-5 relative at each 0.02 h point."""
    spec = request.getfixturevalue(f"{plant_name}_spec")
    fmu = request.getfixturevalue(f"{plant_name}_fmu")
    worst = 0.0
    with FmuPlant(fmu, spec) as plant:
        for start, target in _transitions(spec):
            plant.initialize(x0=start.x, u0=start.u)
            x = np.array([plant.x] + [plant.step(target.u, H).copy() for _ in range(n_steps)])
            reference = _reference(rhs, start.x, target.u, n_steps)
            worst = max(worst, float(np.max(np.abs(x - reference) / np.abs(reference))))
    assert worst < 1e-5, worst


def test_siso_steady_states_are_equilibria(siso_spec, siso_fmu):
    with FmuPlant(siso_fmu, siso_spec) as plant:
        for product in siso_spec.products:
            Q = product.u[0]
            exact = brentq(lambda c, Q=Q: siso_rhs([c], [Q])[0], 0.0, 1.0, xtol=1e-14)
            assert abs(exact - product.x[0]) < 5e-4, (product.name, exact)  # Table 2 prints 4 digits
            assert abs(plant.derivatives([exact], [Q])[0]) < 1e-12
            plant.initialize(x0=[exact], u0=[Q])
            for _ in range(100):
                x = plant.step([Q], H)
            assert abs(x[0] - exact) < 1e-9


def test_mimo_steady_states_are_equilibria(mimo_spec, mimo_fmu):
    """With V k = 609.6 m3/h each row of Table 4 balances mass and energy to 0.1 % of the largest term."""
    with FmuPlant(mimo_fmu, mimo_spec) as plant:
        for product in mimo_spec.products:
            f = plant.derivatives(product.x, product.u)
            np.testing.assert_allclose(f, mimo_rhs(product.x, product.u), rtol=1e-12, atol=1e-9)
            C_b, T = product.x
            F_l, F_c = product.u
            mass_scale = 25.4 * (4.0 - C_b)
            energy_scale = 25.4 * (4.0 - C_b) * 70000 / (800 * 3)  # the reaction-heat term, K/h
            assert abs(f[0]) < 1e-3 * mass_scale, product.name
            assert abs(f[1]) < 1e-3 * energy_scale, product.name
            plant.initialize(x0=product.x, u0=product.u)
            for _ in range(50):
                x = plant.step(product.u, H)
            np.testing.assert_allclose(x, product.x, rtol=2e-3)


def test_table5_rate_constant_leaves_ss1_unbalanced(mimo_spec, mimo_fmu):
    """The documented choice: with Table 5's k = 26 the SS1 mass balance is off by 2.3 %."""
    product = mimo_spec.product("A")
    f = mimo_rhs(product.x, product.u, k=26.0)
    assert 0.02 < abs(f[0]) / (26.0 * 3.0) < 0.03


def test_derivatives_batch_matches_reference(siso_spec, siso_fmu, mimo_spec, mimo_fmu):
    rng = np.random.default_rng(0)
    with FmuPlant(siso_fmu, siso_spec) as plant:
        x = rng.uniform(0, 1, (50, 1))
        u = rng.uniform(0, 3000, (50, 1))
        expected = np.array([siso_rhs(xi, ui) for xi, ui in zip(x, u)])
        np.testing.assert_allclose(plant.derivatives(x, u), expected, rtol=1e-12, atol=1e-14)
    with FmuPlant(mimo_fmu, mimo_spec) as plant:
        x = np.column_stack([rng.uniform(0.5, 2.5, 50), rng.uniform(280, 350, 50)])
        u = np.column_stack([rng.uniform(0, 2500, 50), rng.uniform(0, 1000, 50)])
        expected = np.array([mimo_rhs(xi, ui) for xi, ui in zip(x, u)])
        np.testing.assert_allclose(plant.derivatives(x, u), expected, rtol=1e-10, atol=1e-9)


def test_save_restore_reproduces_trajectory_exactly(mimo_spec, mimo_fmu):
    with FmuPlant(mimo_fmu, mimo_spec, x0=mimo_spec.product("C").x, u0=mimo_spec.product("C").u) as plant:
        target = mimo_spec.product("A").u
        for _ in range(3):
            plant.step(target, H)
        saved = plant.get_state()
        serialized = plant.serialize_state(saved)
        first = np.array([plant.step(target, H).copy() for _ in range(20)])
        plant.set_state(saved)
        second = np.array([plant.step(target, H).copy() for _ in range(20)])
        plant.set_state(plant.deserialize_state(serialized))
        third = np.array([plant.step(target, H).copy() for _ in range(20)])
    assert np.array_equal(first, second)
    assert np.array_equal(first, third)


def test_state_disturbance_pulse(siso_spec, siso_fmu):
    """d = delta/h held for one step moves C_R by delta minus the plant's own response over that step."""
    product = siso_spec.product("E")
    delta = -0.09
    with FmuPlant(siso_fmu, siso_spec, x0=product.x, u0=product.u) as plant:
        plant.set_disturbances([delta / H])
        x = plant.step(product.u, H).copy()
        plant.set_disturbances([0.0])
    reference = solve_ivp(lambda _, x: siso_rhs(x, product.u, d=delta / H), (0, H), product.x, method="Radau",
                          rtol=1e-10, atol=1e-12).y[:, -1]
    np.testing.assert_allclose(x, reference, rtol=1e-6)
    assert abs((x[0] - product.x[0]) - delta) < 0.01


def test_model_exchange_only_fmu_is_integrated_by_scipy(siso_spec, siso_fmu):
    me_fmu = ensure_fmu("siso_cstr", interfaces="me")
    start, target = siso_spec.product("B"), siso_spec.product("E")
    with FmuPlant(me_fmu, siso_spec, x0=start.x, u0=start.u) as me, \
            FmuPlant(siso_fmu, siso_spec, x0=start.x, u0=start.u) as cs:
        assert not me.uses_co_simulation and cs.uses_co_simulation
        for _ in range(50):
            np.testing.assert_allclose(me.step(target.u, H), cs.step(target.u, H), rtol=1e-6)
        saved = me.get_state()
        first = [me.step(target.u, H).copy() for _ in range(5)]
        me.set_state(saved)
        second = [me.step(target.u, H).copy() for _ in range(5)]
        np.testing.assert_allclose(first, second, rtol=1e-12)


def test_mimo_step_is_accurate_for_a_single_long_step(mimo_spec, mimo_fmu):
    """One 0.02 h step is several time constants (35 s): the internal substeps keep it accurate."""
    start, target = mimo_spec.product("A"), mimo_spec.product("C")
    with FmuPlant(mimo_fmu, mimo_spec, x0=start.x, u0=start.u) as plant:
        x = plant.step(target.u, 0.2).copy()
    reference = _reference(mimo_rhs, start.x, target.u, 10)[-1]
    np.testing.assert_allclose(x, reference, rtol=1e-6)


def test_co_simulation_only_fmu_is_probed_for_derivatives(mimo_spec, mimo_fmu):
    """Without Model Exchange, f(x, u) comes from short responses (Richardson-combined)."""
    cs_fmu = ensure_fmu("mimo_cstr", interfaces="cs")
    rng = np.random.default_rng(4)
    x = np.column_stack([rng.uniform(0.5, 2.5, 10), rng.uniform(280, 350, 10)])
    u = np.column_stack([rng.uniform(0, 2500, 10), rng.uniform(0, 1000, 10)])
    with FmuPlant(cs_fmu, mimo_spec) as probed:
        assert not probed.can_evaluate_derivatives
        estimate = probed.derivatives(x, u)
    expected = np.array([mimo_rhs(xi, ui) for xi, ui in zip(x, u)])
    np.testing.assert_allclose(estimate, expected, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("plant_name, rhs, feed, value, n_steps", [
    ("siso", siso_rhs, "C_0", 1.1, 150),         # a richer feed: +10 %
    ("mimo", mimo_rhs, "C_a0", 3.8, 25),         # -5 % reactant
    ("mimo", mimo_rhs, "T_l0", 288.0, 25),       # +5 K feed temperature
    ("mimo", mimo_rhs, "T_c0", 268.0, 25),       # -5 K coolant inlet
])
def test_feed_steps_match_radau(request, plant_name, rhs, feed, value, n_steps):
    """A step in every feed input from each product's steady state, against Radau on the reference equations.

    1e-6 relative at every 0.02 h point: the FMU integrates at rtol 1e-8 (README: worst 5e-9 on MIMO).
    """
    spec = request.getfixturevalue(f"{plant_name}_spec")
    fmu = request.getfixturevalue(f"{plant_name}_fmu")
    with FmuPlant(fmu, spec) as plant:
        for product in spec.products:
            plant.initialize(x0=product.x, u0=product.u)
            plant.set_input(feed, value)
            x = np.array([plant.x] + [plant.step(product.u, H).copy() for _ in range(n_steps)])
            t = H * np.arange(n_steps + 1)
            reference = solve_ivp(lambda _, z, u=product.u: rhs(z, u, **{feed: value}), (0, t[-1]), product.x,
                                  method="Radau", rtol=1e-11, atol=1e-12, t_eval=t).y.T
            np.testing.assert_allclose(x, reference, rtol=1e-6, err_msg=f"{feed} from {product.name}")
            assert np.max(np.abs(x[-1] - x[0]) / np.abs(x[0])) > 1e-3  # the feed step moved the plant
