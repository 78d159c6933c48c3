"""Recording a closed loop to Rerun and reading the recording itself back."""

import json
import subprocess
import sys

import numpy as np
import pytest

from common import Event

from orchestrator import load_scenario
from orchestrator.pipeline.identification import identify_plant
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
    assert recording.events == [Event(pytest.approx(0.42), "WARN", "disturbance: T_l +5 K")]
    assert "| 2 | A |" in recording.documents["schedule/plan"]
    assert not list(folder.glob(".*partial"))


def test_summary_and_csv(recorded, tmp_path):
    folder, logged, target = recorded
    recording = read_recording(folder / "run.rrd")
    summary = summarize(recording)
    assert summary["steps"] == 40
    expected = np.max(np.abs(logged["x"][:, 1] - target.x[1]))
    assert summary["largest_deviation"]["T_l"]["max_abs"] == pytest.approx(expected)
    assert summary["piece_switches"] >= 1  # C -> A crosses pieces (exact counts: the synthetic recording below)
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


@pytest.mark.hostile
def test_reading_errors(tmp_path):
    with pytest.raises(RecordingError, match="recording not found"):
        read_recording(tmp_path / "absent.rrd")


def test_recorder_serves_live_and_still_saves(tmp_path):
    """--serve: a gRPC server on 127.0.0.1 beside the file sink; the file is complete on close."""
    import socket

    from viz.inspect import read_recording
    from viz.recording import LiveSink, RunRecorder

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    path = tmp_path / "live.rrd"
    with RunRecorder(path, state_names=["x"], input_names=["u"], product_names=["P", "Q"],
                     live=LiveSink("serve", port=port)) as recorder:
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


def _planned_recording(path, economics: dict, steps: int = 6):
    """A recording with the plan's series: product 0 (A) made in band for the last half of the steps."""
    with RunRecorder(path, state_names=["C_b", "T_l"], input_names=["F_l", "F_c"], product_names=["A", "B"],
                     economics=economics, batch=4) as recorder:
        for k in range(steps):
            x = np.array([1.0, 290.0]) if k >= steps // 2 else np.array([1.5, 300.0])
            recorder.log_step(k + 1, (k + 1) * 0.02, x, x, np.array([1829.0, 774.0]), np.array([1829.0, 774.0]),
                              piece=0, slot=1, product=0, producing=k >= 2, cycle=0,
                              band=(np.array([0.95, 288.0]), np.array([1.05, 292.0])),
                              amounts=np.zeros((2, 2)))


def _economics(**changes) -> dict:
    data = {"format": "plan-economics/1", "products": ["A", "B"], "x_ss": [[1.0, 290.0], [1.3, 310.0]],
            "quality_margin": [0.05, 2.0], "production_rate": [1829.0, 1266.0], "price": [17.0, 25.0],
            "demand_rate": [110.0, 120.0], "inventory_cost": [0.0, 0.0], "input_price": [10.0, 3.0],
            "input_label": ["raw material", "utility"], "cycle_time": 0.12, "state_names": ["C_b", "T_l"],
            "input_names": ["F_l", "F_c"]}
    data.update(changes)
    return data


