"""Explicit (multiparametric) MPC: the FastMPC QP solved offline over the parameters (x, u_prev).

For a piece i and a fixed target x_ref, the condensed QP of :class:`~solvers.mpc.FastMPC`
(same weights, horizon, bounds, soft state bounds, bias estimate) is a multiparametric QP in
theta = (x, u_prev, d_hat):

    min_z 1/2 z' P z + (H theta + c)' z   s.t.  A z <= b + F theta,   theta in the state/input box

PPOPT solves it offline (open-source sub-solvers only: daqp for QPs, GLPK through cvxopt for
LPs) into critical regions {E_r theta <= f_r} with affine laws z = A_r theta + b_r.  Online,
every region's inequalities are stacked into one matrix, so locating theta is one
matrix-vector product and a segmented maximum; the region's law gives the move.  The bias
estimate d_hat (FastMPC's offset-free correction) is a parameter, bounded by `bias_bound`
times the state ranges.
"""

from __future__ import annotations

import contextlib
import io
import time
from dataclasses import dataclass

import numpy as np

from ..errors import SolverFailure, SolverInputError
from .fast import ControlInfo, FastMPC, MPCSettings

__all__ = ["ExplicitMPC", "ExplicitLaw"]


@dataclass
class ExplicitLaw:
    """The explicit solution of one (piece, target) mpQP."""

    E: np.ndarray          # stacked region inequalities E theta <= f, shape (rows, n_theta)
    f: np.ndarray          # shape (rows,)
    starts: np.ndarray     # first row of every region
    gains: np.ndarray      # first move's law per region, in input units: (regions, n_u, n_theta)
    offsets: np.ndarray    # (regions, n_u)
    offline_time_s: float  # PPOPT's solve time
    n_regions: int

    def __post_init__(self):
        self._violation = np.empty(len(self.f))

    def locate(self, theta: np.ndarray) -> tuple[int, float]:
        """Region containing theta (or the least violated one) and its largest violation."""
        violation = np.dot(self.E, theta, out=self._violation)
        violation -= self.f
        worst = np.maximum.reduceat(violation, self.starts)
        region = worst.argmin()
        return int(region), worst[region]

    @property
    def nbytes(self) -> int:
        return int(self.E.nbytes + self.f.nbytes + self.gains.nbytes + self.offsets.nbytes + self.starts.nbytes)


