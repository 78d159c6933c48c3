"""The economics of a planned cycle (paper eqs. 39-42 and Table 6's inventory term): :func:`cycle_economics`."""

from __future__ import annotations

import numpy as np

from .problem import SchedulingProblem
from .report import CycleEconomics
from .schedule import SlotPlan

__all__ = ["cycle_economics"]


def cycle_economics(problem: SchedulingProblem, plans: list[SlotPlan], T: float) -> CycleEconomics:
    """Revenue, costs by category, inventory and profit per hour of cycle (and per cycle) of a plan.

    Transition input costs integrate the planned inputs over the transition (eq. 42), or use
    the measured integral of a plant-checked transition (``SlotPlan.transition_use``);
    production costs use the product's steady input; inventory is
    sum_p c_p (G_p - W_p / T_c) Theta_p / 2 evaluated exactly; a demand D_p = d_p T_c the plan does not
    make costs its shortfall price per unit missing.
    """
    products = {q.name: q for q in problem.products}
    prices = problem.input_price_vector
    revenue = 0.0
    costs: dict[str, float] = {}
    inventory = shortfall = 0.0
    produced = {name: 0.0 for name in products}
    for plan in plans:
        q = products[plan.product]
        produced[plan.product] += plan.production_time
        if plan.transition_use is not None:
            transition_use = plan.transition_use
        else:
            h = np.diff(plan.grid_times)[: plan.end_index]
            transition_use = (plan.u[: plan.end_index] * h[:, None]).sum(axis=0)
        for i, name in enumerate(problem.input_names):
            if prices[i] > 0:
                label = problem.input_prices[name].label
                spent = prices[i] * (transition_use[i] + q.u_ss[i] * plan.production_time)
                costs[label] = costs.get(label, 0.0) + spent
    for name, theta in produced.items():
        q = products[name]
        revenue += q.price * q.production_rate * theta
        amount = q.production_rate * theta
        inventory += q.inventory_cost * (q.production_rate - amount / T) * theta / 2
        missing = q.demand_rate * T - amount
        if missing > 1e-6 * q.demand_rate * T:  # beyond the solver's tolerance on the demand rows
            shortfall += q.shortfall_cost * missing / T
    per_hour = {label: value / T for label, value in costs.items()}
    profit = (revenue - sum(costs.values())) / T - inventory - shortfall
    return CycleEconomics(revenue=revenue / T, costs=per_hour, inventory=inventory, profit=profit, cycle_time=T,
                          shortfall=shortfall,
                          amounts={name: products[name].production_rate * theta for name, theta in produced.items()},
                          demands={name: q.demand_rate * T for name, q in products.items()})
