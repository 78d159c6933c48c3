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

from orchestrator import load_scenario
from orchestrator.identification import identify_plant
from plant_models import open_plant
from solvers.mpc import ExplicitMPC, FastMPC, MPCSettings

TRANSITIONS = {"siso_paper": [("B", "E"), ("E", "D")], "mimo_paper": [("C", "A"), ("A", "B")]}
STEPS = 120


def _setup(name):
    scenario = load_scenario(name)
    with open_plant(scenario.plant) as plant:
        model = identify_plant(scenario, plant).model
    spec = scenario.plant
    bounds = (np.column_stack([spec.x_min, spec.x_max]), np.column_stack([spec.u_min, spec.u_max]), spec.du_max)
    return scenario, model.discretize(scenario.control.sample_time), bounds


def _naive(controller, x, u_prev, target):
    """Two naive steps on the QP the controller would solve at (x, u_prev), timed.

    Returns (a fresh ``qpsolvers.solve_qp`` on prebuilt matrices, the same with the QP also
    built for the step, as a controller that sets nothing up in advance does).
    """
    import qpsolvers

    piece, _ = controller.model.model.locate_point(np.concatenate([x, u_prev]))
    started = time.perf_counter()
    data = controller._condense([piece] * controller.N)
    built = time.perf_counter() - started
    c, h_l, h_u = (v.copy() for v in controller.qp_vectors(data, x, u_prev, target, [piece] * controller.N))
    lower, upper = np.isfinite(h_l), np.isfinite(h_u)
    G = np.vstack([data.G[upper], -data.G[lower]])
    h = np.concatenate([h_u[upper], -h_l[lower]])
    x_l, x_u = (v.copy() for v in controller.variable_bounds(u_prev))
    started = time.perf_counter()
    qpsolvers.solve_qp(np.asarray(data.P), c, G, h, lb=x_l, ub=x_u, solver="piqp")
    solved = time.perf_counter() - started
    return solved, solved + built


def _closed_loop(scenario, controller, start, target, *, naive=False):
    spec, h = scenario.plant, scenario.control.sample_time
    band = np.maximum(0.01 * np.abs(target.x), 1e-3)
    step_times, solve_times, naive_times, states, visited = [], [], [], [], []
    with open_plant(spec, x0=start.x, u0=start.u) as plant:
        x, u = start.x.copy(), start.u.copy()
        for _ in range(STEPS):
            visited.append((x, u))
            u, info = controller.control(x, u, target.x, target.u)
            step_times.append(info.step_time_s)
            solve_times.append(info.solve_time_s)
            x = plant.step(u, h).copy()
            states.append(x)
    if naive:  # afterwards, on the visited points, so that it does not disturb the timed loop
        naive_times = [_naive(controller, x, u, target.x) for x, u in visited]
    states = np.array(states)
    outside = np.flatnonzero(np.any(np.abs(states - target.x) > band, axis=1))
    settle = int(outside[-1]) + 1 if len(outside) else 0
    scale = controller.x_scale if hasattr(controller, "x_scale") else controller.fast.x_scale
    naive = np.array(naive_times).reshape(-1, 2)
    return {"step_times": step_times, "solve_times": solve_times, "naive_times": naive[:, 0],
            "naive_rebuild_times": naive[:, 1],
            "settle_steps": settle, "transition_time_s": float(np.sum(step_times[:max(settle, 1)])),
            "tracking_cost": float(np.sum(((states - target.x) / scale) ** 2)), "final_state": states[-1].tolist()}


def _summary(runs, key):
    values = np.concatenate([r[key] for r in runs]) * 1e6
    return {"median_us": float(np.median(values)), "p99_us": float(np.percentile(values, 99))} if len(values) else None


def _transition_summary(runs):
    values = np.array([r["transition_time_s"] for r in runs]) * 1e6
    return {"median_us": float(np.median(values)), "max_us": float(np.max(values)),
            "settle_steps": [r["settle_steps"] for r in runs]}


