"""PWA identification by optimization (paper problems 1, 7 and A5), with CasADi and IPOPT.

Formulation
-----------
The decision variables are the inner breakpoints of every partitioned dimension and the
affine pieces; continuity holds at every grid vertex (eqs. 5-6, A3-A4); the objective is
the mean squared error over dense sample points in every cell (the integral of problem 1,
computed by Gauss-Legendre quadrature in each cell).

A continuous function that is affine on every cell of a rectangular grid is separable
(see docs/pwa.md): f(z) = c + g_1(z_1) + ... + g_k(z_k) + a . z_U
with every g_d continuous piecewise linear on its breakpoints.  The per-cell coefficients
a_ij, b_ij, c_ij of the paper with the vertex equalities (6) describe exactly this set, so the
NLP is written over it directly: the values of every g_d at its breakpoints, the slopes a of
the unpartitioned inputs z_U, and the breakpoints.  The cell coefficients are then derived
(``coefficients`` of the returned model) and meet at every vertex to rounding.  Writing the
vertex equalities explicitly gives the same optimum but, from three dimensions on, a set of
equalities that is linearly dependent (6669 equalities for 3969 free coefficients on a
10 x 10 x 10 grid), which breaks IPOPT's constraint qualification.

With ``continuity="reference"`` the slopes of the unpartitioned inputs may differ from cell
to cell, and continuity holds at the grid vertices with those inputs at a reference point:
the structure of the paper's MIMO model (eqs. 63-65, where the F_l column differs by piece).

The quadrature points move with the breakpoints, so f must be evaluated at points chosen by
the optimizer.  f is a black box (an FMU, say), so it is sampled once on a dense grid and
replaced inside the NLP by CasADi's cubic B-spline interpolant of the samples; every
reported error is measured on f itself at separate validation points.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import SolverFailure, SolverInputError
from .model import PWAModel

__all__ = ["identify", "IdentificationSettings", "sample_function", "validation_metrics"]


@dataclass(frozen=True)
class IdentificationSettings:
    """Settings of :func:`identify` (see there)."""

    partition: str = "rectangular"
    """``"rectangular"`` (the paper's grid, fitted by the NLP) or ``"simplicial"`` (Kuhn
    triangulation of the grid, vertex values fitted by linear least squares)."""
    continuity: str = "full"
    """``"full"`` or ``"reference"`` (rectangular grids with unpartitioned inputs only)."""
    optimize_breakpoints: bool = True
    """Optimize the inner breakpoints (else they stay uniform or as given)."""
    samples_per_axis: int | None = None
    """Dense sample grid for partitioned dimensions (the surrogate and the simplicial least
    squares); None: 41 in one or two dimensions, 21 in three, fewer beyond (B-spline
    surrogates of larger grids take long to build)."""
    quadrature: int | None = None
    """Gauss-Legendre points per axis and cell in the objective; None chooses
    ``quadrature_per_axis / N_d`` (at least 3, at most 12) within a budget of
    `max_quadrature_points` points in all."""
    quadrature_per_axis: int = 24
    """Target number of quadrature points along a partitioned axis (automatic choice)."""
    quadrature_unpartitioned: int = 3
    """Gauss-Legendre points along each unpartitioned input (exact for residuals up to
    quadratic in those inputs, such as the bilinear terms of the CSTRs)."""
    max_quadrature_points: int = 60000
    """Budget of quadrature points for the automatic choice."""
    min_width: float = 0.1
    """Smallest cell width, as a fraction of the uniform width range / N_d."""
    validation_points: int = 10000
    """Random points (seeded) at which the errors are measured on f itself."""
    seed: int = 0
    """Seed of the validation points."""
    max_iter: int = 500
    """IPOPT iteration limit."""
    tol: float = 1e-6
    """IPOPT tolerance (on the scaled KKT conditions)."""
    hessian: str = "exact"
    """``"exact"`` (CasADi's second derivatives) or ``"gauss-newton"`` (2 J'J: cheaper per
    iteration, more iterations when the fit error is large)."""

    def check(self) -> None:
        """Raise `SolverInputError` naming the first invalid field."""
        if self.partition not in ("rectangular", "simplicial"):
            raise SolverInputError(f"partition: expected 'rectangular' or 'simplicial', got {self.partition!r}")
        if self.continuity not in ("full", "reference"):
            raise SolverInputError(f"continuity: expected 'full' or 'reference', got {self.continuity!r}")
        for name in ("samples_per_axis", "quadrature", "validation_points", "max_iter",
                     "max_quadrature_points", "quadrature_per_axis", "quadrature_unpartitioned"):
            value = getattr(self, name)
            if value is not None and int(value) < (2 if name.startswith("samples") else 1):
                raise SolverInputError(f"{name}: expected a larger integer, got {getattr(self, name)}")
        if self.hessian not in ("exact", "gauss-newton"):
            raise SolverInputError(f"hessian: expected 'exact' or 'gauss-newton', got {self.hessian!r}")
        if not 0 < self.min_width < 1:
            raise SolverInputError(f"min_width: expected a fraction in (0, 1), got {self.min_width}")


def identify(
    f: Callable[[np.ndarray], np.ndarray],
    bounds,
    cells,
    *,
    partitioned: Sequence[int] | None = None,
    breakpoints: Sequence[Sequence[float]] | None = None,
    reference=None,
    input_names: Sequence[str] = (),
    output_names: Sequence[str] = (),
    n_states: int | None = None,
    settings: IdentificationSettings | None = None,
    **overrides,
) -> PWAModel:
    """Fit a continuous PWA approximation of `f` on a grid over the box `bounds`.

    Parameters
    ----------
    f : callable
        Maps an (m, n) array of points to (m,) values, or (m, p) for p outputs that share
        the grid (for instance every state equation of a plant).
    bounds : array_like, shape (n, 2)
        [lo, hi] of every input dimension.
    cells : int or sequence of int
        Number of cells N_d of every partitioned dimension (one int: the same for all).
    partitioned : sequence of int, optional
        The dimensions the grid splits (default: all).  The affine pieces still depend on
        the others (paper eqs. 60-65 split only C_b).
    breakpoints : sequence of array_like, optional
        Initial breakpoints per partitioned dimension, bounds included (default uniform).
    reference : array_like, shape (n,), optional
        Reference point of ``continuity="reference"`` (default: the box centre).
    input_names, output_names : sequence of str
        Names stored in the model.
    n_states : int, optional
        Set when f is the right-hand side of dx/dt = f(x, u) with z = (x, u).
    settings : IdentificationSettings, optional
        Method settings; keyword `overrides` replace single fields.

    Returns
    -------
    PWAModel
        With ``metrics`` holding per-output RMS and maximum absolute error on f at the
        validation points, the same for the uniform grid, the IPOPT status, iterations and
        wall times.

    Raises
    ------
    SolverInputError
        Malformed bounds, cells or settings, or f returning non-finite values or the wrong shape.
    SolverFailure
        IPOPT did not converge (the message carries its return status).
    """
    settings = _settings(settings, overrides)
    started = time.perf_counter()
    bounds = check_bounds(bounds)
    n = bounds.shape[0]
    partitioned = _check_partitioned(partitioned, n, settings)
    cells = _check_cells(cells, len(partitioned))
    initial = _initial_breakpoints(breakpoints, bounds, partitioned, cells)
    reference = bounds.mean(axis=1) if reference is None else np.asarray(reference, dtype=float)
    meta = dict(input_names=tuple(input_names), output_names=tuple(output_names), n_states=n_states)
    if settings.partition == "simplicial":
        model, uniform, solver_info = _fit_simplicial(f, bounds, initial, settings, meta)
    else:
        model, uniform, solver_info = _fit_rectangular(f, bounds, partitioned, initial, reference, settings, meta)
    validation = _validation_points(bounds, settings)
    f_validation = sample_function(f, validation, "f")
    model, solver_info = _accept(model, uniform, validation, f_validation, solver_info)
    model.metrics = {
        "pieces": model.n_pieces,
        "cells": list(model.cells_shape),
        **validation_metrics(model, validation, f_validation),
        "uniform": validation_metrics(uniform, validation, f_validation) if uniform is not None else None,
        "continuity_error": model.continuity_error(),
        "wall_time_s": time.perf_counter() - started,
        **solver_info,
    }
    model.provenance = {"settings": settings.__dict__.copy(), "partitioned": list(partitioned)}
    return model


def _accept(model, uniform, points, values, info):
    """Keep the initial breakpoints if the optimized ones do not lower the error on f itself.

    The NLP minimizes a quadrature of the surrogate's error; where breakpoints barely matter
    (an error dominated by a non-separable term) that can differ from the validation error
    in the last digits.  The optimized model is accepted only if its RMS error, summed over
    the outputs, is not larger than the initial grid's.
    """
    if uniform is None:
        return model, info
    optimized = np.sum(validation_metrics(model, points, values)["rms"])
    initial = np.sum(validation_metrics(uniform, points, values)["rms"])
    accepted = bool(optimized <= initial)
    return (model if accepted else uniform), {**info, "optimized_breakpoints_accepted": accepted}


def _settings(settings, overrides) -> IdentificationSettings:
    settings = settings or IdentificationSettings()
    unknown = set(overrides) - set(IdentificationSettings.__dataclass_fields__)
    if unknown:
        raise SolverInputError(f"identify: unknown setting {sorted(unknown)[0]!r}")
    settings = IdentificationSettings(**{**settings.__dict__, **overrides})
    settings.check()
    return settings


# ---------------------------------------------------------------------- argument checks


def check_bounds(bounds) -> np.ndarray:
    """`bounds` as an (n, 2) array with finite lo < hi in every row; `SolverInputError` naming the row otherwise."""
    try:
        bounds = np.asarray(bounds, dtype=float)
    except (TypeError, ValueError):
        raise SolverInputError("bounds: expected an (n, 2) array of numbers") from None
    if bounds.ndim != 2 or bounds.shape[1] != 2 or bounds.shape[0] < 1:
        raise SolverInputError(f"bounds: expected shape (n, 2), got {bounds.shape}")
    if not np.all(np.isfinite(bounds)):
        raise SolverInputError("bounds: values must be finite")
    for d, (lo, hi) in enumerate(bounds):
        if not lo < hi:
            raise SolverInputError(f"bounds[{d}]: expected lo < hi, got lo = {lo:g}, hi = {hi:g}")
    return bounds


def _check_partitioned(partitioned, n: int, settings: IdentificationSettings) -> tuple[int, ...]:
    partitioned = tuple(range(n)) if partitioned is None else tuple(int(d) for d in partitioned)
    if not partitioned or len(set(partitioned)) != len(partitioned) or not all(0 <= d < n for d in partitioned):
        raise SolverInputError(f"partitioned: expected distinct dimensions among 0..{n - 1}, got {list(partitioned)}")
    if settings.partition == "simplicial" and len(partitioned) != n:
        raise SolverInputError("partitioned: a simplicial partition splits every dimension")
    if settings.continuity == "reference" and len(partitioned) == n:
        raise SolverInputError("continuity: 'reference' needs at least one unpartitioned dimension")
    return tuple(sorted(partitioned))


def _check_cells(cells, k: int) -> tuple[int, ...]:
    values = [cells] * k if np.isscalar(cells) else list(cells)
    if len(values) != k:
        raise SolverInputError(f"cells: expected {k} value(s), one per partitioned dimension, got {len(values)}")
    for d, c in enumerate(values):
        if isinstance(c, bool) or not float(c).is_integer() or c < 1:
            raise SolverInputError(f"cells[{d}]: expected an integer >= 1, got {c}")
    return tuple(int(c) for c in values)


def _initial_breakpoints(breakpoints, bounds, partitioned, cells) -> list[np.ndarray]:
    if breakpoints is None:
        return [np.linspace(bounds[d, 0], bounds[d, 1], c + 1) for d, c in zip(partitioned, cells)]
    if len(breakpoints) != len(partitioned):
        raise SolverInputError(f"breakpoints: expected {len(partitioned)} arrays, got {len(breakpoints)}")
    result = []
    for j, (d, c) in enumerate(zip(partitioned, cells)):
        b = np.asarray(breakpoints[j], dtype=float)
        if b.shape != (c + 1,) or not np.all(np.diff(b) > 0) or not np.allclose(b[[0, -1]], bounds[d]):
            raise SolverInputError(f"breakpoints[{j}]: expected {c + 1} increasing values from "
                                   f"{bounds[d, 0]:g} to {bounds[d, 1]:g}")
        result.append(b)
    return result


def sample_function(f, points: np.ndarray, name: str = "f") -> np.ndarray:
    """Evaluate f at (m, n) points and check its result: returns (m, p), finite.

    Raises
    ------
    SolverInputError
        If f returns the wrong shape or a NaN or infinite value (the first bad point is named).
    """
    values = np.asarray(f(points), dtype=float)
    m = points.shape[0]
    if values.ndim == 1:
        values = values[:, None]
    if values.ndim != 2 or values.shape[0] != m:
        raise SolverInputError(f"{name}: returned shape {np.shape(values)} for {m} points; expected ({m},) or ({m}, p)")
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.argwhere(bad)[0, 0])
        raise SolverInputError(f"{name}: returned {values[row].tolist()} (not finite) at z = {points[row].tolist()}")
    return values


def _samples_per_axis(settings, k: int) -> int:
    if settings.samples_per_axis is not None:
        return int(settings.samples_per_axis)
    return int(min(41, max(5, math.floor(10000 ** (1.0 / k) + 1e-9))))


def _grid_points(grid: list[np.ndarray]) -> np.ndarray:
    """All points of a tensor grid, the first dimension varying fastest (CasADi's order)."""
    mesh = np.meshgrid(*grid, indexing="ij")
    return np.column_stack([m.ravel(order="F") for m in mesh])


def _validation_points(bounds, settings) -> np.ndarray:
    rng = np.random.default_rng(settings.seed)
    return bounds[:, 0] + rng.random((settings.validation_points, bounds.shape[0])) * (bounds[:, 1] - bounds[:, 0])


def validation_metrics(model: PWAModel, points: np.ndarray, values: np.ndarray) -> dict:
    """RMS and maximum absolute error of `model` against `values` at `points`, per output."""
    error = model.evaluate(points) - values
    return {"rms": np.sqrt(np.mean(error**2, axis=0)).tolist(), "max_abs": np.max(np.abs(error), axis=0).tolist()}


# ---------------------------------------------------------------------- rectangular NLP


@dataclass
class _Layout:
    """Constant matrices mapping the NLP variables to values at the quadrature points."""

    cells_shape: tuple[int, ...]
    cell_of_point: np.ndarray        # (M,) cell of every quadrature point
    interval_of_point: np.ndarray    # (M, k) interval index per partitioned dimension
    local: np.ndarray                # (M, k) cell-local coordinate of every point
    unpartitioned_values: np.ndarray  # (M, n_U) coordinates of the unpartitioned inputs
    weights: np.ndarray              # (M,) product Gauss weights (sum 1 per cell)
    u_group: np.ndarray              # (M,) index of the point's node in the unpartitioned inputs
    u_nodes: np.ndarray              # (G, n_U) coordinates of those nodes (fixed: they do not move)


def _quadrature_order(settings: IdentificationSettings, cells_shape, n: int) -> int:
    if settings.quadrature is not None:
        return int(settings.quadrature)
    wanted = math.ceil(settings.quadrature_per_axis / max(cells_shape))
    affordable = math.floor((settings.max_quadrature_points / np.prod(cells_shape)) ** (1.0 / n))
    return int(max(2, min(12, wanted, affordable)))


def _gauss(order: int):
    nodes, weights = np.polynomial.legendre.leggauss(order)
    return (nodes + 1) / 2, weights / 2


def _layout(bounds, partitioned, cells_shape, quadrature, quadrature_unpartitioned) -> _Layout:
    nodes, weights = _gauss(quadrature)
    u_nodes_1d, u_weights_1d = _gauss(quadrature_unpartitioned)
    n = bounds.shape[0]
    unpartitioned = [d for d in range(n) if d not in partitioned]
    local_nodes = list(itertools.product(range(quadrature), repeat=len(partitioned)))
    u_tuples = list(itertools.product(range(quadrature_unpartitioned), repeat=len(unpartitioned)))
    u_nodes = np.array([[bounds[d, 0] + u_nodes_1d[i] * (bounds[d, 1] - bounds[d, 0]) for d, i in zip(unpartitioned, t)]
                        for t in u_tuples]).reshape(len(u_tuples), len(unpartitioned))
    u_weights = [float(np.prod([u_weights_1d[i] for i in t])) for t in u_tuples]
    rows_interval, rows_local, rows_w, rows_cell, rows_group = [], [], [], [], []
    for flat, cell in enumerate(itertools.product(*(range(c) for c in cells_shape))):
        for q in local_nodes:
            for g, u_weight in enumerate(u_weights):
                rows_cell.append(flat)
                rows_interval.append(cell)
                rows_local.append([nodes[i] for i in q])
                rows_group.append(g)
                rows_w.append(np.prod([weights[i] for i in q]) * u_weight)
    m = len(rows_cell)
    group = np.array(rows_group)
    return _Layout(cells_shape=tuple(cells_shape), cell_of_point=np.array(rows_cell),
                   interval_of_point=np.array(rows_interval).reshape(m, -1), local=np.array(rows_local).reshape(m, -1),
                   unpartitioned_values=u_nodes[group], weights=np.array(rows_w), u_group=group, u_nodes=u_nodes)


def _interpolation_matrix(interval, local, size):
    """Sparse (M, size) matrix: row r holds (1 - t) at column i and t at column i + 1."""
    import casadi as ca

    m = interval.shape[0]
    rows = np.concatenate([np.arange(m), np.arange(m)])
    cols = np.concatenate([interval, interval + 1])
    vals = np.concatenate([1 - local, local])
    keep = vals != 0
    return ca.DM.triplet(rows[keep].tolist(), cols[keep].tolist(), ca.DM(vals[keep]), m, size)


def _selection_matrix(index, size):
    """Sparse (M, size) matrix with a one at (r, index[r])."""
    import casadi as ca

    m = len(index)
    return ca.DM.triplet(list(range(m)), [int(i) for i in index], ca.DM.ones(m), m, size)


def _fit_rectangular(f, bounds, partitioned, initial, reference, settings, meta):
    """The rectangular fit: least squares on the initial grid, then the NLP over breakpoints and pieces."""
    n = bounds.shape[0]
    cells_shape = tuple(len(b) - 1 for b in initial)
    unpartitioned = [d for d in range(n) if d not in partitioned]
    per_cell = settings.continuity == "reference"
    layout = _layout(bounds, partitioned, cells_shape, _quadrature_order(settings, cells_shape, len(partitioned)),
                     settings.quadrature_unpartitioned)
    design = _design_matrix(layout, cells_shape, reference[unpartitioned], per_cell)
    structure = dict(bounds=bounds, partitioned=partitioned, cells_shape=cells_shape, unpartitioned=unpartitioned,
                     reference=reference, per_cell=per_cell, settings=settings, meta=meta)

    began = time.perf_counter()
    points = _quadrature_points(layout, initial, bounds, partitioned, unpartitioned)
    f_points = sample_function(f, points, "f")
    root_weight = np.sqrt(_point_weights(layout, initial, bounds, partitioned))
    theta0 = np.linalg.lstsq(design.multiply(root_weight[:, None]).toarray(), f_points * root_weight[:, None],
                             rcond=None)[0]
    fixed = _rectangular_model(theta0, initial, **structure)
    info = {"least_squares_time_s": time.perf_counter() - began}
    if not settings.optimize_breakpoints or all(c == 1 for c in cells_shape):
        return fixed, None, {**info, "solver": "numpy lstsq (breakpoints fixed)"}
    surrogates = _surrogates(f, layout, structure)
    breakpoints, theta, stats = _optimize_breakpoints(surrogates, layout, design, initial, theta0, structure)
    info.update(stats)
    return _rectangular_model(theta, breakpoints, **structure), fixed, info


def _surrogates(f, layout: _Layout, structure) -> tuple[list, np.ndarray]:
    """B-spline interpolants of f over the partitioned inputs, one per node of the others.

    The quadrature points move only in the partitioned inputs, so f is sampled on a dense
    grid of those, at each fixed node of the unpartitioned inputs.  Returns the interpolants
    ``[group][output]`` and a scale per output (1 / standard deviation of the samples).
    """
    import casadi as ca

    bounds, partitioned, settings = structure["bounds"], structure["partitioned"], structure["settings"]
    per_axis = _samples_per_axis(settings, len(partitioned))
    grid = [np.linspace(bounds[d, 0], bounds[d, 1], per_axis) for d in partitioned]
    partitioned_points = _grid_points(grid)
    samples = []
    for node in layout.u_nodes:
        points = np.empty((len(partitioned_points), bounds.shape[0]))
        points[:, list(partitioned)] = partitioned_points
        points[:, structure["unpartitioned"]] = node
        samples.append(sample_function(f, points, "f"))
    stacked = np.vstack(samples)
    scale = 1.0 / np.maximum(stacked.std(axis=0), 1e-12)
    interpolants = [[ca.interpolant(f"f_{g}_{o}", "bspline", grid, values[:, o]) for o in range(values.shape[1])]
                    for g, values in enumerate(samples)]
    return interpolants, scale


def _optimize_breakpoints(surrogates, layout, design, initial, theta0, structure):
    """Problem (7)/(A5) over the inner breakpoints and the separable parameters, with IPOPT."""
    import casadi as ca

    bounds, partitioned = structure["bounds"], structure["partitioned"]
    cells_shape, settings = structure["cells_shape"], structure["settings"]
    interpolants, scale = surrogates
    p = theta0.shape[1]
    inner = [ca.MX.sym(f"b{d}", c - 1) for d, c in zip(partitioned, cells_shape)]
    full = [ca.vertcat(bounds[d, 0], b, bounds[d, 1]) for d, b in zip(partitioned, inner)]
    theta = ca.MX.sym("theta", design.shape[1], p)

    Z = ca.vertcat(*[(_interpolation_matrix(layout.interval_of_point[:, j], layout.local[:, j],
                                            cells_shape[j] + 1) @ full[j]).T for j in range(len(partitioned))])
    root_weight = ca.sqrt(_point_weights(layout, full, bounds, partitioned, symbolic=True))
    fit = _to_casadi(design) @ theta
    residuals = []
    for g, group_interpolants in enumerate(interpolants):
        rows = np.flatnonzero(layout.u_group == g).tolist()
        Zg = Z[:, rows]
        for o, surrogate in enumerate(group_interpolants):
            residuals.append((surrogate.map(len(rows), "thread", 2)(Zg).T - fit[rows,
                                                                                o]) * (scale[o] * root_weight[rows]))
    residual = ca.vertcat(*residuals)
    M = len(layout.weights)
    x = ca.vertcat(*inner, ca.vec(theta))
    constraints = ca.vertcat(*[ca.diff(b) for b in full])
    options = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.max_iter": settings.max_iter,
               "ipopt.tol": settings.tol,
               # the start is the least-squares fit on the initial grid: begin near the central path
               "ipopt.mu_init": 1e-5, "ipopt.warm_start_init_point": "yes"}
    if settings.hessian == "gauss-newton":
        options["hess_lag"] = _gauss_newton_hessian(x, residual, constraints.shape[0])
    solver = ca.nlpsol("pwa_fit", "ipopt", {"x": x, "f": ca.sumsqr(residual), "g": constraints}, options)
    n_b = sum(c - 1 for c in cells_shape)
    lower = np.concatenate([np.full(c - 1, bounds[d, 0]) for d, c in zip(partitioned, cells_shape)]
                           + [np.full(theta.numel(), -np.inf)])
    upper = np.concatenate([np.full(c - 1, bounds[d, 1]) for d, c in zip(partitioned, cells_shape)]
                           + [np.full(theta.numel(), np.inf)])
    min_width = np.concatenate([np.full(c, settings.min_width * (bounds[d, 1] - bounds[d, 0]) / c)
                                for d, c in zip(partitioned, cells_shape)])
    start = np.concatenate([b[1:-1] for b in initial] + [theta0.ravel(order="F")])
    solution, stats, nlp_time = _solve(solver, start, lower, upper, min_width, "optimized breakpoints")
    breakpoints, offset = [], 0
    for d, c in zip(partitioned, cells_shape):
        breakpoints.append(np.concatenate([[bounds[d, 0]], solution[offset:offset + c - 1], [bounds[d, 1]]]))
        offset += c - 1
    theta_opt = solution[n_b:].reshape(theta.shape, order="F")
    return breakpoints, theta_opt, {"solver": "ipopt", "ipopt_status": stats["return_status"],
                                    "ipopt_iterations": stats["iter_count"], "nlp_time_s": nlp_time,
                                    "nlp_variables": int(x.shape[0]), "quadrature_points": M}


