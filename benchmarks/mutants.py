"""One-line mutants of the solver and loop modules against the test suite (not in CI).

``python -m benchmarks.mutants [--tests DIR] [--only PATH_PART] [--out results/mutants.json]``

Each mutant replaces one line's text in one module (a wrong prediction, weight, bound, rule or
bookkeeping step; one in a plant's C model, whose FMU the tests then rebuild), runs the test files
that cover that module, and restores the file.  A mutant
is killed when a test that passes on the unchanged code fails on it.  ``--tests`` points at
another copy of the tests (for instance an older commit's, extracted with ``git archive``) to
score it against the same mutants.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

from orchestrator.output import write_atomically

ROOT = Path(__file__).resolve().parent.parent

UNDISTURBED = "test_run.py::test_undisturbed_cycle_delivers_the_accepted_plan"
THREE_REPLANS = "test_run.py::test_two_disturbances_and_a_market_event_replan_three_times"

#: (module, text to replace, replacement, tests that cover it (files or node ids), what the mutant breaks)
MUTANTS = [
    ("solvers/mpc/qp.py", "Qbar[-nx:, -nx:] = self.terminal_weight(pieces[-1])", "Qbar[-nx:, -nx:] = self.Q",
     ["test_mpc_reference.py", "test_mpc_fast.py"], "terminal weight: stage Q instead of the DARE's"),
    ("solvers/mpc/qp.py", "P_w = K @ S + 2 * difference.T", "P_w = K @ S + 1 * difference.T",
     ["test_mpc_reference.py", "test_mpc_fast.py"], "move weight halved"),
    ("solvers/mpc/qp.py", "Gamma[rows, k * nu:(k + 1) * nu] = B", "Gamma[rows, k * nu:(k + 1) * nu] = 0.9 * B",
     ["test_mpc_reference.py", "test_mpc_fast.py"], "wrong input effect in the prediction"),
    ("plant_models/mimo_cstr/model.c", "f_l * r[VR_RHO] * r[VR_CP] * (r[VR_T_L0] - t_l)",
     "f_l * r[VR_RHO] * r[VR_CP] * (283.0 - t_l)", ["test_fmu_plant.py"],
     "the plant ignores its feed temperature input (rebuilt FMU)"),
    ("solvers/pwa/model.py", "index += bisect.bisect_right(inner, value) * stride",
     "index += bisect.bisect_left(inner, value) * stride", ["test_pwa_breakpoints.py", "test_pwa_model.py"],
     "scalar location: a breakpoint in the cell below"),
    ("solvers/pwa/model.py", 'np.searchsorted(inner, z[:, d], side="right")',
     'np.searchsorted(inner, z[:, d], side="left")',
     ["test_pwa_breakpoints.py", "test_pwa_model.py"], "vectorized location: a breakpoint in the cell below"),
    ("solvers/scheduling/realized.py", "theta = on_spec / economics.production_rate", "theta = on_spec",
     ["test_realized.py"], "inventory on the amount instead of the production time"),
    ("solvers/scheduling/realized.py", "off = producing & ~good", "off = ~good",
     ["test_realized.py"], "transition material counted as off spec"),
    ("solvers/scheduling/economics.py", "inventory += q.inventory_cost * (q.production_rate - amount / T) * theta / 2",
     "inventory += q.inventory_cost * (q.production_rate - amount / T) * theta / 3",
     ["test_realized.py", "test_scheduling_economics.py"], "the plan's inventory term"),
    ("solvers/scheduling/decomposition.py", "theta[a, b], cost[a, b] = result.time_bound, result.objective_bound",
     "theta[a, b], cost[a, b] = result.transition_time, result.input_cost", ["test_scheduling_decomposition.py"],
     "the certified bound from the plan instead of the bounds"),
    ("solvers/scheduling/transitions.py", "scale = np.concatenate([[h[0]], 0.5 * (h[:-1] + h[1:])]) / h0",
     "scale = np.concatenate([[h[0]], h[1:]]) / h0", ["test_scheduling_transitions.py"],
     "move bound on the geometric grid"),
    ("solvers/scheduling/schedule.py", "u[j] = np.clip(u[j], u[j - 1] - du, u[j - 1] + du)", "u[j] = u[j]",
     ["test_plant_check.py"], "input references not held to the move bound"),
    ("orchestrator/loops/run.py", "if in_band_now:", "if producing:", [THREE_REPLANS],
     "the run counts planned production as made (the old bookkeeping)"),
    ("orchestrator/loops/run.py", "            self.armed = True", "            self.armed = False", [THREE_REPLANS],
     "the re-planning trigger never re-arms"),
    ("orchestrator/loops/reference.py", "if self.producing[j]:", "if False:", ["test_plant_check.py"],
     "production windows preview the next transition"),
    ("orchestrator/pipeline/plant_check.py",
     "return j + 1 >= self.end_steps and j - self.last_out >= self.dwell_steps", "return j + 1 >= self.end_steps",
     ["test_plant_check.py", UNDISTURBED], "a checked transition need not stay in band"),
    ("orchestrator/pipeline/plant_check.py", "if measured <= slot.transition_time + 1e-9:", "if True:",
     ["test_plant_check.py"], "the cycle replay confirms every plan"),
]


def _select(tests_dir: Path, name: str) -> str:
    """A file or node id in `tests_dir`; a node id that folder's file lacks (older tests) becomes the whole file."""
    file, _, test = name.partition("::")
    if test and f"def {test}(" not in (tests_dir / file).read_text():
        return str(tests_dir / file)
    return str(tests_dir / name)


