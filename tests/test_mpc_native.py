"""The compiled FastMPC step: on PIQP the same moves and reports as PIQP's Python API; on DAQP (the default)
the moves of an exact active-set solve (quadprog) and PIQP's closed loops; input handling, build errors."""

import dataclasses

import numpy as np
import pytest

from studies.transition_study import TRANSITIONS, discrete_setup
from plant_models import PlantStepError, open_plant
from solvers.errors import SolverInputError
from solvers.mpc import FastMPC, MPCSettings
from solvers.mpc import native
from solvers.pwa import identify

from reference_models import exact_input


@pytest.fixture(scope="module", params=list(TRANSITIONS))
def setup(request):
    return discrete_setup(request.param)


def _pair(discrete, bounds, **settings):
    """(the compiled step on PIQP, PIQP's Python API) with the same settings."""
    return (FastMPC(discrete, *bounds, MPCSettings(backend="native", qp_solver="piqp", **settings)),
            FastMPC(discrete, *bounds, MPCSettings(backend="piqp", **settings)))


def _same(step_a, step_b, u_scale):
    (u_a, info_a), (u_b, info_b) = step_a, step_b
    assert np.all(np.abs(u_a - u_b) <= 1e-9 * u_scale), (u_a, u_b)
    for field in ("piece", "status", "fallback", "outside_domain", "full_qp"):
        assert getattr(info_a, field) == getattr(info_b, field), field
    assert info_a.solve_time_s > 0 and info_a.step_time_s >= info_a.solve_time_s


def test_closed_loop_on_the_fmu_equals_the_python_path(setup):
    """The paper's first transition of each case, with the bias estimate on: identical moves and reports."""
    scenario, discrete, bounds = setup
    spec, h = scenario.plant, scenario.control.sample_time
    start, target = (spec.product(p) for p in TRANSITIONS[scenario.name][0])
    compiled, python = _pair(discrete, bounds)
    with open_plant(spec, x0=start.x, u0=start.u) as plant:
        x, u = start.x.copy(), start.u.copy()
        for _ in range(60):
            step = compiled.control(x, u, target.x)
            _same(step, python.control(x, u, target.x), compiled.u_scale)
            np.testing.assert_allclose(compiled.bias, python.bias, rtol=0, atol=1e-9 * compiled.x_scale.max())
            u = step[0]
            x = plant.step(u, h).copy()
    assert np.any(compiled.bias != 0)
    compiled.reset()
    np.testing.assert_array_equal(compiled.bias, np.zeros(compiled.nx))


def test_trajectory_references_are_padded_and_cut_as_in_python(setup):
    scenario, discrete, bounds = setup
    spec = scenario.plant
    start, target = (spec.product(p) for p in TRANSITIONS[scenario.name][0])
    ramp = np.linspace(start.x, target.x, 30)
    for reference in (ramp[:3], ramp, ramp[::-1][:20], ramp[:, :][::2]):  # short, long, exact, strided
        compiled, python = _pair(discrete, bounds, bias_gain=0.0)
        _same(compiled.control(start.x, start.u, reference), python.control(start.x, start.u, reference),
              compiled.u_scale)


@pytest.mark.parametrize("rows", [1, 3])
def test_a_one_step_horizon_takes_reference_rows(setup, rows):
    """N = 1 with the reference as rows (as the run hands it): the first row, as in Python (was refused)."""
    scenario, discrete, bounds = setup
    start, target = (scenario.plant.product(p) for p in TRANSITIONS[scenario.name][0])
    compiled, python = _pair(discrete, bounds, horizon=1, control_horizon=1, bias_gain=0.0)
    reference = np.linspace(target.x, start.x, rows)
    _same(compiled.control(start.x, start.u, reference), python.control(start.x, start.u, reference),
          compiled.u_scale)


def test_inputs_are_converted_or_named(setup):
    scenario, discrete, bounds = setup
    spec = scenario.plant
    start, target = (spec.product(p) for p in TRANSITIONS[scenario.name][0])
    compiled, python = _pair(discrete, bounds, bias_gain=0.0)
    as_lists = compiled.control(list(start.x), list(start.u), list(target.x))
    _same(as_lists, python.control(start.x, start.u, target.x), compiled.u_scale)
    for arguments, name in (((start.x[:-1], start.u, target.x), "x"),
                            ((start.x, np.append(start.u, 1.0), target.x), "u_prev"),
                            ((start.x, start.u, np.ones((2, compiled.nx + 1))), "x_ref")):
        with pytest.raises(SolverInputError, match=f"^{name}: expected"):
            compiled.control(*arguments)


