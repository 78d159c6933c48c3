"""The tracking MPC's settings (:class:`MPCSettings`), checked against the model's sizes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SolverInputError
from .info import QP_SOLVERS

__all__ = ["BACKENDS", "MODES", "TERMINALS", "MPCSettings"]

#: How FastMPC steps (``MPCSettings.backend``).
BACKENDS = ("native", "piqp", "qpsolvers")
#: The terminal weights (``MPCSettings.terminal``).
TERMINALS = ("dare", "stage")
#: How the pieces run over the horizon (``MPCSettings.mode``).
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
