"""Planning cost against the model's size (``python -m benchmarks --only pieces``).

The four-state Van de Vusse CSTR and the six-state pair in series (tests/data, pythonfmu), each identified by
the adaptive method refined to a fixed number of pieces (``piece_budget`` N with a target it cannot reach, so
that it splits until N; fewer when it runs out of useful splits), then ``orchestrator schedule`` with the plant
check on a fresh pair table, in its own process: the process's wall time, the pairs' and the sequencing's and
the check's times from its JSON, the encoding and processes the size chose (``MILPSettings.for_model``) and the
accepted plan's profit.  Targets (issue 41): six states at 48 pieces in 10 s or less.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from solvers.scheduling.problem import LARGE_HULL_SIZE

from .bench_identify import orchestrator_cli, pythonfmu_folder

PIECES = (6, 12, 24, 48, 96)
PLANTS = ("vdv_cstr", "vdv_series")


def _case(scenario: Path, pieces: int) -> dict:
    folder = scenario.parent
    sized = folder / f"n{pieces}.toml"
    sized.write_text(scenario.read_text().replace('_adaptive"', f'_n{pieces}"', 1)
                     + f"\n[identification.adaptive]\npiece_budget = {pieces}\ntarget = 0.001\n"
                       "jacobian_target = 0.001\n")
    cache = folder / f"pwa_n{pieces}"
    orchestrator_cli("identify", sized, "--cache-dir", cache, "--json", folder / f"fit_n{pieces}.json", cwd=folder)
    fit = json.loads((folder / f"fit_n{pieces}.json").read_text())
    made = fit["model"]["metrics"]["pieces"]
    size = made * len(fit["model"]["bounds"]) * len(fit["model"]["coefficients"][0])
    row = {"pieces": made, "asked": pieces, "hull_size_per_step": size,
           "encoding": "bigm" if size > LARGE_HULL_SIZE else "hull"}
    started = time.perf_counter()
    try:
        out = orchestrator_cli("schedule", sized, "--cache-dir", cache, "--json", folder / f"plan_n{pieces}.json",
                            cwd=folder)
    except RuntimeError as error:  # a model the plant check refuses is a result too
        return {**row, "process_wall_s": time.perf_counter() - started, "error": str(error).split(": error: ")[-1]}
    wall = time.perf_counter() - started
    plan = json.loads((folder / f"plan_n{pieces}.json").read_text())
    solver = plan["solver"]
    check = solver.get("plant_check") or {}
    return {**row, "process_wall_s": wall, "transitions_s": solver.get("transition_time"),
            "plant_check_s": check.get("check_time_s"), "sequence": plan.get("sequence"),
            "profit": plan["economics"]["profit"], "confirmed": "confirmed" in out}


def run() -> dict:
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for plant in PLANTS:
            scenario = pythonfmu_folder(plant, Path(tmp))
            results[plant] = [_case(scenario, n) for n in PIECES]
    return {"plants": results, "target": {"vdv_series_48_pieces_s": 10.0}}


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
