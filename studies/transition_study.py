"""The paper's product transitions under each inner controller, on the FMU (Table 9, Figs. 8-9, 14-15).

One closed loop per transition: the plant starts at one product's steady state and the
controller drives it to the next one's (a fixed target, as in the paper's figures).  Each run
records the trajectory and the time every control step took; ``compare_controllers`` runs the
paper's transitions for FastMPC (N = 20, the compiled step on DAQP), the naive baselines,
LTV FastMPC and ExplicitMPC (N = 4) and returns the Table 9 numbers.  Shared by
``python -m benchmarks --only mpc`` and ``orchestrator reproduce``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from dataclasses import dataclass

import numpy as np

from plant_models import open_plant
from solvers.mpc import ExplicitMPC, FastMPC, MPCSettings, StepQP
from solvers.mpc.info import INFO_STEP_TIME

from orchestrator.loops.engine import ClosedLoop
from orchestrator.pipeline import Pipeline
from orchestrator.pipeline.identification import default_cache_dir

__all__ = ["PAPER_TABLE9", "TRANSITIONS", "TransitionRun", "closed_loop_transition", "compare_controllers",
           "discrete_setup"]

#: The paper's transition figures: SISO 2 -> 5 and 5 -> 4 (Figs. 8-9), MIMO 3 -> 1 and 1 -> 2 (Figs. 14-15).
TRANSITIONS = {"siso_paper": [("B", "E"), ("E", "D")], "mimo_paper": [("C", "A"), ("A", "B")]}
#: The paper's numbers (1.86 GHz PC): SISO in the text before Fig. 8, MIMO in Table 9 and Fig. 17.
PAPER_TABLE9 = {"siso_paper": {"fast_step_s": 0.000279, "fast_transition_s": 0.0636},
                "mimo_paper": {"fast_step_s": 0.00045, "fast_transition_s": 0.028, "mp_step_s": 0.016,
                               "mp_transition_s": 0.437, "regions_3_to_1": 38}}
#: Control steps per transition run (2.4 h SISO, long past settling on both cases).
STEPS = 120


@dataclass
class TransitionRun:
    """One closed-loop transition on the FMU.

    Attributes
    ----------
    time_h : ndarray (steps + 1,)
        Sample times from the start, h.
    x, u : ndarray
        Plant states (steps + 1, n) and applied inputs (steps, m).
    x_target, u_target : ndarray
        The target product's steady state.
    step_times, solve_times : ndarray (steps,)
        Wall time of each controller step and the QP solver's own time, s.
    naive_times, naive_rebuild_times : ndarray
        The naive baselines on the visited points (empty unless asked for), s.
    settle_steps : int
        Steps until the state stays in a 1 % band of the target.
    tracking_cost : float
        Sum over the run of the squared scaled state error.
    """

    time_h: np.ndarray
    x: np.ndarray
    u: np.ndarray
    x_target: np.ndarray
    u_target: np.ndarray
    step_times: np.ndarray
    solve_times: np.ndarray
    naive_times: np.ndarray
    naive_rebuild_times: np.ndarray
    settle_steps: int
    tracking_cost: float

    @property
    def transition_time_s(self) -> float:
        """Controller time summed over the transition (its settling steps), s."""
        return float(np.sum(self.step_times[:max(self.settle_steps, 1)]))


def discrete_setup(name: str, cache_dir=None):
    """The scenario, its PWA model discretized at the control step, and (x bounds, u bounds, move bounds).

    The bounds are the plant spec's, not narrowed to the model's domain (as ``inner_controller``
    narrows them): the paper's transition study runs inputs up to the spec's bounds.
    """
    pipeline = Pipeline(name, cache_dir=cache_dir)
    scenario, model = pipeline.scenario, pipeline.model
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
    data = controller.condense([piece] * controller.N)
    built = time.perf_counter() - started
    c, h_l, h_u = (v.copy() for v in controller.python_step.qp_vectors(data, x, u_prev, target,
                                                                       [piece] * controller.N, controller.bias))
    x_l, x_u = (v.copy() for v in controller.python_step.variable_bounds(u_prev))
    G, h = StepQP(piece, data.P, c, data.G, h_l, h_u, x_l, x_u).inequalities(with_bounds=False)
    started = time.perf_counter()
    qpsolvers.solve_qp(np.asarray(data.P), c, G, h, lb=x_l, ub=x_u, solver="piqp")
    solved = time.perf_counter() - started
    return solved, solved + built


def closed_loop_transition(scenario, controller, start, target, *, steps: int = STEPS,
                           naive: bool = False) -> TransitionRun:
    """Drive the FMU from product `start` to product `target` with `controller` for `steps` steps.

    Parameters
    ----------
    scenario : Scenario
        Gives the plant spec and the control step.
    controller : FastMPC or ExplicitMPC
        Any inner controller with ``step(x, u_prev, x_ref, u_ref)`` and ``reset()`` (reset here: each transition
        is a new closed loop, stepped by :class:`~orchestrator.loops.engine.ClosedLoop`).
    start, target : Product
        Steady states of the two products (``spec.product(name)``).
    steps : int
        Control steps to run.
    naive : bool
        Also time the naive baselines on the visited points, after the loop so that they do
        not disturb it (FastMPC only).
    """
    spec, h = scenario.plant, scenario.control.sample_time
    band = np.maximum(0.01 * np.abs(target.x), 1e-3)
    recorded = _Recorded(target, steps)
    with open_plant(spec, x0=start.x, u0=start.u) as plant:
        ClosedLoop(controller, plant, h, start.u, compiled_cycle=False).run(recorded, steps)
    step_times, solve_times = recorded.step_times, recorded.solve_times
    states, inputs = np.vstack([start.x, recorded.x]), recorded.u
    baselines = np.array([_naive(controller, x, u, target.x) for x, u in zip(states[:-1], [start.u, *inputs[:-1]])]
                         if naive else np.empty((0, 2)))
    outside = np.flatnonzero(np.any(np.abs(states[1:] - target.x) > band, axis=1))
    scale = controller.x_scale if hasattr(controller, "x_scale") else controller.fast.x_scale
    return TransitionRun(time_h=np.arange(steps + 1) * h, x=states, u=inputs, x_target=target.x, u_target=target.u,
                         step_times=np.array(step_times), solve_times=np.array(solve_times),
                         naive_times=baselines[:, 0], naive_rebuild_times=baselines[:, 1],
                         settle_steps=int(outside[-1]) + 1 if len(outside) else 0,
                         tracking_cost=float(np.sum(((states[1:] - target.x) / scale) ** 2)))


class _Recorded:
    """A fixed target's closed loop (a driver of the engine): every step's state, input and times kept."""

    def __init__(self, target, steps: int):
        self.target = target
        self.x, self.u = np.empty((steps, len(target.x))), np.empty((steps, len(target.u)))
        self.step_times, self.solve_times = np.empty(steps), np.empty(steps)

    def start(self, k: int, loop: ClosedLoop):
        return self.target.x, self.target.u

    def end(self, record, loop: ClosedLoop) -> bool:
        k = record.step
        self.x[k], self.u[k] = record.x, record.u
        self.step_times[k], self.solve_times[k] = record.info[INFO_STEP_TIME], record.solve_time_s
        return False


def _summary(runs, key):
    values = np.concatenate([getattr(r, key) for r in runs]) * 1e6
    return {"median_us": float(np.median(values)), "p99_us": float(np.percentile(values, 99))} if len(values) else None


def _transition_summary(runs):
    values = np.array([r.transition_time_s for r in runs]) * 1e6
    return {"median_us": float(np.median(values)), "max_us": float(np.max(values)),
            "settle_steps": [r.settle_steps for r in runs]}


def _same_moves(runs, other_runs, u_bounds) -> bool:
    """Whether two controllers applied the same inputs (to 1e-6 of the input range) on the same transitions."""
    span = u_bounds[:, 1] - u_bounds[:, 0]
    return all(np.all(np.abs(a.u - b.u) <= 1e-6 * span) for a, b in zip(runs, other_runs))


def _prepared(discrete, bounds, settings):
    controller = FastMPC(discrete, *bounds, settings)
    controller.prepare()  # every piece's matrices and solvers up front, as a controller deployed
    return controller


def compare_controllers(name: str, *, steps: int = STEPS, cache_dir=None) -> tuple[dict, dict]:
    """Table 9 on one case: the paper's transitions under each controller, timed per step and per transition.

    Returns
    -------
    numbers : dict
        Median and 99th-percentile us per step and per transition for FastMPC (N = 20, the
        compiled step on DAQP) with the QP solver's own time, the same controller stepped from
        Python (backend ``"piqp"``, with its moves checked equal to 1e-6 of the input range), the naive baselines (a
        fresh ``qpsolvers.solve_qp`` per step on
        prebuilt matrices, and with the QP also built), LTV FastMPC, ExplicitMPC (N = 4, with
        its offline time and region counts) and FastMPC with that same horizon.
    runs : dict
        ``{(start, target): TransitionRun}`` of FastMPC N = 20, for the transition figures.
    """
    scenario, discrete, bounds = discrete_setup(name, cache_dir)
    spec = scenario.plant
    pairs = [(spec.product(a), spec.product(b)) for a, b in TRANSITIONS[name]]
    fast_runs = [closed_loop_transition(scenario, _prepared(discrete, bounds, MPCSettings(horizon=20)), a, b,
                                        steps=steps, naive=True) for a, b in pairs]
    python_runs = [closed_loop_transition(scenario,
                                          _prepared(discrete, bounds, MPCSettings(horizon=20, backend="piqp")),
                                          a, b, steps=steps) for a, b in pairs]
    ltv_runs = [closed_loop_transition(scenario, FastMPC(discrete, *bounds, MPCSettings(horizon=20, mode="ltv")),
                                       a, b, steps=steps) for a, b in pairs]
    short = MPCSettings(horizon=4, control_horizon=2)
    explicit = ExplicitMPC(discrete, *bounds, short)
    laws = Path(cache_dir or default_cache_dir()) / "explicit"
    explicit.prepare(cache_dir=laws, workers=os.cpu_count() or 1)  # every law, offline
    explicit_runs = [closed_loop_transition(scenario, explicit, a, b, steps=steps) for a, b in pairs]
    short_fast_runs = [closed_loop_transition(scenario, _prepared(discrete, bounds, short), a, b, steps=steps)
                       for a, b in pairs]
    fast_step, piqp = _summary(fast_runs, "step_times"), _summary(fast_runs, "solve_times")
    naive_step, rebuild_step = _summary(fast_runs, "naive_times"), _summary(fast_runs, "naive_rebuild_times")
    python_step, python_piqp = _summary(python_runs, "step_times"), _summary(python_runs, "solve_times")
    numbers = {
        "case": name,
        "transitions": TRANSITIONS[name],
        "fast_mpc_N20": {"step": fast_step, "qp_solve": piqp, "transition": _transition_summary(fast_runs),
                         "step_over_qp_solve": fast_step["median_us"] / piqp["median_us"],
                         "naive_over_fast": naive_step["median_us"] / fast_step["median_us"],
                         "naive_rebuild_over_fast": rebuild_step["median_us"] / fast_step["median_us"]},
        "fast_mpc_N20_python": {"step": python_step, "piqp_solve": python_piqp,
                                "step_over_piqp_solve": python_step["median_us"] / python_piqp["median_us"],
                                "step_over_compiled_step": python_step["median_us"] / fast_step["median_us"],
                                "same_moves": _same_moves(fast_runs, python_runs, bounds[1])},
        "naive_solve_qp_N20": {"step": naive_step},
        "naive_build_and_solve_qp_N20": {"step": rebuild_step},
        "ltv_fast_mpc_N20": {"step": _summary(ltv_runs, "step_times"), "transition": _transition_summary(ltv_runs),
                             "tracking_cost": [r.tracking_cost for r in ltv_runs]},
        "local_tracking_cost": [r.tracking_cost for r in fast_runs],
        "explicit_mpc_N4": {"step": _summary(explicit_runs, "step_times"),
                            "transition": _transition_summary(explicit_runs),
                            "laws": len(explicit.laws),
                            "regions": [law.n_regions for law in explicit.laws.values()],
                            "offline_time_s": float(sum(law.offline_time_s for law in explicit.laws.values())),
                            "summary": explicit.summary().to_dict()},
        "fast_mpc_N4": {"step": _summary(short_fast_runs, "step_times"),
                        "qp_solve": _summary(short_fast_runs, "solve_times")},
    }
    return numbers, {pair: run for pair, run in zip(TRANSITIONS[name], fast_runs)}
