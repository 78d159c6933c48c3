"""Fast MPC on the local PWA piece (paper section "Fast MPC for PWA systems", problem 49).

Every control step the piece i of the measured (x, u_prev) is located and the tracking QP

    min  sum_k ||x_k - x_ref,k||^2_Q  (Q_N = P from the DARE)  + sum_j ||du_j||^2_R + rho 1's
    s.t. x_{k+1} = A_i x_k + B_i u_k + C_i + d_hat            (PWA piece, eq. 19)
         u_k = u_prev + du_0 + ... + du_min(k, Nc-1)
         u_min <= u_k <= u_max,  |du_j| <= du_max              (eqs. 25-26)
         x_min - s <= x_k <= x_max + s,  s >= 0                (soft state bounds, exact penalty)

is solved in condensed form.  The decision variables are the first Nc inputs as scaled offsets
from u_prev, w_j = (u_j - u_prev) / range (held after Nc), and one slack per state: input
bounds are then bounds on the variables, and the move bounds rows only where they are finite.
The Hessian and the constraint matrices depend only on the piece, so they are built once per
piece, with the QP solvers set up once per piece; each step only the linear term and the bounds
are updated (``solver.update(c=..., x_l=..., x_u=..., ...)``).  By default (backend
``"native"``) the whole step runs compiled, with DAQP's C solver (or PIQP's C++ solver) on the
same matrices (:mod:`solvers.mpc.native`); the Python path below is the ``"piqp"`` backend and
the reference.

State-bound screening: each step first solves the QP without the state-bound rows and slacks;
if its predicted states satisfy the bounds, that solution is optimal for the full QP (the
feasible set only shrank and the slacks are zero) and is applied; otherwise the full QP is
solved.  d_hat is an optional bias estimate (the last prediction error, filtered) that removes
the steady offset the PWA error would leave.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import SolverInputError
from ..pwa.model import DiscretePWA
from .info import (INFO_FALLBACK, INFO_FIELDS, INFO_PIECE, INFO_QP_FALLBACKS, INFO_SOLVE_TIME, QP_SOLVERS,
                   ControlInfo)

__all__ = ["BACKENDS", "INFO_FIELDS", "INFO_PIECE", "INFO_SOLVE_TIME", "INFO_FALLBACK", "INFO_QP_FALLBACKS",
           "QP_SOLVERS", "MPCSettings", "ControlInfo", "FastMPC", "StepQP", "CondensedQP",
           "QPLayout", "Prediction"]

#: How FastMPC steps (``MPCSettings.backend``).
BACKENDS = ("native", "piqp", "qpsolvers")
TERMINALS = ("dare", "stage")
MODES = ("local", "ltv")
@dataclass(frozen=True)
class MPCSettings:
    """Settings of the tracking MPC (checked by :meth:`check`)."""

    horizon: int = 20
    """Prediction horizon N (sample steps)."""
    control_horizon: int | None = 5
    """Moves optimized, Nc <= N (the input is held after the last); None: N."""
    state_constraint_stride: int = 4
    """Soft state bounds are imposed at every this many prediction steps (and at step N)."""
    state_weight: tuple[float, ...] | None = None
    """Diagonal of Q on x - x_ref in scaled units (x / range); None: ones."""
    move_weight: tuple[float, ...] | None = None
    """Diagonal of R on the moves in scaled units (du / range); None: 1e-3."""
    terminal: str = "dare"
    """Terminal weight: ``"dare"`` (scipy's DARE on the incremental system) or ``"stage"`` (Q)."""
    slack_penalty: float = 1e3
    """rho: linear (exact) penalty on the scaled state-bound violation."""
    bias_gain: float = 1.0
    """Filter gain of the bias estimate d_hat in [0, 1] (0 switches it off)."""
    mode: str = "local"
    """``"local"``: one piece over the horizon (the paper); ``"ltv"``: the pieces along the reference."""
    max_iter: int = 200
    """PIQP iteration limit."""
    tolerance: float = 1e-11
    """PIQP's absolute and relative tolerances (eps_abs, eps_rel, and the duality gap's).  At 1e-11 its
    moves agree with an exact active-set solve to 1e-6 of the input range at random points of both
    cases; at PIQP's own 1e-8 they were up to 2.5e-4 off (docs/mpc.md)."""
    qp_solver: str = "daqp"
    """The compiled step's QP solver: ``"daqp"`` (DAQP's dual active-set C solver, warm-started from
    the last step's working set; a QP it reports failed is solved again by PIQP and counted in
    ``ControlInfo.qp_fallbacks``) or ``"piqp"`` (PIQP's C++ interior-point solver).  The Python
    backends below run PIQP."""
    daqp_tolerance: float = 1e-9
    """DAQP's primal feasibility tolerance (the largest accepted violation of a scaled constraint)."""
    daqp_max_iter: int = 1000
    """DAQP's iteration limit (each iteration adds or removes one constraint of the working set)."""
    screen_state_bounds: bool = True
    """Solve the QP without state bounds first and keep its solution when it respects them."""
    backend: str = "native"
    """``"native"``: the whole step compiled (C++ with DAQP or PIQP, ``qp_solver``, built once; see
    :mod:`solvers.mpc.native`); the LTV mode, whose QP changes every step, then runs as
    ``"piqp"``; ``"piqp"``: PIQP's set-up-once/update API from Python; ``"qpsolvers"``: the full
    QP handed to ``qpsolvers.solve_qp(..., solver="piqp")`` every step (a reference path)."""

    def check(self, n_states: int, n_inputs: int) -> None:
        """Raise `SolverInputError` naming the first invalid field."""
        if int(self.horizon) < 1:
            raise SolverInputError(f"horizon: expected N >= 1, got {self.horizon}")
        if self.control_horizon is not None and not 1 <= self.control_horizon <= self.horizon:
            raise SolverInputError(f"control_horizon: expected 1 <= Nc <= N = {self.horizon}, got "
                                   f"{self.control_horizon}")
        for name, size in (("state_weight", n_states), ("move_weight", n_inputs)):
            value = getattr(self, name)
            if value is None:
                continue
            array = np.asarray(value, dtype=float)
            if array.shape != (size,) or not np.all(np.isfinite(array)):
                raise SolverInputError(f"{name}: expected {size} finite value(s), got {np.atleast_1d(array).tolist()}")
            if np.any(array < 0) or (name == "move_weight" and np.any(array <= 0)):
                raise SolverInputError(f"{name}: weights must be positive semidefinite"
                                       f"{' (R positive definite)' if name == 'move_weight' else ''}, got "
                                       f"{array.tolist()}")
        for name in ("max_iter", "daqp_max_iter"):
            if int(getattr(self, name)) < 1:
                raise SolverInputError(f"{name}: expected an integer >= 1, got {getattr(self, name)}")
        if int(self.state_constraint_stride) < 1:
            raise SolverInputError(f"state_constraint_stride: expected an integer >= 1, got "
                                   f"{self.state_constraint_stride}")
        for name, allowed in (("terminal", TERMINALS), ("backend", BACKENDS), ("mode", MODES),
                              ("qp_solver", QP_SOLVERS)):
            if getattr(self, name) not in allowed:
                raise SolverInputError(f"{name}: expected one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        for name in ("tolerance", "daqp_tolerance"):
            if not 0 < getattr(self, name) < 1:
                raise SolverInputError(f"{name}: expected a number in (0, 1), got {getattr(self, name)}")
        if not self.slack_penalty > 0:
            raise SolverInputError(f"slack_penalty: expected a positive number, got {self.slack_penalty}")
        if not 0 <= self.bias_gain <= 1:
            raise SolverInputError(f"bias_gain: expected a number in [0, 1], got {self.bias_gain}")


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
    against other solvers; :meth:`FastMPC.input_from` turns a solution into the applied input.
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
    """Where the rows and bounds of FastMPC's condensed QP (49) sit: the same for every piece.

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
    (set up on first use); the layout of its rows is the controller's :class:`QPLayout`."""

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


class FastMPC:
    """Tracking MPC on a discretized PWA model, its QP set up once per piece (DAQP or PIQP).

    Parameters
    ----------
    model : DiscretePWA
        The discrete PWA dynamics (``PWAModel.discretize(h)``).
    x_bounds, u_bounds : array_like, shape (n, 2)
        State bounds (soft) and input bounds (hard).
    du_max : array_like, shape (n_u,)
        Largest move per step (inf for none).
    settings : MPCSettings, optional
    """

    def __init__(self, model: DiscretePWA, x_bounds, u_bounds, du_max, settings: MPCSettings | None = None):
        self.model = model
        self.settings = settings or MPCSettings()
        nx, nu = model.A.shape[1], model.B.shape[2]
        self.nx, self.nu = nx, nu
        self.settings.check(nx, nu)
        self.x_bounds = _bounds(x_bounds, nx, "x_bounds")
        self.u_bounds = _bounds(u_bounds, nu, "u_bounds")
        self.du_max = np.broadcast_to(np.asarray(du_max, dtype=float), (nu,)).copy()
        if np.any(self.du_max <= 0):
            raise SolverInputError(f"du_max: expected positive move bounds, got {self.du_max.tolist()}")
        self.N = int(self.settings.horizon)
        self.Nc = int(self.settings.control_horizon or self.N)
        self.x_scale = self.x_bounds[:, 1] - self.x_bounds[:, 0]
        self.u_scale = self.u_bounds[:, 1] - self.u_bounds[:, 0]
        q = np.ones(nx) if self.settings.state_weight is None else np.asarray(self.settings.state_weight, float)
        r = np.full(nu, 1e-3) if self.settings.move_weight is None else np.asarray(self.settings.move_weight, float)
        self.Q = np.diag(q / self.x_scale**2)
        self.R = np.diag(r)
        self._pieces: dict[int, CondensedQP] = {}
        self._predictors: dict[int, np.ndarray] = {}  # per piece: [v, w] -> the prediction (see predict)
        self._ltv_solver = None
        self.AB = np.concatenate([model.A, model.B], axis=2)
        """[A_i B_i] of every piece, shape (pieces, n_x, n_x + n_u)."""
        import piqp

        self._solved = piqp.PIQP_SOLVED
        self._u_lo, self._u_hi = self.u_bounds[:, 0].copy(), self.u_bounds[:, 1].copy()
        self._M = _hold_matrix(self.N, self.Nc, self.u_scale)
        self.layout = self._qp_layout()
        """Where the QP's rows and bounds sit (:class:`QPLayout`): the one place every backend reads them."""
        self._allocate_vectors()
        self._native = None  # the compiled step, created on first use (backend "native")
        self._bias_source: np.ndarray | None = None
        self._compiled = self.settings.backend == "native" and self.settings.mode == "local"
        self.reset()

    def _qp_layout(self) -> QPLayout:
        """The rows and bounds of the condensed QP: moves, then the state bounds at every
        `state_constraint_stride`-th step and the last."""
        nx, nu = self.nx, self.nu
        move_bounded = bool(np.all(np.isfinite(self.du_max)))
        stride = self.settings.state_constraint_stride
        steps = sorted(set(range(stride - 1, self.N, stride)) | {self.N - 1})
        return QPLayout(n_moves=self.Nc * nu, n_move_rows=(self.Nc - 1) * nu if move_bounded else 0,
                        bounded_rows=np.array([k * nx + i for k in steps for i in range(nx)]),
                        x_min=np.tile(self.x_bounds[:, 0], len(steps)), x_max=np.tile(self.x_bounds[:, 1], len(steps)),
                        move_step=np.minimum(self.du_max, self.u_scale) / self.u_scale, move_bounded=move_bounded,
                        x_scale_max=float(self.x_scale.max()))

    def _allocate_vectors(self) -> None:
        """Buffers of the per-step QP vectors (the same sizes for every piece)."""
        layout = self.layout
        n_w, nx, nu, n_moves = self.Nc * self.nu, self.nx, self.nu, layout.n_move_rows
        n_x_rows = len(layout.bounded_rows)
        self._c = np.empty(n_w + nx)
        self._c[n_w:] = self.settings.slack_penalty
        step = layout.move_step
        self._h_l = np.concatenate([np.tile(-step, self.Nc - 1)[:n_moves], np.full(n_x_rows, -np.inf),
                                    np.zeros(n_x_rows)])
        self._h_u = np.concatenate([np.tile(step, self.Nc - 1)[:n_moves], np.zeros(n_x_rows),
                                    np.full(n_x_rows, np.inf)])
        self._x_l = np.concatenate([np.zeros(n_w), np.zeros(nx)])
        self._x_u = np.concatenate([np.zeros(n_w), np.full(nx, np.inf)])  # the slacks have no upper bound
        self._inverse_scale = 1.0 / self.u_scale
        self._scaled_lo = self.u_bounds[:, 0] * self._inverse_scale
        self._scaled_hi = self.u_bounds[:, 1] * self._inverse_scale
        self._w = np.empty(3 * nx + nu)
        self._y = np.empty(n_w + n_x_rows)
        self._slices = (slice(0, n_w), slice(n_moves, n_moves + n_x_rows), slice(n_moves + n_x_rows, None))
        self._x_l_rows = self._x_l[:n_w].reshape(self.Nc, nu)  # views: one row per held input
        self._x_u_rows = self._x_u[:n_w].reshape(self.Nc, nu)

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget the bias estimate and the last prediction."""
        self._bias = np.zeros(self.nx)
        self._last = None
        self._plan = None  # (piece, v, w, the LTV mode's condensed QP and pieces) of the last step: see prediction()
        if self._native is not None:
            self._native.reset()

    @property
    def bias(self) -> np.ndarray:
        """The bias estimate d_hat (the last prediction error, filtered)."""
        return self._native.bias() if self._native is not None else self._bias

    @bias.setter
    def bias(self, value) -> None:
        self.set_bias(value)

    def follow_bias(self, source: np.ndarray | None) -> None:
        """Take d_hat from `source` at every step: a float64 buffer of n_x values that a state estimator keeps up to
        date (B_d d_hat), read without a call per step (None: stop).  Use with ``bias_gain`` 0."""
        if source is not None and (source.dtype != np.float64 or source.shape != (self.nx,)):
            raise SolverInputError(f"follow_bias: expected a float64 buffer of {self.nx} values, got {source.dtype} "
                                   f"{source.shape}")
        self._bias_source = source
        if self._native is None and self._compiled:
            self._start_native()
        if self._native is not None:
            self._native.follow_bias(source)

    def pending_bias(self, x) -> np.ndarray:
        """The d_hat the next step will use when it measures `x`: the bias update from the last step's prediction
        (d_hat itself before any step, with ``bias_gain`` 0, or when it follows an estimator's)."""
        prediction, gain = self.prediction(), self.settings.bias_gain
        bias = (self._bias_source if self._bias_source is not None else self.bias).copy()
        if prediction is None or gain == 0 or self._bias_source is not None:
            return bias
        error = np.asarray(x, float) - (prediction.x[0] - bias)  # x_1 predicted = A z + C + d_hat
        return error if gain == 1 else (1 - gain) * bias + gain * error

    def follow_state(self, source: np.ndarray | None) -> None:
        """The compiled plant cycle (:meth:`link`) controls from `source` instead of the plant's state: n_x float64
        values that a state estimator keeps up to date (None: from the plant's state)."""
        if source is not None and (source.dtype != np.float64 or source.shape != (self.nx,)
                                   or not source.flags.c_contiguous):
            raise SolverInputError(f"follow_state: expected a contiguous float64 buffer of {self.nx} values")
        if self._native is None and self._compiled:
            self._start_native()
        if self._native is not None:
            self._native.follow_state(source)

    def set_bias(self, value) -> None:
        """Set d_hat from outside: a state estimator's disturbance estimate B_d d_hat (kept until set again
        when ``bias_gain`` is 0; otherwise the next step's update starts from it)."""
        value = np.asarray(value, dtype=float)
        if self._native is None and self._compiled:
            self._start_native()
        if self._native is not None:
            self._native.set_bias(value)
        else:
            self._bias = value.copy()

    @property
    def horizon(self) -> int:
        """The prediction horizon N (steps)."""
        return self.N

    def prediction(self) -> Prediction | None:
        """The states and inputs the last control step predicted over the horizon (None before a step).

        Read from the last QP's solution; the compiled step keeps it too.
        """
        if self._native is not None:
            piece, vw = self._native.last_plan_stacked()
            return None if piece < 0 else self._stacked_prediction(piece, self._predictor_of(piece) @ vw)
        if self._plan is None:
            return None
        piece, v, w, ltv = self._plan
        if ltv is None:
            return self.predict(piece, v, w)
        data, pieces = ltv
        return self.predict(piece, v, w, data=data, extra=self._ltv_offsets(pieces))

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
        vw = np.concatenate([v, w])
        if data is None:
            return self._stacked_prediction(piece, self._predictor_of(piece) @ vw)
        stacked = self._predictor(data) @ vw
        stacked[: self.N * self.nx] += extra
        return self._stacked_prediction(piece, stacked)

    def _predictor_of(self, piece: int) -> np.ndarray:
        predictor = self._predictors.get(piece)
        if predictor is None:
            predictor = self._predictors[piece] = self._predictor(self.piece_qp(piece))
        return predictor

    def _stacked_prediction(self, piece: int, stacked: np.ndarray) -> Prediction:
        split = self.N * self.nx
        return Prediction(int(piece), stacked[:split].reshape(self.N, self.nx),
                          stacked[split:].reshape(self.N, self.nu))

    def _predictor(self, data: CondensedQP) -> np.ndarray:
        """[[F, S], [H, M]] with H v = 1_N (x) u_prev: the states and inputs over the horizon from [v, w]."""
        nx, nu = self.nx, self.nu
        hold = np.zeros((self.N * nu, 2 * nx + nu))
        hold[:, nx:nx + nu] = np.tile(np.eye(nu), (self.N, 1))
        return np.block([[data.F, data.S], [hold, self._M]])

    # ------------------------------------------------------------------ control law

    def control(self, x, u_prev, x_ref, u_ref=None) -> tuple[np.ndarray, ControlInfo]:
        """One control step: the input to apply now, and what was done.

        Parameters
        ----------
        x : array_like, shape (n_x,)
            Measured state.
        u_prev : array_like, shape (n_u,)
            Input applied over the previous step.
        x_ref : array_like, shape (n_x,) or (m, n_x)
            State reference for steps 1..N; a shorter trajectory is padded with its last row.
        u_ref : array_like, optional
            Input reference (used by the LTV mode to locate the pieces along the reference).

        Returns
        -------
        u : ndarray
            Input for the next step (a new array); never raises on a solver failure (the previous
            input, clipped to the bounds, is applied and ``info.fallback`` says so).
        info : ControlInfo
            With ``step_time_s`` the whole call's wall time.
        """
        started = _clock()
        u, info = self.step(x, u_prev, x_ref, u_ref)
        if self._native is not None:
            u, info = u.copy(), info.snapshot()
        info.step_time_s = _clock() - started
        return u, info

    def step(self, x, u_prev, x_ref, u_ref=None):
        """The lean control step: as :meth:`control`, without copies on the compiled step.

        Returns
        -------
        u : ndarray
            The input; on the compiled step a buffer that the next step overwrites (copy it to
            keep it).
        info : ControlInfo or StepInfo
            On the compiled step a :class:`~solvers.mpc.native.StepInfo` view of its info buffer
            (the same attributes; ``snapshot()`` copies them), with ``step_time_s`` the compiled
            step's own time; else a ControlInfo.
        """
        native = self._native
        if native is not None:
            return native.control(x, u_prev, x_ref)
        if self._compiled:
            return self._start_native().control(x, u_prev, x_ref)
        return self._control_python(x, u_prev, x_ref, u_ref)

    def _control_python(self, x, u_prev, x_ref, u_ref):
        """The "piqp" and "qpsolvers" backends, and the LTV mode."""
        started = _clock()
        x = np.asarray(x, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        reference = self._reference(x_ref)
        if self._bias_source is not None:
            self._bias = self._bias_source.copy()
        self._update_bias(x)
        z = np.concatenate([x, u_prev])
        piece, inside = self.model.model.locate_point(z)
        outside = not inside
        if self.settings.mode == "ltv":
            pieces = self._reference_pieces(piece, reference, u_ref, u_prev)
            data, solver = self._ltv_problem(pieces)
        else:
            pieces = [piece] * self.N
            data = self.piece_qp(piece)
            solver = data.solver
        u, info = self._solve(data, solver, x, u_prev, reference, pieces)
        info.piece, info.outside_domain = piece, outside
        w = np.zeros(self.Nc * self.nu) if info.fallback else self._solution[:self.Nc * self.nu].copy()
        ltv = (data, pieces) if self.settings.mode == "ltv" else None  # its offsets are derived when asked for
        self._plan = (piece, self._w[:2 * self.nx + self.nu].copy(), w, ltv)
        z[self.nx:] = u
        self._last = (z, piece)
        info.step_time_s = _clock() - started
        return u, info

    def link(self, plant, sample_time: float):
        """One compiled call per sample step for the controller and `plant` together, when both allow it.

        Parameters
        ----------
        plant : FmuPlant
            The plant (an FMI 2.0 Co-Simulation FMU), at its current state and input.
        sample_time : float
            The sample step, hours.

        Returns
        -------
        LinkedCycle or None
            Called with the reference, it does ``plant.step(self.step(plant.x, plant.u, x_ref)[0], h)``
            with the plant's checks, in one compiled call (see :class:`~solvers.mpc.native.LinkedCycle`);
            None where the step is not compiled (backends "piqp" and "qpsolvers", the LTV mode, a
            simplicial grid) or the plant cannot be linked (Model Exchange, FMI 3.0).
        """
        if not self._compiled or plant.link() is None:
            return None
        native = self._native or self._start_native()
        return native.link(plant, sample_time) if native.locates else None

    def native_arguments(self, x, u_prev, x_ref):
        """x, u_prev and x_ref as float64 arrays of the expected shapes (SolverInputError otherwise)."""
        arrays = []
        for name, value, size in (("x", x, self.nx), ("u_prev", u_prev, self.nu)):
            array = np.ascontiguousarray(value, dtype=float)
            if array.shape != (size,):
                raise SolverInputError(f"{name}: expected {size} value(s), got shape {array.shape}")
            arrays.append(array)
        reference = np.ascontiguousarray(x_ref, dtype=float)
        if reference.shape != (self.nx,
                               ) and (reference.ndim != 2 or reference.shape[1] != self.nx or not len(reference)):
            raise SolverInputError(f"x_ref: expected rows of {self.nx} values, got shape {reference.shape}")
        return arrays[0], arrays[1], reference

    def _start_native(self):
        from .native import NativeStep

        self._native = NativeStep(self)
        for piece in self._pieces:
            self._native.add_piece(piece)
        return self._native

    def _reference(self, x_ref) -> np.ndarray:
        """The reference over steps 1..N, flattened; a single row stays a row (a constant reference)."""
        reference = np.asarray(x_ref, dtype=float)
        if reference.shape == (self.nx,):
            return reference
        reference = np.atleast_2d(reference)
        if reference.shape[1] != self.nx:
            raise SolverInputError(f"x_ref: expected rows of {self.nx} values, got shape {reference.shape}")
        if reference.shape[0] < self.N:  # documented padding: hold the last reference value
            reference = np.vstack([reference, np.repeat(reference[-1:], self.N - reference.shape[0], axis=0)])
        return reference[: self.N].ravel()

    def _update_bias(self, x: np.ndarray) -> None:
        if self._last is None or self.settings.bias_gain == 0:
            return
        z_prev, piece = self._last
        error = x - (self.AB[piece] @ z_prev + self.model.C[piece])
        gain = self.settings.bias_gain
        self._bias = error if gain == 1 else (1 - gain) * self._bias + gain * error

    def _full_reference(self, reference: np.ndarray) -> np.ndarray:
        return np.tile(reference, self.N) if reference.shape == (self.nx,) else reference

    def _reference_pieces(self, piece, reference, u_ref, u_prev) -> list[int]:
        rows = self._full_reference(reference).reshape(self.N, self.nx)
        inputs = np.tile(u_prev, (self.N, 1)) if u_ref is None else np.atleast_2d(np.asarray(u_ref, float))
        if inputs.shape[0] < self.N:
            inputs = np.vstack([inputs, np.repeat(inputs[-1:], self.N - inputs.shape[0], axis=0)])
        along = self.model.locate(rows[: self.N - 1], inputs[: self.N - 1])
        return [piece] + [int(p) for p in np.atleast_1d(along)]

    # ------------------------------------------------------------------ QP data

    def prepare(self, pieces=None) -> None:
        """Build the QP matrices of `pieces` (default: every piece) now instead of at first use."""
        for piece in range(len(self.model.A)) if pieces is None else pieces:
            self.piece_qp(int(piece))
        if self._compiled:
            self._native or self._start_native()
        else:
            self._warm_up()

    def _warm_up(self) -> None:
        """Load the compiled step kernels now (numba's first call costs about 0.5 s), on scratch buffers."""
        if not self._pieces or self.settings.mode == "ltv":
            return
        data = next(iter(self._pieces.values()))
        moves, upper, lower = self._slices
        n_moves = self.Nc * self.nu
        _fill_vectors(data.W, self._w, n_moves, self.layout.x_min, self.layout.x_max, self._c, self._h_u, self._h_l,
                      upper.start, lower.start, self._y)
        if getattr(data, "S_bounded", None) is not None:
            solution = np.zeros(data.S_bounded.shape[1])
            solution.flags.writeable = False  # as PIQP's result.x
            _bound_excess(data.S_bounded, solution, self._y[n_moves:], self.layout.x_min, self.layout.x_max)

    def piece_qp(self, piece: int) -> CondensedQP:
        """The condensed QP of `piece` (its matrices built on first use, then kept)."""
        data = self._pieces.get(piece)
        if data is None:
            data = self.condense([piece] * self.N)
            self._pieces[piece] = data
        return data

    def _ltv_problem(self, pieces):
        data = self.condense(pieces)
        data.solver = self._ltv_solver
        return data, self._ltv_solver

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
        S = Gamma @ self._M
        F = np.hstack([Phi, Psi, Lam])
        Qbar = np.kron(np.eye(N), self.Q)
        Qbar[-nx:, -nx:] = self._terminal_weight(pieces[-1])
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

    def _terminal_weight(self, piece: int) -> np.ndarray:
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

    def variable_bounds(self, u_prev) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of [w, slacks] for this u_prev (views of buffers reused every step).

        w_j lies in [(u_min - u_prev), (u_max - u_prev)] / range, and the first move also within
        the move bound; the slacks in [0, inf).
        """
        offset = u_prev * self._inverse_scale
        self._x_l_rows[...] = self._scaled_lo - offset
        self._x_u_rows[...] = self._scaled_hi - offset
        if self.layout.move_bounded:
            np.maximum(self._x_l_rows[0], -self.layout.move_step, out=self._x_l_rows[0])
            np.minimum(self._x_u_rows[0], self.layout.move_step, out=self._x_u_rows[0])
        return self._x_l, self._x_u

    def step_qp(self, x, u_prev, x_ref) -> StepQP:
        """The full QP the local-mode controller solves at (x, u_prev) towards `x_ref` (copies).

        It uses the current bias estimate, and changes nothing.
        """
        x, u_prev = np.asarray(x, dtype=float), np.asarray(u_prev, dtype=float)
        piece, _ = self.model.model.locate_point(np.concatenate([x, u_prev]))
        data = self.piece_qp(piece)
        c, h_l, h_u = (v.copy() for v in self.qp_vectors(data, x, u_prev, self._reference(x_ref), [piece] * self.N))
        x_l, x_u = (v.copy() for v in self.variable_bounds(u_prev))
        return StepQP(piece, np.asarray(data.P), c, np.asarray(data.G), h_l, h_u, x_l, x_u)

    def input_from(self, solution, u_prev) -> np.ndarray:
        """The input a QP solution z gives: u_prev plus the first move (within the move bound), within the input
        bounds."""
        move = np.asarray(solution, dtype=float)[: self.nu] * self.u_scale
        if self.layout.move_bounded:  # guard the solver's tolerance on the move bounds
            move = np.clip(move, -self.du_max, self.du_max)
        return np.clip(np.asarray(u_prev, dtype=float) + move, self._u_lo, self._u_hi)

    # ------------------------------------------------------------------ solving

    def qp_vectors(self, data: CondensedQP, x, u_prev, reference, pieces):
        """Linear term and constraint bounds of the step's QP (views of buffers reused every step)."""
        nx, nu = self.nx, self.nu
        w = self._w  # [x, u_prev, C + d_hat, x_ref]
        w[:nx] = x
        w[nx:nx + nu] = u_prev
        np.add(self.model.C[pieces[0]], self.bias, out=w[nx + nu:2 * nx + nu])
        v = w[:2 * nx + nu]
        moves, upper, lower = self._slices
        n_moves = self.Nc * nu  # the w part of c
        if self.settings.mode == "ltv":
            free = data.F @ v + self._ltv_offsets(pieces)
            self._c[moves] = data.K @ (free - self._full_reference(reference))
            bounded = free[self.layout.bounded_rows]
        elif reference.shape == (nx,):  # the hot path: one compiled pass gives every vector
            w[2 * nx + nu:] = reference
            _fill_vectors(data.W, w, n_moves, self.layout.x_min, self.layout.x_max, self._c, self._h_u, self._h_l,
                          upper.start, lower.start, self._y)
            self._bounded = self._y[n_moves:]
            return self._c, self._h_l, self._h_u
        else:
            self._c[moves] = data.KF @ v - data.K @ reference
            bounded = data.F_bounded @ v
        np.subtract(self.layout.x_max, bounded, out=self._h_u[upper])
        np.subtract(self.layout.x_min, bounded, out=self._h_l[lower])
        self._bounded = bounded
        return self._c, self._h_l, self._h_u

    def _ltv_offsets(self, pieces) -> np.ndarray:
        """Extra offsets when the pieces differ along the horizon (the first piece's is in Lam)."""
        m = self.model
        nx = self.nx
        extra = np.zeros(self.N * nx)
        state = np.zeros(nx)
        for k in range(self.N):
            state = m.A[pieces[k]] @ state + (m.C[pieces[k]] - m.C[pieces[0]])
            extra[k * nx:(k + 1) * nx] = state
        return extra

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
        u, info = self._finish(solution, status, result.info, pieces, u_prev, slack=max(solution[self.Nc * self.nu:]))
        info.solve_time_s += screened_time  # both QPs count as the solver's time
        info.iterations += screened_iterations
        return u, info

    def _solve_with_qpsolvers(self, data, c, h_l, h_u, x_l, x_u, pieces, u_prev):
        """The full QP through ``qpsolvers.solve_qp`` (one-sided rows G z <= h), built every step."""
        import qpsolvers

        G, h = StepQP(pieces[0], data.P, c, data.G, h_l, h_u, x_l, x_u).inequalities(with_bounds=False)
        started = time.perf_counter()
        # a million ranges on the slacks: cold through qpsolvers, PIQP missed 1e-11 (MIMO) with them unbounded
        solution = qpsolvers.solve_qp(np.asarray(data.P), c, G, h, lb=x_l, ub=np.minimum(x_u, 1e6), solver="piqp",
                                      eps_abs=self.settings.tolerance, eps_rel=self.settings.tolerance,
                                      max_iter=self.settings.max_iter)
        elapsed = time.perf_counter() - started
        result_info = _QpsolversInfo(solve_time=elapsed, iter=0)
        if solution is None:
            return self._finish(np.full(len(c), np.nan), "qpsolvers: no solution", result_info, pieces, u_prev, 0.0)
        return self._finish(solution, self._solved, result_info, pieces, u_prev,
                            slack=max(solution[self.Nc * self.nu:]))

    def _solve_relaxed(self, data, c, h_l, h_u, x_l, x_u):
        """The QP without state bounds; its solution if that keeps the predicted states in bounds."""
        n_w, n_moves = self.Nc * self.nu, self.layout.n_move_rows
        rows = slice(0, n_moves)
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
        w = result.x
        if status != self._solved:
            return None, status, result.info
        excess = _bound_excess(data.S_bounded, w, self._bounded, self.layout.x_min, self.layout.x_max)
        if excess <= self.settings.tolerance * 10 * self.layout.x_scale_max:
            return w, status, result.info
        return None, status, result.info

    def _finish(self, solution, status, result_info, pieces, u_prev, slack, full_qp=True):
        self._solution = solution
        solved = status == self._solved and math.isfinite(solution.sum())
        info = ControlInfo(piece=pieces[0], status="solved" if solved else str(status),
                           solve_time_s=result_info.solve_time, step_time_s=0.0, iterations=result_info.iter,
                           full_qp=full_qp)
        if not solved:
            info.fallback = "previous input"
            return np.minimum(np.maximum(u_prev, self._u_lo), self._u_hi), info
        info.slack = slack
        return self.input_from(solution, u_prev), info


@dataclass
class _QpsolversInfo:
    """The solve statistics the qpsolvers path can report (wall time of the call)."""

    solve_time: float
    iter: int


_clock = time.perf_counter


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

    _fill_vectors = numba.njit(cache=True)(_fill_vectors_python)
    _bound_excess = numba.njit(cache=True)(_bound_excess_python)
except ImportError:  # numba comes with PPOPT; without it the same loops run in Python
    _fill_vectors, _bound_excess = _fill_vectors_python, _bound_excess_python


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
