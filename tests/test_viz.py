"""Recording a closed loop to Rerun and reading the recording itself back."""

import json
import subprocess
import sys

import numpy as np
import pytest

from orchestrator import load_scenario
from orchestrator.identification import identify_plant
from plant_models import open_plant
from solvers.mpc import FastMPC, MPCSettings
from viz.inspect import RecordingError, export_csv, read_recording, summarize
from viz.recording import RunRecorder


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """MIMO transition 3 -> 1 by FastMPC on the FMU, recorded; returns the file and what was logged."""
    folder = tmp_path_factory.mktemp("run")
    scenario = load_scenario("mimo_paper")
    spec, h = scenario.plant, scenario.control.sample_time
    start, target = spec.product("C"), spec.product("A")
    logged = {"x": [], "u": [], "piece": []}
    with open_plant(spec, x0=start.x, u0=start.u) as plant:
        model = identify_plant(scenario, plant, cache_dir=folder / "pwa").model
        mpc = FastMPC(model.discretize(h), np.column_stack([spec.x_min, spec.x_max]),
                      np.column_stack([spec.u_min, spec.u_max]), spec.du_max, MPCSettings())
        x, u = start.x.copy(), start.u.copy()
        with RunRecorder(folder / "run.rrd", state_names=spec.state_names, input_names=spec.input_names,
                         batch=16) as recorder:
            recorder.log_schedule("| slot | product |\n|---|---|\n| 1 | C |\n| 2 | A |")
            for k in range(40):
                u, info = mpc.control(x, u, target.x)
                x = plant.step(u, h).copy()
                recorder.log_step(k, (k + 1) * h, x, target.x, u, target.u, piece=info.piece, slot=1, product=0,
                                  solve_time_s=info.solve_time_s)
                logged["x"].append(x)
                logged["u"].append(u.copy())
                logged["piece"].append(info.piece)
                if k == 20:
                    recorder.log_event((k + 1) * h, "disturbance: T_l +5 K", "WARN")
    return folder, {key: np.array(value) for key, value in logged.items()}, target


def test_series_read_back_equal_what_was_logged(recorded):
    folder, logged, target = recorded
    recording = read_recording(folder / "run.rrd")
    np.testing.assert_array_equal(recording.series["states/C_b/plant"].value, logged["x"][:, 0])
    np.testing.assert_array_equal(recording.series["inputs/F_c/plant"].value, logged["u"][:, 1])
    np.testing.assert_array_equal(recording.series["pwa/piece"].value, logged["piece"])
    np.testing.assert_allclose(recording.series["states/T_l/plant"].time_h, 0.02 * np.arange(1, 41))
    assert recording.events == [(pytest.approx(0.42), "WARN", "disturbance: T_l +5 K")]
    assert "| 2 | A |" in recording.documents["schedule/plan"]
    assert not list(folder.glob(".*partial"))


def test_summary_and_csv(recorded, tmp_path):
    folder, logged, target = recorded
    recording = read_recording(folder / "run.rrd")
    summary = summarize(recording)
    assert summary["steps"] == 40
    expected = np.max(np.abs(logged["x"][:, 1] - target.x[1]))
    assert summary["largest_deviation"]["T_l"]["max_abs"] == pytest.approx(expected)
    assert summary["piece_switches"] == int(np.count_nonzero(np.diff(logged["piece"])))
    files = export_csv(recording, tmp_path / "csv")
    assert (tmp_path / "csv" / "states__C_b__plant.csv").read_text().count("\n") == 41
    assert len(files) == len(recording.series) + 1


def test_inspect_command(recorded, tmp_path):
    folder, _, _ = recorded
    result = subprocess.run([sys.executable, "-m", "orchestrator", "inspect", str(folder / "run.rrd"), "--json"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["events"][0]["text"] == "disturbance: T_l +5 K"
    bad = tmp_path / "not.rrd"
    bad.write_text("time,x\n")
    for path, message in ((bad, "not a readable Rerun recording"), (tmp_path, "is a directory")):
        result = subprocess.run([sys.executable, "-m", "orchestrator", "inspect", str(path)], capture_output=True,
                                text=True, timeout=120)
        assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr


def test_reading_errors(tmp_path):
    with pytest.raises(RecordingError, match="recording not found"):
        read_recording(tmp_path / "absent.rrd")


def test_recorder_serves_live_and_still_saves(tmp_path):
    """--serve: a gRPC server on 127.0.0.1 beside the file sink; the file is complete on close."""
    import socket

    from viz.inspect import read_recording
    from viz.recording import RunRecorder

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    path = tmp_path / "live.rrd"
    with RunRecorder(path, state_names=["x"], input_names=["u"], product_names=["P", "Q"],
                     live=f"serve:127.0.0.1:{port}") as recorder:
        for k in range(10):
            recorder.log_step(k + 1, 0.02 * (k + 1), [0.1 * k], [0.0], [1.0], [1.0], piece=k // 4, product=k // 5)
    assert len(read_recording(path).series["states/x/plant"].value) == 10
    from rerun.chunk import RrdReader

    lanes = {}
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path.startswith("/lanes/"):
            lanes[chunk.entity_path] = lanes.get(chunk.entity_path, 0) + chunk.num_rows
    # state lanes hold only the changes: pieces 0, 1, 2 and products P, Q
    assert lanes == {"/lanes/pwa_piece": 3, "/lanes/product": 2}
