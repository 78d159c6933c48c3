"""Pacing of a live run (``orchestrator run --live``): simulated hours per wall second against the speed asked.

Each round runs the MIMO cycle (10 h, 500 steps) and the SISO one (116.5 h, 5,826 steps) with ``--live`` on a
free loopback port at a speed that makes the loop last about 10 s, no linger, and reads the loop's wall time
from the run's JSON (``loop_s``: the loop without re-planning).  Target: within 5 % of the speed.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

CASES = {"mimo_paper": 1.0, "siso_paper": 11.652}


def _port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def run() -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as folder:
        for scenario, speed in CASES.items():
            summary = Path(folder) / f"{scenario}.json"
            subprocess.run([sys.executable, "-m", "orchestrator", "run", scenario, "--live", f"127.0.0.1:{_port()}",
                            "--speed", str(speed), "--linger", "0", "--save", str(Path(folder) / f"{scenario}.rrd"),
                            "--json", str(summary)], check=True, capture_output=True, timeout=600)
            data = json.loads(summary.read_text())
            hours = data["hours"]
            achieved = hours / data["loop_s"]
            out[scenario] = {"speed": speed, "simulated_h": hours, "loop_s": data["loop_s"], "achieved": achieved,
                             "error": achieved / speed - 1.0, "within_5_percent": abs(achieved / speed - 1.0) <= 0.05}
    return out
