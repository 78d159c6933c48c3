"""FastMPC's Python step: the ``"piqp"`` and ``"qpsolvers"`` backends and the LTV mode, on the condensed QP.

PIQP's dense solver is set up once per piece and updated every step (``solver.update(c=..., x_l=..., ...)``);
the ``"qpsolvers"`` backend hands the full QP to ``qpsolvers.solve_qp`` every step (a reference path).

State-bound screening: each step first solves the QP without the state-bound rows and slacks; if its
predicted states satisfy the bounds, that solution is optimal for the full QP (the feasible set only
shrank and the slacks are zero) and is applied; otherwise the full QP is solved.  d_hat is the bias
estimate (the last prediction error, filtered, or a state estimator's) that removes the steady offset
the PWA error would leave.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .info import ControlInfo
from .qp import CondensedProblem, CondensedQP, Prediction, StepQP, bound_excess, fill_vectors

__all__ = ["PythonStep"]


class PythonStep:
    """The control step of :class:`~solvers.mpc.fast.FastMPC` in Python, with its per-step buffers.

    Parameters
    ----------
    problem : CondensedProblem
        The condensed QP and its settings.
    """

    def __init__(self, problem: CondensedProblem):
        import piqp

        self.problem = problem
        self.settings = problem.settings
        self._solved = piqp.PIQP_SOLVED
        self._ltv_solver = None
        self.bias_source: np.ndarray | None = None
        """A buffer of d_hat that an estimator keeps up to date, read at every step (None: the own filter)."""
        self._allocate_vectors()
        self.reset()

    def _allocate_vectors(self) -> None:
        """Buffers of the per-step QP vectors (the same sizes for every piece)."""
        problem, layout = self.problem, self.problem.layout
        n_w, nx, nu, n_moves, Nc = layout.n_moves, problem.nx, problem.nu, layout.n_move_rows, problem.Nc
        n_x_rows = len(layout.bounded_rows)
        self._c = np.empty(n_w + nx)
        self._c[n_w:] = self.settings.slack_penalty
        step = layout.move_step
        self._h_l = np.concatenate([np.tile(-step, Nc - 1)[:n_moves], np.full(n_x_rows, -np.inf), np.zeros(n_x_rows)])
        self._h_u = np.concatenate([np.tile(step, Nc - 1)[:n_moves], np.zeros(n_x_rows), np.full(n_x_rows, np.inf)])
        self._x_l = np.concatenate([np.zeros(n_w), np.zeros(nx)])
        self._x_u = np.concatenate([np.zeros(n_w), np.full(nx, np.inf)])  # the slacks have no upper bound
        self._inverse_scale = 1.0 / problem.u_scale
        self._scaled_lo = problem.u_bounds[:, 0] * self._inverse_scale
        self._scaled_hi = problem.u_bounds[:, 1] * self._inverse_scale
        self._w = np.empty(3 * nx + nu)
        self._y = np.empty(n_w + n_x_rows)
        self._slices = (slice(0, n_w), slice(n_moves, n_moves + n_x_rows), slice(n_moves + n_x_rows, None))
        self._x_l_rows = self._x_l[:n_w].reshape(Nc, nu)  # views: one row per held input
        self._x_u_rows = self._x_u[:n_w].reshape(Nc, nu)

    def reset(self) -> None:
        """Forget the bias estimate and the last prediction."""
        self.bias = np.zeros(self.problem.nx)
        """d_hat: the last prediction error, filtered (or the estimator's)."""
        self._last = None
        self._plan = None  # (piece, v, w, the LTV mode's condensed QP and pieces) of the last step: see prediction()

    def prediction(self) -> Prediction | None:
        """The states and inputs the last step predicted over the horizon (None before a step)."""
        if self._plan is None:
            return None
        piece, v, w, ltv = self._plan
        if ltv is None:
            return self.problem.predict(piece, v, w)
        data, pieces = ltv
        return self.problem.predict(piece, v, w, data=data, extra=self.problem.ltv_offsets(pieces))

    def control(self, x, u_prev, x_ref, u_ref=None) -> tuple[np.ndarray, ControlInfo]:
        """One control step (see :meth:`FastMPC.control`), its ``step_time_s`` this call's wall time."""
        started = time.perf_counter()
        problem = self.problem
        x = np.asarray(x, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        reference = problem.reference(x_ref)
        if self.bias_source is not None:
            self.bias = self.bias_source.copy()
        self._update_bias(x)
        z = np.concatenate([x, u_prev])
        piece, inside = problem.model.model.locate_point(z)
        if self.settings.mode == "ltv":
            pieces = self._reference_pieces(piece, reference, u_ref, u_prev)
            data, solver = problem.condense(pieces), self._ltv_solver
            data.solver = solver
        else:
            pieces = [piece] * problem.N
            data = problem.piece_qp(piece)
            solver = data.solver
        u, info = self._solve(data, solver, x, u_prev, reference, pieces)
        info.piece, info.outside_domain = piece, not inside
        n_w = problem.layout.n_moves
        w = np.zeros(n_w) if info.fallback else self._solution[:n_w].copy()
        ltv = (data, pieces) if self.settings.mode == "ltv" else None  # its offsets are derived when asked for
        self._plan = (piece, self._w[:2 * problem.nx + problem.nu].copy(), w, ltv)
        z[problem.nx:] = u
        self._last = (z, piece)
        info.step_time_s = time.perf_counter() - started
        return u, info

    def _update_bias(self, x: np.ndarray) -> None:
        if self._last is None or self.settings.bias_gain == 0:
            return
        z_prev, piece = self._last
        error = x - (self.problem.AB[piece] @ z_prev + self.problem.model.C[piece])
        gain = self.settings.bias_gain
        self.bias = error if gain == 1 else (1 - gain) * self.bias + gain * error

    def _full_reference(self, reference: np.ndarray) -> np.ndarray:
        return np.tile(reference, self.problem.N) if reference.shape == (self.problem.nx,) else reference

    def _reference_pieces(self, piece, reference, u_ref, u_prev) -> list[int]:
        N = self.problem.N
        rows = self._full_reference(reference).reshape(N, self.problem.nx)
        inputs = np.tile(u_prev, (N, 1)) if u_ref is None else np.atleast_2d(np.asarray(u_ref, float))
        if inputs.shape[0] < N:
            inputs = np.vstack([inputs, np.repeat(inputs[-1:], N - inputs.shape[0], axis=0)])
        along = self.problem.model.locate(rows[: N - 1], inputs[: N - 1])
        return [piece] + [int(p) for p in np.atleast_1d(along)]

    def warm_up(self) -> None:
        """Load the compiled step kernels now (numba's first call costs about 0.5 s), on scratch buffers."""
        if not self.problem.pieces or self.settings.mode == "ltv":
            return
        data = next(iter(self.problem.pieces.values()))
        layout = self.problem.layout
        _, upper, lower = self._slices
        fill_vectors(data.W, self._w, layout.n_moves, layout.x_min, layout.x_max, self._c, self._h_u, self._h_l,
                     upper.start, lower.start, self._y)
        solution = np.zeros(data.S_bounded.shape[1])
        solution.flags.writeable = False  # as PIQP's result.x
        bound_excess(data.S_bounded, solution, self._y[layout.n_moves:], layout.x_min, layout.x_max)

    def variable_bounds(self, u_prev) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of [w, slacks] for this u_prev (views of buffers reused every step).

        w_j lies in [(u_min - u_prev), (u_max - u_prev)] / range, and the first move also within
        the move bound; the slacks in [0, inf).
        """
        layout = self.problem.layout
        offset = u_prev * self._inverse_scale
        self._x_l_rows[...] = self._scaled_lo - offset
        self._x_u_rows[...] = self._scaled_hi - offset
        if layout.move_bounded:
            np.maximum(self._x_l_rows[0], -layout.move_step, out=self._x_l_rows[0])
            np.minimum(self._x_u_rows[0], layout.move_step, out=self._x_u_rows[0])
        return self._x_l, self._x_u

    def step_qp(self, x, u_prev, x_ref, bias=None) -> StepQP:
        """The full QP the local-mode controller solves at (x, u_prev) towards `x_ref` (copies), with d_hat `bias`
        (default: this step's own); it changes nothing."""
        problem = self.problem
        x, u_prev = np.asarray(x, dtype=float), np.asarray(u_prev, dtype=float)
        piece, _ = problem.model.model.locate_point(np.concatenate([x, u_prev]))
        data = problem.piece_qp(piece)
        c, h_l, h_u = (v.copy() for v in self.qp_vectors(data, x, u_prev, problem.reference(x_ref),
                                                            [piece] * problem.N, bias))
        x_l, x_u = (v.copy() for v in self.variable_bounds(u_prev))
        return StepQP(piece, np.asarray(data.P), c, np.asarray(data.G), h_l, h_u, x_l, x_u)

    def qp_vectors(self, data: CondensedQP, x, u_prev, reference, pieces, bias=None):
        """Linear term and constraint bounds of the step's QP (views of buffers reused every step), with d_hat
        `bias` (default: this step's own)."""
        problem, layout = self.problem, self.problem.layout
        nx, nu = problem.nx, problem.nu
        w = self._w  # [x, u_prev, C + d_hat, x_ref]
        w[:nx] = x
        w[nx:nx + nu] = u_prev
        np.add(problem.model.C[pieces[0]], self.bias if bias is None else bias, out=w[nx + nu:2 * nx + nu])
        v = w[:2 * nx + nu]
        moves, upper, lower = self._slices
        if self.settings.mode == "ltv":
            free = data.F @ v + problem.ltv_offsets(pieces)
            self._c[moves] = data.K @ (free - self._full_reference(reference))
            bounded = free[layout.bounded_rows]
        elif reference.shape == (nx,):  # the hot path: one compiled pass gives every vector
            w[2 * nx + nu:] = reference
            fill_vectors(data.W, w, layout.n_moves, layout.x_min, layout.x_max, self._c, self._h_u, self._h_l,
                         upper.start, lower.start, self._y)
            self._bounded = self._y[layout.n_moves:]
            return self._c, self._h_l, self._h_u
        else:
            self._c[moves] = data.KF @ v - data.K @ reference
            bounded = data.F_bounded @ v
        np.subtract(layout.x_max, bounded, out=self._h_u[upper])
        np.subtract(layout.x_min, bounded, out=self._h_l[lower])
        self._bounded = bounded
        return self._c, self._h_l, self._h_u

    def _solve(self, data, solver, x, u_prev, reference, pieces):
        c, h_l, h_u = self.qp_vectors(data, x, u_prev, reference, pieces)
        x_l, x_u = self.variable_bounds(u_prev)
        if self.settings.backend == "qpsolvers":
            return self._solve_with_qpsolvers(data, c, h_l, h_u, x_l, x_u, pieces, u_prev)
        ltv = self.settings.mode == "ltv"
        screened_time, screened_iterations = 0.0, 0
        if not ltv and self.settings.screen_state_bounds:
            solution, status, result_info = self._solve_relaxed(data, c, h_l, h_u, x_l, x_u)
            if solution is not None:
                return self._finish(solution, status, result_info, pieces, u_prev, slack=0.0, full_qp=False)
            screened_time, screened_iterations = result_info.solve_time, result_info.iter
        if solver is None:
            solver = self._new_solver(data.P, c, data.G, h_l, h_u, x_l, x_u)
            if ltv:
                self._ltv_solver = solver
            else:
                data.solver = solver
        elif ltv:
            solver.update(P=data.P, c=c, G=data.G, h_l=h_l, h_u=h_u, x_l=x_l, x_u=x_u)
        else:
            solver.update(c=c, h_l=h_l, h_u=h_u, x_l=x_l, x_u=x_u)
        status = solver.solve()
        result = solver.result
        solution = result.x
        u, info = self._finish(solution, status, result.info, pieces, u_prev,
                               slack=max(solution[self.problem.layout.n_moves:]))
        info.solve_time_s += screened_time  # both QPs count as the solver's time
        info.iterations += screened_iterations
        return u, info

    def _new_solver(self, P, c, G, h_l, h_u, x_l, x_u):
        """A PIQP dense solver set up with a piece's matrices (once per piece and QP)."""
        import piqp

        solver = piqp.DenseSolver()
        solver.settings.compute_timings = True
        solver.settings.max_iter = self.settings.max_iter
        solver.settings.preconditioner_reuse_on_update = True
        solver.settings.eps_abs = solver.settings.eps_rel = self.settings.tolerance
        solver.settings.eps_duality_gap_abs = solver.settings.eps_duality_gap_rel = self.settings.tolerance
        solver.setup(P, c, None, None, G, h_l, h_u, x_l, x_u)
        return solver

    def _solve_with_qpsolvers(self, data, c, h_l, h_u, x_l, x_u, pieces, u_prev):
        """The full QP through ``qpsolvers.solve_qp`` (one-sided rows G z <= h), built every step."""
        import qpsolvers

        G, h = StepQP(pieces[0], data.P, c, data.G, h_l, h_u, x_l, x_u).inequalities(with_bounds=False)
        started = time.perf_counter()
        # a million ranges on the slacks: cold through qpsolvers, PIQP missed 1e-11 (MIMO) with them unbounded
        solution = qpsolvers.solve_qp(np.asarray(data.P), c, G, h, lb=x_l, ub=np.minimum(x_u, 1e6), solver="piqp",
                                      eps_abs=self.settings.tolerance, eps_rel=self.settings.tolerance,
                                      max_iter=self.settings.max_iter)
        result_info = _QpsolversInfo(solve_time=time.perf_counter() - started, iter=0)
        if solution is None:
            return self._finish(np.full(len(c), np.nan), "qpsolvers: no solution", result_info, pieces, u_prev, 0.0)
        return self._finish(solution, self._solved, result_info, pieces, u_prev,
                            slack=max(solution[self.problem.layout.n_moves:]))

    def _solve_relaxed(self, data, c, h_l, h_u, x_l, x_u):
        """The QP without state bounds; its solution if that keeps the predicted states in bounds."""
        layout = self.problem.layout
        n_w, rows = layout.n_moves, slice(0, layout.n_move_rows)
        solver = data.relaxed_solver
        if solver is None:
            G = data.G_relaxed
            solver = self._new_solver(data.P_relaxed, c[:n_w], G, h_l[rows] if G is not None else None,
                                      h_u[rows] if G is not None else None, x_l[:n_w], x_u[:n_w])
            data.relaxed_solver = solver
        else:
            solver.update(c=c[:n_w], x_l=x_l[:n_w], x_u=x_u[:n_w])
        status = solver.solve()
        result = solver.result
        if status != self._solved:
            return None, status, result.info
        excess = bound_excess(data.S_bounded, result.x, self._bounded, layout.x_min, layout.x_max)
        if excess <= self.settings.tolerance * 10 * layout.x_scale_max:
            return result.x, status, result.info
        return None, status, result.info

    def _finish(self, solution, status, result_info, pieces, u_prev, slack, full_qp=True):
        self._solution = solution
        solved = status == self._solved and math.isfinite(solution.sum())
        info = ControlInfo(piece=pieces[0], status="solved" if solved else str(status),
                           solve_time_s=result_info.solve_time, step_time_s=0.0, iterations=result_info.iter,
                           full_qp=full_qp)
        if not solved:
            info.fallback = "previous input"
            bounds = self.problem.u_bounds
            return np.minimum(np.maximum(u_prev, bounds[:, 0]), bounds[:, 1]), info
        info.slack = slack
        return self.problem.input_from(solution, u_prev), info


@dataclass
class _QpsolversInfo:
    """The solve statistics the qpsolvers path can report (wall time of the call)."""

    solve_time: float
    iter: int
