"""The inner loop against its peer QP solvers, on the same QPs (the paper's transitions at N = 20).

Per case, the QPs are those of the paper's two transitions under FastMPC (N = 20, the default
settings, bias estimate on), taken from the closed loop on the FMU (``FastMPC.step_qp``).  In
one run, in interleaved rounds, every contender solves every step's QP:

- FastMPC's compiled step on DAQP (the default; also without the state-bound screening) and on
  PIQP: the whole control step (bias update, piece location, QP vectors, screening, solve,
  input), through ``control()`` as a user calls it;
- from Python, each set up once per piece and warm-started, given the step's vectors ready-made
  (so only their update and solve is timed): DAQP (``daqp.Model``), ProxSuite's dense ProxQP,
  PIQP's own API (``piqp.DenseSolver``) and OSQP (tight tolerances, polishing);
- quadprog (Goldfarb-Idnani), solved cold each step: the exact reference every move is checked
  against (to 1e-6 of the input range);
- ExplicitMPC at its own settings (N = 4, Nc = 2) on the same (x, u_prev): another QP, timed
  for the comparison only.

Each step is timed on its own (perf_counter around the call); medians and 99th percentiles are
over every step of every round.
"""

from __future__ import annotations

import time

import numpy as np

from orchestrator.pipeline.identification import default_cache_dir
from studies.transition_study import TRANSITIONS, closed_loop_transition, discrete_setup
from solvers.mpc import ExplicitMPC, FastMPC, MPCSettings

ROUNDS = 5
#: Moves within this fraction of the input range of the exact solve count as exact.
EXACT = 1e-6
BIG = 1e20  # the finite stand-in for an infinite bound, where a solver needs one


def _steps(name: str):
    """(scenario, discrete model, bounds, [(x, u_prev, x_ref, first)], [StepQP]) along the paper's transitions.

    `first` marks a transition's first step (a controller replaying the steps is reset there).
    """
    scenario, discrete, bounds = discrete_setup(name)
    spec = scenario.plant
    steps, qps = [], []
    for start, target in ((spec.product(a), spec.product(b)) for a, b in TRANSITIONS[name]):
        run = closed_loop_transition(scenario, FastMPC(discrete, *bounds, MPCSettings()), start, target)
        replay = FastMPC(discrete, *bounds, MPCSettings(backend="piqp"))  # its bias estimate, step by step
        for k, (x, u_prev) in enumerate(zip(run.x[:-1], np.vstack([start.u, run.u[:-1]]))):
            replay.control(x, u_prev, target.x)
            steps.append((x, u_prev, target.x, k == 0))
            qps.append(replay.step_qp(x, u_prev, target.x))
    return scenario, discrete, bounds, steps, qps


def _exact_solutions(qps):
    import quadprog

    solutions = []
    for qp in qps:
        A, b = qp.inequalities()
        solutions.append(quadprog.solve_qp(qp.P, -qp.c, -A.T, -b)[0])
    return solutions


class _PerPiece:
    """A Python QP solver set up once per piece (its first QP), then updated and warm-started each step."""

    name = ""

    def __init__(self):
        self.solvers = {}


class _Daqp(_PerPiece):
    name = "DAQP from Python (daqp.Model, warm)"

    @staticmethod
    def prepared(qp):
        return qp.c, np.minimum(np.concatenate([qp.x_u, qp.h_u]), BIG), np.maximum(np.concatenate([qp.x_l, qp.h_l]),
                                                                                   -BIG)

    def setup(self, qp):
        import daqp

        model = daqp.Model()
        f, upper, lower = self.prepared(qp)
        kept = np.ascontiguousarray(qp.P), np.ascontiguousarray(qp.G)  # the model points into them
        model.setup(kept[0], f, kept[1], upper, lower)
        return model, kept

    @staticmethod
    def step(solver, vectors):
        f, upper, lower = vectors
        model, _ = solver
        model.update(f=f, bupper=upper, blower=lower)
        return model.solve()[0]


