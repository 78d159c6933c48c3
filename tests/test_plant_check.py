"""The plant check (orchestrator.pipeline.plant_check): plans measured on the FMU before they are accepted."""

import dataclasses

import numpy as np
import pytest

from orchestrator import load_scenario
from orchestrator.pipeline import Pipeline
from orchestrator.pipeline.identification import identify_plant
from orchestrator.pipeline.plant_check import plant_check
from orchestrator.pipeline.planning import milp_settings, plan_cycle, scheduling_problem
from orchestrator.loops.run import run_cycles
from orchestrator.pipeline.controllers import inner_controller
from plant_models import open_plant
from solvers.errors import SolverFailure
from solvers.scheduling import ProductData, realizable_schedule
from solvers.scheduling.schedule import rate_limited, transition_reference
from solvers.scheduling.transitions import TransitionMeasurement, TransitionResult


@pytest.fixture(scope="module")
def mimo():
    scenario = load_scenario("mimo_paper")
    with open_plant(scenario.plant) as plant:
        model = identify_plant(scenario, plant).model
    with plant_check(scenario, model) as check:
        accepted = plan_cycle(scenario, model, check=check)
    return scenario, model, accepted


def test_measured_transitions_replace_the_models(mimo):
    scenario, _, accepted = mimo
    h = scenario.control.sample_time
    checks = {pair: t.check for pair, t in accepted.transitions.items()}
    assert all(c is not None and c.reached for c in checks.values())
    for result in accepted.transitions.values():  # measured on the control grid, bounds are the measured values
        assert result.transition_time / h == pytest.approx(round(result.transition_time / h), abs=1e-9)
        assert result.time_bound == result.transition_time
    # the model's transitions are faster than the plant's somewhere (the issue: B -> A in one step)
    assert any(c.measured_h > c.planned_h + h / 2 for c in checks.values())
    report = accepted.solver.plant_check
    assert report.confirmed and report.rounds >= 1 and report.check_time_s > 0
    for slot in accepted.slots:
        assert slot.transition_time == accepted.transitions[(accepted.slots[accepted.slots.index(slot) - 1].product,
                                                              slot.product)].transition_time


def test_the_run_makes_every_planned_hour_on_spec(mimo):
    """An independent path (the run's loop, not the check's replay): no production step off spec."""
    scenario, model, accepted = mimo
    with open_plant(scenario.plant) as plant:
        result = run_cycles(scenario, plant, model, inner_controller("fast", scenario, model), accepted,
                            scheduling_problem(scenario, model), milp_settings(scenario))
    for slot in result.realized.slots:
        assert slot.off_spec == 0.0, slot
    h = scenario.control.sample_time
    planned = {s.product: s.start + s.transition_time for s in accepted.slots}
    for slot in result.realized.slots:  # in band at the end of the first planned production step
        assert slot.first_in_band_h <= planned[slot.product] + h + 1e-9


def test_references_keep_the_move_bound(mimo):
    scenario, _, accepted = mimo
    refs = accepted.references(scenario.control.sample_time)
    moves = np.abs(np.diff(refs.u_ref, axis=0))
    assert np.all(moves <= scenario.plant.du_max * (1 + 1e-9))
    siso = load_scenario("siso_paper")
    h = siso.control.sample_time
    grid = np.concatenate([[0.0], np.cumsum(h * 1.5 ** np.arange(8))])  # geometric steps as on the MILP's grid
    u = np.array([[0.0], [200.0], [500.0], [950.0], [1600.0], [2000.0], [2400.0], [2600.0]])
    _, u_ref = transition_reference(grid, np.zeros((9, 1)), u, 8, [0.5], [2500.0], np.arange(200) * h, h)
    # within the grid: moves no larger than the MILP's bound scaled by the step (eq. 26 on the geometric grid)
    assert np.max(np.abs(np.diff(u_ref[: int(grid[-1] / h)], axis=0))) <= 200.0 + 1e-9
    assert np.max(np.abs(np.diff(rate_limited(u_ref, [200.0]), axis=0))) <= 200.0 + 1e-9


