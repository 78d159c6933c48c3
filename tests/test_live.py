"""`run --live`: Rerun's web viewer served on loopback, the loop paced, the run kept for late viewers
(orchestrator.live)."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.errors import UserError
from orchestrator.live import LiveSession, Pacer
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
                            "--speed", "2", "--linger", "60", "--save", str(save)], stdout=subprocess.PIPE,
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
    (["--live", "--speed", "fast"], "--speed 'fast': expected simulated hours per wall second (> 0) or 'max'"),
    (["--live", "--speed", "-1"], "--speed '-1': expected"),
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