class _ProxQP(_PerPiece):
    name = "ProxSuite dense ProxQP from Python (warm)"

    def setup(self, qp):
        from proxsuite import proxqp

        solver = proxqp.dense.QP(len(qp.c), 0, len(qp.G), True)
        solver.settings.eps_abs, solver.settings.eps_rel = 1e-10, 0.0
        solver.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        solver.settings.verbose = False
        c, lower, upper, x_l, x_u = self.prepared(qp)
        solver.init(np.ascontiguousarray(qp.P), c, None, None, np.ascontiguousarray(qp.G), lower, upper, x_l, x_u)
        solver.solve()  # a warm start with no previous result crashes ProxSuite 0.8
        return solver

    @staticmethod
    def prepared(qp):
        return qp.c, np.maximum(qp.h_l, -BIG), np.minimum(qp.h_u, BIG), qp.x_l, np.minimum(qp.x_u, BIG)

    @staticmethod
    def step(solver, vectors):
        c, lower, upper, x_l, x_u = vectors
        solver.update(g=c, l=lower, u=upper, l_box=x_l, u_box=x_u)
        solver.solve()
        return solver.results.x


class _Piqp(_PerPiece):
    name = "PIQP's own Python API (DenseSolver, eps 1e-11)"

    def setup(self, qp):
        import piqp

        solver = piqp.DenseSolver()
        solver.settings.eps_abs = solver.settings.eps_rel = 1e-11
        solver.settings.eps_duality_gap_abs = solver.settings.eps_duality_gap_rel = 1e-11
        solver.settings.max_iter = 200
        solver.setup(qp.P, qp.c, None, None, qp.G, qp.h_l, qp.h_u, qp.x_l, qp.x_u)
        return solver

    @staticmethod
    def prepared(qp):
        return qp.c, qp.h_l, qp.h_u, qp.x_l, qp.x_u

    @staticmethod
    def step(solver, vectors):
        c, h_l, h_u, x_l, x_u = vectors
        solver.update(c=c, h_l=h_l, h_u=h_u, x_l=x_l, x_u=x_u)
        solver.solve()
        return solver.result.x


class _Osqp(_PerPiece):
    name = "OSQP from Python (warm, eps 1e-9, polished)"

    def setup(self, qp):
        import osqp
        import scipy.sparse as sparse

        solver = osqp.OSQP()
        A = sparse.csc_matrix(np.vstack([qp.G, np.eye(len(qp.c))]))
        c, lower, upper = self.prepared(qp)
        solver.setup(P=sparse.csc_matrix(np.triu(qp.P)), q=c, A=A, l=lower, u=upper, eps_abs=1e-9, eps_rel=1e-9,
                     polishing=True, warm_starting=True, verbose=False, max_iter=20000)
        return solver

    @staticmethod
    def prepared(qp):
        return qp.c, np.maximum(np.concatenate([qp.h_l, qp.x_l]), -BIG), np.minimum(np.concatenate([qp.h_u, qp.x_u]),
                                                                                    BIG)

    @staticmethod
    def step(solver, vectors):
        c, lower, upper = vectors
        solver.update(q=c, l=lower, u=upper)
        return solver.solve().x


def _time_python(contender, qps, prepared):
    times, solutions = [], []
    for qp, vectors in zip(qps, prepared):
        solver = contender.solvers.get(qp.piece)
        if solver is None:
            solver = contender.solvers[qp.piece] = contender.setup(qp)
        started = time.perf_counter()
        z = contender.step(solver, vectors)
        times.append(time.perf_counter() - started)
        solutions.append(np.array(z))
    return times, solutions


def _time_controller(controller, steps):
    times, inputs = [], []
    for x, u_prev, x_ref, first in steps:
        if first:
            controller.reset()
        started = time.perf_counter()
        u, _ = controller.control(x, u_prev, x_ref)
        times.append(time.perf_counter() - started)
        inputs.append(u)
    return times, inputs