def test_inspect_recomputes_what_the_plant_made(tmp_path):
    _planned_recording(tmp_path / "plan.rrd", _economics())
    recording = read_recording(tmp_path / "plan.rrd")
    assert "delivery/A/on_spec" in recording.series and "states/C_b/band_low" in recording.series
    realized = summarize(recording)["realized"]
    a = realized.cycles[0].products["A"]
    assert a.on_spec == pytest.approx(3 * 0.02 * 1829.0) and a.off_spec == pytest.approx(1 * 0.02 * 1829.0)
    spent = (10.0 * 1829.0 + 3.0 * 774.0) * 6 * 0.02
    b = realized.cycles[0].products["B"]  # never made: its demand 120 x 0.12 undelivered, at B's price (the default)
    assert b.undelivered == pytest.approx(120.0 * 0.12) and b.shortfall_cost == pytest.approx(25.0 * b.undelivered)
    assert realized.profit == pytest.approx((17.0 * a.on_spec - spent - 25.0 * b.undelivered) / 0.12)
    result = subprocess.run([sys.executable, "-m", "orchestrator", "inspect", str(tmp_path / "plan.rrd")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0
    assert "read from the recording" in result.stdout and "A: on spec 109.74" in result.stdout


@pytest.mark.hostile
def test_a_malformed_economics_document_is_one_line(tmp_path):
    _planned_recording(tmp_path / "bad.rrd", _economics(price=[17.0]))
    result = subprocess.run([sys.executable, "-m", "orchestrator", "inspect", str(tmp_path / "bad.rrd")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "run/economics: price: expected 2 values" in result.stderr
    assert "Traceback" not in result.stderr


def test_summary_of_a_synthetic_recording_with_known_answers(tmp_path):
    """Pieces 0,0,1,1,2,1 (3 switches), products B,B,A,A,C,C, known deviations and solve times."""
    pieces, products = [0, 0, 1, 1, 2, 1], [1, 1, 0, 0, 2, 2]
    solve_us = [10.0, 30.0, 20.0, 40.0, 50.0, 60.0]
    x = [0.5, 0.6, 0.4, 0.45, 0.3, 0.35]
    x_ref = [0.5, 0.5, 0.5, 0.5, 0.5, 0.5]  # |x - ref| largest (0.2) at the fifth step, 0.10 h
    with RunRecorder(tmp_path / "s.rrd", state_names=["C"], input_names=["Q"], product_names=["A", "B", "C"],
                     batch=4) as recorder:
        for k in range(6):
            recorder.log_step(k + 1, 0.02 * (k + 1), [x[k]], [x_ref[k]], [1.0], [1.0], piece=pieces[k], slot=1,
                              product=products[k], solve_time_s=solve_us[k] * 1e-6)
    summary = summarize(read_recording(tmp_path / "s.rrd"))
    assert summary["steps"] == 6 and summary["duration_h"] == pytest.approx(0.1)
    assert summary["piece_switches"] == 3
    assert summary["products_made"] == ["B", "A", "C"]
    assert summary["largest_deviation"]["C"] == {"max_abs": pytest.approx(0.2), "at_h": pytest.approx(0.1)}
    assert summary["controller_time_us"]["median"] == pytest.approx(35.0)
    assert summary["controller_time_us"]["max"] == pytest.approx(60.0)
    assert summary["realized"] is None  # no plan economics in this recording


def test_an_estimated_loop_is_recorded_with_its_samples_on_a_clock_from_its_start(tmp_path):
    """The estimate every step, the samples at the steps they were taken (not rows: the step count holds), every row
    on the clock timeline from clock_start; the estimation summary's numbers by hand."""
    from rerun.chunk import RrdReader

    from viz.inspect import estimation_summary

    start = 1767225600.0  # 2026-01-01 00:00 UTC
    x, x_hat = [0.5, 0.6, 0.4, 0.45], [0.52, 0.58, 0.41, 0.45]
    with RunRecorder(tmp_path / "e.rrd", state_names=["C"], input_names=["Q"], clock_start=start,
                     estimated=True) as recorder:
        recorder.log_samples([(0, 0, 0.49), (0, 2, 0.61)], 0.5)
        for k in range(4):
            recorder.log_steps(np.array([k + 1]), np.array([0.5 * (k + 1)]), [[x[k]]], [[0.5]], [[1.0]], [[1.0]],
                               piece=[0], slot=[1], product=[0], solve_time_s=[0.0], x_hat=[[x_hat[k]]])
    recording = read_recording(tmp_path / "e.rrd")
    assert summarize(recording)["steps"] == 4
    samples = recording.series["states/C/measured"]
    assert samples.step.tolist() == [0, 2] and samples.time_h.tolist() == [0.0, 1.0]
    error = np.array(x_hat) - np.array(x)
    summary = estimation_summary(recording)["C"]
    assert summary["rms"] == pytest.approx(np.sqrt(np.mean(error ** 2))) and summary["max_abs"] == pytest.approx(0.02)
    assert summary["samples"] == 2 and summary["margin"] is None
    clocks = []
    reader = RrdReader(str(tmp_path / "e.rrd"))
    for store in reader.recordings():
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            if chunk.entity_path.lstrip("/") == "states/C/plant" and "clock" in batch.schema.names:  # not the static
                clocks += batch.column(batch.schema.names.index("clock")).cast("int64").to_pylist()
    assert sorted(clocks) == [int((start + 1800.0 * (k + 1)) * 1e9) for k in range(4)]


@pytest.mark.hostile
def test_ctrl_c_taken_by_another_thread_mid_batch_sends_the_batch_once(tmp_path, monkeypatch):
    """The signal is sent from a helper thread while a batch is being sent (the kernel may hand a
    process signal to any thread): Python's handler then runs in the main thread mid-batch unless the
    recorder defers it. The batch must be whole and sent once, the closing record must agree."""
    import signal
    import threading

    recorder = RunRecorder(tmp_path / "run.rrd", state_names=["c"], input_names=["q"], batch=50)
    real_send = recorder.rec.send_columns
    go = threading.Event()
    # started now, before any batch, so that it does not inherit a signal mask taken during one; the signal is
    # sent to the helper thread itself, so that it has been taken (by that thread) when pthread_kill returns,
    # however loaded the machine is (os.kill would leave the kernel to deliver it to some thread later)
    sender = threading.Thread(target=lambda: go.wait() and signal.pthread_kill(threading.get_ident(), signal.SIGINT))
    sender.start()

    def send_with_a_signal(*args, **kwargs):  # the batch's first series sent, then the signal taken
        real_send(*args, **kwargs)
        if not go.is_set():
            go.set()
            sender.join()
        sum(range(10000))  # bytecodes: where Python would run the handler, between two series of the batch

    monkeypatch.setattr(recorder.rec, "send_columns", send_with_a_signal)
    with pytest.raises(KeyboardInterrupt):
        for k in range(120):
            recorder.log_step(k, (k + 1) * 0.01, np.array([0.5]), np.array([0.5]), np.array([1.0]), np.array([1.0]),
                              piece=0, slot=0, product=0, solve_time_s=1e-5)
    monkeypatch.setattr(recorder.rec, "send_columns", real_send)
    recorder.close()
    steps = read_recording(tmp_path / "run.rrd").series["states/c/plant"].step
    assert steps.tolist() == list(range(50))  # the first batch, whole and once; the interrupt came after it
