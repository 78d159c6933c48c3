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
3. **Refinement**: greedily, the breakpoint that lowers the weighted error (in quality margins,
   see below) most per added piece is added, from the midpoints between the products'
   coordinates and the midpoints of the current cells, until the error along the products and
   their paths is below `target` margins, the pieces would exceed `piece_budget`, or no split
   helps; the report says which.
4. Errors are measured on f itself at held-out Sobol points.

An error e of f is measured in margins as max_i |(A^-1 e)_i| / margin_i, A = df/dx of the plant at
the nearest product: the shift of the steady state that the error would cause.  Cost: f is evaluated at the probe's stencils and at
the fixed samples once; refinement refits least squares only.  It grows with the samples and the
pieces, not with 2^dimensions.
"""

from __future__ import annotations

import itertools
import resource
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import SolverInputError
from .model import PWAModel
from .structure import Structure, probe_structure, sobol_points

__all__ = ["AdaptiveSettings", "identify_adaptive", "Evaluator", "fit_cells", "model_steady_state"]


@dataclass(frozen=True)
class AdaptiveSettings:
    """Settings of :func:`identify_adaptive`."""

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
    jacobian_target: float = 0.15
    """The relative error of the product's piece [A B] against the plant's Jacobian (RMS over its
    columns of each column's relative error) that refinement aims at: the MPC predicts with that piece."""
    min_width: float = 0.05
    """Smallest cell width, as a fraction of the range."""
    seed: int = 0
    """Seed of the Sobol samples."""

    def check(self) -> "AdaptiveSettings":
        """Raise `SolverInputError` naming the first invalid field; return self."""
        for name in ("probe_points", "validation_points", "local_points", "path_points", "piece_budget"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 2:
                raise SolverInputError(f"{name}: expected an integer >= 2, got {value!r}")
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
                  disable=not self.progress, leave=False) as bar:
            for start in range(0, len(points), block):
                out.append(sample_function(self.f, points[start:start + block], "f"))
                bar.update(len(out[-1]))
        self.count += len(points)
        return np.vstack(out)

    def probe(self, f, points, what):
        """The interface of :func:`probe_structure`'s `evaluate`."""
        return self(points, what)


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


def identify_adaptive(f: Callable[[np.ndarray], np.ndarray], bounds, *, anchors, state_tolerance=None,
                      input_names: Sequence[str] = (), output_names: Sequence[str] = (), n_states: int,
                      settings: AdaptiveSettings | None = None, progress: bool = True) -> PWAModel:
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
    from .identification import check_bounds, validation_metrics

    settings = (settings or AdaptiveSettings()).check()
    started = time.perf_counter()
    bounds = check_bounds(bounds)
    anchors = _check_anchors(anchors, bounds)
    evaluate = Evaluator(f, progress=progress)
    structure = probe_structure(f, bounds, points=settings.probe_points, step=settings.probe_step,
                                tolerance=settings.nonlinearity_tolerance, seed=settings.seed,
                                input_names=input_names, output_names=output_names, evaluate=evaluate.probe)
    probe_time = time.perf_counter() - started
    tolerance = _tolerance(state_tolerance, anchors, n_states)
    fit = _Refinement(evaluate, bounds, structure, anchors, tolerance, settings)
    began = time.perf_counter()
    fit.refine()
    sample_time = time.perf_counter() - began
    meta = dict(input_names=tuple(input_names), output_names=tuple(output_names), n_states=n_states)
    model = PWAModel(bounds=bounds, partitioned=fit.split, breakpoints=tuple(fit.breakpoints),
                     coefficients=fit.coefficients(fit.breakpoints), continuity="none", **meta)
    names = model.input_names or tuple(f"z{d}" for d in range(bounds.shape[0]))
    model.metrics = {
        "pieces": model.n_pieces,
        "cells": list(model.cells_shape),
        **validation_metrics(model, *fit.report),
        "uniform": None,
        "continuity_error": model.continuity_error(),
        "structure": structure.to_dict(),
        "structure_lines": structure.describe(),
        "split": [names[d] for d in fit.split],
        "refinement": fit.steps,
        "stopped": fit.stopped,
        "steady_state_shift_margins": fit.error[0],
        "jacobian_error": fit.error[1],
        "path_defect_margins": fit.path_defect(model),
        "evaluations": evaluate.count,
        "probe_time_s": probe_time,
        "sample_time_s": sample_time,
        "wall_time_s": time.perf_counter() - started,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "solver": "per-cell weighted least squares (numpy), breakpoints by greedy refinement",
    }
    model.provenance = {"settings": settings.__dict__.copy(), "partitioned": list(fit.split), "method": "adaptive"}
    return model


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


def _tolerance(state_tolerance, anchors, n_states) -> np.ndarray:
    if state_tolerance is not None:
        tolerance = np.asarray(state_tolerance, dtype=float)
        if tolerance.shape != (n_states,) or not np.all(tolerance > 0):
            raise SolverInputError(f"state_tolerance: expected {n_states} positive margins, got {tolerance.tolist()}")
        return tolerance
    magnitude = np.abs(anchors[:, :n_states]).mean(axis=0)
    return np.where(magnitude > 0, 0.01 * magnitude, 1e-3)


class _Refinement:
    """The samples, the grid and the greedy refinement of :func:`identify_adaptive`."""

    def __init__(self, evaluate: Evaluator, bounds, structure: Structure, anchors, tolerance, settings):
        self.evaluate, self.bounds, self.settings = evaluate, bounds, settings
        self.anchors, self.tolerance = anchors, tolerance
        self.structure = structure
        self.split = structure.nonlinear or (int(np.argmax(structure.curvature.max(axis=0))),)
        self.breakpoints = [bounds[d].copy() for d in self.split]
        self.steps, self.stopped, self.error = [], "", np.inf

    def refine(self) -> None:
        """Sample f, then add breakpoints greedily (see the module's docstring)."""
        s = self.settings
        box = sobol_points(self.bounds, s.validation_points, s.seed + 1)
        f_box = self.evaluate(box, "box sample")
        near = np.vstack([self._local_samples(), self._path_samples()])
        f_near = self.evaluate(near, "samples around the products and their paths")
        self.f_anchors = self.evaluate(self.anchors, "products")
        fit_box, self.report = (box[0::2], f_box[0::2]), (box[1::2], f_box[1::2])
        self.points = np.vstack([fit_box[0], near])
        self.values = np.vstack([fit_box[1], f_near])
        self.weights = np.concatenate([np.ones(len(fit_box[0])), np.full(len(near), s.weight)])
        self.jacobians = self._plant_jacobians()
        self.shift = self._steady_state_shift(near)
        self.near = (near, f_near)
        self.error = self._error(self.breakpoints)
        while True:
            if self._score(self.error) <= 1.0:
                self.stopped = f"targets reached: {self._describe(self.error)}"
                return
            best = self._best_split()
            if best is None:
                self.stopped = f"piece_budget ({s.piece_budget}) reached or no split helps: {self._describe(self.error)}"
                return
            axis, value, breakpoints, error = best
            self.steps.append({"split": self.structure.input_names[self.split[axis]], "at": float(value),
                               "pieces": int(np.prod([len(b) - 1 for b in breakpoints])),
                               "steady_state_margins": error[0], "jacobian_error": error[1]})
            self.breakpoints, self.error = breakpoints, error

    def _score(self, error) -> float:
        return max(error[0] / self.settings.target, error[1] / self.settings.jacobian_target)

    def _describe(self, error) -> str:
        return (f"steady-state shift {error[0]:.3g} margins (target {self.settings.target}), product Jacobians "
                f"within {error[1]:.3g} (target {self.settings.jacobian_target})")

    def coefficients(self, breakpoints) -> np.ndarray:
        return fit_cells(self.bounds, self.split, breakpoints, self.points, self.values, self.weights,
                         self.anchors, self.f_anchors)

    def _error(self, breakpoints) -> tuple[float, float]:
        """The fit on `breakpoints`: its RMS steady-state shift, in margins, at the samples near the
        products and paths, and the largest relative error of a product's piece against the plant's Jacobian."""
        coefficients = self.coefficients(breakpoints)
        grid = PWAModel(bounds=self.bounds, partitioned=self.split, breakpoints=tuple(breakpoints),
                        coefficients=coefficients, continuity="none")
        points, values = self.near
        shift = np.einsum("mij,mj->mi", self.shift, grid.evaluate(points) - values)
        steady = float(np.sqrt(np.mean(np.max(np.abs(shift) / self.tolerance, axis=1) ** 2)))
        pieces = coefficients[grid.locate(self.anchors), :, :-1]
        column = np.linalg.norm(self.jacobians, axis=1)
        relative = np.linalg.norm(pieces - self.jacobians, axis=1) / np.maximum(column, 1e-12 * column.max())
        return steady, float(np.sqrt(np.mean(relative ** 2, axis=1)).max())

    def _plant_jacobians(self) -> np.ndarray:
        """df/dz of the plant at every product, by central differences of f (2 n evaluations per product)."""
        n = self.bounds.shape[0]
        h = 1e-4 * np.ptp(self.bounds, axis=1)
        stencil = np.concatenate([np.diag(h), -np.diag(h)])
        shifted = np.repeat(self.anchors, 2 * n, axis=0) + np.tile(stencil, (len(self.anchors), 1))
        values = self.evaluate(shifted, "plant Jacobians at the products").reshape(len(self.anchors), 2, n, -1)
        return np.transpose((values[:, 0] - values[:, 1]) / (2 * h[None, :, None]), (0, 2, 1))

    def _steady_state_shift(self, points) -> np.ndarray:
        """Per point, -A^-1 of the plant at the nearest product: the steady-state shift an error of f causes."""
        nx = len(self.tolerance)
        inverse = -np.linalg.inv(self.jacobians[:, :, :nx])
        scaled = (points - self.bounds[:, 0]) / np.ptp(self.bounds, axis=1)
        anchors = (self.anchors - self.bounds[:, 0]) / np.ptp(self.bounds, axis=1)
        nearest = np.argmin(np.linalg.norm(scaled[:, None] - anchors[None], axis=2), axis=1)
        return inverse[nearest]

    def _best_split(self):
        """The candidate breakpoint that lowers the error most per added piece, within the budget."""
        pieces = int(np.prod([len(b) - 1 for b in self.breakpoints]))
        best, best_gain = None, 0.0
        for axis, d in enumerate(self.split):
            current = self.breakpoints[axis]
            added = pieces // (len(current) - 1)
            if pieces + added > self.settings.piece_budget:
                continue
            for value in self._candidates(axis, d):
                trial = list(self.breakpoints)
                trial[axis] = np.sort(np.append(current, value))
                error = self._error(trial)
                gain = (self._score(self.error) - self._score(error)) / added
                if gain > best_gain:
                    best, best_gain = (axis, value, trial, error), gain
        return best

    def _candidates(self, axis: int, d: int) -> list[float]:
        """Midpoints between the products' coordinates and of the current cells, not too close to a breakpoint."""
        current = self.breakpoints[axis]
        coordinates = np.unique(self.anchors[:, d])
        values = np.concatenate([(coordinates[:-1] + coordinates[1:]) / 2, (current[:-1] + current[1:]) / 2])
        width = self.settings.min_width * np.ptp(self.bounds[d])
        return [float(v) for v in np.unique(values) if np.min(np.abs(current - v)) >= width]

    def _local_samples(self) -> np.ndarray:
        radius = self.settings.local_radius * np.ptp(self.bounds, axis=1)
        points = []
        for a, anchor in enumerate(self.anchors):
            box = np.column_stack([np.maximum(anchor - radius, self.bounds[:, 0]),
                                   np.minimum(anchor + radius, self.bounds[:, 1])])
            points.append(sobol_points(box, self.settings.local_points, self.settings.seed + 2 + a))
        return np.vstack(points)

    def _path_samples(self) -> np.ndarray:
        t = np.linspace(0.0, 1.0, self.settings.path_points + 2)[1:-1, None]
        segments = [(1 - t) * self.anchors[a] + t * self.anchors[b]
                    for a, b in itertools.combinations(range(len(self.anchors)), 2)]
        return np.vstack(segments) if segments else np.empty((0, self.bounds.shape[0]))

    def path_defect(self, model: PWAModel, steps: int = 7) -> float:
        """Largest distance, in margins, between the model's steady state and the plant's (one Newton
        step on f with the piece's A) at inputs along the paths between the products."""
        nx = len(self.tolerance)
        t = np.linspace(0.0, 1.0, steps)
        points, pieces = [], []
        for a, b in itertools.combinations(range(len(self.anchors)), 2):
            for s in t:
                z = (1 - s) * self.anchors[a] + s * self.anchors[b]
                x, piece = model_steady_state(model, z[:nx], z[nx:])
                if piece is not None:
                    points.append(np.concatenate([x, z[nx:]]))
                    pieces.append(piece)
        if not points:
            return float("nan")
        points = np.array(points)
        residual = self.evaluate(points, "steady states along the product paths")
        step = -np.linalg.solve(model.coefficients[pieces][:, :, :nx], residual[:, :, None])[:, :, 0]
        return float(np.max(np.abs(step) / self.tolerance))


def model_steady_state(model: PWAModel, x, u, iterations: int = 12):
    """The model's steady state at input u, from x, piece by piece; and its piece (None if singular)."""
    nx = len(x)
    piece = None
    for _ in range(iterations):
        located = int(model.locate(np.concatenate([x, u])))
        if located == piece:
            return x, piece
        piece = located
        W = model.coefficients[piece]
        try:
            x = np.linalg.solve(W[:, :nx], -(W[:, nx:-1] @ u + W[:, -1]))
        except np.linalg.LinAlgError:
            return x, None
        x = np.clip(x, model.bounds[:nx, 0], model.bounds[:nx, 1])
    return x, piece
