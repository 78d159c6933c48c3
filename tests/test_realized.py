"""Realized accounting (solvers.scheduling.realized): hand-counted cases and the plan's own books."""

import json

import numpy as np
import pytest

from solvers.scheduling import (InputPrice, PlanEconomics, ProductData, SchedulingProblem, TransitionGrid,
                                cycle_economics, in_band, realized_accounting)
from solvers.scheduling.schedule import SlotPlan


def _problem(cycle_time=1.0, inventory=(0.0, 0.0)):
    products = (ProductData("A", np.array([1.0]), np.array([10.0]), production_rate=5.0, demand_rate=2.0, price=3.0,
                            inventory_cost=inventory[0]),
                ProductData("B", np.array([2.0]), np.array([20.0]), production_rate=4.0, demand_rate=1.0, price=7.0,
                            inventory_cost=inventory[1]))
    return SchedulingProblem(products=products, n_slots=2, state_names=("c",), input_names=("q",),
                             x_min=np.array([0.0]), x_max=np.array([3.0]), u_min=np.array([0.0]),
                             u_max=np.array([30.0]), du_max=np.array([100.0]), quality_margin=np.array([0.1]),
                             grid=TransitionGrid(0.1, 2, 0.2), cycle_time=cycle_time,
                             input_prices={"q": InputPrice(0.5, "raw material")})


def test_hand_counted_cycle():
    """Ten steps of 0.1 h: A's slot (2 transition steps, 3 production steps of which 1 out of band), then B's."""
    economics = PlanEconomics.from_problem(_problem())
    x = np.array([0.5, 0.95, 1.05, 1.2, 1.0, 1.5, 1.95, 2.0, 2.05, 2.3])[:, None]
    product = np.array([0] * 5 + [1] * 5)
    producing = np.array([False, False, True, True, True, False, True, True, True, True])
    u = np.full((10, 1), 10.0)
    result = realized_accounting(economics, 0.1, x, u, product, producing)
    a, b = result.cycles[0].products["A"], result.cycles[0].products["B"]
    # A: in band at steps 1, 2, 4 (step 1 is a transition step that ended in band: counted)
    assert a.on_spec == pytest.approx(3 * 0.1 * 5.0) and a.off_spec == pytest.approx(1 * 0.1 * 5.0)
    assert a.hours_in_band == pytest.approx(0.3) and a.hours_producing == pytest.approx(0.3)
    # B: in band at steps 6, 7, 8; step 9 (production) is off spec
    assert b.on_spec == pytest.approx(3 * 0.1 * 4.0) and b.off_spec == pytest.approx(0.1 * 4.0)
    assert a.undelivered == pytest.approx(2.0 - 1.5) and b.undelivered == 0.0
    assert b.delivered == 1.0 and a.delivered == pytest.approx(0.75)
    cycle = result.cycles[0]
    assert cycle.revenue == pytest.approx(3.0 * 1.5 + 7.0 * 1.2)
    assert cycle.costs == {"raw material": pytest.approx(0.5 * 10.0 * 1.0)}
    assert cycle.shortfall == pytest.approx(3.0 * 0.5) and a.shortfall_cost == pytest.approx(3.0 * 0.5)  # at A's price
    assert cycle.profit == pytest.approx(3.0 * 1.5 + 7.0 * 1.2 - 5.0 - 3.0 * 0.5)
    assert result.worst_delivery == pytest.approx(0.75)
    slots = result.slots
    assert [s.product for s in slots] == ["A", "B"]
    assert slots[0].first_in_band_h == pytest.approx(0.2) and slots[1].start_h == pytest.approx(0.5)
    document = json.loads(json.dumps(result.to_dict()))  # the JSON form: the same figures, per-cycle totals added
    assert document["cycles"][0]["products"]["A"]["on_spec"] == pytest.approx(a.on_spec)
    assert document["cycles"][0]["per_cycle"]["profit"] == pytest.approx(cycle.profit * cycle.hours)
    assert document["slots"][1]["product"] == "B" and document["worst_delivery"] == pytest.approx(0.75)


