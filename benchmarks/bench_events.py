"""Scheduled events against the loop's cost (``python -m benchmarks --only events``): ``run siso_nominal`` with an
events file of 100,000 pulses that never fire (all after the cycle's end) against the same run without it, in
alternating rounds; the loop's own wall time from each run's JSON (the events file's parse is timed apart)."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

EVENTS = 100_000
ROUNDS = 5


def _run(folder: Path, tag: str, *extra) -> dict:
    started = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", "orchestrator", "run", "siso_nominal", "--save",
                             folder / f"{tag}.rrd", "--json", folder / f"{tag}.json", *map(str, extra)],
                            capture_output=True, text=True, timeout=900)
    if result.returncode:
        raise RuntimeError(result.stderr.strip())
    return {"loop_s": json.loads((folder / f"{tag}.json").read_text())["wall_time_s"],
            "process_s": time.perf_counter() - started}


def run() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        events = folder / "events.toml"
        events.write_text("".join(f'[[disturbances]]\ninput = "d_C_R"\nkind = "pulse"\ntime = {200.0 + 0.01 * i!r}\n'
                                  f"size = 0.01\n\n" for i in range(EVENTS)))
        _run(folder, "warm")  # the plan and the caches, once
        rounds = []
        for k in range(ROUNDS):
            plain = _run(folder, f"plain{k}")
            many = _run(folder, f"many{k}", "--events", events)
            rounds.append({"without": plain, "with": many, "ratio": many["loop_s"] / plain["loop_s"]})
    return {"events": EVENTS, "rounds": rounds, "median_loop_ratio": statistics.median(r["ratio"] for r in rounds),
            "target": 1.2}


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
