"""The inner loop against the FMU along a campaign: bands, disturbances, threshold events, recording."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestrator import load_scenario
from orchestrator.loops.track import track_campaign
from orchestrator.pipeline.identification import identify_plant
from plant_models import SpecError, open_plant
from solvers.mpc import FastMPC, MPCSettings
from viz.inspect import read_recording
from viz.recording import RunRecorder

ROOT = Path(__file__).resolve().parent.parent


def _scenario(tmp_path, extra=""):
    text = (ROOT / "scenarios" / "siso_paper.toml").read_text()
    text = text.split("[[disturbances]]")[0] + extra
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return load_scenario(path)


def _track(scenario, tmp_path, recorder=None, settings=None, compiled_cycle=True):
    spec = scenario.plant
    first = spec.product(scenario.campaign[0].product)
    with open_plant(spec, x0=first.x, u0=first.u) as plant:
        model = identify_plant(scenario, plant, cache_dir=tmp_path / "pwa").model
        controller = FastMPC(model.discretize(scenario.control.sample_time), np.column_stack([spec.x_min, spec.x_max]),
                             np.column_stack([spec.u_min, spec.u_max]), spec.du_max, settings or MPCSettings())
        return track_campaign(scenario, plant, controller, recorder=recorder, compiled_cycle=compiled_cycle)


def test_the_controller_s_fallbacks_are_counted(tmp_path):
    """DAQP held to 3 iterations fails on the transitions (PIQP solves those QPs); PIQP held to one fails outright."""
    scenario = _scenario(tmp_path)
    rescued = _track(scenario, tmp_path, settings=MPCSettings(daqp_max_iter=3))
    assert rescued.controller.qp_fallbacks > 0 and rescued.controller.fallbacks == 0
    assert [slot.reached for slot in rescued.slots] == [slot.reached for slot in _track(scenario, tmp_path).slots]
    failing = _track(scenario, tmp_path, settings=MPCSettings(qp_solver="piqp", max_iter=1))
    assert failing.controller.fallbacks == failing.controller.steps == len(failing.time_h)


PULSE = '''
[[disturbances]]
input = "d_C_R"
time = {time}
size = {size}
'''


@pytest.mark.parametrize("size, expect_event", [(0.05, False), (-0.09, True)])
def test_disturbance_in_production_and_the_threshold(tmp_path, size, expect_event):
    """Paper Figs. 10-12: +0.05 during production stays under the 0.08 threshold, -0.09 exceeds it."""
    scenario = _scenario(tmp_path, PULSE.format(time=2.3, size=size))
    result = _track(scenario, tmp_path)
    assert [slot.product for slot in result.slots] == ["B", "E", "D"]
    assert result.slots[0].reached and result.slots[2].reached  # B held; D reached after the pulse in E's slot
    warnings = [e.text for e in result.events if "threshold" in e.text]
    assert bool(warnings) == expect_event
    after = (result.time_h > 2.3) & (result.time_h < 2.5)
    assert abs(np.max(np.abs(result.x[after, 0] - 0.5)) - abs(size)) < 0.02  # the pulse moved C_R by ~size
    assert np.all(np.abs(result.x[-5:, 0] - 0.393) <= 0.004)  # D reached at the end


def test_the_compiled_cycle_tracks_as_the_two_calls_do(tmp_path):
    """Controller and FMU in one compiled call per step: the same trajectory, events and counts, bit for bit."""
    scenario = _scenario(tmp_path, PULSE.format(time=2.3, size=-0.09))
    linked, separate = (_track(scenario, tmp_path, compiled_cycle=flag) for flag in (True, False))
    for name in ("time_h", "x", "u", "x_ref", "pieces"):
        np.testing.assert_array_equal(getattr(linked, name), getattr(separate, name), err_msg=name)
    assert linked.events == separate.events and any("threshold" in e.text for e in linked.events)
    assert linked.controller == separate.controller and linked.slots == separate.slots


def test_track_records_a_readable_run(tmp_path):
    scenario = _scenario(tmp_path, PULSE.format(time=0.7, size=-0.04))
    spec = scenario.plant
    with RunRecorder(tmp_path / "run.rrd", state_names=spec.state_names, input_names=spec.input_names) as recorder:
        result = _track(scenario, tmp_path, recorder)
    recording = read_recording(tmp_path / "run.rrd")
    np.testing.assert_array_equal(recording.series["states/C_R/plant"].value, result.x[:, 0])
    texts = [e.text for e in recording.events]
    assert any("disturbance on d_C_R: -0.04" in t for t in texts)
    assert any("reference is now product E" in t for t in texts)
    u = result.u[:, 0]
    assert np.all((u >= 0) & (u <= 3000)) and np.all(np.abs(np.diff(u)) <= 200 + 1e-9)


@pytest.mark.parametrize("extra, message", [
    ('\n[[campaign]]\nproduct = "Z"\nhours = 1.0\n', "campaign[3].product: 'Z' is not a product"),
    (PULSE.format(time=1.0, size=0.1).replace("d_C_R", "d_X"), "disturbances[0].input: 'd_X' is not an input"),
    (PULSE.format(time=1.0, size=0.1).replace('"d_C_R"', '"Q"').replace("pulse", "step"),
     "disturbances[0].input: 'Q' is a manipulated input, which the controller sets every step"),
    (PULSE.format(time=1.0, size=0.1) + 'kind = "ramp"\n',
     "disturbances[0].kind: expected 'pulse', 'step' or 'random'"),
    ('\n[[disturbances]]\nparameter = "k"\ntime = 1.0\nsize = 0.1\nkind = "pulse"\n',
     "disturbances[0].kind: a parameter changes in steps only: kind = 'step', got 'pulse'"),
    (PULSE.format(time=1.0, size=0.1) + 'parameter = "k"\n', "disturbances[0]: give input or parameter, not both"),
])
@pytest.mark.hostile
def test_bad_campaign_and_disturbances(tmp_path, extra, message):
    with pytest.raises(SpecError, match=message.replace("[", r"\[").replace("]", r"\]")):
        _scenario(tmp_path, extra)


def test_track_command(tmp_path):
    result = subprocess.run([sys.executable, "-m", "orchestrator", "track", "mimo_paper", "--save", tmp_path / "m.rrd",
                             "--json", tmp_path / "m.json"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "slot 2 (A, 0.2-0.6 h): in band from" in result.stdout and (tmp_path / "m.rrd").is_file()
    data = json.loads((tmp_path / "m.json").read_text())
    assert [(s["product"], s["reached"]) for s in data["slots"]] == [("C", True), ("A", True), ("B", True)]
    assert data["controller"]["fallbacks"] == 0 and data["controller"]["qp_fallbacks"] == 0
    assert data["controller"]["steps"] == data["steps"]
    assert data["hours"] == pytest.approx(data["steps"] * 0.02) and data["events"][0]["level"] == "INFO"
    bad = subprocess.run([sys.executable, "-m", "orchestrator", "track", "--save", tmp_path], capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and "is a directory" in bad.stderr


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


def test_random_disturbance_needs_a_positive_size(tmp_path):
    extra = '\n[[disturbances]]\ninput = "d_C_R"\ntime = 0.0\nsize = -0.01\nkind = "random"\n'
    with pytest.raises(SpecError, match="size: expected a number > 0"):
        _scenario(tmp_path, extra)


def test_a_product_made_twice_is_reported_per_slot_and_held_in_its_margin_band(tmp_path):
    """D -> E -> D: two slots of D, each judged on its own; reached means in the 0.01 mol/L band at the
    slot's end, from the time it entered the band for good (the in-band time counts every step)."""
    text = (ROOT / "scenarios" / "siso_paper.toml").read_text().split("[[campaign]]")[0]
    campaign = "".join(f'[[campaign]]\nproduct = "{p}"\nhours = {h}\n' for p, h in (("D", 0.5), ("E", 2.0), ("D", 2.0)))
    (tmp_path / "twice.toml").write_text(text + campaign)
    scenario = load_scenario(tmp_path / "twice.toml")
    result = _track(scenario, tmp_path)
    assert [(s.product, s.start_h, s.end_h) for s in result.slots] == [("D", 0.0, 0.5), ("E", 0.5, 2.5),
                                                                       ("D", 2.5, 4.5)]
    assert all(s.band == [0.01] for s in result.slots)
    for slot in result.slots:
        inside = (result.time_h > slot.start_h + 1e-9) & (result.time_h <= slot.end_h + 1e-9)
        good = np.abs(result.x[inside, 0] - scenario.plant.product(slot.product).x[0]) <= 0.01
        assert slot.in_band_h == pytest.approx(0.02 * good.sum())
        assert slot.reached == bool(good[-1])
        if slot.reached:
            times = result.time_h[inside]
            entered = times[np.flatnonzero(~good)[-1] + 1] if not good.all() else times[0]
            assert slot.reached_h == pytest.approx(entered)
    assert result.slots[2].reached and result.slots[2].reached_h > 2.5 + 0.02  # the way back took time


@pytest.mark.parametrize("kind", ["fast", "explicit"])
def test_the_mpc_s_predictions_are_recorded_ahead_as_the_controller_made_them(tmp_path, kind):
    """Every N-th step a window of N points at the future steps it is for; the window of a checked step is, bit for
    bit, what the controller's own ``prediction()`` gives at that step of the same loop, and ``inspect`` reads it."""
    from orchestrator.loops.engine import InnerLoop
    from orchestrator.pipeline.controllers import inner_controller
    from viz.inspect import prediction_summary

    scenario = _scenario(tmp_path)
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
