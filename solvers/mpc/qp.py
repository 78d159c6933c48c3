"""The condensed tracking QP (paper problem 49) of FastMPC: its row layout, its matrices per piece, its predictions.

Over z = [w, s] (w: the first Nc inputs as scaled offsets from u_prev, w_j = (u_j - u_prev) / range, held
after Nc; s: one slack per state) the QP of a step on piece i is

    min  sum_k ||x_k - x_ref,k||^2_Q  (Q_N = P from the DARE)  + sum_j ||du_j||^2_R + rho 1's
    s.t. x_{k+1} = A_i x_k + B_i u_k + C_i + d_hat            (PWA piece, eq. 19)
         u_min <= u_k <= u_max,  |du_j| <= du_max              (eqs. 25-26)
         x_min - s <= x_k <= x_max + s,  s >= 0                (soft state bounds, exact penalty)

Input bounds are bounds on the variables, and the move bounds rows only where they are finite.  The
Hessian and the constraint matrices depend only on the piece (:class:`CondensedProblem` builds them
once per piece); a step changes only the linear term and the bounds, which every backend fills from
the same matrices (:func:`fill_vectors`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import SolverInputError
from ..pwa.model import DiscretePWA
from .settings import MPCSettings

__all__ = ["CondensedProblem", "CondensedQP", "Prediction", "QPLayout", "StepQP", "bound_excess", "fill_vectors",
           "next_bias", "reference_vector"]


@dataclass(slots=True)
class Prediction:
    """What the MPC planned at one control step: the states and inputs over its horizon.

    x_k = A_i x_k-1 + B_i u_k-1 + C_i + d_hat on the step's piece i from the measured x_0, with
    u_k = u_prev + range w_min(k, Nc-1) from the QP's solution w (w = 0 after a fallback: the
    previous input held).
    """

    piece: int
    """The piece the prediction runs on (local mode: the measured point's)."""
    x: np.ndarray
    """Predicted states x_1 ... x_N, shape (N, n_x)."""
    u: np.ndarray
    """Planned inputs u_0 ... u_N-1, shape (N, n_u) (u_0 before the move and input bounds' clip)."""


@dataclass(frozen=True)
class StepQP:
    """The full condensed QP (49) of one control step, over z = [w, s] (scaled input offsets, slacks):

        min 1/2 z' P z + c' z   s.t.   h_l <= G z <= h_u,   x_l <= z <= x_u

    (infinite entries of h_l, h_u: no bound).  What :meth:`FastMPC.step_qp` gives, for checks
    against other solvers; :meth:`CondensedProblem.input_from` turns a solution into the applied input.
    """

    piece: int
    """The PWA piece of the step's (x, u_prev)."""
    P: np.ndarray
    c: np.ndarray
    G: np.ndarray
    h_l: np.ndarray
    h_u: np.ndarray
    x_l: np.ndarray
    x_u: np.ndarray

    def inequalities(self, with_bounds: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Rows A z <= b: the finite rows of G both ways, then (`with_bounds`) the variable bounds."""
        upper, lower = np.isfinite(self.h_u), np.isfinite(self.h_l)
        blocks, limits = [self.G[upper], -self.G[lower]], [self.h_u[upper], -self.h_l[lower]]
        if with_bounds:
            eye = np.eye(len(self.c))
            blocks, limits = blocks + [eye, -eye], limits + [self.x_u, -self.x_l]
        return np.vstack(blocks), np.concatenate(limits)


@dataclass(frozen=True)
class QPLayout:
    """Where the rows and bounds of the condensed QP (49) sit: the same for every piece.

    Over z = [w, s] (w: the Nc n_u scaled input offsets from u_prev, s: the n_x slacks), the rows
    of G are the move rows, then x <= x_max + s, then x >= x_min - s at the bounded steps.
    """

    n_moves: int
    """Nc n_u: the size of w."""
    n_move_rows: int
    """Rows bounding the moves w_j - w_j-1, j >= 1 ((Nc - 1) n_u with a move bound, else 0)."""
    bounded_rows: np.ndarray
    """Indices into the N n_x predicted states of the rows with (soft) state bounds."""
    x_min: np.ndarray
    """The lower state bound of every bounded row."""
    x_max: np.ndarray
    """The upper state bound of every bounded row."""
    move_step: np.ndarray
    """The move bound per input, scaled: min(du_max, range) / range."""
    move_bounded: bool
    """Whether the moves are bounded (every du_max finite)."""
    x_scale_max: float
    """The largest state range (the screening's tolerance scale)."""

    def move_row_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) of the move rows: -/+ move_step per input and row."""
        step = np.tile(self.move_step, self.n_move_rows // len(self.move_step))
        return -step, step


@dataclass
class CondensedQP:
    """Condensed prediction matrices of one piece (or one sequence of pieces, LTV), and its solvers
    (set up on first use); the layout of its rows is the problem's :class:`QPLayout`."""

    F: np.ndarray        # (N nx, 2 nx + nu): free response to v = [x0, u_prev, C + d_hat]
    F_bounded: np.ndarray  # rows of F at the steps with state bounds
    S: np.ndarray        # (N nx, Nc nu) effect of the scaled input offsets w
    K: np.ndarray        # (Nc nu, N nx) 2 S' Qbar
    KF: np.ndarray       # K @ F
    K_constant: np.ndarray  # K @ (1_N (x) I): K applied to a constant reference
    W: np.ndarray        # [[KF, -K_constant], [F_bounded, 0]]: all step vectors from one product with [v, x_ref]
    S_bounded: np.ndarray  # rows of S at the steps with state bounds
    P: np.ndarray        # full QP Hessian over [w, slacks]
    G: np.ndarray        # full QP constraint matrix: [move rows; x <= x_max + s; x >= x_min - s]
    P_relaxed: np.ndarray  # Hessian over w alone (state bounds dropped)
    G_relaxed: np.ndarray | None  # move rows alone (None without move bounds)
    solver: object = field(default=None)
    relaxed_solver: object = field(default=None)


class CondensedProblem:
    """The condensed QP (49) of a discrete PWA model: its layout, its matrices per piece (built on first use,
    then kept), and the predictions and inputs its solutions give.

    Its parameters are :class:`~solvers.mpc.fast.FastMPC`'s (the settings required: they are checked against the
    model's sizes here).
    """

    def __init__(self, model: DiscretePWA, x_bounds, u_bounds, du_max, settings: MPCSettings):
        self.model, self.settings = model, settings
        nx, nu = model.A.shape[1], model.B.shape[2]
        self.nx, self.nu = nx, nu
        settings.check(nx, nu)
        self.x_bounds = _bounds(x_bounds, nx, "x_bounds")
        self.u_bounds = _bounds(u_bounds, nu, "u_bounds")
        self.du_max = np.broadcast_to(np.asarray(du_max, dtype=float), (nu,)).copy()
        if np.any(self.du_max <= 0):
            raise SolverInputError(f"du_max: expected positive move bounds, got {self.du_max.tolist()}")
        self.N = int(settings.horizon)
        self.Nc = int(settings.control_horizon or self.N)
        self.x_scale = self.x_bounds[:, 1] - self.x_bounds[:, 0]
        self.u_scale = self.u_bounds[:, 1] - self.u_bounds[:, 0]
        q = np.ones(nx) if settings.state_weight is None else np.asarray(settings.state_weight, float)
        r = np.full(nu, 1e-3) if settings.move_weight is None else np.asarray(settings.move_weight, float)
        self.Q = np.diag(q / self.x_scale**2)
        self.R = np.diag(r)
        self.AB = np.concatenate([model.A, model.B], axis=2)
        """[A_i B_i] of every piece, shape (pieces, n_x, n_x + n_u)."""
        self.M = _hold_matrix(self.N, self.Nc, self.u_scale)
        """U = 1 (x) u_prev + M w: the inputs over the horizon from the scaled offsets."""
        self.layout = self._layout()
        """Where the QP's rows and bounds sit (:class:`QPLayout`): the one place every backend reads them."""
        self.pieces: dict[int, CondensedQP] = {}
        """The condensed QP of every piece built so far."""
        self._predictors: dict[int, np.ndarray] = {}  # per piece: [v, w] -> the prediction (see predict)

    def _layout(self) -> QPLayout:
        """The moves' rows, then the state bounds at every `state_constraint_stride`-th step and the last."""
        nx, nu = self.nx, self.nu
        move_bounded = bool(np.all(np.isfinite(self.du_max)))
        stride = self.settings.state_constraint_stride
        steps = sorted(set(range(stride - 1, self.N, stride)) | {self.N - 1})
        return QPLayout(n_moves=self.Nc * nu, n_move_rows=(self.Nc - 1) * nu if move_bounded else 0,
                        bounded_rows=np.array([k * nx + i for k in steps for i in range(nx)]),
                        x_min=np.tile(self.x_bounds[:, 0], len(steps)), x_max=np.tile(self.x_bounds[:, 1], len(steps)),
                        move_step=np.minimum(self.du_max, self.u_scale) / self.u_scale, move_bounded=move_bounded,
                        x_scale_max=float(self.x_scale.max()))

    def piece_qp(self, piece: int) -> CondensedQP:
        """The condensed QP of `piece` (its matrices built on first use, then kept)."""
        data = self.pieces.get(piece)
        if data is None:
            data = self.pieces[piece] = self.condense([piece] * self.N)
        return data

    def condense(self, pieces) -> CondensedQP:
        """The condensed QP along `pieces` (N piece indices, one per prediction step), built now (not kept)."""
        nx, nu, N, Nc = self.nx, self.nu, self.N, self.Nc
        m = self.model
        Phi = np.zeros((N * nx, nx))
        Gamma = np.zeros((N * nx, N * nu))
        Lam = np.zeros((N * nx, nx))
        transition = np.eye(nx)
        accumulated = np.zeros((nx, nx))
        for k in range(N):
            A, B = m.A[pieces[k]], m.B[pieces[k]]
            rows = slice(k * nx, (k + 1) * nx)
            if k > 0:
                Gamma[rows, : k * nu] = A @ Gamma[(k - 1) * nx: k * nx, : k * nu]
            Gamma[rows, k * nu:(k + 1) * nu] = B
            transition = A @ transition
            accumulated = A @ accumulated + np.eye(nx)
            Phi[rows] = transition
            Lam[rows] = accumulated
        Psi = Gamma @ np.tile(np.eye(nu), (N, 1))
        S = Gamma @ self.M
        F = np.hstack([Phi, Psi, Lam])
        Qbar = np.kron(np.eye(N), self.Q)
        Qbar[-nx:, -nx:] = self.terminal_weight(pieces[-1])
        K = 2 * S.T @ Qbar
        n_w = Nc * nu
        difference = np.eye(n_w) - np.eye(n_w, k=-nu)  # moves: w_0, w_1 - w_0, ...
        P_w = K @ S + 2 * difference.T @ np.kron(np.eye(Nc), self.R) @ difference
        P = np.zeros((n_w + nx, n_w + nx))
        P[:n_w, :n_w] = P_w
        P[n_w:, n_w:] = 2e-6 * np.eye(nx)  # keeps the Hessian positive definite
        rows = self.layout.bounded_rows
        slack = np.tile(np.diag(self.x_scale), (len(rows) // nx, 1))
        move_rows = difference[nu:] if self.layout.n_move_rows else np.zeros((0, n_w))
        S_bounded = np.ascontiguousarray(S[rows])
        G = np.vstack([
            np.hstack([move_rows, np.zeros((len(move_rows), nx))]),  # |u_j - u_j-1| <= du_max
            np.hstack([S_bounded, -slack]),                          # x <= x_max + s
            np.hstack([S_bounded, slack]),                           # x >= x_min - s
        ])
        KF, K_constant, F_bounded = K @ F, K @ np.tile(np.eye(nx), (N, 1)), np.ascontiguousarray(F[rows])
        W = np.block([[KF, -K_constant], [F_bounded, np.zeros((len(rows), nx))]])
        return CondensedQP(F=F, F_bounded=F_bounded, S=S, K=K, KF=KF, K_constant=K_constant, W=W, S_bounded=S_bounded,
                           P=np.asfortranarray(P), G=np.asfortranarray(G), P_relaxed=np.asfortranarray(P_w),
                           G_relaxed=np.asfortranarray(move_rows) if len(move_rows) else None)

    def terminal_weight(self, piece: int) -> np.ndarray:
        """Q_N of `piece`: the DARE's on the incremental system ([x, u] with moves as inputs), or Q (``"stage"``,
        and where the piece is not stabilizable)."""
        if self.settings.terminal == "stage":
            return self.Q
        from scipy.linalg import solve_discrete_are

        A, B = self.model.A[piece], self.model.B[piece] * self.u_scale
        nx, nu = self.nx, self.nu
        A_aug = np.block([[A, B], [np.zeros((nu, nx)), np.eye(nu)]])
        B_aug = np.vstack([B, np.eye(nu)])
        Q_aug = np.zeros((nx + nu, nx + nu))
        Q_aug[:nx, :nx] = self.Q
        Q_aug[nx:, nx:] = 1e-6 * np.eye(nu)
        try:
            X = solve_discrete_are(A_aug, B_aug, Q_aug, self.R)
        except (np.linalg.LinAlgError, ValueError):  # not stabilizable: the stage weight is the documented fallback
            return self.Q
        return X[:nx, :nx]

    def ltv_offsets(self, pieces) -> np.ndarray:
        """Extra offsets when the pieces differ along the horizon (the first piece's is in Lam)."""
        m, nx = self.model, self.nx
        extra = np.zeros(self.N * nx)
        state = np.zeros(nx)
        for k in range(self.N):
            state = m.A[pieces[k]] @ state + (m.C[pieces[k]] - m.C[pieces[0]])
            extra[k * nx:(k + 1) * nx] = state
        return extra

    def predict(self, piece: int, v, w, *, data: CondensedQP | None = None, extra=None) -> Prediction:
        """The prediction F v + S w of piece `piece`'s condensed QP, with its inputs u_prev + M w.

        Parameters
        ----------
        piece : int
            The step's (first) piece.
        v : array_like
            [x, u_prev, C_i + d_hat], shape (2 n_x + n_u,).
        w : array_like
            The QP's scaled input offsets, shape (Nc n_u,).
        data : CondensedQP, optional
            Another condensed QP than the piece's (the LTV mode's), with `extra` its offsets.
        """
        return self.predict_stacked(piece, np.concatenate([v, w]), data=data, extra=extra)

    def predict_stacked(self, piece: int, vw: np.ndarray, *, data: CondensedQP | None = None,
                        extra=None) -> Prediction:
        """As :meth:`predict`, from [v, w] in one vector."""
        if data is None:
            predictor = self._predictors.get(piece)
            if predictor is None:
                predictor = self._predictors[piece] = self._predictor(self.piece_qp(piece))
            stacked = predictor @ vw
        else:
            stacked = self._predictor(data) @ vw
            stacked[: self.N * self.nx] += extra
        split = self.N * self.nx
        return Prediction(int(piece), stacked[:split].reshape(self.N, self.nx),
                          stacked[split:].reshape(self.N, self.nu))

    def _predictor(self, data: CondensedQP) -> np.ndarray:
        """[[F, S], [H, M]] with H v = 1_N (x) u_prev: the states and inputs over the horizon from [v, w]."""
        nx, nu = self.nx, self.nu
        hold = np.zeros((self.N * nu, 2 * nx + nu))
        hold[:, nx:nx + nu] = np.tile(np.eye(nu), (self.N, 1))
        return np.block([[data.F, data.S], [hold, self.M]])

    def input_from(self, solution, u_prev) -> np.ndarray:
        """The input a QP solution z gives: u_prev plus the first move (within the move bound), within the input
        bounds."""
        move = np.asarray(solution, dtype=float)[: self.nu] * self.u_scale
        if self.layout.move_bounded:  # guard the solver's tolerance on the move bounds
            move = np.clip(move, -self.du_max, self.du_max)
        return np.clip(np.asarray(u_prev, dtype=float) + move, self.u_bounds[:, 0], self.u_bounds[:, 1])

    def reference(self, x_ref) -> np.ndarray:
        """The reference over steps 1..N, flattened (:func:`reference_vector`)."""
        return reference_vector(x_ref, self.nx, self.N)


def reference_vector(x_ref, nx: int, N: int) -> np.ndarray:
    """The reference over steps 1..N, flattened; a single row stays a row (a constant reference), a shorter
    trajectory is padded with its last row."""
    reference = np.asarray(x_ref, dtype=float)
    if reference.shape == (nx,):
        return reference
    reference = np.atleast_2d(reference)
    if reference.shape[1] != nx:
        raise SolverInputError(f"x_ref: expected rows of {nx} values, got shape {reference.shape}")
    if reference.shape[0] < N:  # documented padding: hold the last reference value
        reference = np.vstack([reference, np.repeat(reference[-1:], N - reference.shape[0], axis=0)])
    return reference[:N].ravel()


def next_bias(x, prediction: Prediction | None, bias: np.ndarray, gain: float) -> np.ndarray:
    """The bias estimate d_hat after measuring `x`: the last step's prediction error x - (A z + C), filtered by `gain`
    (d_hat itself before any step or with gain 0)."""
    if prediction is None or gain == 0:
        return bias.copy()
    error = np.asarray(x, float) - (prediction.x[0] - bias)  # x_1 predicted = A z + C + d_hat
    return error if gain == 1 else (1 - gain) * bias + gain * error


def _fill_vectors_python(W, w, n_w, x_min, x_max, c, h_u, h_l, upper_start, lower_start, y):
    """y = W w; c[:n_w] = y[:n_w]; the state-row bounds x_max - y[n_w:] and x_min - y[n_w:]."""
    for i in range(W.shape[0]):
        total = 0.0
        for j in range(W.shape[1]):
            total += W[i, j] * w[j]
        y[i] = total
    for i in range(n_w):
        c[i] = y[i]
    for r in range(W.shape[0] - n_w):
        h_u[upper_start + r] = x_max[r] - y[n_w + r]
        h_l[lower_start + r] = x_min[r] - y[n_w + r]


def _bound_excess_python(S, w, bounded, x_min, x_max):
    """Largest violation of x_min <= bounded + S w <= x_max (negative when inside)."""
    worst = -np.inf
    for i in range(S.shape[0]):
        value = bounded[i]
        for j in range(S.shape[1]):
            value += S[i, j] * w[j]
        worst = max(worst, value - x_max[i], x_min[i] - value)
    return worst


try:
    import numba

    fill_vectors = numba.njit(cache=True)(_fill_vectors_python)
    bound_excess = numba.njit(cache=True)(_bound_excess_python)
except ImportError:  # numba comes with PPOPT; without it the same loops run in Python
    fill_vectors, bound_excess = _fill_vectors_python, _bound_excess_python


def _bounds(bounds, n: int, name: str) -> np.ndarray:
    array = np.asarray(bounds, dtype=float)
    if array.shape != (n, 2) or not np.all(np.isfinite(array)) or not np.all(array[:, 0] < array[:, 1]):
        raise SolverInputError(f"{name}: expected {n} finite [lo, hi] pairs with lo < hi")
    return array


def _hold_matrix(N: int, Nc: int, u_scale: np.ndarray) -> np.ndarray:
    """M with U = 1 (x) u_prev + M w: u_k = u_prev + range * w_min(k, Nc-1) (held after Nc)."""
    nu = len(u_scale)
    M = np.zeros((N * nu, Nc * nu))
    D = np.diag(u_scale)
    for k in range(N):
        j = min(k, Nc - 1)
        M[k * nu:(k + 1) * nu, j * nu:(j + 1) * nu] = D
    return M
