"""A plan on the run's step grid (PlanReference): the production still to come per product, and the window the
MPC tracks (cut at the slot's end while producing)."""

import numpy as np

from orchestrator.loops.reference import PlanReference
from solvers.scheduling import Schedule, SlotPlan

H = 0.1


def _slot(product, start, transition, production, x_from, x_to):
    grid = np.array([0.0, transition / 2, transition])
    x = np.array([[x_from], [(x_from + x_to) / 2], [x_to]])
    return SlotPlan(product=product, start=start, transition_time=transition, production_time=production,
                    amount=production, grid_times=grid, x=x, u=np.array([[x_to], [x_to]]), end_index=2)


def _reference(first: int = 0) -> PlanReference:
    """A then B in a 1 h cycle: A from 0 h (0.1 h of transition, then producing), B from 0.5 h (0.2 h)."""
    schedule = Schedule(products=["A", "B"], state_names=["x"], input_names=["u"],
                        slots=[_slot("A", 0.0, 0.1, 0.4, 2.0, 1.0), _slot("B", 0.5, 0.2, 0.3, 1.0, 2.0)],
                        cycle_time=1.0, economics=None, solver=None, x_ss={"A": np.array([1.0]), "B": np.array([2.0])},
                        u_ss={"A": np.array([1.0]), "B": np.array([2.0])})
    return PlanReference(schedule, first, H, ["A", "B"])


def test_the_production_after_a_step_counts_each_product_s_producing_steps_to_come():
    """Steps 1-4 make A and 7-9 make B: after step 0, 4 and 3; after step 4, none of A."""
    reference = _reference()
    assert reference.producing.tolist() == [False, True, True, True, True, False, False, True, True, True]
    np.testing.assert_array_equal(reference.production_after(0), [4, 3])
    np.testing.assert_array_equal(reference.production_after(4), [0, 3])
    np.testing.assert_array_equal(reference.production_after(9), [0, 0])


def test_the_window_stops_at_the_slot_s_end_while_producing_and_runs_on_in_a_transition():
    reference = _reference(first=10)
    j, window = reference.at(12, horizon=5)  # plan step 2, producing A: steps 3 to 5 (the slot ends at step 5)
    assert j == 2
    np.testing.assert_array_equal(window, reference.x_ref[3:6])
    j, window = reference.at(15, horizon=5)  # B's transition: the whole horizon, to the plan's end
    np.testing.assert_array_equal(window, reference.x_ref[6:10])
    j, window = reference.at(30, horizon=5)  # past the plan: its last step, held
    assert j == 9 and window.shape == (1, 1)
