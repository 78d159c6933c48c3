"""The closed-loop engine on the SISO FMU: the driver's protocol, the record, stopping, disturbances, both paths."""

import signal
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

from common import Event

from orchestrator import load_scenario
from orchestrator.config.scenario import Disturbance
from orchestrator.loops.engine import ClosedLoop, StepLog
from orchestrator.pipeline.identification import identify_plant
from plant_models import PlantModelError, open_plant
from solvers.mpc import FastMPC, MPCSettings


@dataclass
class _Columns:
    x: np.ndarray


class Target:
    """A fixed target; stops after `stop_after` steps; keeps every record's copy and the references asked for."""

    def __init__(self, x_ref, u_ref, stop_after=None, fail_at=None):
        self.x_ref, self.u_ref, self.stop_after, self.fail_at = x_ref, u_ref, stop_after, fail_at
        self.started, self.records = [], []

    def start(self, k, loop):
        self.started.append((k, loop.k))
        if k == self.fail_at:
            raise KeyboardInterrupt
        return self.x_ref, self.u_ref

    def x_ref_at(self, steps):
        return np.tile(self.x_ref, (len(steps), 1))

    def end(self, record, loop):
        self.records.append((record.step, loop.k, record.x.copy(), record.u.copy(), record.piece, record.fallback))
        return self.stop_after is not None and loop.k >= self.stop_after


@pytest.fixture(scope="module")
def siso():
    scenario = load_scenario("siso_paper")
    spec = scenario.plant
    with open_plant(spec) as plant:
        model = identify_plant(scenario, plant).model
    discrete = model.discretize(scenario.control.sample_time)
    bounds = (np.column_stack([spec.x_min, spec.x_max]), np.column_stack([spec.u_min, spec.u_max]), spec.du_max)
    return scenario, lambda: FastMPC(discrete, *bounds, MPCSettings())


def test_the_driver_sees_every_step_in_order_and_can_stop_the_loop(siso):
    """start(k) before step k (k steps done), end after it (k + 1 done) with the step's record; True stops."""
    scenario, controller = siso
    a, b = scenario.plant.product("A"), scenario.plant.product("B")
    driver = Target(b.x, b.u, stop_after=7)
    with open_plant(scenario.plant, x0=a.x, u0=a.u) as plant:
        loop = ClosedLoop(controller(), plant, scenario.control.sample_time, a.u)
        assert loop.run(driver, 50) == 7 and loop.k == 7
        again = loop.run(Target(b.x, b.u, stop_after=9), 50)  # runs on from step 7
    assert driver.started == [(k, k) for k in range(7)]
    assert [(step, done) for step, done, *_ in driver.records] == [(k, k + 1) for k in range(7)]
    assert again == 9 and not loop.interrupted and loop.stopped_by is None
    moves = np.array([u for *_, u, _, _ in driver.records])
    assert np.all(moves[1:] >= moves[:-1] - 1e-12) or np.all(moves[1:] <= moves[:-1] + 1e-12)  # heading one way
    assert all(piece >= 0 and not fallback for *_, piece, fallback in driver.records)


def test_the_compiled_cycle_and_the_two_calls_step_the_same_trajectory(siso):
    """InnerLoop's compiled cycle against controller.step + plant.step, and the record against the plant: bit for
    bit (the record holds the states the plant reports)."""
    scenario, controller = siso
    a, b = scenario.plant.product("A"), scenario.plant.product("C")
    runs = []
    for compiled in (True, False):
        driver = Target(b.x, b.u)
        with open_plant(scenario.plant, x0=a.x, u0=a.u) as plant:
            loop = ClosedLoop(controller(), plant, scenario.control.sample_time, a.u, compiled_cycle=compiled)
            assert (loop.inner.cycle is not None) == compiled
            loop.run(driver, 40)
            np.testing.assert_array_equal(plant.x, driver.records[-1][2])
        runs.append(np.array([x for _, _, x, *_ in driver.records]))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_a_stop_exception_ends_the_loop_where_it_happened_and_others_propagate(siso):
    """An exception in `stop_on` is kept (steps done until then); one not listed propagates; the log gets the rows
    done."""
    scenario, controller = siso
    a = scenario.plant.product("A")
    h = scenario.control.sample_time
    with open_plant(scenario.plant, x0=a.x, u0=a.u) as plant:
        log = StepLog(20, _Columns, {"x": 1}, None, lambda rows: None)
        loop = ClosedLoop(controller(), plant, h, a.u, log=log)
        assert loop.run(Target(a.x, a.u, fail_at=5), 20, stop_on=(KeyboardInterrupt,)) == 5
        assert loop.interrupted and isinstance(loop.stopped_by, KeyboardInterrupt)
        with pytest.raises(KeyboardInterrupt):
            ClosedLoop(controller(), plant, h, a.u).run(Target(a.x, a.u, fail_at=2), 20)
        with pytest.raises(PlantModelError):  # a plant fault not listed: the caller's
            ClosedLoop(controller(), plant, h, np.array([np.nan])).run(Target(a.x, a.u), 3)