def test_a_transition_the_plant_cannot_complete_is_named():
    """C_R = 0.8 needs Q = 25,600 L/h at steady state, beyond the 3000 L/h bound: never reached."""
    scenario = load_scenario("siso_paper")
    with open_plant(scenario.plant) as plant:
        model = identify_plant(scenario, plant).model
    problem = scheduling_problem(scenario, model)
    a = problem.products[0]
    x = ProductData("X", np.array([0.8]), np.array([3000.0]), production_rate=1.0, demand_rate=1.0, price=1.0)
    problem = dataclasses.replace(problem, products=(a, x), n_slots=2, first_product="A")
    h = scenario.control.sample_time
    grid = np.arange(11) * h

    def planned(prev, nxt, start, end):
        states = np.linspace(start, end, 11)[:, None]
        return TransitionResult(prev, nxt, "Optimal", states, np.full((10, 1), 3000.0 if nxt else 10.0), 10, 10 * h,
                                0.0, 10 * h, 0.0, 0.0, grid)

    table = {(0, 1): planned(0, 1, a.x_ss[0], 0.8), (1, 0): planned(1, 0, 0.8, a.x_ss[0])}
    with plant_check(scenario, model) as check:
        failed = check.transition(problem, table[(0, 1)])
        assert failed.x is None and not failed.check.reached and np.isinf(failed.transition_time)
        assert failed.check.excess[0] > 0.2  # the plant stays near C_R 0.52 at full flow
        schedule = plan_cycle(scenario, model, check=None)
        with pytest.raises(SolverFailure, match=r"A -> X not in its band within .* h \(still \[0\.\d+\] outside\)"):
            realizable_schedule(problem, table, milp_settings(scenario), check, schedule)


class _SlowerEveryReplay:
    """A TransitionCheck whose replay always finds the plan's first transition one step late.

    It tests the round limit of the fixed point (solvers.scheduling.realizable_schedule), not a
    plant: every time it reports comes from the table it is given.
    """

    rounds = 3

    def __init__(self, h):
        self.h = h

    def transition(self, problem, result):
        check = TransitionMeasurement(planned_h=result.transition_time, reached=True, measured_h=result.transition_time)
        return dataclasses.replace(result, check=check)

    def cycle(self, problem, schedule, table):
        names = problem.product_names
        pair = (names.index(schedule.slots[-1].product), names.index(schedule.slots[0].product))
        late = table[pair]
        theta = late.transition_time + self.h
        return {pair: dataclasses.replace(late, transition_time=theta, time_bound=theta,
                                          check=dataclasses.replace(late.check, measured_h=theta))}


def test_an_unconfirmed_plan_is_returned_with_what_is_still_late(mimo):
    scenario, model, _ = mimo
    problem = scheduling_problem(scenario, model)
    from solvers.scheduling import plan_transitions

    settings = milp_settings(scenario)
    table = plan_transitions(problem, model, settings)
    unchecked = plan_cycle(scenario, model)
    schedule, final = realizable_schedule(problem, table, settings, _SlowerEveryReplay(0.02), unchecked)
    report = schedule.solver.plant_check
    assert report.rounds == 3 and not report.confirmed
    assert report.still_late and " -> " in report.still_late[0] and "measured" in report.still_late[0]
    assert len(report.history) == 3 and report.planned_profit == unchecked.profit


def test_the_cycle_replay_finds_the_models_too_fast_transitions(mimo):
    """The model's unchecked plan replayed: its slots into B start production before the plant is in band."""
    scenario, model, _ = mimo
    problem = scheduling_problem(scenario, model)
    unchecked = plan_cycle(scenario, model)
    names = problem.product_names
    table = {(names.index(a), names.index(b)): t for (a, b), t in unchecked.transitions.items()}
    with plant_check(scenario, model) as check:
        late = check.cycle(problem, unchecked, table)
    assert late, "the replay found no late slot"
    h = scenario.control.sample_time
    for (a, b), corrected in late.items():
        assert corrected.transition_time > table[(a, b)].transition_time + h / 2
        assert corrected.check.reached and corrected.check.planned_h == table[(a, b)].transition_time