def test_solver_failure_and_outside_domain_as_in_python(setup):
    scenario, discrete, bounds = setup
    spec = scenario.plant
    target = spec.products[0]
    compiled, python = _pair(discrete, bounds, max_iter=1)
    step = compiled.control(target.x * 0.5, target.u, target.x)
    _same(step, python.control(target.x * 0.5, target.u, target.x), compiled.u_scale)
    assert step[1].fallback == "previous input" and step[1].status.startswith("Status.")
    outside = spec.x_max + 0.1 * (spec.x_max - spec.x_min)
    compiled, python = _pair(discrete, bounds)
    step = compiled.control(outside, target.u, target.x)
    _same(step, python.control(outside, target.u, target.x), compiled.u_scale)
    assert step[1].outside_domain


def _random_steps(spec, count, seed):
    """(x, u_prev, reference) at random points of the spec's box, with random previews of 1-7 rows."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        x = spec.x_min + rng.random(len(spec.states)) * (spec.x_max - spec.x_min)
        u = spec.u_min + rng.random(len(spec.inputs)) * (spec.u_max - spec.u_min)
        rows = rng.random((rng.integers(1, 8), len(spec.states)))
        yield x, u, spec.x_min + rows * (spec.x_max - spec.x_min)


@pytest.mark.parametrize("qp_solver", ["daqp", "piqp"])
def test_moves_equal_an_exact_active_set_solve(setup, qp_solver):
    """At random points and previews, with the default tolerances: within 1e-6 of the input range."""
    scenario, discrete, bounds = setup
    controller = FastMPC(discrete, *bounds, MPCSettings(qp_solver=qp_solver, bias_gain=0.0))
    exact = FastMPC(discrete, *bounds, MPCSettings(backend="piqp", bias_gain=0.0))  # builds the QPs
    for x, u, reference in _random_steps(scenario.plant, 120, seed=3):
        moved, info = controller.control(x, u, reference)
        assert info.status == "solved" and info.qp_fallbacks == 0
        assert np.all(np.abs(moved - exact_input(exact, x, u, reference)) <= 1e-6 * controller.u_scale), (x, u)


def test_daqp_closed_loop_on_the_fmu_equals_piqp_s(setup):
    """The paper's transitions, bias estimate on: the plant's states within 1e-6 of their range of PIQP's loop."""
    scenario, discrete, bounds = setup
    spec, h = scenario.plant, scenario.control.sample_time
    for pair in TRANSITIONS[scenario.name]:
        start, target = (spec.product(p) for p in pair)
        states = []
        for qp_solver in ("daqp", "piqp"):
            controller = FastMPC(discrete, *bounds, MPCSettings(qp_solver=qp_solver))
            with open_plant(spec, x0=start.x, u0=start.u) as plant:
                x, u, visited = start.x.copy(), start.u.copy(), []
                for _ in range(120):
                    u, info = controller.control(x, u, target.x)
                    assert info.fallback is None and info.qp_fallbacks == 0
                    x = plant.step(u, h).copy()
                    visited.append(x)
            states.append(np.array(visited))
        assert np.all(np.abs(states[0] - states[1]) <= 1e-6 * (spec.x_max - spec.x_min)), pair


@pytest.mark.hostile
def test_a_daqp_failure_is_solved_by_piqp_and_counted(setup):
    """DAQP held to one iteration fails on a cold far step: PIQP solves the same QP, and the info says so."""
    scenario, discrete, bounds = setup
    spec = scenario.plant
    start, target = spec.products[0], spec.products[-1]
    failing = FastMPC(discrete, *bounds, MPCSettings(daqp_max_iter=1, bias_gain=0.0))
    piqp = FastMPC(discrete, *bounds, MPCSettings(qp_solver="piqp", bias_gain=0.0))
    u, info = failing.control(start.x, start.u, target.x)
    assert info.qp_fallbacks >= 1 and info.status == "solved" and info.fallback is None
    u_piqp, _ = piqp.control(start.x, start.u, target.x)
    np.testing.assert_allclose(u, u_piqp, rtol=0, atol=1e-9 * failing.u_scale.max())


