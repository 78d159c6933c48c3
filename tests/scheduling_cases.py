"""Scheduling test cases shared by the scheduling test files: small problems and a full MILP started from a plan."""

import numpy as np

from solvers.scheduling import IntegratedMILP, ProductData, SchedulingProblem, TransitionGrid


def full_from_plan(problem, model, plan, settings):
    """The full MILP (43) and a start vector holding the decomposition's plan."""
    names = problem.product_names
    order = [names.index(n) for n in plan.sequence]
    production = np.zeros((len(names), problem.n_slots))
    for s, slot in enumerate(plan.slots):
        production[order[s], s] = slot.production_time
    full = IntegratedMILP(problem, model, settings)
    start = full.start_vector([(order[s], slot.x, slot.u, slot.end_index) for s, slot in enumerate(plan.slots)],
                              production)
    return full, start


def two_product_problem():
    products = (ProductData("P", np.array([0.0]), np.array([1.0]), production_rate=10.0, demand_rate=1.0, price=5.0),
                ProductData("R", np.array([1.0]), np.array([1.0]), production_rate=10.0, demand_rate=1.0, price=8.0))
    return SchedulingProblem(products=products, n_slots=2, state_names=("x",), input_names=("u",),
                             x_min=np.array([-1.0]), x_max=np.array([2.0]), u_min=np.array([0.0]),
                             u_max=np.array([2.0]), du_max=np.array([np.inf]), quality_margin=np.array([0.1]),
                             grid=TransitionGrid(0.1, 10, 1.0), cycle_time=10.0)
