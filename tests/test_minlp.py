"""The original MINLP comparator: the FMU's f in CasADi, the MINLP against the MILP and against scipy."""

import json
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from orchestrator.pipeline.identification import identify_plant
from orchestrator.pipeline.planning import plan_cycle, plan_cycle_original, scheduling_problem
from orchestrator.config.scenario import load_scenario
from plant_models import open_plant
from plant_models.casadi_dynamics import casadi_dynamics
from plant_models.spec import builtin_spec, load_spec
from solvers.errors import SolverInputError
from solvers.scheduling import IntegratedMINLP, MINLPSettings
from solvers.scheduling.progress import BonminProgress


@pytest.mark.parametrize("spec", [builtin_spec("siso_cstr"), builtin_spec("mimo_cstr"),
                                  load_spec("scenarios/plants/mimo_k26.toml")], ids=["siso", "mimo", "mimo_k26"])
def test_casadi_dynamics_equal_the_fmu_through_fmpy(spec):
    f, opened = casadi_dynamics(spec)
    try:
        rng = np.random.default_rng(1)
        x = spec.x_min + rng.random((6, len(spec.x_min))) * (spec.x_max - spec.x_min)
        u = spec.u_min + rng.random((6, len(spec.u_min))) * (spec.u_max - spec.u_min)
        got = np.array([np.asarray(f(a, b)).ravel() for a, b in zip(x, u)])
        jacobian = f.jacobian()(x[0], u[0], 0)
    finally:
        opened.tempdir.cleanup()
    with open_plant(spec) as plant:
        expected = plant.derivatives(x, u)
        step = 1e-4 * (spec.x_max - spec.x_min)
        column = (plant.derivatives(x[0] + np.eye(len(step))[0] * step, u[0])
                  - plant.derivatives(x[0] - np.eye(len(step))[0] * step, u[0])) / (2 * step[0])
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(jacobian[0])[:, 0], column, rtol=1e-5, atol=1e-8)


@pytest.fixture(scope="module")
def mimo():
    scenario = load_scenario("mimo_paper")
    with open_plant(scenario.plant) as plant:
        model = identify_plant(scenario, plant).model
    return scenario, model


@pytest.fixture(scope="module")
def mimo_progress():
    return []


@pytest.fixture(scope="module")
def mimo_original(mimo, mimo_progress):
    scenario, model = mimo
    return plan_cycle_original(scenario, model, progress=mimo_progress.append)


def test_minlp_reports_progress_while_bonmin_works(mimo_original, mimo_progress):
    assert mimo_progress and all(isinstance(p, BonminProgress) for p in mimo_progress)
    times = [p.time for p in mimo_progress]
    assert times == sorted(times) and times[-1] <= mimo_original.solver.wall_time + 1.0


def test_mimo_minlp_agrees_with_the_milp(mimo, mimo_original):
    scenario, model = mimo
    milp = plan_cycle(scenario, model)
    assert mimo_original.solver.method == "original MINLP"
    assert sorted(mimo_original.sequence) == ["A", "B", "C"]
    assert mimo_original.cycle_time == pytest.approx(10.0)
    demands = mimo_original.economics.demands
    for name, amount in mimo_original.economics.amounts.items():
        assert amount >= demands[name] * (1 - 1e-6)
    # the same data on two models: the MINLP (exact f, free transition times) is no worse, and close
    assert mimo_original.profit == pytest.approx(milp.profit, rel=0.02)
    assert mimo_original.profit >= milp.profit * (1 - 1e-3)


def test_mimo_minlp_transitions_hold_on_scipy(mimo, mimo_original):
    """Each planned transition, integrated by scipy's Radau on the FMU's f, ends in the product's band."""
    scenario, _ = mimo
    margin = scenario.scheduling.quality_margin[scenario.plant.products[0].name]  # every product's: the paper's form
    with open_plant(scenario.plant) as plant:
        previous = mimo_original.slots[-1].product
        for slot in mimo_original.slots:
            x = mimo_original.x_ss[previous].astype(float)
            for k in range(slot.end_index):
                t0, t1 = slot.grid_times[k], slot.grid_times[k + 1]
                u = slot.u[k]
                x = solve_ivp(lambda t, z, u=u: plant.derivatives(z, u), (t0, t1), x, method="Radau", rtol=1e-10,
                              atol=1e-10).y[:, -1]
            excess = np.abs(x - mimo_original.x_ss[slot.product]) - margin
            assert np.all(excess <= 0.02 * margin), (slot.product, x)
            assert slot.transition_time >= scenario.control.sample_time - 1e-9
            previous = slot.product


@pytest.mark.hostile
def test_bad_inputs_name_the_field(mimo):
    scenario, model = mimo
    problem = scheduling_problem(scenario, model)
    x, u = ca.MX.sym("x", 3), ca.MX.sym("u", 2)
    with pytest.raises(SolverInputError, match="rhs: expected f"):
        IntegratedMINLP(problem, ca.Function("f", [x, u], [x]))
    for field, value in (("elements", 0), ("degree", 0), ("time_limit", -1.0), ("mip_gap", 1.5), ("algorithm", "X")):
        with pytest.raises(SolverInputError, match=field):
            MINLPSettings(**{field: value}).check()


def test_cli_schedule_original_writes_json(tmp_path):
    out = tmp_path / "original.json"
    result = subprocess.run([sys.executable, "-m", "orchestrator", "schedule", "mimo_paper", "--original", "--json",
                             str(out)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "original MINLP" in result.stdout and "plan replayed open loop" in result.stdout
    data = json.loads(out.read_text())
    assert data["solver"]["method"] == "original MINLP" and len(data["references"]["t"]) == 500


def test_minlp_started_from_the_milp_plan(mimo):
    scenario, model = mimo
    milp = plan_cycle(scenario, model)
    rhs, opened = casadi_dynamics(scenario.plant)
    try:
        minlp = IntegratedMINLP(scheduling_problem(scenario, model), rhs, MINLPSettings(time_limit=120))
        minlp.start_from(milp)
        started = minlp.solve()
    finally:
        opened.tempdir.cleanup()
    assert started.sequence == milp.sequence
    assert started.profit >= milp.profit * (1 - 1e-3)


def test_reproduce_rows_compare_the_milp_with_the_minlp(mimo, mimo_original):
    from studies.reproduce import comparison_rows

    scenario, model = mimo
    milp = plan_cycle(scenario, model)
    rows = {r["quantity"]: r for r in comparison_rows(milp, mimo_original, None)}
    below = rows["MILP profit below the MINLP's (relative)"]["project"]
    assert below == pytest.approx((mimo_original.profit - milp.profit) / mimo_original.profit) and 0 <= below < 0.02
    assert rows["MINLP: sequence"]["project"] == "-".join(mimo_original.sequence)
    assert rows["MINLP time over MILP time"]["project"] > 1
