"""Tracking a campaign on the FMU (orchestrator track): the recording, bad campaigns, the command, slots."""

import json
import subprocess
import sys

import numpy as np
import pytest

from orchestrator import load_scenario
from plant_models import SpecError
from viz.inspect import read_recording
from viz.recording import RunRecorder

from campaign_cases import PULSE, ROOT, siso_scenario, track_siso


def test_track_records_a_readable_run(tmp_path):
    scenario = siso_scenario(tmp_path, PULSE.format(time=0.7, size=-0.04))
    spec = scenario.plant
    with RunRecorder(tmp_path / "run.rrd", state_names=spec.state_names, input_names=spec.input_names) as recorder:
        result = track_siso(scenario, tmp_path, recorder)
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
        siso_scenario(tmp_path, extra)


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


def test_a_product_made_twice_is_reported_per_slot_and_held_in_its_margin_band(tmp_path):
    """D -> E -> D: two slots of D, each judged on its own; reached means in the 0.01 mol/L band at the
    slot's end, from the time it entered the band for good (the in-band time counts every step)."""
    text = (ROOT / "scenarios" / "siso_paper.toml").read_text().split("[[campaign]]")[0]
    campaign = "".join(f'[[campaign]]\nproduct = "{p}"\nhours = {h}\n' for p, h in (("D", 0.5), ("E", 2.0), ("D", 2.0)))
    (tmp_path / "twice.toml").write_text(text + campaign)
    scenario = load_scenario(tmp_path / "twice.toml")
    result = track_siso(scenario, tmp_path)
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


