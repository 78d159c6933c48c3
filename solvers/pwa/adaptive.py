"""A PWA model whose structure follows the plant: split where f is nonlinear, refine where it matters.

`identify_adaptive` fits a PWA model of a right-hand side dx/dt = f(x, u) in four steps:

1. **Structure** (:func:`~solvers.pwa.structure.probe_structure`): second and mixed differences on a
   Sobol sample tell which variables the equations depend on nonlinearly; only those may be split.
   f is affine in the others, which are never split.
2. **Pieces**: a rectangular grid over the split variables whose every cell holds its own affine
   function of all variables (x, u), fitted by weighted least squares on samples of f: a Sobol
   sample of the box, denser samples around every product and along the straight paths between
   them (weighted: the plan and the MPC run there).  A cell that holds a product passes through
   f there exactly (an equality in its fit), so every product's steady state is the model's own
   wherever the cell's A is regular.  The pieces are not separable (each has its own slopes in
   every variable: F x T or k(T) x C_a are held) and not forced to meet at the cell faces: the
   fit report gives the largest jump between neighbours, in the same units as the error.
3. **Refinement**: greedily, the breakpoint that lowers the score most per added piece is added,
   from the midpoints between the products' coordinates and the midpoints of the current cells,
   until the score is 1, the pieces would exceed `piece_budget`, or no split helps; the report
   says which.  The score is the larger of the RMS steady-state shift near the products and their
   paths over `target` margins, and the products' pieces' relative Jacobian error over
   `jacobian_target` (from data: the runs' simulation error over `target`, see
   :func:`identify_from_data`).
4. Errors are measured on f itself at held-out Sobol points.

An error e of f is measured in margins as max_i |(A^-1 e)_i| / margin_i, A = df/dx of the plant at
the nearest product: the shift of the steady state that the error would cause.  Cost: f is
evaluated at the probe's stencils and at the fixed samples once; refinement refits least squares
only.  It grows with the samples and the pieces, not with 2^dimensions.
"""

from __future__ import annotations

import itertools
import resource
import sys
import time
from collections.abc import Callable, Sequence
import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import SolverInputError
from .model import PWAModel
from .resting import boxes_around, path_defect, steady_states_between
from .structure import Structure, probe_structure, sobol_points, structure_from_samples

__all__ = ["AdaptiveSettings", "identify_adaptive", "identify_from_data", "Evaluator", "fit_cells",
           "peak_rss_mb", "grade_tolerance"]


#: Changes with every change of the fit's results (cached models of another version are fitted again).
ALGORITHM_VERSION = 6