def test_the_linked_cycle_is_the_step_then_the_plant_bit_for_bit(setup):
    """FastMPC.link: one compiled call per sample step does what control() then FmuPlant.step do, exactly."""
    scenario, discrete, bounds = setup
    spec, h = scenario.plant, scenario.control.sample_time
    start, target = (spec.product(p) for p in TRANSITIONS[scenario.name][0])
    separate, linked = (FastMPC(discrete, *bounds, MPCSettings()) for _ in range(2))
    with open_plant(spec, x0=start.x, u0=start.u) as plant, open_plant(spec, x0=start.x, u0=start.u) as twin:
        cycle = linked.link(twin, h)
        assert cycle is not None and cycle.x.base is not None  # the plant's own buffer
        x, u = start.x.copy(), start.u.copy()
        for _ in range(60):
            u, info = separate.control(x, u, target.x)
            x = plant.step(u, h).copy()
            cycle(target.x)
            np.testing.assert_array_equal(cycle.u, u)
            np.testing.assert_array_equal(cycle.x, x)
            np.testing.assert_array_equal(twin.u, u)
            assert cycle.info.piece == info.piece and cycle.info.qp_fallbacks == info.qp_fallbacks
        assert twin.t == pytest.approx(plant.t, abs=1e-12) and twin.x.tolist() == x.tolist()
    assert FastMPC(discrete, *bounds, MPCSettings(backend="piqp")).link(plant, h) is None


def test_a_controller_linked_to_two_plants_steps_the_one_called(setup):
    scenario, discrete, bounds = setup
    spec, h = scenario.plant, scenario.control.sample_time
    start, target = (spec.product(p) for p in TRANSITIONS[scenario.name][0])
    controller = FastMPC(discrete, *bounds, MPCSettings())
    with open_plant(spec, x0=start.x, u0=start.u) as first, open_plant(spec, x0=start.x, u0=start.u) as second:
        first_cycle, second_cycle = controller.link(first, h), controller.link(second, h)
        first_cycle(target.x)
        assert (first.t, second.t) == (pytest.approx(h), 0.0)
        assert not np.array_equal(first.x, start.x) and np.array_equal(second.x, start.x)
        second_cycle(target.x)
        assert second.t == pytest.approx(h) and not np.array_equal(second.x, start.x)


@pytest.mark.hostile
def test_the_linked_cycle_raises_the_plant_s_own_errors(setup):
    """A non-finite input is refused before the FMU sees it, a failed fmi2DoStep reported with its message."""
    scenario, discrete, bounds = setup
    spec, h = scenario.plant, scenario.control.sample_time
    start = spec.products[0]
    controller = FastMPC(discrete, *bounds, MPCSettings())
    with open_plant(spec, x0=start.x, u0=start.u) as plant:
        cycle = controller.link(plant, h)
        plant.link().u[0] = np.nan  # the last input, as a broken loop might leave it
        with pytest.raises(PlantStepError, match=f"input '{spec.input_names[0]}' = nan is not finite"):
            cycle(start.x)
        assert plant.t == 0.0
        plant.set_inputs(start.u)
        cycle(start.x)
        assert plant.t == pytest.approx(h)
        with pytest.raises(ValueError, match="code: expected one of"):
            plant.raise_link_failure(7, 0, start.u, h)
    if scenario.name.startswith("siso"):  # k < 0 makes the SISO FMU's integrator give up within the step
        failing = dataclasses.replace(spec, parameters={**spec.parameters, "k": -1.0e4})
        with open_plant(failing, x0=[1.0], u0=start.u) as plant:
            with pytest.raises(PlantStepError, match=r"fmi2DoStep returned Error at t = 0: .*integration failed"):
                FastMPC(discrete, *bounds, MPCSettings()).link(plant, h)(start.x)


def test_simplicial_models_are_located_in_python():
    """A non-separable toy system on a simplicial partition (pieces located by PWAModel)."""
    def f(z):
        x, u = z[:, 0], z[:, 1]
        return -x + u + 0.8 * x * u

    model = identify(f, [[0.0, 1.0], [0.0, 1.0]], 3, partition="simplicial", n_states=1)
    discrete = model.discretize(0.1)
    bounds = (np.array([[0.0, 1.0]]), np.array([[0.0, 1.0]]), np.array([0.2]))
    compiled, python = _pair(discrete, bounds, horizon=6, control_horizon=2)
    x, u = np.array([0.1]), np.array([0.1])
    for _ in range(15):
        step = compiled.control(x, u, np.array([0.7]))
        _same(step, python.control(x, u, np.array([0.7])), np.ones(1))
        u = step[0]
        x = discrete.step(x, u)
    assert abs(x[0] - 0.7) < 0.05


@pytest.mark.hostile
def test_a_missing_compiled_step_is_named_with_what_to_do(monkeypatch):
    monkeypatch.setattr(native, "_library", None)
    monkeypatch.setattr(native, "MODULE", "solvers.mpc._no_such_module")
    with pytest.raises(native.NativeBuildError, match=r"_no_such_module is not installed .* backend='piqp'"):
        native.load()


