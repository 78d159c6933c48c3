"""Trajectory data for identification: derivative samples from recorded runs, and the model's multi-step
prediction error on held-out runs.

A run is what a historian or a step test records: times t_k, states x_k and the inputs u_k held from
t_k to t_k+1 (zero-order hold).  Where the input is held over two steps, f(x_k, u_k) is estimated by
the second-order forward difference (-3 x_k + 4 x_k+1 - x_k+2) / (2 h) (uniform steps) or by the
three-point formula of unequal steps; samples across an input change are dropped (x has a kink there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SolverInputError
from .model import PWAModel

__all__ = ["Run", "derivative_samples", "prediction_error", "decimated"]


@dataclass(frozen=True)
class Run:
    """One recorded trajectory."""

    name: str
    """Its label (the data file's ``run`` column)."""
    t: np.ndarray
    """Times t_k, strictly increasing, shape (K,)."""
    x: np.ndarray
    """States x_k, shape (K, n_x)."""
    u: np.ndarray
    """Inputs u_k held on [t_k, t_k+1), shape (K, n_u)."""

    def __post_init__(self):
        if len(self.t) < 3 or not np.all(np.diff(self.t) > 0):
            raise SolverInputError(f"run {self.name}: expected at least 3 strictly increasing times")


def derivative_samples(runs: list[Run]) -> tuple[np.ndarray, np.ndarray]:
    """Points z_k = (x_k, u_k) and estimates of dx/dt there, from every run (see the module's docstring)."""
    points, derivatives = [], []
    for run in runs:
        h1, h2 = np.diff(run.t)[:-1], np.diff(run.t)[1:]
        held = np.all(run.u[:-2] == run.u[1:-1], axis=1)
        x0, x1, x2 = run.x[:-2], run.x[1:-1], run.x[2:]
        # the derivative at t_k of the parabola through (t_k, x_k), (t_k+1, x_k+1), (t_k+2, x_k+2)
        a = -(2 * h1 + h2) / (h1 * (h1 + h2))
        b = (h1 + h2) / (h1 * h2)
        c = -h1 / (h2 * (h1 + h2))
        slope = a[:, None] * x0 + b[:, None] * x1 + c[:, None] * x2
        points.append(np.hstack([x0, run.u[:-2]])[held])
        derivatives.append(slope[held])
    return np.vstack(points), np.vstack(derivatives)


def prediction_error(model: PWAModel, runs: list[Run], tolerance) -> dict:
    """Multi-step prediction of every run by the model from its first state, against the record.

    The model steps with the exact zero-order hold of the piece at (x_k, u_k) over each recorded
    step; nothing of the record but x_0 and the inputs enters the prediction.

    Returns
    -------
    dict
        ``rms`` per state over all runs, ``rms_margins`` (rms over the quality margin, per state),
        ``worst_margins`` (the largest |error| over the margin anywhere) and ``steps``.
    """
    nx = model.n_states
    tolerance = np.asarray(tolerance, dtype=float)
    errors = []
    for run in runs:
        x = run.x[0].copy()
        predicted = [x]
        for k in range(len(run.t) - 1):
            step = model.discretize(float(run.t[k + 1] - run.t[k]))
            piece = int(model.locate(np.concatenate([x, run.u[k]])))
            x = step.A[piece] @ x + step.B[piece] @ run.u[k] + step.C[piece]
            predicted.append(x)
        errors.append(np.array(predicted) - run.x[:, :nx])
    error = np.vstack(errors)
    rms = np.sqrt(np.mean(error ** 2, axis=0))
    return {"rms": rms.tolist(), "rms_margins": (rms / tolerance).tolist(),
            "worst_margins": float(np.max(np.abs(error) / tolerance)), "steps": int(len(error))}


def decimated(run: Run, points: int) -> Run:
    """Every m-th row of `run` (m the smallest that leaves at most `points`): a coarser record of the same run,
    each kept row's input held until the next kept row (exact where the input did not change in between)."""
    m = max(1, -(-len(run.t) // points))
    return run if m == 1 else Run(name=run.name, t=run.t[::m], x=run.x[::m], u=run.u[::m])