def test_a_pulse_moves_the_state_as_the_fmu_input_says(siso):
    """A pulse of size s on d_C_R holds that input at s / h for one step, at the pulse's time: with the manipulated
    input held (the controller's move bound 1e-9 per step), the state moves by about s over that step and relaxes
    after it; the event is logged at the step's start."""
    scenario, _ = siso
    spec, h = scenario.plant, scenario.control.sample_time
    a = spec.product("A")
    with open_plant(spec) as plant:
        model = identify_plant(scenario, plant).model
    bounds = (np.column_stack([spec.x_min, spec.x_max]), np.column_stack([spec.u_min, spec.u_max]), np.full(1, 1e-9))
    still = FastMPC(model.discretize(h), *bounds, MPCSettings())
    driver = Target(a.x, a.u)
    pulse = Disturbance(input="d_C_R", time=2 * h, size=0.05, kind="pulse")
    with open_plant(spec, x0=a.x, u0=a.u) as plant:
        loop = ClosedLoop(still, plant, h, a.u, disturbances=(pulse,))
        loop.run(driver, 6)
    x = np.array([x[0] for _, _, x, *_ in driver.records])
    u = np.array([u[0] for *_, u, _, _ in driver.records])
    np.testing.assert_allclose(u, a.u[0], atol=1e-8)
    assert loop.events == [Event(pytest.approx(2 * h), "WARN", "disturbance on d_C_R: +0.05 over one step")]
    assert abs(x[1] - x[0]) < 1e-6 and x[2] - x[1] == pytest.approx(0.05, rel=0.01)  # about `size`, in one step
    assert x[3] < x[2]  # the pulse is over: the plant relaxes back


def test_a_ctrl_c_while_rows_go_to_the_recorder_sends_each_row_once():
    """SIGINT taken while a block of rows is handed over (as SIGTERM once did at a batch's end, step 16,500): the
    block counts as sent, so the run's last send hands over only the rest (no step recorded twice)."""
    blocks = []

    def emit(rows):
        blocks.append((rows.start, rows.stop))
        if len(blocks) == 1:
            signal.raise_signal(signal.SIGINT)

    log = StepLog(10, _Columns, {"x": 1}, SimpleNamespace(batch=4), emit)
    with pytest.raises(KeyboardInterrupt):
        log.advance(4)
    log.send(6)
    assert blocks == [(0, 4), (4, 6)] and log.sent == 6


def test_a_step_log_names_its_columns_views_of_its_rows_vectors_first():
    """The columns are views of one row array: the vectors in the dataclass's order, then the scalars; a width for
    a field the dataclass lacks is refused by name."""

    @dataclass
    class Columns:
        x: np.ndarray
        piece: np.ndarray
        u: np.ndarray

    log = StepLog(3, Columns, {"x": 2, "u": 1}, None, lambda rows: None)
    log.columns.x[1] = (1.0, 2.0)
    log.columns.u[1] = 3.0
    log.columns.piece[1] = 7.0
    np.testing.assert_array_equal(log.rows[1], [1.0, 2.0, 3.0, 7.0])
    with pytest.raises(ValueError, match="y not a column of Columns"):
        StepLog(3, Columns, {"x": 2, "y": 1}, None, lambda rows: None)
