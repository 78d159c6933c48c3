"""PWA identification: fit times against the paper's, Table 1 (locating a piece), error versus pieces.

- ``siso_fit``: the SISO right-hand side sampled from the FMU, 10 x 10 cells (paper: 3.4 s with
  GAMS/IPOPT; target 1 s or less here).
- ``fit_3d``: a 3-D analytic function on 10 x 10 x 10 cells (target 60 s or less).
- ``table1``: locating points in a 3-D grid with 10, 100 and 200 points per axis, binary search
  (`PWAModel.locate`) against enumeration of every cell, in the same run (target 2 us or less
  per point on the 200-point grid).
- ``error_vs_pieces``: RMS error against number of pieces for the paper's rectangular grid
  (optimized and uniform breakpoints) and the simplicial alternative, on both plants.
"""

from __future__ import annotations

import time

import numpy as np

from studies.reproduce import PAPER_TABLE1, locate_study
from plant_models import builtin_spec, open_plant
from solvers.pwa import identify

THREE_D_BOUNDS = [[0.0, 3.0], [-1.0, 1.0], [0.0, 2.0]]


def three_d_function(z):
    return np.exp(z[:, 0]) + z[:, 1] ** 3 + np.sin(2 * z[:, 2]) + 0.2 * z[:, 0] * z[:, 1]


def _plant_function(plant):
    nx = plant.n_states
    return lambda z: plant.derivatives(z[:, :nx], z[:, nx:])


def _sample_box(spec):
    return np.array([(s.min, s.max) for s in spec.states] + [(u.min, u.max) for u in spec.inputs])


def siso_fit() -> dict:
    spec = builtin_spec("siso_cstr")
    with open_plant(spec) as plant:
        f = _plant_function(plant)
        started = time.perf_counter()
        model = identify(f, _sample_box(spec), 10, n_states=1)
        wall = time.perf_counter() - started
    return {"cells": [10, 10], "pieces": model.n_pieces, "wall_time_s": wall, "nlp_time_s": model.metrics["nlp_time_s"],
            "ipopt_iterations": model.metrics["ipopt_iterations"], "rms": model.metrics["rms"][0],
            "paper_time_s": 3.4, "target_s": 1.0, "meets_target": wall <= 1.0}


def fit_3d() -> dict:
    started = time.perf_counter()
    model = identify(three_d_function, THREE_D_BOUNDS, 10)
    wall = time.perf_counter() - started
    return {"cells": [10, 10, 10], "pieces": model.n_pieces, "wall_time_s": wall,
            "nlp_time_s": model.metrics["nlp_time_s"], "ipopt_iterations": model.metrics["ipopt_iterations"],
            "rms": model.metrics["rms"][0], "uniform_rms": model.metrics["uniform"]["rms"][0],
            "target_s": 60.0, "meets_target": wall <= 60.0}


def table1() -> list[dict]:
    """Table 1 through :func:`studies.reproduce.locate_study` (100,000 points per grid)."""
    rows = []
    for points_per_axis in (10, 100, 200):
        row = locate_study(points_per_axis)
        paper = PAPER_TABLE1[points_per_axis]
        row.update({"paper_binary_s": paper[0], "paper_enumeration_s": paper[1],
                    "target_us": 2.0 if points_per_axis == 200 else None})
        rows.append(row)
    return rows


def error_vs_pieces() -> list[dict]:
    rows = []
    studies = {
        "siso_cstr": [("rectangular", dict(partitioned=None), [2, 4, 6, 10, 16]),
                      ("simplicial", dict(partition="simplicial"), [2, 4, 6, 10, 16])],
        "mimo_cstr": [("rectangular C_b only (paper)", dict(partitioned=[0], continuity="reference"), [3, 6, 10]),
                      ("rectangular all inputs", dict(partitioned=None), [2, 3, 4]),
                      ("simplicial all inputs", dict(partition="simplicial"), [2, 3, 4])],
    }
    for plant_name, methods in studies.items():
        spec = builtin_spec(plant_name)
        with open_plant(spec) as plant:
            f = _plant_function(plant)
            bounds = _sample_box(spec)
            for method, options, cell_counts in methods:
                for cells in cell_counts:
                    started = time.perf_counter()
                    model = identify(f, bounds, cells, n_states=plant.n_states, validation_points=5000, **options)
                    uniform = model.metrics.get("uniform") or {}
                    rows.append({"plant": plant_name, "method": method, "cells_per_axis": cells,
                                 "pieces": model.n_pieces, "rms": model.metrics["rms"],
                                 "max_abs": model.metrics["max_abs"], "uniform_rms": uniform.get("rms"),
                                 "wall_time_s": time.perf_counter() - started})
    return rows


def run() -> dict:
    return {"siso_fit": siso_fit(), "fit_3d": fit_3d(), "table1": table1()}


def run_study() -> dict:
    return {"error_vs_pieces": error_vs_pieces()}