class ExplicitMPC:
    """Explicit MPC with the same interface as :class:`FastMPC` (``control(x, u_prev, x_ref, u_ref)``).

    Laws are built per (piece, target) the first time they are needed, or ahead of time with
    :meth:`prepare`; the target is the last row of the reference (a transition's fixed target).

    Parameters
    ----------
    model, x_bounds, u_bounds, du_max, settings
        As for :class:`FastMPC` (``mode`` must be ``"local"``).
    algorithm : str
        PPOPT's mpQP algorithm: ``"geometric"`` (default), ``"combinatorial"`` or ``"graph"`` (the
        latter two call a Gurobi-based full-dimensionality check inside PPOPT 1.6).
    tolerance : float
        Largest violation of a region's inequalities still taken as inside.
    bias_bound : float
        Range of the bias parameter, as a fraction of each state's range (per step).
    """

    def __init__(self, model, x_bounds, u_bounds, du_max, settings: MPCSettings | None = None, *,
                 algorithm: str = "geometric", tolerance: float = 1e-7, bias_bound: float = 0.1):
        settings = settings or MPCSettings()
        if settings.mode != "local":
            raise SolverInputError("mode: explicit MPC solves the local-piece problem only ('local')")
        self.fast = FastMPC(model, x_bounds, u_bounds, du_max, settings)
        self.algorithm = algorithm
        self.tolerance = tolerance
        self.bias_bound = bias_bound * self.fast.x_scale
        self._move_bounded = bool(np.all(np.isfinite(self.fast.du_max)))
        self._u_min, self._u_max = self.fast.u_bounds[:, 0].copy(), self.fast.u_bounds[:, 1].copy()
        self.laws: dict[tuple, ExplicitLaw] = {}

    def reset(self) -> None:
        """Forget the bias estimate and the last prediction (the laws are kept)."""
        self.fast.reset()

    def prepare(self, piece: int, target) -> ExplicitLaw:
        """Solve (offline) the mpQP of `piece` with the fixed `target`; cached."""
        target = np.asarray(target, dtype=float)
        key = (int(piece), target.tobytes())
        law = self.laws.get(key)
        if law is None:
            law = self._solve_mpqp(int(piece), target)
            self.laws[key] = law
        return law

    def control(self, x, u_prev, x_ref, u_ref=None) -> tuple[np.ndarray, ControlInfo]:
        """One step: locate the region of (x, u_prev) and apply its affine law (see FastMPC.control)."""
        started = time.perf_counter()
        fast = self.fast
        nx, nu = fast.nx, fast.nu
        theta = np.empty(2 * nx + nu)  # (x, u_prev, d_hat); its head is kept as the last (x, u)
        theta[:nx] = x
        theta[nx:nx + nu] = u_prev
        z = theta[:nx + nu]
        u_prev = z[nx:].copy()
        target = np.asarray(x_ref, dtype=float)
        if target.ndim > 1:
            target = target[-1]
        piece, inside = fast.model.model.locate_point(z)
        law = self.prepare(piece, target)
        last_z, last_piece = fast._last if fast._last is not None else (z, -1)
        located = time.perf_counter()
        u = np.empty(nu)
        region, violation = _explicit_step(theta, last_z, fast._AB, fast.model.C, last_piece, fast.settings.bias_gain,
                                           fast._bias, self.bias_bound, law.E, law.f, law.starts, law.gains,
                                           law.offsets, u_prev, fast.du_max, self._u_min, self._u_max, u)
        info = ControlInfo(piece, "solved", time.perf_counter() - located, 0.0, region, None, not inside)
        if violation > self.tolerance:
            info.status = "outside every region"
            info.fallback = "nearest region"
        z[nx:] = u
        fast._last = (z, piece)
        info.step_time_s = time.perf_counter() - started
        return u, info

    # ------------------------------------------------------------------ offline

    def _solve_mpqp(self, piece: int, target: np.ndarray) -> ExplicitLaw:
        from ppopt.mp_solvers.solve_mpqp import mpqp_algorithm, solve_mpqp
        from ppopt.mpqp_program import MPQP_Program
        from ppopt.solver import Solver

        fast = self.fast
        data = fast._piece(piece)
        nx, nu, Nc = fast.nx, fast.nu, fast.Nc
        n_theta, n_moves = 2 * nx + nu, Nc * nu  # theta = (x, u_prev, d_hat)
        offset = fast.model.C[piece]
        rows = fast._bounded_rows
        F_bounded = data.F_bounded
        nz = data.P.shape[0]
        H = np.zeros((nz, n_theta))
        H[:n_moves] = data.KF[:, :n_theta]
        c = np.zeros(nz)
        c[:n_moves] = data.KF[:, n_theta - nx:] @ offset - data.K_constant @ target
        c[n_moves:] = fast.settings.slack_penalty
        n_move_rows, n_bounded = fast._n_move_rows, len(rows)
        move_rows = data.G[:n_move_rows]
        upper_rows = data.G[n_move_rows:n_move_rows + n_bounded]
        lower_rows = data.G[n_move_rows + n_bounded:]
        free_offset = F_bounded[:, n_theta - nx:] @ offset  # F's last columns act on C + d_hat
        hold = np.zeros((n_moves, n_theta))  # w_j's input bounds move with u_prev
        hold[:, nx:nx + nu] = np.tile(np.diag(1.0 / fast.u_scale), (Nc, 1))
        w_rows = np.hstack([np.eye(n_moves), np.zeros((n_moves, nx))])
        first = np.hstack([np.eye(nu), np.zeros((nu, nz - nu))])
        slack_rows = np.hstack([np.zeros((nx, n_moves)), np.eye(nx)])
        step = fast._step
        bounded_first = fast._move_bounded
        A = np.vstack([move_rows, -move_rows, upper_rows, -lower_rows, w_rows, -w_rows]
                      + ([first, -first] if bounded_first else []) + [slack_rows, -slack_rows])
        b = np.concatenate([fast._h_u[:n_move_rows], -fast._h_l[:n_move_rows],
                            fast._x_max - free_offset, -fast._x_min + free_offset,
                            np.tile(fast.u_bounds[:, 1] / fast.u_scale, Nc), -np.tile(fast.u_bounds[:, 0] / fast.u_scale, Nc)]
                           + ([step, step] if bounded_first else []) + [np.full(nx, 1e6), np.zeros(nx)])
        F = np.vstack([np.zeros((2 * n_move_rows, n_theta)), -F_bounded[:, :n_theta], F_bounded[:, :n_theta],
                       -hold, hold] + ([np.zeros((2 * nu, n_theta))] if bounded_first else [])
                      + [np.zeros((2 * nx, n_theta))])
        box = np.concatenate([fast.x_bounds, fast.u_bounds, np.column_stack([-self.bias_bound, self.bias_bound])])
        A_t = np.vstack([np.eye(n_theta), -np.eye(n_theta)])
        b_t = np.concatenate([box[:, 1], -box[:, 0]])
        solver = Solver({"qp": "daqp", "lp": "glpk"})
        program = MPQP_Program(A, b[:, None], c[:, None], H, np.asarray(data.P), A_t, b_t[:, None], F, solver=solver)
        algorithms = {"graph": mpqp_algorithm.graph, "combinatorial": mpqp_algorithm.combinatorial,
                      "geometric": mpqp_algorithm.geometric}
        if self.algorithm not in algorithms:
            raise SolverInputError(f"algorithm: expected one of {', '.join(algorithms)}, got {self.algorithm!r}")
        began = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):  # PPOPT prints its progress
            solution = solve_mpqp(program, algorithms[self.algorithm])
        elapsed = time.perf_counter() - began
        regions = solution.critical_regions
        if not regions:
            raise SolverFailure(f"explicit MPC: PPOPT found no critical region for piece {piece}", status="empty")
        return _stack(regions, nu, elapsed, fast.u_scale)


