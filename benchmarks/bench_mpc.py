"""Table 9 analogue: fast MPC (the compiled step on DAQP) against explicit MPC and a naive baseline.

Per case (SISO and MIMO, the paper's transitions, on the FMU plant), in one run:
- FastMPC: median and 99th-percentile microseconds per control step and per whole transition
  (the steps until the state stays in a 1 % band), with the QP solver's own time;
- the naive baseline: the same QP handed to a fresh ``qpsolvers.solve_qp(..., solver="piqp")``
  every step (timed on the same step data, not applied);
- ExplicitMPC (PPOPT) with a short horizon, offline time and regions, and FastMPC with that
  same horizon for a like-for-like online comparison;
- local-piece against LTV fast MPC in closed loop (tracking cost and settling time).
Then every peer QP solver on the same QPs (:mod:`benchmarks.bench_qp`, also ``--only qp``), every law of each case
offline (into an empty cache, then loaded from it) and Table 9
against the horizon N = 1..20 on each case (regions, offline time, memory, online step of
both controllers, the crossover).
"""

from __future__ import annotations

import numpy as np

from orchestrator.pipeline.identification import default_cache_dir
from studies.transition_study import PAPER_TABLE9, TRANSITIONS, compare_controllers, discrete_setup
from solvers.mpc import ExplicitMPC, FastMPC, MPCSettings

from .bench_qp import peer_study


def bench_case(name: str) -> dict:
    numbers, _ = compare_controllers(name)
    return {**numbers, "paper": PAPER_TABLE9[name]}


HORIZONS = (1, 2, 4, 8, 12, 16, 20)


def scaling_study(case: str, max_offline_s: float = 400.0, points: int = 400) -> dict:
    """Table 9 against the horizon N (control horizon min(N, 2)) on one case, fast against explicit in the same run.

    The law is the one of the piece holding the first transition's target (MIMO 3 -> 1: A;
    SISO 2 -> 5: E); offline time is PPOPT's and the tree's (solved here, or as recorded in the
    law cache).  Online: both controllers, interleaved, at the same random (x, u_prev) of that
    piece towards random reference previews.  Stops after a law that took `max_offline_s`.
    """
    from solvers.errors import SolverFailure

    scenario, discrete, bounds = discrete_setup(case)
    target = scenario.plant.product(TRANSITIONS[case][0][1])
    piece, _ = discrete.model.locate_point(np.concatenate([target.x, target.u]))
    rng = np.random.default_rng(0)
    rows = []
    for N in HORIZONS:
        settings = MPCSettings(horizon=N, control_horizon=min(N, 2))
        explicit = ExplicitMPC(discrete, *bounds, settings)
        try:
            explicit.prepare([piece], cache_dir=default_cache_dir() / "explicit")
        except SolverFailure as error:
            rows.append({"N": N, "error": str(error)})
            continue
        law = explicit.laws[piece]
        fast = FastMPC(discrete, *bounds, settings)
        fast.prepare([piece])
        box = law.box[: explicit.fast.nx + explicit.fast.nu]
        x_box = explicit.fast.x_bounds
        times = {"explicit": [], "fast": []}
        for _ in range(points):
            z = box[:, 0] + rng.random(len(box)) * (box[:, 1] - box[:, 0])
            reference = x_box[:, 0] + rng.random((N, len(x_box))) * (x_box[:, 1] - x_box[:, 0])
            for name, controller in (("explicit", explicit), ("fast", fast)):
                controller.reset()
                times[name].append(controller.control(z[:len(x_box)], z[len(x_box):], reference)[1].step_time_s)
        explicit_us, fast_us = (float(np.median(times[k]) * 1e6) for k in ("explicit", "fast"))
        rows.append({"N": N, "control_horizon": settings.control_horizon, "regions": law.n_regions,
                     "tree": len(law.tree.dim) > 0, "offline_s": law.offline_time_s,
                     "memory_bytes": law.nbytes, "explicit_step_median_us": explicit_us,
                     "fast_step_median_us": fast_us, "explicit_over_fast": explicit_us / fast_us})
        if law.offline_time_s > max_offline_s:
            break
    measured = [r for r in rows if "regions" in r]
    slower = [r["N"] for r in measured if r["explicit_over_fast"] > 1]
    return {"case": case, "piece": piece, "rows": rows,
            "online_crossover_N": slower[0] if slower else None,
            "crossover": (f"explicit slower online from N = {slower[0]}" if slower else
                          f"explicit faster online at every N measured (up to {measured[-1]['N']}); its cost is "
                          f"offline: {measured[-1]['offline_s']:.0f} s and {measured[-1]['regions']} regions per law "
                          f"at N = {measured[-1]['N']}")}


def offline_study(case: str) -> dict:
    """Every law of `case` at the run's settings: solved into an empty cache (both cores), then loaded from it."""
    import os
    import tempfile
    from pathlib import Path

    from orchestrator.pipeline.controllers import EXPLICIT_SETTINGS

    _, discrete, bounds = discrete_setup(case)
    with tempfile.TemporaryDirectory() as folder:
        solved = ExplicitMPC(discrete, *bounds, EXPLICIT_SETTINGS)
        first = solved.prepare(cache_dir=Path(folder), workers=os.cpu_count() or 1)
        loaded = ExplicitMPC(discrete, *bounds, EXPLICIT_SETTINGS).prepare(cache_dir=Path(folder))
    summary = solved.summary()
    return {"case": case, "laws": summary.laws, "regions_total": summary.regions_total,
            "regions_max": summary.regions_max, "memory_bytes": summary.memory_bytes,
            "offline_wall_s": first.wall_s, "offline_cpu_s": first.solve_s, "cached_load_s": loaded.wall_s,
            "within_120_s": first.wall_s <= 120.0}


def run() -> dict:
    cases = ("siso_paper", "mimo_paper")
    return {"cases": [bench_case(c) for c in cases], "peers": [peer_study(c) for c in cases],
            "offline": [offline_study(c) for c in cases], "scaling": [scaling_study(c) for c in cases]}
