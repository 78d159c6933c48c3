"""Identification at the plants' own size (``python -m benchmarks --only identify``): the adaptive fit
(structure probed on the FMU, per-cell pieces refined around the products) on the paper's SISO and MIMO FMUs,
the four-state Van de Vusse FMU, the six-state pair of Van de Vusse CSTRs in series and the four-state
polymerization CSTR graded by its molecular weight (states over five orders of magnitude) of tests/data
(pythonfmu), each beside the paper's separable grid (IPOPT breakpoints) on the same cells and box; time, peak memory,
pieces, RMS error per equation, every product's steady-state error against its band and the schedule's time.
Each case runs ``orchestrator identify`` in its own process, so that the reported peak memory is the case's."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from orchestrator.pipeline.fit_report import SteadyStateError, steady_state_errors

DATA = Path(__file__).resolve().parent.parent / "tests" / "data"

#: The paper's scenarios, identified by the adaptive method instead of their grid (everything else kept).
BUILTIN = ("siso_paper", "mimo_paper")
SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


def orchestrator_cli(*args, cwd) -> str:
    result = subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                            cwd=cwd, timeout=1800)
    if result.returncode:
        raise RuntimeError(f"orchestrator {' '.join(map(str, args))}: {result.stderr.strip()}")
    return result.stdout


def _identify(scenario: Path) -> dict:
    folder = scenario.parent
    started = time.perf_counter()
    orchestrator_cli("identify", scenario, "--json", folder / f"{scenario.stem}.json", "--no-cache", "--cache-dir",
                  folder / "pwa", cwd=folder)
    wall = time.perf_counter() - started
    document = json.loads((folder / f"{scenario.stem}.json").read_text())
    fit, metrics = document["report"], document["model"]["metrics"]  # identify's JSON (FitReport.to_dict)
    rows = [SteadyStateError(**row) for row in fit["steady_states"]]
    return {"method": fit["method"], "pieces": metrics["pieces"], "cells": metrics["cells"],
            "split": fit["partitioned"], "rms": metrics["rms"], "fit_time_s": fit["wall_time_s"],
            "process_wall_s": wall, "peak_rss_mb": metrics.get("peak_rss_mb"),
            "worst_steady_state_error_margins": _worst(rows),
            "steady_state_error_margins_per_product": _per_product(rows),
            "stopped": fit.get("stopped")}


@dataclass(frozen=True)
class ThirdParty:
    """A pythonfmu plant of tests/data, walked through as the README does."""

    script: str
    model: str
    inputs: tuple[str, ...]
    """The manipulated inputs (new-plant's --inputs)."""
    bounds: dict
    """The bounds a user gives the variables new-plant marks 'assumed' (inputs, and states or outputs)."""
    products: tuple[str, ...]
    """steady-states' --at arguments."""
    margins: str
    """The scenario's quality_margin table."""
    rates: tuple[float, ...]
    demands: tuple[float, ...]
    prices: tuple[float, ...]
    sample_time: float = 0.005
    cycle_time: float = 8.0
    max_transition_time: float = 0.6


PYTHONFMU = {
    "vdv_cstr": ThirdParty("vdv_cstr_fmi2.py", "VdvCstr2", ("F", "Q_dot"), {"F": (2.0, 30.0), "Q_dot": (-3000.0, 0.0)},
                           ("A:F=8,Q_dot=-1500", "B:F=14,Q_dot=-1100", "C:F=22,Q_dot=-2000"),
                           "C_a = 0.1, C_b = 0.02, T_R = 1.0, T_K = 1.5", (80.0, 140.0, 220.0), (20.0, 30.0, 40.0),
                           (10.0, 9.0, 8.0)),
    "vdv_series": ThirdParty("vdv_series_fmi2.py", "VdvSeries2", ("F", "Q_dot"),
                             {"F": (2.0, 40.0), "Q_dot": (-3000.0, 3000.0)},
                             ("A:F=10,Q_dot=-500", "B:F=15,Q_dot=0", "C:F=22,Q_dot=500"),
                             "C_a1 = 0.1, C_b1 = 0.03, T_1 = 1.0, C_a2 = 0.1, C_b2 = 0.02, T_2 = 1.0",
                             (100.0, 150.0, 220.0), (20.0, 30.0, 40.0), (10.0, 9.0, 8.0)),
    "polymer_cstr": ThirdParty("polymer_cstr_fmi2.py", "PolymerCstr2", ("F_I",),
                               {"C_m": (4.0, 7.0), "C_I": (0.0, 0.6), "D0": (0.0, 0.008), "D1": (10.0, 100.0),
                                "F_I": (0.002, 0.08), "MW": (10000.0, 60000.0)},
                               ("MW15:MW=15000", "MW25:MW=25000", "MW35:MW=35000", "MW45:MW=45000"),
                               'MW = "3 %"', (1.0,) * 4, (0.2,) * 4, (30.0, 32.0, 34.0, 36.0), sample_time=0.01,
                               cycle_time=10.0, max_transition_time=1.0),
}


def _per_product(rows) -> dict:
    """Per product, the largest steady-state error over its band of steady_state_errors' rows (on the variables its
    grade bounds)."""
    return {row.product: max(abs(e) / row.margin[n] for n, e in row.error.items() if n in row.margin)
            for row in rows if row.error and row.margin}


def _worst(rows) -> float | None:
    """The largest steady-state error over the band of steady_state_errors' rows."""
    return max(_per_product(rows).values(), default=None)


def pythonfmu_folder(name: str, folder: Path) -> Path:
    """The FMU, its spec and products as the README's walk-through makes them; returns its scenario."""
    plant = PYTHONFMU[name]
    folder = folder / name
    folder.mkdir()
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(DATA / plant.script), "-d", str(folder)],
                   check=True, capture_output=True, timeout=300)
    orchestrator_cli("new-plant", f"{plant.model}.fmu", "--inputs", ",".join(plant.inputs), "--name", name,
                  "--time-unit", "h", cwd=folder)
    text = (folder / "plant.toml").read_text()
    for variable, (lo, hi) in plant.bounds.items():
        text = re.sub(rf'(name = "{variable}"[^\n]*\n)min = .*\nmax = .*\n', rf"\g<1>min = {lo}\nmax = {hi}\n", text)
    (folder / "plant.toml").write_text(text)
    orchestrator_cli("steady-states", "plant.toml", *[arg for at in plant.products for arg in ("--at", at)], "--write",
                  cwd=folder)
    scenario = folder / f"{name}_adaptive.toml"
    names = [at.split(":", 1)[0] for at in plant.products]
    economics = "".join(f"[economics.products.{p}]\nproduction_rate = {rate}\ndemand_rate = {demand}\nprice = {price}\n"
                        for p, rate, demand, price in zip(names, plant.rates, plant.demands, plant.prices))
    scenario.write_text(f'[scenario]\nname = "{name}_adaptive"\n[plant]\nspec = "plant.toml"\n[control]\n'
                        f'sample_time = {plant.sample_time}\nthreshold = 0.3\n[scheduling]\nslots = {len(names)}\n'
                        f'cycle_time = {plant.cycle_time}\nquality_margin = {{ {plant.margins} }}\n'
                        f'transition_steps = 20\nmax_transition_time = {plant.max_transition_time}\n' + economics)
    return scenario