def _apply_law_python(E, f, starts, gains, offsets, theta, u_prev, du_max, u_min, u_max, u):
    """Locate theta's region (least violated if none contains it) and write its input to u.

    Compiled with numba when available: one pass over the stacked region inequalities, then
    the region's affine first move, clipped to the move and input bounds (the law meets them to
    PPOPT's accuracy; clipping makes them exact).
    """
    n_regions = len(starts)
    best, best_violation = 0, np.inf
    for r in range(n_regions):
        end = starts[r + 1] if r + 1 < n_regions else len(f)
        worst = -np.inf
        for row in range(starts[r], end):
            value = -f[row]
            for j in range(len(theta)):
                value += E[row, j] * theta[j]
            if value > worst:
                worst = value
                if worst >= best_violation:
                    break
        if worst < best_violation:
            best, best_violation = r, worst
    for i in range(len(u)):
        move = offsets[best, i]
        for j in range(len(theta)):
            move += gains[best, i, j] * theta[j]
        move = min(max(move, -du_max[i]), du_max[i])
        u[i] = min(max(u_prev[i] + move, u_min[i]), u_max[i])
    return best, best_violation


def _explicit_step_python(theta, last_z, AB, C, last_piece, gain, bias, bias_bound, E, f, starts, gains, offsets,
                          u_prev, du_max, u_min, u_max, u):
    """The bias estimate d_hat (as FastMPC's, updated in place), clipped into theta, then the law.

    theta holds (x, u_prev) on entry; `last_piece` < 0: no last prediction yet.
    """
    nx = len(bias)
    n_z = AB.shape[2]
    if last_piece >= 0 and gain != 0.0:
        for i in range(nx):
            predicted = C[last_piece, i]
            for j in range(n_z):
                predicted += AB[last_piece, i, j] * last_z[j]
            bias[i] = (1.0 - gain) * bias[i] + gain * (theta[i] - predicted)
    for i in range(nx):
        theta[n_z + i] = min(max(bias[i], -bias_bound[i]), bias_bound[i])
    return _apply_law(E, f, starts, gains, offsets, theta, u_prev, du_max, u_min, u_max, u)


try:
    import numba

    _apply_law = numba.njit(cache=True)(_apply_law_python)
    _explicit_step = numba.njit(cache=True)(_explicit_step_python)
except ImportError:  # numba comes with PPOPT; without it the same loops run in Python
    _apply_law, _explicit_step = _apply_law_python, _explicit_step_python


def _stack(regions, nu: int, elapsed: float, u_scale: np.ndarray) -> ExplicitLaw:
    """Stack the regions for point location; the first move's law in input units (not scaled)."""
    E = np.vstack([r.E for r in regions])
    f = np.concatenate([np.asarray(r.f).ravel() for r in regions])
    sizes = [r.E.shape[0] for r in regions]
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.intp)
    gains = np.array([r.A[:nu] for r in regions]) * u_scale[None, :, None]
    offsets = np.array([np.asarray(r.b).ravel()[:nu] for r in regions]) * u_scale
    return ExplicitLaw(E=np.ascontiguousarray(E), f=f, starts=starts, gains=gains, offsets=offsets,
                       offline_time_s=elapsed, n_regions=len(regions))