def _design_matrix(layout: _Layout, cells_shape, reference_u, per_cell: bool):
    """Sparse matrix Phi with PWA(z_q) = Phi @ theta at the quadrature points (constant in the breakpoints).

    theta = [c; g_1(b_1..b_N1); ...; g_k(...); slopes of the unpartitioned inputs], g_d(b_0) = 0.
    """
    from scipy.sparse import csr_matrix, hstack

    M = len(layout.weights)
    rows = np.arange(M)
    blocks = [csr_matrix(np.ones((M, 1)))]
    for j, c in enumerate(cells_shape):
        i, t = layout.interval_of_point[:, j], layout.local[:, j]
        hat = csr_matrix((np.concatenate([1 - t, t]), (np.concatenate([rows, rows]), np.concatenate([i, i + 1]))),
                         shape=(M, c + 1))
        blocks.append(hat[:, 1:])
    offsets = layout.unpartitioned_values - reference_u
    n_cells = int(np.prod(cells_shape))
    for j in range(offsets.shape[1]):
        if per_cell:
            blocks.append(csr_matrix((offsets[:, j], (rows, layout.cell_of_point)), shape=(M, n_cells)))
        else:
            blocks.append(csr_matrix(offsets[:, j:j + 1]))
    return hstack(blocks, format="csr")