def test_the_plans_own_trajectory_reproduces_its_books():
    """States at the steady state while producing, far outside every band in transitions: the plan's economics."""
    problem = _problem(cycle_time=2.0, inventory=(1.5, 0.8))
    h = 0.1
    plans = [SlotPlan("A", 0.0, 0.2, 0.6, 3.0, np.array([0.0, 0.1, 0.2]), np.array([[2.0], [1.5], [1.0]]),
                      np.array([[20.0], [10.0]]), 2),
             SlotPlan("B", 0.8, 0.3, 0.9, 3.6, np.array([0.0, 0.1, 0.3]), np.array([[1.0], [1.5], [2.0]]),
                      np.array([[10.0], [20.0]]), 2)]
    plan = cycle_economics(problem, plans, 2.0)
    product, producing, u, x = [], [], [], []
    for slot, index in zip(plans, (0, 1)):
        q = problem.products[index]
        for k in range(round(slot.transition_time / h)):
            t = k * h
            step = np.searchsorted(slot.grid_times, t, side="right") - 1
            product.append(index), producing.append(False), u.append(slot.u[step]), x.append([10.0])
        for _ in range(round(slot.production_time / h)):
            product.append(index), producing.append(True), u.append(q.u_ss), x.append(q.x_ss)
    realized = realized_accounting(PlanEconomics.from_problem(problem), h, np.array(x), np.array(u), product, producing)
    cycle = realized.cycles[0]
    for key in ("revenue", "inventory", "profit"):
        assert getattr(cycle, key) == pytest.approx(getattr(plan, key), rel=1e-9), key
    assert cycle.costs["raw material"] == pytest.approx(plan.costs["raw material"], rel=1e-9)
    for name in ("A", "B"):
        assert cycle.products[name].on_spec == pytest.approx(plan.amounts[name])
        assert cycle.products[name].off_spec == 0.0


def test_cycles_are_accounted_apart_and_the_document_round_trips():
    economics = PlanEconomics.from_problem(_problem(cycle_time=0.3))
    again = PlanEconomics.from_dict(economics.to_dict())
    assert again.products == economics.products and np.array_equal(again.x_ss, economics.x_ss)
    x = np.array([[1.0], [1.0], [1.0], [5.0], [2.0], [2.0]])
    result = realized_accounting(again, 0.1, x, np.zeros((6, 1)), [0, 0, 0, 0, 1, 1], [True] * 6,
                                 cycle=[0, 0, 0, 1, 1, 1])
    first, second = result.cycles
    assert first.products["A"].on_spec == pytest.approx(1.5) and first.products["B"].on_spec == 0.0
    assert second.products["A"].off_spec == pytest.approx(0.5)
    assert second.products["B"].on_spec == pytest.approx(0.8)
    assert in_band(again, np.array([[1.09], [1.11]]), np.array([0, 0])).tolist() == [True, False]


@pytest.mark.parametrize("edit, field", [
    (lambda d: d.pop("price"), "price: missing"),
    (lambda d: d.update(price=[1.0]), "price: expected 2 values"),
    (lambda d: d.update(format="other"), "format: expected 'plan-economics/1'"),
    (lambda d: d.update(x_ss=[[1.0, 2.0]]), "x_ss: expected shape (2, 1)"),
])
@pytest.mark.hostile
def test_bad_economics_document_names_the_field(edit, field):
    data = PlanEconomics.from_problem(_problem()).to_dict()
    edit(data)
    with pytest.raises(ValueError, match=field.replace("(", r"\(").replace(")", r"\)")):
        PlanEconomics.from_dict(data)


def test_undelivered_demand_costs_its_shortfall_price_and_older_recordings_read_at_the_price():
    """Two products, one short by 4 units: shortfall = s_p x 4 / T_c in the profit; without shortfall_price in
    the document (recordings before it), s_p is the price."""
    economics = PlanEconomics(products=("A", "B"), x_ss=np.array([[0.0], [1.0]]), quality_margin=np.array([0.1]),
                              production_rate=np.array([10.0, 10.0]), price=np.array([2.0, 3.0]),
                              demand_rate=np.array([10.0, 5.0]), inventory_cost=np.zeros(2), input_price=np.zeros(1),
                              input_label=("",), cycle_time=1.0, state_names=("x",), input_names=("u",),
                              shortfall_price=np.array([7.0, 0.0]))
    # 0.6 h in A's band (6 of its demand 10), then 0.4 h in B's (4 of 5: B short by 1, priced 0)
    x = np.r_[np.zeros(60), np.ones(40)][:, None]
    product = np.r_[np.zeros(60, int), np.ones(40, int)]
    realized = realized_accounting(economics, 0.01, x, np.zeros((100, 1)), product, np.ones(100, bool))
    cycle = realized.cycles[0]
    assert cycle.products["A"].undelivered == pytest.approx(4.0)
    assert cycle.products["A"].shortfall_cost == pytest.approx(28.0)
    assert cycle.shortfall == pytest.approx(28.0)
    assert cycle.profit == pytest.approx(cycle.revenue - 28.0)
    document = economics.to_dict()
    assert PlanEconomics.from_dict(document).shortfall_price.tolist() == [7.0, 0.0]
    del document["shortfall_price"]
    assert PlanEconomics.from_dict(document).shortfall_price.tolist() == [2.0, 3.0]