def peer_study(name: str, rounds: int = ROUNDS) -> dict:
    """Every contender on the QPs of `name`'s transitions, interleaved over `rounds` rounds (see the module)."""
    scenario, discrete, bounds, steps, qps = _steps(name)
    reference = FastMPC(discrete, *bounds, MPCSettings(backend="piqp"))
    exact = [reference.input_from(z, step[1]) for z, step in zip(_exact_solutions(qps), steps)]
    controllers = {"FastMPC compiled step, DAQP (default)": FastMPC(discrete, *bounds, MPCSettings()),
                   "FastMPC compiled step, DAQP, no state-bound screening":
                       FastMPC(discrete, *bounds, MPCSettings(screen_state_bounds=False)),
                   "FastMPC compiled step, PIQP": FastMPC(discrete, *bounds, MPCSettings(qp_solver="piqp"))}
    for controller in controllers.values():
        controller.prepare()
    explicit = ExplicitMPC(discrete, *bounds, MPCSettings(horizon=4, control_horizon=2))
    explicit.prepare(cache_dir=default_cache_dir() / "explicit")
    peers = [_Daqp(), _ProxQP(), _Piqp(), _Osqp()]
    prepared = {peer.name: [peer.prepared(qp) for qp in qps] for peer in peers}
    times = {key: [] for key in [*controllers, *(p.name for p in peers), "quadprog (cold, the exact reference)",
                                 "ExplicitMPC (N = 4, Nc = 2: its own QP)"]}
    deviation = {}
    scale = reference.u_scale
    for _ in range(rounds):
        for key, controller in controllers.items():
            spent, inputs = _time_controller(controller, steps)
            times[key] += spent
            deviation[key] = max(float(np.max(np.abs(u - e) / scale)) for u, e in zip(inputs, exact))
        for peer in peers:
            spent, solutions = _time_python(peer, qps, prepared[peer.name])
            times[peer.name] += spent
            deviation[peer.name] = max(float(np.max(np.abs(reference.input_from(z, step[1]) - e) / scale))
                                       for z, step, e in zip(solutions, steps, exact))
        started = time.perf_counter()
        _exact_solutions(qps)
        times["quadprog (cold, the exact reference)"] += [(time.perf_counter() - started) / len(qps)] * len(qps)
        times["ExplicitMPC (N = 4, Nc = 2: its own QP)"] += _time_controller(explicit, steps)[0]
    rows = {key: {"median_us": float(np.median(values) * 1e6), "p99_us": float(np.percentile(values, 99) * 1e6),
                  "max_move_error": deviation.get(key), "exact": deviation[key] <= EXACT if key in deviation else None}
            for key, values in times.items()}
    ours = rows["FastMPC compiled step, DAQP (default)"]["median_us"]
    daqp_python = rows[_Daqp.name]["median_us"]
    others = {k: v["median_us"] for k, v in rows.items() if k != "FastMPC compiled step, DAQP (default)"}
    solve = _solver_times(controllers, steps)
    return {"case": name, "steps": len(steps), "rounds": rounds, "contenders": rows, "compiled_solve_only": solve,
            "fast_over_daqp_python": ours / daqp_python, "within_1_2_of_daqp_python": ours <= 1.2 * daqp_python,
            "ahead_of_every_contender": all(ours < value for value in others.values()),
            "default_moves_exact": rows["FastMPC compiled step, DAQP (default)"]["exact"]}


def _solver_times(controllers, steps) -> dict:
    """The QP solvers' own time inside the compiled step (their timers), median us per step."""
    out = {}
    for key, controller in controllers.items():
        solve_times = []
        for x, u_prev, x_ref, first in steps:
            if first:
                controller.reset()
            solve_times.append(controller.control(x, u_prev, x_ref)[1].solve_time_s)
        out[key] = float(np.median(solve_times) * 1e6)
    return out


def run() -> dict:
    return {"peers": [peer_study(c) for c in ("siso_paper", "mimo_paper")]}