@dataclass(frozen=True)
class AdaptiveSettings:
    """Settings of :func:`identify_adaptive` and :func:`identify_from_data` (``[identification.adaptive]``)."""

    probe_points: int = 12
    """Sobol points of the structure probe (each 1 + 2 n + n (n - 1) / 2 evaluations of f)."""
    probe_step: float = 0.05
    """Difference step of the probe, as a fraction of each range."""
    nonlinearity_tolerance: float = 2e-3
    """A second-order term above this fraction of an equation's first-order spread is nonlinear."""
    validation_points: int = 1024
    """Sobol points of the box at which f is evaluated once: half to fit on, half (held out) to report."""
    local_points: int = 64
    """Sobol points around each product (weighted in the fit)."""
    local_radius: float = 0.08
    """Half-width of the box around each product, as a fraction of each range."""
    path_points: int = 24
    """Points on the straight path between every pair of products (weighted in the fit)."""
    weight: float = 10.0
    """Weight of a product or path sample against one of the box sample."""
    piece_budget: int = 48
    """Most pieces (cells) refinement may reach."""
    target: float = 0.5
    """The RMS steady-state shift caused by the model's error near the products and their paths
    that refinement aims at, in quality margins."""
    jacobian_target: float = 0.05
    """The relative error of the product's piece [A B] against the plant's Jacobian that refinement aims at
    (RMS over the equations of each equation's relative error, every variable over its range, so that it
    does not depend on the states' units): the MPC predicts with that piece."""
    min_width: float = 0.05
    """Smallest cell width, as a fraction of the range."""
    seed: int = 0
    """Seed of the Sobol samples."""
    steady_path_points: int = 0
    """Points per pair of products on the plant's own steady states along the straight input path between them
    (found by root finding on f, continued from the first product), each with `local_points` // 4 samples around
    it among the near samples: where the plant rests in a transition, which the straight path in (x, u) misses
    when the steady states curve (0: none; docs/pwa.md has the six-state plant's figures)."""
    steady_path_retry: int = 9
    """With `steady_path_points` 0: when the fit's steady states along the product paths lie more than `target`
    margins from the plant's, fit again with this many steady-path points and keep the fit whose paths are
    closer (0: never)."""

    def check(self) -> "AdaptiveSettings":
        """Raise `SolverInputError` naming the first invalid field; return self."""
        for name in ("probe_points", "validation_points", "local_points", "path_points", "piece_budget"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 2:
                raise SolverInputError(f"{name}: expected an integer >= 2, got {value!r}")
        for name in ("steady_path_points", "steady_path_retry"):
            points = getattr(self, name)
            if isinstance(points, bool) or not isinstance(points, int) or points < 0:
                raise SolverInputError(f"{name}: expected an integer >= 0, got {points!r}")
        for name in ("nonlinearity_tolerance", "target", "jacobian_target", "weight"):
            if not getattr(self, name) > 0:
                raise SolverInputError(f"{name}: expected a positive number, got {getattr(self, name)!r}")
        for name, top in (("probe_step", 0.25), ("local_radius", 0.5), ("min_width", 0.5)):
            if not 0 < getattr(self, name) < top:
                raise SolverInputError(f"{name}: expected a fraction in (0, {top}), got {getattr(self, name)!r}")
        return self


class Evaluator:
    """Calls f on blocks of points, counts the evaluations and shows progress on stderr.

    A bar (tqdm) appears for a call that lasts longer than `delay` seconds.
    """

    def __init__(self, f: Callable[[np.ndarray], np.ndarray], *, progress: bool = True, delay: float = 2.0):
        self.f, self.progress, self.delay, self.count = f, progress, delay, 0

    def __call__(self, points: np.ndarray, what: str) -> np.ndarray:
        from tqdm import tqdm

        from .identification import sample_function

        points = np.atleast_2d(points)
        block = max(1, min(256, len(points) // 20))
        out = []
        with tqdm(total=len(points), desc=what, unit="pt", file=sys.stderr, delay=self.delay,
                  mininterval=0.5 if sys.stderr.isatty() else 10.0, disable=not self.progress, leave=False) as bar:
            for start in range(0, len(points), block):
                out.append(sample_function(self.f, points[start:start + block], "f"))
                bar.update(len(out[-1]))
        self.count += len(points)
        return np.vstack(out)


def fit_cells(bounds, split, breakpoints, points, values, weights=None, anchors=None, f_anchors=None,
              ridge: float = 1e-6) -> np.ndarray:
    """Per-cell affine least squares on a rectangular grid: coefficients (cells, p, n + 1).

    Every cell's affine function of all n variables minimizes the weighted squared error at the
    samples it holds, plus `ridge` times the squared distance (in box-scaled variables) from the
    one affine fit of all samples (so that a cell with few samples stays well posed); a cell that
    holds an anchor passes through f there exactly.
    """
    bounds = np.asarray(bounds, dtype=float)
    n = bounds.shape[0]
    weights = np.ones(len(points)) if weights is None else np.asarray(weights, dtype=float)
    grid = PWAModel(bounds=bounds, partitioned=tuple(split), breakpoints=tuple(breakpoints),
                    coefficients=np.zeros((int(np.prod([len(b) - 1 for b in breakpoints])), values.shape[1], n + 1)))
    lo, span = bounds[:, 0], np.ptp(bounds, axis=1)
    scaled = np.column_stack([(points - lo) / span, np.ones(len(points))])
    root = np.sqrt(weights)[:, None]
    overall = np.linalg.lstsq(scaled * root, values * root, rcond=None)[0]
    cells = grid.locate(points)
    anchor_cells = grid.locate(anchors) if anchors is not None and len(anchors) else np.empty(0, int)
    anchor_rows = (np.column_stack([(anchors - lo) / span, np.ones(len(anchors))])
                   if anchor_cells.size else np.empty((0, n + 1)))
    scaled_coefficients = np.empty((grid.n_pieces, values.shape[1], n + 1))
    regularizer = ridge * np.sum(weights) / grid.n_pieces
    for cell in range(grid.n_pieces):
        rows = cells == cell
        design, target = scaled[rows] * root[rows], values[rows] * root[rows]
        normal = design.T @ design + regularizer * np.eye(n + 1)
        rhs = design.T @ target + regularizer * overall
        held = anchor_cells == cell
        if held.any():
            c = anchor_rows[held]
            kkt = np.block([[normal, c.T], [c, np.zeros((len(c), len(c)))]])
            theta = np.linalg.lstsq(kkt, np.vstack([rhs, f_anchors[held]]), rcond=None)[0][:n + 1]
        else:
            theta = np.linalg.solve(normal, rhs)
        scaled_coefficients[cell] = theta.T
    coefficients = scaled_coefficients.copy()
    coefficients[:, :, :n] = scaled_coefficients[:, :, :n] / span
    coefficients[:, :, n] = scaled_coefficients[:, :, n] - coefficients[:, :, :n] @ lo
    return coefficients


def identify_adaptive(f: Callable[[np.ndarray], np.ndarray], bounds, *, anchors, state_tolerance=None, grades=None,
                      input_names: Sequence[str] = (), output_names: Sequence[str] = (), n_states: int,
                      settings: AdaptiveSettings | None = None, progress: bool = True,
                      anchor_names: Sequence[str] = ()) -> PWAModel:
    """Fit a rectangular PWA model of dx/dt = f(x, u) split only where f is nonlinear, refined adaptively.

    Parameters
    ----------
    f : callable
        (m, n) points z = (x, u) to (m, n_states) derivatives.
    bounds : array_like, shape (n, 2)
        The box.
    anchors : array_like, shape (m, n)
        Points where the model must equal f: the products' steady states (x_p, u_p).
    state_tolerance : array_like, shape (n_states,), optional
        The quality margin per state (default 1 % of the anchors' mean magnitude).
    grades : array_like, shape (m, r, n_states), optional
        What defines each anchor's grade, instead of `state_tolerance`: rows G_a with a state error e within
        the grade's band when max |G_a e| <= 1 (a state margin m_i is the row e_i / m_i, an output band the
        row C_j / m_j of the output's Jacobian); errors are measured in these margins.
    anchor_names : sequence of str
        The anchors' names (the products), for the report.
    input_names, output_names : sequence of str
    n_states : int
    settings : AdaptiveSettings, optional
    progress : bool
        Progress bars on stderr for evaluations longer than 2 s.

    Returns
    -------
    PWAModel
        ``continuity = "none"``; ``metrics`` holds the errors on held-out points, the structure
        found, the refinement's steps and why it stopped, the steady-state defects along the
        product paths, evaluations, wall time and peak memory.

    Raises
    ------
    SolverInputError
        Malformed bounds, anchors, tolerances or settings, or f returning non-finite values.
    """
    from .identification import check_bounds

    settings = (settings or AdaptiveSettings()).check()
    started = time.perf_counter()
    bounds = check_bounds(bounds)
    anchors = _check_anchors(anchors, bounds)
    evaluate = Evaluator(f, progress=progress)
    structure = probe_structure(f, bounds, points=settings.probe_points, step=settings.probe_step,
                                tolerance=settings.nonlinearity_tolerance, seed=settings.seed,
                                input_names=input_names, output_names=output_names, evaluate=evaluate)
    probe_time = time.perf_counter() - started
    began = time.perf_counter()

    tolerance, graded = _tolerance(state_tolerance, anchors, n_states), _grades(grades, anchors, n_states)

    def refinement(points: int) -> _Refinement:
        return _Refinement(bounds, structure, anchors, tolerance,
                           dataclasses.replace(settings, steady_path_points=points), grades=graded,
                           anchor_names=anchor_names)

    first = refinement(settings.steady_path_points)
    *samples, report = _probe_samples(first, evaluate)
    names = (input_names, output_names, n_states)
    model = _refined_model(first, samples, report, evaluate, *names)
    retry = settings.steady_path_retry
    if not settings.steady_path_points and retry and model.metrics["path_defect_margins"] > settings.target:
        again = _refined_model(refinement(retry), samples, report, evaluate, *names)
        if again.metrics["path_defect_margins"] < model.metrics["path_defect_margins"]:
            model = again
    model.metrics.update({"evaluations": evaluate.count, "probe_time_s": probe_time,
                          "sample_time_s": time.perf_counter() - began, "wall_time_s": time.perf_counter() - started})
    return model


def _refined_model(fit: _Refinement, samples, report: dict, evaluate: Evaluator, input_names, output_names,
                   n_states) -> PWAModel:
    """`fit` refined on `samples` (with its steady-path samples), as a model with its path defect."""
    fit.refine(*_with_steady_path_samples(samples, fit, evaluate), **report)
    model = _model(fit, input_names, output_names, n_states, "probes")
    model.metrics["path_defect_margins"] = path_defect(model, fit.anchors, len(fit.tolerance), fit.in_margins, evaluate)
    return model


def identify_from_data(runs, bounds, *, anchors, state_tolerance=None, grades=None, input_names: Sequence[str] = (),
                       output_names: Sequence[str] = (), n_states: int, settings: AdaptiveSettings | None = None,
                       held_out: int = 4, validation=(), anchor_names: Sequence[str] = ()) -> PWAModel:
    """The model of :func:`identify_adaptive` from recorded runs (step tests, historian data) instead of probes.

    Derivative samples come from the runs (:func:`~solvers.pwa.data.derivative_samples`); the structure
    is read from a quadratic least-squares fit of them
    (:func:`~solvers.pwa.structure.structure_from_samples`); every product is a steady state, so the
    model passes through 0 there.  Refinement is judged on the runs' own simulation, cross-validated
    in time: the cells are fitted on the first two thirds of every run, and a split is scored by how
    well the model simulates the last third from its recorded first state (RMS error in margins,
    the worst state).  Data excite only some directions, so the local Jacobians they give are poor
    in the others, while the simulation of unseen stretches is what they do determine.  The final
    cells are then fitted on all samples; every `held_out`-th sample is kept out and reports the errors.

    Parameters
    ----------
    runs : sequence of Run
        The recorded runs (:mod:`solvers.pwa.data`).
    validation : sequence of Run, optional
        Held-out runs, predicted from their first states into ``metrics["prediction"]``.
    bounds : array_like, shape (n, 2)
        The box (samples outside it are dropped).
    anchors, state_tolerance, grades, input_names, output_names, n_states, settings, anchor_names
        As :func:`identify_adaptive` (the runs' simulation error is in the tightest margin the grades imply).

    Raises
    ------
    SolverInputError
        Malformed runs, fewer samples than a quadratic fit needs, or the arguments of
        :func:`identify_adaptive`.
    """
    from .data import Run, decimated, derivative_samples, prediction_error
    from .identification import check_bounds

    settings = (settings or AdaptiveSettings()).check()
    started = time.perf_counter()
    bounds = check_bounds(bounds)
    anchors = _check_anchors(anchors, bounds)
    heads, tails = [], []
    for run in runs:
        cut = max(3, (2 * len(run.t)) // 3)
        heads.append(Run(name=run.name, t=run.t[:cut], x=run.x[:cut], u=run.u[:cut]))
        if len(run.t) - cut >= 3:
            tails.append(decimated(Run(name=run.name, t=run.t[cut:], x=run.x[cut:], u=run.u[cut:]), SIMULATION_POINTS))
    head_points, head_derivatives = _check_samples(*derivative_samples(heads), bounds, n_states)
    points, derivatives = _check_samples(*derivative_samples(runs), bounds, n_states)
    structure, _ = structure_from_samples(points, derivatives, bounds, tolerance=settings.nonlinearity_tolerance,
                                          input_names=input_names, output_names=output_names)
    grades = _grades(grades, anchors, n_states)
    tolerance = _tolerance(state_tolerance, anchors, n_states)
    if grades is not None:
        tolerance = grade_tolerance(grades, tolerance)
    fit = _Refinement(bounds, structure, anchors, tolerance, settings, grades=grades, anchor_names=anchor_names)
    f_anchors = np.zeros((len(anchors), n_states))
    jacobians = np.array([_local_jacobian(fit, points, derivatives, a) for a in range(len(anchors))])
    near = _near_products(fit, head_points)
    simulation = (lambda model: prediction_error(model, tails, tolerance)["rms_margins"]) if tails else None
    fit.refine(head_points, head_derivatives, np.where(near, settings.weight, 1.0), near, f_anchors, jacobians,
               report=(points, derivatives), simulation=simulation)
    fitting = np.arange(len(points)) % held_out != held_out - 1
    weights = np.where(_near_products(fit, points), settings.weight, 1.0)
    fit.use_samples(points[fitting], derivatives[fitting], weights[fitting], report=(points[~fitting],
                                                                                      derivatives[~fitting]))
    model = _model(fit, input_names, output_names, n_states, "data")
    model.metrics.update({"path_defect_margins": None, "evaluations": 0, "samples": int(len(points)),
                          "wall_time_s": time.perf_counter() - started})
    if validation:
        model.metrics["prediction"] = {"runs": [r.name for r in validation],
                                       **prediction_error(model, validation, tolerance)}
    return model


#: Most points of a run that refinement simulates (longer runs are decimated for the criterion only).
SIMULATION_POINTS = 1500


def _local_jacobian(fit, points, derivatives, anchor: int) -> np.ndarray:
    """df/dz at a product from the samples around it: a linear least-squares fit through f = 0 there
    (a steady state), on the samples within twice `local_radius` (box-scaled) of it."""
    span = np.ptp(fit.bounds, axis=1)
    offset = (points - fit.anchors[anchor]) / span
    near = np.all(np.abs(offset) <= 2 * fit.settings.local_radius, axis=1)
    if near.sum() < 2 * points.shape[1]:
        raise SolverInputError(f"samples: {int(near.sum())} near product {anchor + 1}, a local Jacobian needs "
                               f"{2 * points.shape[1]}: record step tests around it")
    slope = np.linalg.lstsq(offset[near], derivatives[near], rcond=None)[0]   # (n, p) in scaled variables
    return slope.T / span


def peak_rss_mb() -> float:
    """The process's peak resident memory so far, in MB (getrusage)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _model(fit, input_names, output_names, n_states, source: str) -> PWAModel:
    """The model on the refinement's grid, with the metrics and provenance both sources share."""
    from .identification import validation_metrics

    model = PWAModel(bounds=fit.bounds, partitioned=fit.split, breakpoints=tuple(fit.breakpoints),
                     coefficients=fit.coefficients(fit.breakpoints), continuity="none", input_names=tuple(input_names),
                     output_names=tuple(output_names), n_states=n_states)
    names = model.input_names or tuple(f"z{d}" for d in range(fit.bounds.shape[0]))
    model.metrics = {
        "pieces": model.n_pieces,
        "cells": list(model.cells_shape),
        **validation_metrics(model, *fit.report),
        "uniform": None,
        "continuity_error": model.continuity_error(),
        "structure": fit.structure.to_dict(),
        "structure_lines": fit.structure.describe(),
        "split": [names[d] for d in fit.split],
        "refinement": fit.steps,
        "stopped": fit.stopped,
        "steady_state_shift_margins": fit.error[0],
        "simulation_margins" if fit.simulation else "jacobian_error": fit.error[1],
        "solver": "per-cell weighted least squares (numpy), breakpoints by greedy refinement",
        "peak_rss_mb": peak_rss_mb(),
    }
    model.provenance = {"settings": fit.settings.__dict__.copy(), "partitioned": list(fit.split),
                        "method": "adaptive", "source": source}
    return model


def _check_samples(points, derivatives, bounds, n_states):
    try:
        points, derivatives = np.asarray(points, dtype=float), np.asarray(derivatives, dtype=float)
    except (TypeError, ValueError):
        raise SolverInputError("samples: expected arrays of numbers") from None
    n = bounds.shape[0]
    if points.ndim != 2 or points.shape[1] != n or derivatives.shape != (len(points), n_states):
        raise SolverInputError(f"samples: expected points (m, {n}) and derivatives (m, {n_states}), got "
                               f"{points.shape} and {derivatives.shape}")
    finite = np.all(np.isfinite(points), axis=1) & np.all(np.isfinite(derivatives), axis=1)
    inside = np.all((points >= bounds[:, 0]) & (points <= bounds[:, 1]), axis=1)
    keep = finite & inside
    needed = 2 * (n + 1) * (n + 2) // 2
    if keep.sum() < needed:
        raise SolverInputError(f"samples: {int(keep.sum())} finite samples inside the box, a quadratic fit of "
                               f"{n} variables needs at least {needed}")
    return points[keep], derivatives[keep]


def _check_anchors(anchors, bounds) -> np.ndarray:
    anchors = np.atleast_2d(np.asarray(anchors, dtype=float))
    if anchors.shape[1] != bounds.shape[0] or not np.all(np.isfinite(anchors)):
        raise SolverInputError(f"anchors: expected finite points with {bounds.shape[0]} coordinates, "
                               f"got shape {anchors.shape}")
    outside = np.flatnonzero(~np.all((anchors >= bounds[:, 0]) & (anchors <= bounds[:, 1]), axis=1))
    if outside.size:
        raise SolverInputError(f"anchors[{outside[0]}]: {anchors[outside[0]].tolist()} lies outside the box "
                               f"{bounds.tolist()}")
    return anchors


def _grades(grades, anchors, n_states) -> np.ndarray | None:
    if grades is None:
        return None
    grades = np.asarray(grades, dtype=float)
    if grades.ndim != 3 or grades.shape[0] != len(anchors) or grades.shape[2] != n_states \
            or not np.all(np.isfinite(grades)) or not np.all(np.abs(grades).sum(axis=(1, 2)) > 0):
        raise SolverInputError(f"grades: expected ({len(anchors)}, rows, {n_states}) finite rows, some nonzero for "
                               f"every anchor, got shape {grades.shape}")
    return grades


def grade_tolerance(grades: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """The margin per state that the grades' rows imply at their tightest, 1 / max_{a,r} |G_a[r, i]| (`fallback`
    for a state no grade bounds)."""
    weight = np.abs(grades).max(axis=(0, 1))
    return np.where(weight > 0, 1.0 / np.where(weight > 0, weight, 1.0), fallback)


def _tolerance(state_tolerance, anchors, n_states) -> np.ndarray:
    if state_tolerance is not None:
        tolerance = np.asarray(state_tolerance, dtype=float)
        if tolerance.shape != (n_states,) or not np.all(tolerance > 0):
            raise SolverInputError(f"state_tolerance: expected {n_states} positive margins, got {tolerance.tolist()}")
        return tolerance
    magnitude = np.abs(anchors[:, :n_states]).mean(axis=0)
    return np.where(magnitude > 0, 0.01 * magnitude, 1e-3)


class _Refinement:
    """The grid and the greedy refinement of :func:`identify_adaptive` on given samples of f."""

    def __init__(self, bounds, structure: Structure, anchors, tolerance, settings, *, grades=None,
                 anchor_names=()):
        self.bounds, self.settings = bounds, settings
        self.simulation = None
        self.anchors, self.tolerance, self.grades = anchors, tolerance, grades
        self.anchor_names = tuple(anchor_names) or tuple(f"product {a + 1}" for a in range(len(anchors)))
        self.structure = structure
        self.split = structure.nonlinear or (int(np.argmax(structure.curvature.max(axis=0))),)
        self.breakpoints = [bounds[d].copy() for d in self.split]
        self.steps, self.stopped, self.error = [], "", np.inf

    def refine(self, points, values, weights, near, f_anchors, jacobians, *, report, simulation=None) -> None:
        """Add breakpoints greedily (see the module's docstring).

        Parameters
        ----------
        points, values, weights : ndarray
            The samples of f the cells are fitted on, and their weights.
        near : ndarray of bool
            The samples near the products and their paths, on which the error is measured.
        f_anchors : ndarray
            f at the anchors (each anchor's cell passes through it).
        jacobians : ndarray, shape (anchors, n_states, n)
            The plant's df/dz at every anchor.
        report : tuple of ndarray
            Held-out points and values of f for the reported errors.
        simulation : callable, optional
            model -> its simulation error per state, in margins: the criterion instead of the
            Jacobians (see :func:`identify_from_data`).
        """
        self.simulation = simulation
        self.use_samples(points, values, weights, report=report)
        self.f_anchors, self.jacobians = f_anchors, jacobians
        self.near = (points[near], values[near])
        self.nearest = self._nearest_anchor(self.near[0])
        self.shift = -np.linalg.inv(self.jacobians[:, :, :len(self.tolerance)])[self.nearest]
        self.error = self._error(self.breakpoints)
        while True:
            if self._score(self.error) <= 1.0:
                self.stopped = f"targets reached: {self._describe(self.error)}"
                return
            best = self._best_split()
            if best is None:
                self.stopped = self._stop_reason()
                return
            axis, value, breakpoints, error = best
            self.steps.append({"split": self.structure.input_names[self.split[axis]], "at": float(value),
                               "pieces": int(np.prod([len(b) - 1 for b in breakpoints])),
                               "steady_state_margins": error[0],
                               "simulation_margins" if self.simulation else "jacobian_error": error[1]})
            self.breakpoints, self.error = breakpoints, error

    def use_samples(self, points, values, weights, *, report) -> None:
        """Fit the cells on these samples from now on (`report`: held-out points and values for the errors)."""
        self.points, self.values, self.weights, self.report = points, values, weights, report

    def _score(self, error) -> float:
        if self.simulation is not None:
            return max(error[0], error[1]) / self.settings.target
        return max(error[0] / self.settings.target, error[1] / self.settings.jacobian_target)

    def _describe(self, error) -> str:
        if self.simulation is not None:
            return (f"steady-state shift {error[0]:.3g} margins, simulation of the runs within {error[1]:.3g} "
                    f"margins RMS (target {self.settings.target})")
        return (f"steady-state shift {error[0]:.3g} margins (target {self.settings.target}), product Jacobians "
                f"within {error[1]:.3g} (target {self.settings.jacobian_target})")

    def coefficients(self, breakpoints) -> np.ndarray:
        return fit_cells(self.bounds, self.split, breakpoints, self.points, self.values, self.weights,
                         self.anchors, self.f_anchors)

    def _error(self, breakpoints) -> tuple:
        """The fit on `breakpoints`: its RMS steady-state shift, in margins, at the samples near the products and
        paths; the largest relative error of a product's piece against the plant's Jacobian (RMS over the
        equations of each equation's relative error, every variable over its range: no state's units weigh
        more than another's); and both per product."""
        coefficients = self.coefficients(breakpoints)
        grid = PWAModel(bounds=self.bounds, partitioned=self.split, breakpoints=tuple(breakpoints),
                        coefficients=coefficients, continuity="none", n_states=len(self.tolerance))
        points, values = self.near
        shift = np.einsum("mij,mj->mi", self.shift, grid.evaluate(points) - values)
        margins = self.in_margins(shift, self.nearest)
        steady = float(np.sqrt(np.mean(margins ** 2)))
        per_anchor = np.array([np.sqrt(np.mean(margins[self.nearest == a] ** 2)) if np.any(self.nearest == a)
                               else 0.0 for a in range(len(self.anchors))])
        if self.simulation is not None:
            simulated = float(np.max(self.simulation(grid)))
            return steady, simulated, per_anchor, np.full(len(self.anchors), simulated)
        columns = np.ptp(self.bounds, axis=1)[None, None, :]  # each variable over its range
        pieces = coefficients[grid.locate(self.anchors), :, :-1] * columns
        jacobians = self.jacobians * columns
        row = np.linalg.norm(jacobians, axis=2)  # per equation: its relative error, whatever its state's unit
        relative = np.linalg.norm(pieces - jacobians, axis=2) / np.maximum(row, 1e-12 * row.max())
        per_jacobian = np.sqrt(np.mean(relative ** 2, axis=1))
        return steady, float(per_jacobian.max()), per_anchor, per_jacobian

    def in_margins(self, shift: np.ndarray, anchor: np.ndarray) -> np.ndarray:
        """A state error per row, in the margins of the grade of the row's `anchor`: max_r |G_a e| (or
        max_i |e_i| / m_i without grades)."""
        if self.grades is None:
            return np.max(np.abs(shift) / self.tolerance, axis=1)
        return np.max(np.abs(np.einsum("mrj,mj->mr", self.grades[anchor], shift)), axis=1)

    def _anchor_scores(self, error) -> np.ndarray:
        s = self.settings
        if self.simulation is not None:
            return np.maximum(error[2], error[3]) / s.target
        return np.maximum(error[2] / s.target, error[3] / s.jacobian_target)

    def _progress(self, error) -> float:
        """What a split must lower: the score, plus every product's excess over its targets (a split that helps
        one product counts even while another sets the score)."""
        return self._score(error) + float(np.sum(np.maximum(self._anchor_scores(error) - 1.0, 0.0)))

    def worst(self) -> str:
        """The product furthest from its targets, what is off and by how much."""
        error, s = self.error, self.settings
        a = int(np.argmax(self._anchor_scores(error)))
        kind, target = ("simulation", s.target) if self.simulation else ("Jacobian", s.jacobian_target)
        return (f"{self.anchor_names[a]} furthest: steady-state shift {error[2][a]:.3g} margins (target {s.target}), "
                f"{kind} error {error[3][a]:.3g} (target {target})")

    def _nearest_anchor(self, points) -> np.ndarray:
        """Per point, the nearest product (box-scaled); `shift` holds -A^-1 of the plant there per point, the
        steady-state shift an error of f causes."""
        scaled = (points - self.bounds[:, 0]) / np.ptp(self.bounds, axis=1)
        anchors = (self.anchors - self.bounds[:, 0]) / np.ptp(self.bounds, axis=1)
        return np.argmin(np.linalg.norm(scaled[:, None] - anchors[None], axis=2), axis=1)

    def _best_split(self, budget: bool = True):
        """The candidate breakpoint that lowers the progress measure most per added piece (within the budget
        unless `budget` is False), or None when none lowers it."""
        pieces = int(np.prod([len(b) - 1 for b in self.breakpoints]))
        best, best_gain = None, 0.0
        now = self._progress(self.error)
        for axis, d in enumerate(self.split):
            current = self.breakpoints[axis]
            added = pieces // (len(current) - 1)
            if budget and pieces + added > self.settings.piece_budget:
                continue
            for value in self._candidates(axis, d):
                trial = list(self.breakpoints)
                trial[axis] = np.sort(np.append(current, value))
                error = self._error(trial)
                gain = (now - self._progress(error)) / added
                if gain > best_gain:
                    best, best_gain = (axis, value, trial, error), gain
        return best

    def _stop_reason(self) -> str:
        """Why refinement stops short of its targets: the budget (and the split it would make next) or no
        candidate helping; the product furthest from its targets and by how much."""
        beyond = self._best_split(budget=False)
        if beyond is None:
            why = "no candidate split lowers the error"
        else:
            axis, value, breakpoints, error = beyond
            pieces = int(np.prod([len(b) - 1 for b in breakpoints]))
            why = (f"piece_budget ({self.settings.piece_budget}) reached; next split "
                   f"{self.structure.input_names[self.split[axis]]} at {value:.4g} ({pieces} pieces: score "
                   f"{self._score(error):.3g})")
        return f"{why}: {self._describe(self.error)}; {self.worst()}"

    def _candidates(self, axis: int, d: int) -> list[float]:
        """Midpoints between the products' coordinates and of the current cells, not too close to a breakpoint."""
        current = self.breakpoints[axis]
        coordinates = np.unique(self.anchors[:, d])
        values = np.concatenate([(coordinates[:-1] + coordinates[1:]) / 2, (current[:-1] + current[1:]) / 2])
        width = self.settings.min_width * np.ptp(self.bounds[d])
        return [float(v) for v in np.unique(values) if np.min(np.abs(current - v)) >= width]


def _probe_samples(fit: _Refinement, evaluate: Evaluator) -> tuple:
    """The samples :meth:`_Refinement.refine` takes, from f: a Sobol sample of the box (half held out),
    samples around the products and along their paths, f at the products, the Jacobians there."""
    s = fit.settings
    box = sobol_points(fit.bounds, s.validation_points, s.seed + 1)
    f_box = evaluate(box, "box sample")
    near = np.vstack([_local_samples(fit), _path_samples(fit)])
    f_near = evaluate(near, "samples around the products and their paths")
    points, values = np.vstack([box[0::2], near]), np.vstack([f_box[0::2], f_near])
    weights = np.concatenate([np.ones(len(box[0::2])), np.full(len(near), s.weight)])
    is_near = np.concatenate([np.zeros(len(box[0::2]), bool), np.ones(len(near), bool)])
    return (points, values, weights, is_near, evaluate(fit.anchors, "products"), _plant_jacobians(fit, evaluate),
            {"report": (box[1::2], f_box[1::2])})


def _plant_jacobians(fit: _Refinement, evaluate: Evaluator) -> np.ndarray:
    """df/dz of the plant at every product, by central differences of f (2 n evaluations per product)."""
    n = fit.bounds.shape[0]
    h = 1e-4 * np.ptp(fit.bounds, axis=1)
    stencil = np.concatenate([np.diag(h), -np.diag(h)])
    shifted = np.repeat(fit.anchors, 2 * n, axis=0) + np.tile(stencil, (len(fit.anchors), 1))
    values = evaluate(shifted, "plant Jacobians at the products").reshape(len(fit.anchors), 2, n, -1)
    return np.transpose((values[:, 0] - values[:, 1]) / (2 * h[None, :, None]), (0, 2, 1))


def _local_samples(fit: _Refinement) -> np.ndarray:
    """Sobol points in a box around every product (:func:`~.resting.boxes_around`)."""
    return boxes_around(fit.bounds, fit.anchors, fit.settings.local_points, fit.settings.seed + 2,
                        fit.settings.local_radius)


def _path_samples(fit: _Refinement) -> np.ndarray:
    t = np.linspace(0.0, 1.0, fit.settings.path_points + 2)[1:-1, None]
    pairs = itertools.combinations(range(len(fit.anchors)), 2)
    segments = [(1 - t) * fit.anchors[a] + t * fit.anchors[b] for a, b in pairs]
    return np.vstack(segments) if segments else np.empty((0, fit.bounds.shape[0]))


def _with_steady_path_samples(samples: tuple, fit: _Refinement, evaluate: Evaluator) -> tuple:
    """`samples` (points, values, weights, near, f at the anchors, Jacobians) with the samples around the plant's
    steady states at `steady_path_points` inputs on each pair's path (:func:`~.resting.steady_states_between`)
    added as near samples, `local_points` // 4 around each (none with 0 points)."""
    points, values, weights, near, *rest = samples
    count = fit.settings.steady_path_points
    rests = steady_states_between(fit.bounds, fit.anchors, len(fit.tolerance), count, evaluate) if count else []
    if not len(rests):
        return samples
    resting = boxes_around(fit.bounds, rests, max(2, fit.settings.local_points // 4), fit.settings.seed + 100,
                           fit.settings.local_radius)
    return (np.vstack([points, resting]), np.vstack([values, evaluate(resting, "samples where the plant rests")]),
            np.concatenate([weights, np.full(len(resting), fit.settings.weight)]),
            np.concatenate([near, np.ones(len(resting), bool)]), *rest)


def _near_products(fit: _Refinement, points) -> np.ndarray:
    """Which points lie within `local_radius` (box-scaled, every coordinate) of a product or of a path between two."""
    span = np.ptp(fit.bounds, axis=1)
    radius = fit.settings.local_radius
    scaled = (points - fit.bounds[:, 0]) / span
    anchors = (fit.anchors - fit.bounds[:, 0]) / span
    near = np.zeros(len(points), bool)
    for a in range(len(anchors)):
        near |= np.all(np.abs(scaled - anchors[a]) <= radius, axis=1)
    for a, b in itertools.combinations(range(len(anchors)), 2):
        direction = anchors[b] - anchors[a]
        t = np.clip((scaled - anchors[a]) @ direction / max(direction @ direction, 1e-300), 0.0, 1.0)
        near |= np.all(np.abs(scaled - (anchors[a] + t[:, None] * direction)) <= radius, axis=1)
    return near
