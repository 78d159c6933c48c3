"""Run the benchmarks and write their JSON: ``python -m benchmarks [--only NAME ...] [--out FILE]``."""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

from orchestrator.output import write_atomically

from . import (bench_cosim, bench_estimation, bench_events, bench_fmu, bench_identify, bench_live, bench_late_results,
               bench_location, bench_mpc, bench_pieces, bench_policy, bench_pwa, bench_qp, bench_schedule, bench_sweep)

BENCHMARKS = {"cosim": bench_cosim.run, "fmu": bench_fmu.run, "identify": bench_identify.run,
              "location": bench_location.run, "mpc": bench_mpc.run, "pwa": bench_pwa.run,
              "pwa_study": bench_pwa.run_study,
              "qp": bench_qp.run,
              "schedule": bench_schedule.run, "minlp": bench_schedule.run_minlp, "run": bench_cosim.run_two_loops,
              "sweep": bench_sweep.run, "policy": bench_policy.run,
              "live": bench_live.run, "events": bench_events.run, "estimation": bench_estimation.run,
              "late_results": bench_late_results.run,
              "pieces": bench_pieces.run}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("--only", action="append", choices=sorted(BENCHMARKS), help="run only these")
    parser.add_argument("--out", type=Path, default=Path("results/benchmarks.json"), help="JSON output file")
    args = parser.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    results = {"machine": {"python": sys.version.split()[0], "platform": platform.platform(),
                           "processor": platform.processor()},
               "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
    for name in args.only or sorted(BENCHMARKS):
        started = time.perf_counter()
        results[name] = BENCHMARKS[name]()
        results[name + "_wall_s"] = time.perf_counter() - started
    text = json.dumps(results, indent=2)
    write_atomically(args.out, lambda handle: handle.write(text + "\n"))
    print(text)
    print(f"written to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