def _schedule(scenario: Path) -> dict:
    """`orchestrator schedule` on the cached adaptive model: its process's wall time and the plan."""
    folder = scenario.parent
    started = time.perf_counter()
    out = orchestrator_cli("schedule", scenario, "--cache-dir", folder / "pwa", "--json", folder / "schedule.json",
                        cwd=folder)
    wall = time.perf_counter() - started
    document = json.loads((folder / "schedule.json").read_text())
    return {"process_wall_s": wall, "sequence": document.get("sequence"), "confirmed": "confirmed" in out,
            "solve_time_s": document.get("solver", {}).get("wall_time")}


#: The paper's grid fits quadrature points on every cell of every split variable (at least 3 per axis): above
#: this many split variables it samples the FMU more than 10^4 times per cell and is left out.
GRID_MAX_SPLIT = 3


def _grid_twin(adaptive: Path, result: dict, document: dict) -> Path:
    """The paper's separable grid on the adaptive fit's cells and box (least squares, uniform breakpoints kept
    where the adaptive fit put its own: the comparison is of the pieces' form, not of the breakpoints)."""
    names = document["model"]["input_names"]
    bounds = document["model"]["bounds"]
    cells = ", ".join(f"{n} = {c}" for n, c in zip(result["split"], result["cells"]))
    box = ", ".join(f"{n} = [{lo!r}, {hi!r}]" for n, (lo, hi) in zip(names, bounds))
    text = adaptive.read_text().replace('name = "', 'name = "grid_', 1)
    text += (f"[identification]\nmethod = \"grid\"\ncells = {{ {cells} }}\nbounds = {{ {box} }}\n"
             "optimize_breakpoints = false\nvalidation_points = 2000\n")
    twin = adaptive.parent / f"grid_{adaptive.stem}.toml"
    twin.write_text(text)
    return twin


