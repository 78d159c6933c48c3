"""Fast MPC on the local PWA piece (paper section "Fast MPC for PWA systems", problem 49).

Every control step the piece i of the measured (x, u_prev) is located and the tracking QP of that
piece (:mod:`solvers.mpc.qp`: condensed, its matrices built once per piece) is solved with the step's
linear term and bounds.  By default (backend ``"native"``) the whole step runs compiled, with DAQP's
C solver (or PIQP's C++ solver) on the same matrices (:mod:`solvers.mpc.native`); the Python step
(:mod:`solvers.mpc.python_step`) is the ``"piqp"`` and ``"qpsolvers"`` backends, the LTV mode and
the reference.  d_hat is a bias estimate (the last prediction error, filtered, or a state estimator's
disturbance estimate) that removes the steady offset the PWA error would leave.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import SolverInputError
from ..pwa.model import DiscretePWA
from .info import (INFO_FALLBACK, INFO_FIELDS, INFO_PIECE, INFO_QP_FALLBACKS, INFO_SOLVE_TIME, QP_SOLVERS,
                   ControlInfo)
from .python_step import PythonStep
from .qp import CondensedProblem, CondensedQP, Prediction, QPLayout, StepQP, next_bias
from .settings import BACKENDS, MPCSettings

__all__ = ["BACKENDS", "INFO_FIELDS", "INFO_PIECE", "INFO_SOLVE_TIME", "INFO_FALLBACK", "INFO_QP_FALLBACKS",
           "QP_SOLVERS", "MPCSettings", "ControlInfo", "FastMPC", "StepQP", "CondensedQP",
           "QPLayout", "Prediction"]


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
        self.qp = CondensedProblem(model, x_bounds, u_bounds, du_max, self.settings)
        """The condensed QP: its layout, its matrices per piece, its predictions."""
        qp = self.qp
        self.nx, self.nu, self.N, self.Nc = qp.nx, qp.nu, qp.N, qp.Nc
        self.x_bounds, self.u_bounds, self.du_max = qp.x_bounds, qp.u_bounds, qp.du_max
        self.x_scale, self.u_scale, self.Q, self.R, self.AB = qp.x_scale, qp.u_scale, qp.Q, qp.R, qp.AB
        self.layout = qp.layout
        """Where the QP's rows and bounds sit (:class:`QPLayout`): the one place every backend reads them."""
        self.python_step = PythonStep(qp)
        """The Python step (backends ``"piqp"``, ``"qpsolvers"``, the LTV mode), its buffers and bias."""
        self._native = None  # the compiled step, created on first use (backend "native")
        self._bias_source: np.ndarray | None = None
        self._compiled = self.settings.backend == "native" and self.settings.mode == "local"
        self.reset()

    def piece_qp(self, piece: int) -> CondensedQP:
        """The condensed QP of `piece` (its matrices built on first use, then kept)."""
        return self.qp.piece_qp(piece)

    def condense(self, pieces) -> CondensedQP:
        """The condensed QP along `pieces` (N piece indices), built now (not kept)."""
        return self.qp.condense(pieces)

    def step_qp(self, x, u_prev, x_ref) -> StepQP:
        """The full QP the local-mode controller solves at (x, u_prev) towards `x_ref` (copies), with the current
        bias estimate; it changes nothing."""
        return self.python_step.step_qp(x, u_prev, x_ref, self.bias)

    def input_from(self, solution, u_prev) -> np.ndarray:
        """The input a QP solution z gives (:meth:`CondensedProblem.input_from`)."""
        return self.qp.input_from(solution, u_prev)

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget the bias estimate and the last prediction."""
        self.python_step.reset()
        if self._native is not None:
            self._native.reset()

    def _compiled_step(self):
        """The compiled step (started now if the settings compile it), or None."""
        if self._native is None and self._compiled:
            self._start_native()
        return self._native

    @property
    def bias(self) -> np.ndarray:
        """The bias estimate d_hat (the last prediction error, filtered)."""
        return self._native.bias() if self._native is not None else self.python_step.bias

    @bias.setter
    def bias(self, value) -> None:
        self.set_bias(value)

    def follow_bias(self, source: np.ndarray | None) -> None:
        """Take d_hat from `source` at every step: a float64 buffer of n_x values that a state estimator keeps up to
        date (B_d d_hat), read without a call per step (None: stop).  Use with ``bias_gain`` 0."""
        if source is not None and (source.dtype != np.float64 or source.shape != (self.nx,)):
            raise SolverInputError(f"follow_bias: expected a float64 buffer of {self.nx} values, got {source.dtype} "
                                   f"{source.shape}")
        self._bias_source = self.python_step.bias_source = source
        if self._compiled_step() is not None:
            self._native.follow_bias(source)

    def pending_bias(self, x) -> np.ndarray:
        """The d_hat the next step will use when it measures `x`: the bias update from the last step's prediction
        (d_hat itself before any step, with ``bias_gain`` 0, or when it follows an estimator's)."""
        if self._bias_source is not None:
            return self._bias_source.copy()
        return next_bias(x, self.prediction(), self.bias, self.settings.bias_gain)

    def follow_state(self, source: np.ndarray | None) -> None:
        """The compiled plant cycle (:meth:`link`) controls from `source` instead of the plant's state: n_x float64
        values that a state estimator keeps up to date (None: from the plant's state)."""
        if source is not None and (source.dtype != np.float64 or source.shape != (self.nx,)
                                   or not source.flags.c_contiguous):
            raise SolverInputError(f"follow_state: expected a contiguous float64 buffer of {self.nx} values")
        if self._compiled_step() is not None:
            self._native.follow_state(source)

    def set_bias(self, value) -> None:
        """Set d_hat from outside: a state estimator's disturbance estimate B_d d_hat (kept until set again
        when ``bias_gain`` is 0; otherwise the next step's update starts from it)."""
        value = np.asarray(value, dtype=float)
        if self._compiled_step() is not None:
            self._native.set_bias(value)
        else:
            self.python_step.bias = value.copy()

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
            return None if piece < 0 else self.qp.predict_stacked(piece, vw)
        return self.python_step.prediction()

    def predict(self, piece: int, v, w, *, data: CondensedQP | None = None, extra=None) -> Prediction:
        """The prediction F v + S w of piece `piece`'s condensed QP (:meth:`CondensedProblem.predict`)."""
        return self.qp.predict(piece, v, w, data=data, extra=extra)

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
        started = time.perf_counter()
        u, info = self.step(x, u_prev, x_ref, u_ref)
        if self._native is not None:
            u, info = u.copy(), info.snapshot()
        info.step_time_s = time.perf_counter() - started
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
        return self.python_step.control(x, u_prev, x_ref, u_ref)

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
        for piece in self.qp.pieces:
            self._native.add_piece(piece)
        return self._native

    def prepare(self, pieces=None) -> None:
        """Build the QP matrices of `pieces` (default: every piece) now instead of at first use."""
        for piece in range(len(self.model.A)) if pieces is None else pieces:
            self.qp.piece_qp(int(piece))
        if self._compiled:
            self._compiled_step()
        else:
            self.python_step.warm_up()
