"""HiGHS for the MILPs: a small MILP against SciPy's milp, a start vector, a relaxed row group, a refused run."""

import numpy as np
import pytest
from scipy.optimize import Bounds, LinearConstraint, milp

from solvers.scheduling import MILPSettings
from solvers.scheduling.highs import run_highs
from solvers.scheduling.linear import INF, LinearModel


def _knapsack():
    """max 5 a + 4 b + 3 c + 0.5 s, with 2 a + 3 b + c + s <= 5, a + b <= 1 (binaries a, b, c; s in [0, 1.5])."""
    lm = LinearModel()
    a, b, c = lm.binaries(3)
    s = lm.variables((), 0.0, 1.5)
    lm.row([a, b, c, s], [2.0, 3.0, 1.0, 1.0], -INF, 5.0, "capacity")
    lm.row([a, b], [1.0, 1.0], -INF, 1.0, "choice")
    cost = np.array([5.0, 4.0, 3.0, 0.5])
    return lm, cost


def test_a_small_milp_equals_scipy_s_milp():
    lm, cost = _knapsack()
    run = run_highs(lm, cost, MILPSettings(mip_gap=0.0))
    lower, upper = lm.bounds()
    A = lm.matrix().toarray()
    reference = milp(-cost, constraints=LinearConstraint(A, np.array(lm.row_lo), np.array(lm.row_hi)),
                     integrality=np.array(lm.integrality, dtype=int), bounds=Bounds(lower, upper))
    assert run.status == "Optimal" and reference.success
    assert run.objective == pytest.approx(-reference.fun, abs=1e-9)
    assert run.objective == pytest.approx(8.75)  # a, c and s = 1.5: 5 + 3 + 0.75
    np.testing.assert_allclose(run.values, reference.x, atol=1e-9)
    assert run.bound == pytest.approx(run.objective) and run.nodes >= 0


def test_a_start_is_taken_and_a_relaxed_group_is_solved_without_its_rows():
    lm, cost = _knapsack()
    started = run_highs(lm, cost, MILPSettings(mip_gap=0.0), start=np.array([1.0, 0.0, 1.0, 1.5]))
    assert started.objective == pytest.approx(8.75) and started.nodes <= 1  # the optimum given: nothing to search
    relaxed = run_highs(lm, cost, MILPSettings(mip_gap=0.0), relaxed_groups=("choice",))
    assert relaxed.objective == pytest.approx(9.0)  # a and b together: 5 + 4


def test_an_infeasible_milp_has_no_values():
    lm, cost = _knapsack()
    lm.row([0], [1.0], 2.0, INF, "impossible")  # a binary >= 2
    run = run_highs(lm, cost, MILPSettings())
    assert run.status == "Infeasible" and run.values is None and run.objective is None


def test_highs_thread_pool_conflict_is_reported_not_swallowed(tmp_path):
    """HiGHS keeps one thread pool per process: a second solve with other threads fails with a message."""
    script = tmp_path / "threads.py"
    script.write_text(
        "import dataclasses\n"
        "from orchestrator.pipeline.identification import identify_plant\n"
        "from orchestrator.pipeline.planning import milp_settings, plan_cycle\n"
        "from orchestrator.config.scenario import load_scenario\n"
        "from plant_models import open_plant\n"
        "from solvers.errors import SolverFailure\n"
        "scenario = load_scenario('mimo_paper')\n"
        "with open_plant(scenario.plant) as plant:\n"
        "    model = identify_plant(scenario, plant).model\n"
        "plan_cycle(scenario, model, settings=dataclasses.replace(milp_settings(scenario), threads=2))\n"
        "try:\n"
        "    plan_cycle(scenario, model, settings=dataclasses.replace(milp_settings(scenario), threads=1))\n"
        "except SolverFailure as error:\n"
        "    print('FAILED:', error)\n")
    import subprocess
    import sys
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "FAILED: HiGHS refused to run" in result.stdout and "threads" in result.stdout