def _independent_cells(scenario: Path, document: dict, points: int = 4000) -> dict:
    """An independent per-cell affine least-squares fit on the adaptive model's cells: plain numpy lstsq per
    cell on a fresh uniform random sample of the FMU's f (no anchors, no weights), RMS on a held-out half."""
    import numpy as np

    from orchestrator import load_scenario
    from plant_models import open_plant
    from solvers.pwa import PWAModel

    model = PWAModel.from_dict(document["model"])
    rng = np.random.default_rng(7)
    z = model.bounds[:, 0] + rng.random((points, model.n_inputs)) * np.ptp(model.bounds, axis=1)
    with open_plant(load_scenario(scenario).plant) as plant:
        nx = plant.n_states
        f = np.reshape(plant.derivatives(z[:, :nx], z[:, nx:]), (points, nx))
    cells = model.locate(z)
    fit, held = np.arange(points) % 2 == 0, np.arange(points) % 2 == 1
    design = np.column_stack([z, np.ones(points)])
    coefficients = np.zeros_like(model.coefficients)
    for cell in range(model.n_pieces):
        rows = fit & (cells == cell)
        coefficients[cell] = np.linalg.lstsq(design[rows], f[rows], rcond=None)[0].T
    independent = PWAModel(bounds=model.bounds, partitioned=model.partitioned, breakpoints=model.breakpoints,
                           coefficients=coefficients, continuity="none", n_states=nx,
                           input_names=model.input_names)
    error = independent.evaluate(z[held]) - f[held]
    own = model.evaluate(z[held]) - f[held]
    scenario_data = load_scenario(scenario)
    margin = scenario_data.scheduling.quality_margin
    return {"rms": np.sqrt((error ** 2).mean(axis=0)).tolist(),
            "adaptive_rms_same_points": np.sqrt((own ** 2).mean(axis=0)).tolist(),
            "worst_steady_state_error_margins": _worst(steady_state_errors(independent, scenario_data.plant.products,
                                                                           margin))}


def run() -> dict:
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        scenarios = {}
        for name in BUILTIN:
            (folder / name).mkdir()
            path = folder / name / f"{name}_adaptive.toml"
            text = re.sub(r"\n\[identification\]\n(?:(?!\[).*\n)*", "\n", (SCENARIOS / f"{name}.toml").read_text())
            path.write_text(text.replace(f'name = "{name}"', f'name = "{name}_adaptive"'))
            scenarios[name] = path
        for name in PYTHONFMU:
            scenarios[name] = pythonfmu_folder(name, folder)
        for name, path in scenarios.items():
            adaptive = _identify(path)
            document = json.loads((path.parent / f"{path.stem}.json").read_text())
            row = {"states": len(document["model"]["output_names"]), "adaptive": adaptive,
                   "independent_per_cell_lstsq": _independent_cells(path, document), "schedule": _schedule(path)}
            if len(adaptive["split"]) <= GRID_MAX_SPLIT:
                row["paper_grid_same_cells"] = _identify(_grid_twin(path, adaptive, document))
            rows[name] = row
    return rows


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