def _to_casadi(matrix):
    import casadi as ca

    coo = matrix.tocoo()
    return ca.DM.triplet(coo.row.tolist(), coo.col.tolist(), ca.DM(coo.data), matrix.shape[0], matrix.shape[1])


def _quadrature_points(layout: _Layout, breakpoints, bounds, partitioned, unpartitioned) -> np.ndarray:
    points = np.empty((len(layout.weights), bounds.shape[0]))
    for j, d in enumerate(partitioned):
        b = breakpoints[j]
        lo, hi = b[layout.interval_of_point[:, j]], b[layout.interval_of_point[:, j] + 1]
        points[:, d] = lo + layout.local[:, j] * (hi - lo)
    for j, d in enumerate(unpartitioned):
        points[:, d] = layout.unpartitioned_values[:, j]
    return points


def _point_weights(layout: _Layout, breakpoints, bounds, partitioned, symbolic: bool = False):
    """Quadrature weight of every point: Gauss weight times its cell's share of the domain volume."""
    total = float(np.prod(bounds[list(partitioned), 1] - bounds[list(partitioned), 0]))
    weight = layout.weights / total
    for j in range(len(partitioned)):
        index = layout.interval_of_point[:, j]
        if symbolic:
            import casadi as ca

            widths = ca.diff(breakpoints[j])
            weight = weight * (_selection_matrix(index, widths.shape[0]) @ widths)
        else:
            weight = weight * np.diff(breakpoints[j])[index]
    return weight