def _failing(tests: list[str]) -> tuple[set[str], bool]:
    """Failed test ids of a pytest run over `tests` (and whether it ran at all)."""
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rf", "-p", "no:cacheprovider", *map(str, tests)],
                         capture_output=True, text=True, cwd=ROOT, timeout=1800)
    failed = set(re.findall(r"^FAILED (\S+)", run.stdout, flags=re.M))
    return failed, "passed" in run.stdout or bool(failed)


def run(tests_dir: Path, only: str | None = None) -> dict:
    results, killed, baselines = [], 0, {}
    chosen = [m for m in MUTANTS if only is None or only in m[0]]
    for module, old, new, files, what in chosen:
        path = ROOT / module
        source = path.read_text()
        if source.count(old) != 1:
            raise AssertionError(f"{module}: the mutant's text must occur once: {old!r}")
        tests = sorted({_select(tests_dir, f) for f in files if (tests_dir / f.split("::")[0]).is_file()})
        started = time.perf_counter()
        if not tests:  # that test folder has nothing covering the module: the mutant survives unseen
            results.append({"module": module, "mutant": what, "tests": files, "killed": False, "killed_by": [],
                            "ran": False, "seconds": 0.0})
            print(f"SURVIVED {module}: {what} (no test covers it)", file=sys.stderr, flush=True)
            continue
        key = tuple(tests)
        if key not in baselines:
            baselines[key] = _failing(tests)[0]
        baseline = baselines[key]
        path.write_text(source.replace(old, new))
        try:
            failed, ran = _failing(tests)
        finally:  # also on Ctrl-C: the module is restored
            path.write_text(source)
        dead = bool(failed - baseline)
        killed += dead
        results.append({"module": module, "mutant": what, "tests": files, "killed": dead,
                        "killed_by": sorted(failed - baseline)[:3], "ran": ran,
                        "seconds": time.perf_counter() - started})
        print(f"{'killed  ' if dead else 'SURVIVED'} {module}: {what}", file=sys.stderr, flush=True)
    return {"tests": str(tests_dir), "mutants": len(chosen), "killed": killed, "score": killed / max(len(chosen), 1),
            "results": results}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.mutants", description=__doc__.splitlines()[0])
    parser.add_argument("--tests", type=Path, default=ROOT / "tests", help="the test folder to score")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "mutants.json")
    parser.add_argument("--only", help="only the mutants of modules whose path contains this")
    args = parser.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    data = run(args.tests.resolve(), args.only)
    write_atomically(args.out, lambda handle: json.dump(data, handle, indent=1))
    print(f"{data['killed']} of {data['mutants']} mutants killed ({data['score']:.0%}); {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
