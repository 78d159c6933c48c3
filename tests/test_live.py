"""`run --live`: Rerun's web viewer served on loopback, the loop paced, the run kept for late viewers
(orchestrator.app.live)."""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from common import Event

from orchestrator.errors import UserError
from orchestrator.app.live import LiveSession, Pacer
from orchestrator.config.scenario import RunEvents
from viz.inspect import RecordingError, read_recording

RERUN = str(Path(sys.executable).with_name("rerun"))


def _free_port_pair() -> int:
    """A port P with P and P + 1 free on loopback."""
    for _ in range(50):
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        if port < 65000:
            with socket.socket() as other:
                if other.connect_ex(("127.0.0.1", port + 1)) != 0:
                    return port
    raise RuntimeError("no free pair of ports")


def _client(url: str, save: Path, *, seconds: float = 0.0, until_steps: int = 0) -> subprocess.CompletedProcess:
    """A real Rerun client saving the served stream for `seconds`, or until the file holds `until_steps`
    steps (at most 120 s), then stopped like Ctrl-C."""
    port = _free_port_pair()
    process = subprocess.Popen([RERUN, url, "--bind", "127.0.0.1", "--port", str(port), "--save", str(save)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + (seconds or 120.0)
    while time.monotonic() < deadline and not (until_steps and _steps_so_far(save) >= until_steps):
        time.sleep(0.25)
    os.killpg(process.pid, signal.SIGINT)
    process.wait(timeout=30)
    return process


def _steps_so_far(path: Path) -> int:
    try:
        return _steps(path, partial=True)
    except (RecordingError, KeyError):  # not written yet, or no step in it yet
        return 0


def _listening(port: int) -> set[str]:
    """The IPv4 addresses listening on `port` (Linux's /proc/net/tcp: state 0A is LISTEN)."""
    found = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, hex_port = local.split(":")
        if state == "0A" and int(hex_port, 16) == port:
            found.add(".".join(str(int(address[i:i + 2], 16)) for i in (6, 4, 2, 0)))
    return found


def _steps(path: Path, partial: bool = False) -> int:
    return len(read_recording(path, partial=partial).series["states/C_b/plant"].step)


def test_a_live_run_serves_late_viewers_the_whole_run_and_ctrl_c_keeps_the_recording(tmp_path):
    """The MIMO cycle (500 steps, 10 h) at 2 h per s: a client that reads the stream in the middle of the
    loop gets a part of it; one that connects after the loop, while the run lingers, gets all of it; Ctrl-C
    in the linger exits 130 with the recording complete; the viewer listens on loopback only."""
    port = _free_port_pair()
    save = tmp_path / "run.rrd"
    run = subprocess.Popen([sys.executable, "-m", "orchestrator", "run", "mimo_paper", "--live", f"127.0.0.1:{port}",
                            "--speed", "2", "--linger", "60", "--save", str(save)], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    first = run.stdout.readline()
    url = f"rerun+http://127.0.0.1:{port + 1}/proxy"
    assert first.startswith("live: open http://127.0.0.1:") and url in first
    assert _listening(port) == {"127.0.0.1"} and _listening(port + 1) == {"127.0.0.1"}  # loopback only
    started = time.monotonic()
    part = _client(url, tmp_path / "part.rrd", until_steps=50)  # the loop has begun: 50 of its 500 steps are in
    assert part.returncode in (0, -signal.SIGINT, 130), part.stderr.read()
    lines = []
    while not any(line.startswith("live: the run is over") for line in lines):
        lines.append(run.stdout.readline())
        assert lines[-1], run.stderr.read()
    loop_wall = time.monotonic() - started  # from before the loop's 50th step to after its end
    whole = _client(url, tmp_path / "whole.rrd", until_steps=500)
    assert whole.returncode in (0, -signal.SIGINT, 130)
    run.send_signal(signal.SIGINT)
    assert run.wait(timeout=30) == 130
    # a served stream is saved without the run's closing record: read as far as it goes
    assert 0 < _steps(tmp_path / "part.rrd", partial=True) < 500 and _steps(tmp_path / "whole.rrd", partial=True) == 500
    assert _steps(save) == 500  # the saved recording, complete
    assert loop_wall >= 0.8 * 10 / 2  # paced (the benchmark measures how closely)
    assert not _listening(port) and not _listening(port + 1)  # the viewer stopped with the run


@pytest.mark.hostile
@pytest.mark.parametrize("args, message", [
    (["--live", "127.0.0.1:70000"], "--live '127.0.0.1:70000': expected HOST:PORT with a port in 1-65534"),
    (["--live", "0.0.0.0:9090"], "0.0.0.0 is reachable from other machines"),
    (["--live", "127.0.0.1:9090:9091"], "--live '127.0.0.1:9090:9091': expected HOST:PORT with a port in 1-65534 (an "
                                        "IPv6 address in brackets: [::1]:PORT)"),
    (["--live", "::1"], "--live '::1': expected HOST:PORT"),
    (["--live", "--speed", "fast"], "--speed 'fast': expected simulated hours per wall second in [0.001, 1e+06] or "
                                    "'max'"),
    (["--live", "--speed", "-1"], "--speed '-1': expected"),
    (["--live", "--speed", "1e-320"], "--speed '1e-320': expected simulated hours per wall second in [0.001, 1e+06]"),
    (["--live", "--linger", "-5"], "--linger: expected seconds >= 0"),
    (["--speed", "2"], "--speed and --linger pace and keep a --live run: add --live"),
    (["--live", "--serve"], "--live serves its own viewer"),
])
def test_bad_live_options_are_one_line(tmp_path, args, message):
    result = subprocess.run([sys.executable, "-m", "orchestrator", "run", "mimo_paper", *args], capture_output=True,
                            text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 2 and message in result.stderr and len(result.stderr.strip().splitlines()) == 1, \
        result.stderr


@pytest.mark.hostile
def test_live_on_a_port_in_use_is_one_line(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = subprocess.run([sys.executable, "-m", "orchestrator", "run", "mimo_paper", "--live",
                                 f"127.0.0.1:{port}"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 2 and f"port {port} is in use" in result.stderr, result.stderr
    assert not (tmp_path / "runs" / "mimo_paper.rrd").exists()


def test_the_pacer_holds_the_loop_to_its_speed():
    pacer = Pacer(speed=36.0, sample_time=0.01)  # 100 steps of 0.01 h at 36 h/s: 1/36 s
    started = time.monotonic()
    flushes = sum(pacer.wait(k) for k in range(1, 101))
    assert 1 / 36 * 0.95 <= time.monotonic() - started <= 1 / 36 + 0.2 and flushes == 0
    with pytest.raises(UserError, match="--speed '0'"):
        LiveSession("127.0.0.1:9090", "0", 1.0, False, 0.02)


def _series(path: Path, names=("states/C_b/plant", "states/T_l/plant", "inputs/F_l/plant", "inputs/F_c/plant")):
    recording = read_recording(path)
    return np.column_stack([recording.series[name].value for name in names]), recording


def test_a_command_typed_mid_run_is_the_event_a_scenario_would_hold_and_replays_bit_for_bit(tmp_path):
    """A pulse typed on standard input in the middle of a live MIMO cycle: taken at its simulated time, echoed
    in the events with the disturbance it is, saved in the JSON and in an events file; a bad command gets one
    line and the run goes on; `run --events` of that file gives the same trajectory bit for bit, and a run
    without it the same trajectory up to the command only."""
    port = _free_port_pair()
    run = subprocess.Popen([sys.executable, "-m", "orchestrator", "run", "mimo_paper", "--live", f"127.0.0.1:{port}",
                            "--speed", "2", "--linger", "0", "--save", "live.rrd", "--json", "live.json"],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           cwd=tmp_path)
    while not (line := run.stdout.readline()).startswith("steering: type commands"):
        assert line, run.stderr.read()
    time.sleep(1.5)  # about 3 h into the 10 h cycle
    run.stdin.write("pulse d_C_b\nwobble 3\npulse d_C_b 0.05\n")
    run.stdin.flush()
    out, err = run.communicate(timeout=120)
    assert run.returncode == 0, err
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert errors == ["error: pulse: expected 'pulse INPUT SIZE', got 1 argument(s); the run goes on",
                      "error: command 'wobble': unknown; expected one of pulse, step, demand, price, replan, pause, "
                      "resume, speed, help; the run goes on"]
    (command,) = json.loads((tmp_path / "live.json").read_text())["operator_commands"]
    assert command["command"] == "pulse d_C_b 0.05" and 1.0 < command["time_h"] < 9.0
    t, k = command["time_h"], command["step"]
    assert t == k * 0.02
    live, recording = _series(tmp_path / "live.rrd")
    assert Event(t, "INFO", "operator: pulse d_C_b 0.05") in recording.events
    assert Event(t, "WARN", "disturbance on d_C_b: +0.05 over one step") in recording.events
    events_file = tmp_path / "live.events.toml"
    assert f"--events {events_file.name}" in out or f"--events {events_file}" in out
    inspected = subprocess.run([sys.executable, "-m", "orchestrator", "inspect", "live.rrd"], capture_output=True,
                               text=True, timeout=120, cwd=tmp_path)
    assert "operator: pulse d_C_b 0.05" in inspected.stdout
    assert "MPC predictions: 25 of 20 steps, every 20 steps; error at the horizon's end" in inspected.stdout
    for name, extra in (("replay", ["--events", str(events_file)]), ("plain", [])):
        replay = subprocess.run([sys.executable, "-m", "orchestrator", "run", "mimo_paper", "--save", f"{name}.rrd",
                                 *extra], capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert replay.returncode == 0, replay.stderr
    replayed, _ = _series(tmp_path / "replay.rrd")
    plain, _ = _series(tmp_path / "plain.rrd")
    assert np.array_equal(replayed, live)  # bit for bit
    assert np.array_equal(plain[:k], live[:k]) and not np.array_equal(plain[k:], live[k:])
    assert np.max(np.abs(plain[k:, 0] - live[k:, 0])) >= 0.02  # the pulse moved C_b (half its size within the step)


def test_the_pacer_pauses_resumes_and_changes_speed():
    pacer = Pacer(speed=36.0, sample_time=0.01)
    pacer.wait(1)
    pacer.pause()
    threading.Timer(0.3, pacer.resume).start()
    started = time.monotonic()
    pacer.wait(2)
    assert time.monotonic() - started >= 0.28  # held while paused
    pacer.set_speed(0.36)  # from step 2: step 3 (0.01 h on) is due 1/36 s later
    started = time.monotonic()
    pacer.wait(3)
    assert 0.025 <= time.monotonic() - started <= 0.5


@pytest.mark.parametrize("text, address", [("localhost:19090", ("127.0.0.1", 19090)), ("[::1]:9090", ("::1", 9090)),
                                           (":9090", ("127.0.0.1", 9090)), ("10.0.0.5:80", ("10.0.0.5", 80))])
def test_one_address_rule_binds_loopback_names_to_an_address(text, address):
    """`localhost` binds 127.0.0.1 (the viewer's executable takes addresses, not names) and counts as loopback, as
    [::1] does; another machine's address is not."""
    from orchestrator.app.live import is_loopback, parse_address

    assert parse_address(text, "--live", 65534) == address
    assert is_loopback(address[0]) == (address[0] != "10.0.0.5")


def test_the_replay_line_names_the_scenario_as_it_was_given(tmp_path, capsys):
    """A scenario given as a path (with a space in it) is printed so that the replay line runs as it is."""
    import shlex

    from orchestrator.app import commands

    scenario, events = tmp_path / "my runs" / "plant.toml", tmp_path / "my runs" / "live.events.toml"
    events.parent.mkdir()
    commands._write_events(events, RunEvents(replans=(1.0,)), str(scenario), 1)
    line = capsys.readouterr().out
    replay = line[line.index("replay: ") + len("replay: "):].rstrip(")\n")
    assert shlex.split(replay) == ["orchestrator", "run", str(scenario), "--events", str(events)]
    assert f"Replay: {replay}" in events.read_text()


def _processes_naming(text: str) -> list[int]:
    """The pids whose command line holds `text` (from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if text in (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    found.append(int(entry.name))
            except OSError:
                pass
    return found


@pytest.mark.hostile
@pytest.mark.parametrize("signals, status", [(("SIGHUP",), 129), (("SIGINT",) * 3, 130)])
def test_the_terminal_closed_during_a_live_run_with_a_client_keeps_everything_and_stops_the_viewer(tmp_path, signals,
                                                                                                   status):
    """SIGHUP, or three Ctrl-C 20 ms apart, in the middle of a paced live run that a client reads: the recording
    complete, its JSON, and neither the viewer nor its ports left behind."""
    port = _free_port_pair()
    save, summary = tmp_path / "run.rrd", tmp_path / "run.json"
    run = subprocess.Popen([sys.executable, "-m", "orchestrator", "run", "mimo_paper", "--live", f"127.0.0.1:{port}",
                            "--speed", "2", "--linger", "60", "--save", str(save), "--json", str(summary)],
                           stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           cwd=tmp_path)
    assert run.stdout.readline().startswith("live: open http://127.0.0.1:")
    client = _client(f"rerun+http://127.0.0.1:{port + 1}/proxy", tmp_path / "client.rrd", until_steps=50)
    assert client.returncode in (0, -signal.SIGINT, 130)
    assert _processes_naming(f"--web-viewer-port {port} ")  # the viewer runs (what is checked gone below)
    for name in signals:
        run.send_signal(getattr(signal, name))
        time.sleep(0.02)
    assert run.wait(timeout=60) == status, run.stderr.read()
    data = json.loads(summary.read_text())
    assert data["interrupted"] and 0 < data["steps"] < 500
    assert abs(_steps(save) - data["steps"]) <= 1 and not list(tmp_path.glob(".*partial"))
    assert not _listening(port) and not _listening(port + 1)
    assert not _processes_naming(f"--web-viewer-port {port} ")  # the viewer (rerun --serve-web) is gone