def _gauss_newton_hessian(x, residual, n_constraints):
    """Hessian of the Lagrangian in the Gauss-Newton form 2 J'J (the constraints are linear).

    The objective is a sum of squared residuals, so 2 J'J is its Hessian without the
    residual-curvature terms; objective and gradient stay exact, so IPOPT converges to the
    same stationary points, more cheaply per iteration but in more iterations when the fit
    error is large.
    """
    import casadi as ca

    p = ca.MX.sym("p", 0)
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", n_constraints)
    J = ca.jacobian(residual, x)
    H = ca.triu(2 * lam_f * ca.mtimes(J.T, J))
    return ca.Function("hess_gauss_newton", [x, p, lam_f, lam_g], [H])


def _solve(solver, start, lower, upper, min_width, what):
    began = time.perf_counter()
    result = solver(x0=start, lbx=lower, ubx=upper, lbg=min_width, ubg=np.inf)
    elapsed = time.perf_counter() - began
    stats = solver.stats()
    if not stats["success"]:
        raise SolverFailure(f"identify: IPOPT failed on the fit with {what}: status {stats['return_status']}",
                            status=stats["return_status"])
    return np.asarray(result["x"]).ravel(), stats, elapsed


def _rectangular_model(theta, breakpoints, *, bounds, partitioned, cells_shape, unpartitioned, reference, per_cell,
                       settings, meta) -> PWAModel:
    """Cell coefficients (paper eq. 4) from the separable parameters theta (one column per output)."""
    n, p = bounds.shape[0], theta.shape[1]
    n_cells = int(np.prod(cells_shape))
    coefficients = np.zeros((n_cells, p, n + 1))
    cells = np.array(list(itertools.product(*(range(c) for c in cells_shape))))
    coefficients[:, :, n] = theta[0]
    offset = 1
    for j, (d, c) in enumerate(zip(partitioned, cells_shape)):
        g = np.vstack([np.zeros((1, p)), theta[offset:offset + c]])
        b = breakpoints[j][:, None]
        slope = np.diff(g, axis=0) / np.diff(b, axis=0)
        intercept = g[:-1] - slope * b[:-1]
        coefficients[:, :, d] = slope[cells[:, j]]
        coefficients[:, :, n] += intercept[cells[:, j]]
        offset += c
    for d in unpartitioned:
        a = theta[offset:offset + n_cells] if per_cell else theta[offset:offset + 1]
        coefficients[:, :, d] = a
        coefficients[:, :, n] -= a * reference[d]
        offset += n_cells if per_cell else 1
    return PWAModel(bounds=bounds, partitioned=partitioned, breakpoints=tuple(breakpoints), coefficients=coefficients,
                    partition="rectangular", continuity=settings.continuity, reference=reference, **meta)