def bench_case(name: str) -> dict:
    scenario, discrete, bounds = _setup(name)
    spec = scenario.plant
    pairs = [(spec.product(a), spec.product(b)) for a, b in TRANSITIONS[name]]
    fast_settings = MPCSettings(horizon=20)
    fast_runs = []
    for a, b in pairs:
        controller = FastMPC(discrete, *bounds, fast_settings)
        controller.prepare()  # every piece's matrices and solvers up front, as a controller deployed
        fast_runs.append(_closed_loop(scenario, controller, a, b, naive=True))
    ltv_runs = [_closed_loop(scenario, FastMPC(discrete, *bounds, MPCSettings(horizon=20, mode="ltv")), a, b)
                for a, b in pairs]
    short = MPCSettings(horizon=4, control_horizon=2)
    explicit = ExplicitMPC(discrete, *bounds, short)
    offline_started = time.perf_counter()
    for a, b in pairs:  # offline: build the laws of the pieces the transitions visit
        _closed_loop(scenario, explicit, a, b)
    explicit_total = time.perf_counter() - offline_started
    explicit_runs = [_closed_loop(scenario, explicit, a, b) for a, b in pairs]
    offline = float(sum(law.offline_time_s for law in explicit.laws.values()))
    short_fast_runs = []
    for a, b in pairs:
        controller = FastMPC(discrete, *bounds, short)
        controller.prepare()
        short_fast_runs.append(_closed_loop(scenario, controller, a, b))
    fast_step = _summary(fast_runs, "step_times")
    naive_step = _summary(fast_runs, "naive_times")
    rebuild_step = _summary(fast_runs, "naive_rebuild_times")
    piqp = _summary(fast_runs, "solve_times")
    return {
        "case": name,
        "transitions": TRANSITIONS[name],
        "fast_mpc_N20": {"step": fast_step, "piqp_solve": piqp, "transition": _transition_summary(fast_runs),
                         "step_over_piqp_solve": fast_step["median_us"] / piqp["median_us"],
                         "naive_over_fast": naive_step["median_us"] / fast_step["median_us"],
                         "naive_rebuild_over_fast": rebuild_step["median_us"] / fast_step["median_us"]},
        "naive_solve_qp_N20": {"step": naive_step},
        "naive_build_and_solve_qp_N20": {"step": rebuild_step},
        "ltv_fast_mpc_N20": {"step": _summary(ltv_runs, "step_times"), "transition": _transition_summary(ltv_runs),
                             "tracking_cost": [r["tracking_cost"] for r in ltv_runs]},
        "local_tracking_cost": [r["tracking_cost"] for r in fast_runs],
        "explicit_mpc_N4": {"step": _summary(explicit_runs, "step_times"),
                            "transition": _transition_summary(explicit_runs),
                            "laws": len(explicit.laws),
                            "regions": [law.n_regions for law in explicit.laws.values()],
                            "offline_time_s": offline, "offline_run_wall_s": explicit_total},
        "fast_mpc_N4": {"step": _summary(short_fast_runs, "step_times"),
                        "piqp_solve": _summary(short_fast_runs, "solve_times")},
        "paper": {"siso_paper": {"fast_step_s": 0.000279, "fast_transition_s": 0.0636},
                  "mimo_paper": {"fast_step_s": 0.00045, "fast_transition_s": 0.028, "mp_step_s": 0.016,
                                 "mp_transition_s": 0.437, "regions_3_to_1": 38}}[name],
    }


def scaling_study(max_offline_s: float = 60.0) -> list[dict]:
    """Explicit regions, offline and online time, memory against FastMPC over the horizon (MIMO, 3 -> 1)."""
    scenario, discrete, bounds = _setup("mimo_paper")
    spec = scenario.plant
    start, target = spec.product("C"), spec.product("A")
    piece, _ = discrete.model.locate_point(np.concatenate([start.x, start.u]))
    rows = []
    rng = np.random.default_rng(0)
    box = np.concatenate([bounds[0], bounds[1]])
    for N in (1, 2, 4, 8, 16):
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
