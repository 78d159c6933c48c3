"""Identification at the plants' own size (``python -m benchmarks --only identify``): the adaptive fit
(structure probed on the FMU, per-cell pieces refined around the products) on the paper's SISO and MIMO FMUs
and on the four-state Van de Vusse FMU of tests/data (pythonfmu), each beside the paper's separable grid on
the same cells and box; time, peak memory, pieces, RMS error per equation and the products' steady-state
error against the margin. Each case runs ``orchestrator identify`` in its own process, so that the
reported peak memory is the case's."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DATA = Path(__file__).resolve().parent.parent / "tests" / "data"

#: The built-in scenarios, identified by the adaptive method on their own plants (the paper's grid kept).
BUILTIN = {"siso_cstr": "C_R = 0.01", "mimo_cstr": "C_b = 0.02, T_l = 1.0"}


def _orchestrator(*args, cwd) -> str:
    result = subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                            cwd=cwd, timeout=1800)
    if result.returncode:
        raise RuntimeError(f"orchestrator {' '.join(map(str, args))}: {result.stderr.strip()}")
    return result.stdout


def _identify(scenario: Path, folder: Path) -> dict:
    started = time.perf_counter()
    _orchestrator("identify", scenario, "--json", folder / f"{scenario.stem}.json", "--no-cache", "--cache-dir",
                  folder / "pwa", cwd=folder)
    wall = time.perf_counter() - started
    document = json.loads((folder / f"{scenario.stem}.json").read_text())
    report, metrics = document["report"], document["model"]["metrics"]
    worst = max((max(abs(e) / row["margin"][n] for n, e in row["error"].items() if n in (row["margin"] or {}))
                 for row in report["steady_states"] if row["error"] and row["margin"]), default=None)
    return {"method": report["method"], "pieces": metrics["pieces"], "cells": metrics["cells"],
            "split": report["partitioned"], "rms": metrics["rms"], "fit_time_s": report["wall_time_s"],
            "process_wall_s": wall, "peak_rss_mb": metrics.get("peak_rss_mb"),
            "worst_steady_state_error_margins": worst, "stopped": report.get("stopped")}


def _vdv_folder(folder: Path) -> Path:
    """The Van de Vusse FMU, its spec and products as the walk-through makes them; returns its scenario."""
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(DATA / "vdv_cstr_fmi2.py"), "-d",
                    str(folder)], check=True, capture_output=True, timeout=300)
    _orchestrator("new-plant", "VdvCstr2.fmu", "--inputs", "F,Q_dot", "--disturbance", "d_C_b=C_b", "--name",
                  "vdv_cstr", "--time-unit", "h", cwd=folder)
    text = (folder / "plant.toml").read_text()
    text = re.sub(r'(name = "F"\n)min = .*\nmax = .*\n', r"\1min = 2.0\nmax = 30.0\n", text)
    text = re.sub(r'(name = "Q_dot"\n)min = .*\nmax = .*\n', r"\1min = -3000.0\nmax = 0.0\n", text)
    (folder / "plant.toml").write_text(text)
    _orchestrator("steady-states", "plant.toml", "--at", "A:F=8,Q_dot=-1500", "--at", "B:F=14,Q_dot=-1100",
                  "--at", "C:F=22,Q_dot=-2000", "--write", cwd=folder)
    scenario = folder / "vdv_adaptive.toml"
    scenario.write_text('[scenario]\nname = "vdv_adaptive"\n[plant]\nspec = "plant.toml"\n[control]\n'
                        'sample_time = 0.005\n[scheduling]\nslots = 3\ncycle_time = 8.0\nquality_margin = '
                        '{ C_a = 0.1, C_b = 0.02, T_R = 1.0, T_K = 1.5 }\n')
    return scenario


def _grid_twin(adaptive: Path, result: dict, document: dict, folder: Path) -> Path:
    """The paper's separable grid (IPOPT breakpoints) on the adaptive fit's cells and box."""
    names = document["model"]["input_names"]
    bounds = document["model"]["bounds"]
    cells = ", ".join(f"{n} = {c}" for n, c in zip(result["split"], result["cells"]))
    box = ", ".join(f"{n} = [{lo!r}, {hi!r}]" for n, (lo, hi) in zip(names, bounds))
    text = adaptive.read_text().replace('name = "', 'name = "grid_', 1)
    text += f"[identification]\nmethod = \"grid\"\ncells = {{ {cells} }}\nbounds = {{ {box} }}\n"
    twin = folder / f"grid_{adaptive.stem}.toml"
    twin.write_text(text)
    return twin


def run() -> dict:
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        scenarios = {}
        for name, margin in BUILTIN.items():
            path = folder / f"{name}_adaptive.toml"
            path.write_text(f'[scenario]\nname = "{name}_adaptive"\n[plant]\nspec = "{name}"\n'
                            f'[scheduling]\ncycle_time = 10.0\nquality_margin = {{ {margin} }}\n')
            scenarios[name] = path
        scenarios["vdv_cstr"] = _vdv_folder(folder)
        for name, path in scenarios.items():
            adaptive = _identify(path, folder)
            document = json.loads((folder / f"{path.stem}.json").read_text())
            grid = _identify(_grid_twin(path, adaptive, document, folder), folder)
            rows[name] = {"adaptive": adaptive, "paper_grid_same_cells": grid,
                          "states": len(document["model"]["output_names"])}
    return rows


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
