"""Table 9 analogue: fast MPC (PIQP set up once per piece) against explicit MPC and a naive baseline.

Per case (SISO and MIMO, the paper's transitions, on the FMU plant), in one run:
- FastMPC: median and 99th-percentile microseconds per control step and per whole transition
  (the steps until the state stays in a 1 % band), with PIQP's own solve time;
- the naive baseline: the same QP handed to a fresh ``qpsolvers.solve_qp(..., solver="piqp")``
  every step (timed on the same step data, not applied);
- ExplicitMPC (PPOPT) with a short horizon, offline time and regions, and FastMPC with that
  same horizon for a like-for-like online comparison;
- local-piece against LTV fast MPC in closed loop (tracking cost and settling time).
Then the scaling study over the horizon on the MIMO case.
"""

from __future__ import annotations

import time

import numpy as np

from orchestrator.transition_study import PAPER_TABLE9, compare_controllers, discrete_setup
from solvers.mpc import ExplicitMPC, FastMPC, MPCSettings


def bench_case(name: str) -> dict:
    numbers, _ = compare_controllers(name)
    return {**numbers, "paper": PAPER_TABLE9[name]}


def scaling_study(max_offline_s: float = 60.0) -> list[dict]:
    """Explicit regions, offline and online time, memory against FastMPC over the horizon (MIMO, 3 -> 1)."""
    scenario, discrete, bounds = discrete_setup("mimo_paper")
    spec = scenario.plant
    start, target = spec.product("C"), spec.product("A")
    piece, _ = discrete.model.locate_point(np.concatenate([start.x, start.u]))
    rows = []
    rng = np.random.default_rng(0)
    box = np.concatenate([bounds[0], bounds[1]])
    for N in (1, 2, 4, 8, 16, 32, 64):
        settings = MPCSettings(horizon=N, control_horizon=N, state_constraint_stride=1)
        explicit = ExplicitMPC(discrete, *bounds, settings)
        started = time.perf_counter()
        law = explicit.prepare(piece, target.x)
        offline = time.perf_counter() - started
        fast = FastMPC(discrete, *bounds, settings)
        explicit_times, fast_times = [], []
        for _ in range(300):
            theta = box[:, 0] + rng.random(4) * (box[:, 1] - box[:, 0])
            if discrete.model.locate_point(theta)[0] != piece:
                continue
            explicit_times.append(explicit.control(theta[:2], theta[2:], target.x)[1].step_time_s)
            fast_times.append(fast.control(theta[:2], theta[2:], target.x)[1].step_time_s)
        rows.append({"N": N, "control_horizon": settings.control_horizon, "regions": law.n_regions,
                     "offline_s": offline, "explicit_online_median_us": float(np.median(explicit_times) * 1e6),
                     "fast_online_median_us": float(np.median(fast_times) * 1e6), "explicit_memory_bytes": law.nbytes})
        if offline > max_offline_s:
            break
    return rows


def run() -> dict:
    return {"cases": [bench_case("siso_paper"), bench_case("mimo_paper")], "scaling": scaling_study()}
