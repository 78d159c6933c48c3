"""The cycle's economics (eqs. 39-42, Table 6's inventory term), written out."""

import numpy as np
import pytest

from orchestrator.config.scenario import load_scenario
from solvers.scheduling import (ProductData, SchedulingProblem, TransitionGrid, cycle_economics)


def test_cycle_economics_matches_table_6_arithmetic():
    """With Table 6's own times the economics reproduce its revenue and inventory (docs/scheduling.md)."""
    scenario = load_scenario("mimo_paper")
    spec = scenario.plant
    data = tuple(ProductData(p.name, p.x, p.u, production_rate=scenario.products[p.name].production_rate,
                             demand_rate=scenario.products[p.name].demand_rate, price=scenario.products[p.name].price,
                             inventory_cost=scenario.products[p.name].inventory_cost) for p in spec.products)
    problem = SchedulingProblem(products=data, n_slots=3, state_names=tuple(spec.state_names),
                                input_names=tuple(spec.input_names), x_min=spec.x_min, x_max=spec.x_max,
                                u_min=spec.u_min,
                                u_max=spec.u_max, du_max=spec.du_max, quality_margin=np.array([0.05, 2.0]),
                                grid=TransitionGrid(0.02, 1, 0.02), cycle_time=10.0)
    from solvers.scheduling import SlotPlan
    plans = [SlotPlan(name, 0.0, 0.0, theta, 0.0, np.array([0.0, 0.02]), np.zeros((2, 2)), np.zeros((1, 2)), 0)
             for name, theta in (("C", 1.15), ("A", 0.60), ("B", 7.93))]
    econ = cycle_economics(problem, plans, 10.0)
    assert econ.revenue == pytest.approx(29211.73, rel=2e-3)
    assert econ.inventory == pytest.approx(3513.85, rel=2e-3)