# ---------------------------------------------------------------------- simplicial least squares


def _fit_simplicial(f, bounds, breakpoints, settings, meta):
    """Vertex values of the Kuhn-triangulated grid by linear least squares on dense samples of f."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.linalg import lsqr

    began = time.perf_counter()
    n = bounds.shape[0]
    per_axis = _samples_per_axis(settings, n)
    grid = [np.linspace(lo, hi, per_axis) for lo, hi in bounds]
    values = sample_function(f, _grid_points(grid), "f")
    shape = tuple(len(b) for b in breakpoints)
    template = PWAModel(bounds=bounds, partitioned=tuple(range(n)), breakpoints=tuple(breakpoints),
                        coefficients=np.zeros((int(np.prod([s - 1 for s in shape])) * math.factorial(n), 1, n + 1)),
                        partition="simplicial", **meta)
    points = _grid_points(grid)
    vertices, weights = _kuhn_weights(template, points)
    rows = np.repeat(np.arange(points.shape[0]), n + 1)
    design = csr_matrix((weights.ravel(), (rows, vertices.ravel())), shape=(points.shape[0], int(np.prod(shape))))
    vertex_values = np.column_stack([lsqr(design, values[:, o], atol=1e-12, btol=1e-12)[0]
                                     for o in range(values.shape[1])])
    coefficients = _simplex_coefficients(template, vertex_values)
    model = PWAModel(bounds=bounds, partitioned=tuple(range(n)), breakpoints=tuple(breakpoints),
                     coefficients=coefficients, partition="simplicial", **meta)
    return model, None, {"solver": "scipy lsqr", "nlp_time_s": time.perf_counter() - began}


def _kuhn_weights(model: PWAModel, points: np.ndarray):
    """Grid-vertex indices (m, n+1) and barycentric weights (m, n+1) of each point's simplex."""
    n = model.n_inputs
    intervals = model.interval_indices(points)
    local = model.local_coordinates(points, intervals)
    order = np.argsort(-local, axis=1, kind="stable")
    sorted_local = np.take_along_axis(local, order, axis=1)
    padded = np.column_stack([np.ones(len(points)), sorted_local, np.zeros(len(points))])
    weights = padded[:, :-1] - padded[:, 1:]
    shape = tuple(len(b) for b in model.breakpoints)
    corner = intervals.copy()
    vertices = [np.ravel_multi_index(corner.T, shape)]
    for j in range(n):
        corner[np.arange(len(points)), order[:, j]] += 1
        vertices.append(np.ravel_multi_index(corner.T, shape))
    return np.column_stack(vertices), weights


def _simplex_coefficients(model: PWAModel, vertex_values: np.ndarray) -> np.ndarray:
    """Affine coefficients of every simplex from the values at the grid vertices."""
    n = model.n_inputs
    shape = tuple(len(b) for b in model.breakpoints)
    p = vertex_values.shape[1]
    coefficients = np.empty((model.n_pieces, p, n + 1))
    perms = list(itertools.permutations(range(n)))
    for flat, cell in enumerate(itertools.product(*(range(s - 1) for s in shape))):
        for rank, perm in enumerate(perms):
            corner = list(cell)
            index = [corner.copy()]
            for d in perm:
                corner[d] += 1
                index.append(corner.copy())
            z = np.array([[model.breakpoints[d][i[d]] for d in range(n)] + [1.0] for i in index])
            v = vertex_values[[int(np.ravel_multi_index(i, shape)) for i in index]]
            coefficients[flat * len(perms) + rank] = np.linalg.solve(z, v).T
    return coefficients
