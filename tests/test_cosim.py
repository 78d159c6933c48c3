"""The inner loop against the FMU along a campaign: bands, disturbances, threshold events, recording."""

import numpy as np
import pytest

from orchestrator.loops.track import track_campaign
from orchestrator.pipeline.identification import identify_plant
from plant_models import open_plant
from solvers.mpc import MPCSettings
from viz.inspect import read_recording
from viz.recording import RunRecorder

from campaign_cases import PULSE, siso_scenario, track_siso


def test_the_controller_s_fallbacks_are_counted(tmp_path):
    """DAQP held to 3 iterations fails on the transitions (PIQP solves those QPs); PIQP held to one fails outright."""
    scenario = siso_scenario(tmp_path)
    rescued = track_siso(scenario, tmp_path, settings=MPCSettings(daqp_max_iter=3))
    assert rescued.controller.qp_fallbacks > 0 and rescued.controller.fallbacks == 0
    assert [slot.reached for slot in rescued.slots] == [slot.reached for slot in track_siso(scenario, tmp_path).slots]
    failing = track_siso(scenario, tmp_path, settings=MPCSettings(qp_solver="piqp", max_iter=1))
    assert failing.controller.fallbacks == failing.controller.steps == len(failing.time_h)




@pytest.mark.parametrize("size, expect_event", [(0.05, False), (-0.09, True)])
def test_disturbance_in_production_and_the_threshold(tmp_path, size, expect_event):
    """Paper Figs. 10-12: +0.05 during production stays under the 0.08 threshold, -0.09 exceeds it."""
    scenario = siso_scenario(tmp_path, PULSE.format(time=2.3, size=size))
    result = track_siso(scenario, tmp_path)
    assert [slot.product for slot in result.slots] == ["B", "E", "D"]
    assert result.slots[0].reached and result.slots[2].reached  # B held; D reached after the pulse in E's slot
    warnings = [e.text for e in result.events if "threshold" in e.text]
    assert bool(warnings) == expect_event
    after = (result.time_h > 2.3) & (result.time_h < 2.5)
    assert abs(np.max(np.abs(result.x[after, 0] - 0.5)) - abs(size)) < 0.02  # the pulse moved C_R by ~size
    assert np.all(np.abs(result.x[-5:, 0] - 0.393) <= 0.004)  # D reached at the end


def test_the_compiled_cycle_tracks_as_the_two_calls_do(tmp_path):
    """Controller and FMU in one compiled call per step: the same trajectory, events and counts, bit for bit."""
    scenario = siso_scenario(tmp_path, PULSE.format(time=2.3, size=-0.09))
    linked, separate = (track_siso(scenario, tmp_path, compiled_cycle=flag) for flag in (True, False))
    for name in ("time_h", "x", "u", "x_ref", "pieces"):
        np.testing.assert_array_equal(getattr(linked, name), getattr(separate, name), err_msg=name)
    assert linked.events == separate.events and any("threshold" in e.text for e in linked.events)
    assert linked.controller == separate.controller and linked.slots == separate.slots


def test_random_disturbance_is_reproducible_and_bounded_in_time():
    from orchestrator.config.scenario import Disturbance
    from orchestrator.loops.engine import Disturbances

    noise = Disturbances((Disturbance(input="d_C_R", time=1.0, size=0.01, kind="random", duration=2.0, seed=3),), None)
    reseeded = Disturbances((Disturbance("d_C_R", 1.0, 0.01, "random", 2.0, 4),), None)
    h = 0.02
    first = [noise.inputs(k * h, h, k).get("d_C_R") for k in range(200)]
    again = [noise.inputs(k * h, h, k).get("d_C_R") for k in range(200)]
    other = [reseeded.inputs(k * h, h, k).get("d_C_R") for k in range(200)]
    assert first == again and first != other
    active = np.array([v for v in first[50:150]]) * h  # the state change of every step, for 2 h from 1 h
    assert first[49] is None and first[150] == 0.0 and first[151] is None
    assert 0.006 < np.std(active) < 0.014


@pytest.mark.parametrize("kind", ["fast", "explicit"])
def test_the_mpc_s_predictions_are_recorded_ahead_as_the_controller_made_them(tmp_path, kind):
    """Every N-th step a window of N points at the future steps it is for; the window of a checked step is, bit for
    bit, what the controller's own ``prediction()`` gives at that step of the same loop, and ``inspect`` reads it."""
    from orchestrator.loops.engine import InnerLoop
    from orchestrator.pipeline.controllers import inner_controller
    from viz.inspect import prediction_summary

    scenario = siso_scenario(tmp_path)
    spec, h = scenario.plant, scenario.control.sample_time
    first = spec.product(scenario.campaign[0].product)
    with open_plant(spec, x0=first.x, u0=first.u) as plant:
        model = identify_plant(scenario, plant, cache_dir=tmp_path / "pwa").model
        controller = inner_controller(kind, scenario, model)
        with RunRecorder(tmp_path / "run.rrd", state_names=spec.state_names, input_names=spec.input_names) as recorder:
            result = track_campaign(scenario, plant, controller, recorder=recorder)
    N = controller.horizon
    recording = read_recording(tmp_path / "run.rrd")
    made, predicted = recording.series["prediction/made_at"], recording.series["prediction/states/C_R/x"]
    steps = len(result.time_h)
    np.testing.assert_array_equal(np.unique(made.value), np.arange(0, steps, N))
    np.testing.assert_array_equal(predicted.step, made.value.astype(int) + 1 + np.arange(len(made.step)) % N)
    np.testing.assert_allclose(predicted.time_h, predicted.step * h, rtol=1e-12)
    checked = 3 * N  # inside the first transition
    references = np.array([spec.product(step.product).x for step in scenario.campaign])
    ends = np.cumsum([step.hours for step in scenario.campaign])
    with open_plant(spec, x0=first.x, u0=first.u) as plant:
        loop = InnerLoop(controller, plant, h, first.u)
        for k in range(checked + 1):
            loop.step(references[np.searchsorted(ends[:-1] - 1e-9, k * h, side="right")], None)
        own = controller.prediction()
    window = made.value == checked
    np.testing.assert_array_equal(predicted.value[window], own.x[:, 0])
    np.testing.assert_array_equal(recording.series["prediction/inputs/Q/u"].value[window], own.u[:, 0])
    assert abs(own.x[0, 0] - result.x[checked, 0]) <= 0.01 * (spec.x_max[0] - spec.x_min[0])  # one step ahead
    summary = prediction_summary(recording)
    assert summary["every_steps"] == summary["horizon_steps"] == N
    assert summary["windows"] == len(np.arange(0, steps, N)) and summary["horizon_error"]["C_R"]["windows"] >= 1
