"""The typed reports of a schedule (solvers/scheduling/report.py): economics and the solver's report,
checked against arithmetic written out here and through their JSON form."""

import json

import numpy as np
import pytest

from solvers.scheduling import (CycleEconomics, MILPSettings, PairReport, SolverReport,
                                sequence_schedule)
from solvers.scheduling.transitions import TransitionResult

from scheduling_cases import two_product_problem


def _table(problem, theta=1.0, bound=0.5):
    from solvers.scheduling import time_value

    mu = time_value(problem)
    return {(a, b): TransitionResult(a, b, "Optimal", np.zeros((11, 1)), np.zeros((10, 1)), 10, theta, 0.0, bound,
                                     mu * bound, 0.0, np.linspace(0.0, 1.0, 11)) for a, b in ((0, 1), (1, 0))}


def test_cycle_economics_per_cycle_and_without_a_product():
    economics = CycleEconomics(revenue=120.0, costs={"raw material": 20.0}, inventory=5.0, profit=95.0,
                               amounts={"P": 10.0, "start": 0.0}, demands={"P": 10.0, "start": 0.0}, cycle_time=4.0)
    assert economics.per_cycle == {"revenue": 480.0, "costs": {"raw material": 80.0}, "inventory": 20.0,
                                   "shortfall": 0.0,
                                   "profit": 380.0}
    trimmed = economics.without("start")
    assert trimmed.amounts == {"P": 10.0} and trimmed.demands == {"P": 10.0} and economics.amounts["start"] == 0.0
    assert json.loads(json.dumps(economics.to_dict()))["per_cycle"]["profit"] == 380.0


def test_a_sequencing_schedule_reports_its_solver_typed():
    """Two products, 1 h transitions (bound 0.5 h): the report names HiGHS, the method and the certified gap
    against the bound written out; its JSON form holds the same numbers."""
    problem = two_product_problem()
    schedule = sequence_schedule(problem, _table(problem), MILPSettings(mip_gap=0.0))
    report = schedule.solver
    assert isinstance(report, SolverReport) and report.name.startswith("HiGHS ")
    assert report.method == "sequencing MILP" and report.status == "Optimal" and not report.time_limited
    profit = (5 * 10 * 1 + 8 * 10 * (10 - 2 * 1.0 - 1)) / 10
    bound = (5 * 10 * 1 + 8 * 10 * (10 - 2 * 0.5 - 1)) / 10
    assert schedule.profit == pytest.approx(profit) and report.profit_bound == pytest.approx(bound)
    assert report.mip_gap == pytest.approx((bound - profit) / profit) and report.sequencing_gap <= 1e-9
    assert schedule.economics.revenue == pytest.approx((5 * 10 * 1 + 8 * 10 * 7) / 10)
    assert schedule.economics.amounts == pytest.approx({"P": 10.0, "R": 70.0})
    document = json.loads(json.dumps(schedule.to_dict()))
    assert document["solver"]["mip_gap"] == pytest.approx(report.mip_gap)
    assert document["solver"]["plant_check"] is None and document["economics"]["per_cycle"]["profit"] == pytest.approx(
        profit * 10)


def test_a_pair_report_is_json():
    pair = PairReport(source="A", target="B", status="Optimal", theta=0.4, theta_bound=0.3, input_cost=1.5,
                      solve_time=0.01)
    report = SolverReport(name="HiGHS", status="Optimal", method="decomposition", objective=1.0, solve_time=0.1,
                          model_size={}, time_limited=False, transitions=[pair])
    assert json.loads(json.dumps(report.to_dict()))["transitions"][0] == {
        "source": "A", "target": "B", "status": "Optimal", "theta": 0.4, "theta_bound": 0.3, "input_cost": 1.5,
        "solve_time": 0.01, "plant_check": None}