def test_production_windows_end_with_the_slot(mimo):
    from orchestrator.loops.reference import PlanReference

    scenario, _, accepted = mimo
    h = scenario.control.sample_time
    reference = PlanReference(accepted, 0, h, [p.name for p in scenario.plant.products])
    first_slot_end = round((accepted.slots[0].start + accepted.slots[0].transition_time
                            + accepted.slots[0].production_time) / h)
    j, window = reference.at(first_slot_end - 5, 20)
    assert reference.producing[j] and len(window) == 5  # up to the next slot's first point, not 20 steps
    np.testing.assert_allclose(window, np.tile(accepted.x_ss[accepted.slots[0].product], (5, 1)))
    j, window = reference.at(1, 20)  # in a transition the preview runs on
    assert not reference.producing[j] and len(window) == 20


def test_references_are_held_to_the_move_bound_at_the_transition_end():
    """A planned transition ending 900 L/h below its target's steady input: the reference ramps there."""
    from solvers.scheduling import Schedule, SlotPlan

    h = 0.02
    grid = np.arange(6) * h
    slot = SlotPlan("E", 0.0, 5 * h, 1.0, 1.0, grid, np.linspace(0.2, 0.49, 6)[:, None],
                    np.array([[200.0], [400.0], [600.0], [800.0], [1000.0]]), 5)
    kwargs = dict(products=["E"], state_names=["C_R"], input_names=["Q"], slots=[slot], cycle_time=1.0 + 5 * h,
                  economics={}, solver={}, x_ss={"E": np.array([0.5])}, u_ss={"E": np.array([1900.0])})
    raw = Schedule(**kwargs).references(h).u_ref
    held = Schedule(**kwargs, du_max=np.array([200.0])).references(h).u_ref
    assert np.max(np.abs(np.diff(raw[:, 0]))) == pytest.approx(900.0)
    assert np.max(np.abs(np.diff(held[:, 0]))) <= 200.0 + 1e-9 and held[-1, 0] == 1900.0


def test_a_delivery_replan_after_a_pulse_delivers_what_it_promised(tmp_path):
    """mimo_paper, +11.15 K on d_T_l at 0.78 h, default policy: the delivery trigger re-plans at 0.80 h while C is
    short.  Its plant check now replays the re-plan from the measured state with the run's controller as it will go
    on (its pending d_hat: the pulse in it), so the transition back into C is measured as the run takes it, and
    every product is made to at least 99.5 % of its demand, judged from the recording (before: C 99.34 %, its
    re-plan confirmed by a replay whose controller had forgotten the pulse)."""
    import subprocess
    import sys

    from viz.inspect import read_recording, realized_from_recording

    path = tmp_path / "pulse.toml"
    path.write_text('[scenario]\nname = "pulse"\nbase = "mimo_paper"\n\n[[disturbances]]\ninput = "d_T_l"\n'
                    'time = 0.78\nsize = 11.15\nkind = "pulse"\n')
    done = subprocess.run([sys.executable, "-m", "orchestrator", "run", path, "--save", tmp_path / "pulse.rrd",
                           "--json", tmp_path / "pulse.json"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    import json

    run = json.loads((tmp_path / "pulse.json").read_text())
    assert [r["cause"].split(":")[0] for r in run["reschedules"]] == ["delivery"]
    assert run["reschedules"][0]["plant_check"]["confirmed"]
    realized = realized_from_recording(read_recording(tmp_path / "pulse.rrd"))
    shares = {n: p.delivered for n, p in realized.cycles[0].products.items()}
    assert min(shares.values()) >= 0.995, shares


def test_with_instruments_the_replay_is_the_estimated_loop_the_run_will_be():
    """mimo_analyzer: the check replays the nominal plan through instruments and a filter of its own, seeded as the
    run's, so the checked trajectory (the deviation reference) is what the undisturbed run's loop sees, step for
    step, and not the plant's true state."""
    scenario = load_scenario("mimo_analyzer")
    pipeline = Pipeline(scenario)
    with pipeline.open_plant() as plant:
        model = pipeline.identify(plant)
        with plant_check(scenario, model, "fast") as check:
            assert check.observer is not None and check.observer is not pipeline.observer()
            nominal = pipeline.plan(check=check)
            result = pipeline.run(plant, nominal, check=check)
    assert not result.reschedules and len(nominal.checked_x) == len(result.x_hat)
    np.testing.assert_array_equal(nominal.checked_x, result.x_hat)
    assert np.abs(nominal.checked_x - result.x).max() > 0.1  # the estimate, not the plant's state
