"""Which variables each equation depends on nonlinearly, and which of them interact.

A PWA model needs pieces only along the variables in which f is not affine.  `probe_structure`
finds them from f itself: at points of a scrambled Sobol sample of the box it takes, per input
dimension d, the second difference f(z + h_d) - 2 f(z) + f(z - h_d), and per pair (i, j) the
mixed difference f(z + h_i + h_j) - f(z + h_i) - f(z + h_j) + f(z), with h_d a fixed fraction of
the range of d.  Scaled to the box, a second difference is the largest error of an affine
interpolant along d over the whole range (f_dd range_d^2 / 8), a mixed one the bilinear term
f_ij range_i range_j / 4; each is compared with the equation's first-order spread
sum_d |f_d| range_d.  A variable with no significant term in any equation enters f affinely
with a constant slope, so a model may be affine in it everywhere.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import SolverInputError

__all__ = ["Structure", "probe_structure", "sobol_points", "structure_from_samples"]


@dataclass(frozen=True)
class Structure:
    """The nonlinear structure of f found by :func:`probe_structure`."""

    input_names: tuple[str, ...]
    """Names of z's components."""
    output_names: tuple[str, ...]
    """Names of f's components (the equations)."""
    curvature: np.ndarray
    """(p, n): largest second-order term along each variable, relative to the equation's spread."""
    interaction: np.ndarray
    """(p, n, n): largest mixed term of each pair, relative to the equation's spread (symmetric)."""
    slope: np.ndarray
    """(p, n): mean first derivative over the sample (the slope where f is affine)."""
    tolerance: float
    """A relative term above it is significant."""
    evaluations: int
    """Evaluations of f the probe took."""

    def nonlinear_in(self, output: int) -> tuple[int, ...]:
        """Variables on which equation `output` depends nonlinearly (curvature or interaction)."""
        mixed = self.interaction[output].max(axis=1)
        return tuple(int(d) for d in np.flatnonzero(np.maximum(self.curvature[output], mixed) > self.tolerance))

    @property
    def nonlinear(self) -> tuple[int, ...]:
        """Variables on which some equation depends nonlinearly: the ones a model must split."""
        return tuple(sorted({d for o in range(len(self.output_names)) for d in self.nonlinear_in(o)}))

    @property
    def affine(self) -> tuple[int, ...]:
        """Variables every equation depends on affinely, with a constant slope."""
        return tuple(d for d in range(len(self.input_names)) if d not in self.nonlinear)

    def interacting(self, output: int) -> list[tuple[int, int]]:
        """Pairs of variables whose mixed term in equation `output` is significant."""
        n = len(self.input_names)
        return [(i, j) for i, j in itertools.combinations(range(n), 2)
                if self.interaction[output, i, j] > self.tolerance]

    def describe(self) -> list[str]:
        """One line per equation: what it is nonlinear in and which pairs interact, with the sizes."""
        names = self.input_names
        lines = []
        for o, equation in enumerate(self.output_names):
            curved = [f"{names[d]} ({self.curvature[o, d]:.2g})" for d in range(len(names))
                      if self.curvature[o, d] > self.tolerance]
            pairs = [f"{names[i]} x {names[j]} ({self.interaction[o, i, j]:.2g})" for i, j in self.interacting(o)]
            if not curved and not pairs:
                lines.append(f"{equation}: affine")
                continue
            lines.append(f"{equation}: curved in {', '.join(curved) or 'none'}; "
                         f"interacting {', '.join(pairs) or 'none'}")
        return lines

    def to_dict(self) -> dict:
        """JSON-ready: per equation its nonlinear variables and interacting pairs, and the chosen split."""
        names = self.input_names
        return {
            "tolerance": self.tolerance,
            "evaluations": self.evaluations,
            "split": [names[d] for d in self.nonlinear],
            "affine": [names[d] for d in self.affine],
            "equations": [{"equation": eq, "nonlinear": [names[d] for d in self.nonlinear_in(o)],
                           "interacting": [[names[i], names[j]] for i, j in self.interacting(o)],
                           "curvature": dict(zip(names, np.round(self.curvature[o], 6).tolist()))}
                          for o, eq in enumerate(self.output_names)],
        }


def sobol_points(bounds: np.ndarray, count: int, seed: int) -> np.ndarray:
    """`count` points of a scrambled Sobol sequence in the box (scipy.stats.qmc), shape (count, n)."""
    import warnings

    from scipy.stats import qmc

    sampler = qmc.Sobol(bounds.shape[0], scramble=True, seed=seed)
    with warnings.catch_warnings():  # counts that are not powers of 2 lose the balance property only
        warnings.simplefilter("ignore", UserWarning)
        unit = sampler.random(count)
    return bounds[:, 0] + unit * (bounds[:, 1] - bounds[:, 0])


def probe_structure(f: Callable[[np.ndarray], np.ndarray], bounds, *, points: int = 16, step: float = 0.05,
                    tolerance: float = 1e-3, seed: int = 0, input_names: Sequence[str] = (),
                    output_names: Sequence[str] = (), evaluate=None) -> Structure:
    """Second and mixed differences of f on a Sobol sample: which variables f is nonlinear in.

    Parameters
    ----------
    f : callable
        (m, n) points to (m, p) values.
    bounds : array_like, shape (n, 2)
        The box.
    points : int
        Sample points (each costs 1 + 2 n + n (n - 1) / 2 evaluations of f).
    step : float
        Difference step h_d as a fraction of the range of d.
    tolerance : float
        A term larger than this fraction of the equation's first-order spread is significant.
    seed : int
        Seed of the scrambled Sobol sample.
    input_names, output_names : sequence of str
        Names for the report (default z0.., f0..).
    evaluate : callable, optional
        ``evaluate(points, what)``: how f is called (default: f(points)); a progress reporter.

    Returns
    -------
    Structure
    """
    bounds = np.asarray(bounds, dtype=float)
    n = bounds.shape[0]
    if not 0 < step < 0.25:
        raise SolverInputError(f"probe_step: expected a fraction in (0, 0.25), got {step}")
    if int(points) < 2:
        raise SolverInputError(f"probe_points: expected at least 2, got {points}")
    span = bounds[:, 1] - bounds[:, 0]
    h = step * span
    inner = np.column_stack([bounds[:, 0] + h, bounds[:, 1] - h])
    centres = sobol_points(inner, int(points), seed)
    pairs = list(itertools.combinations(range(n), 2))
    eye = np.diag(h)
    stencil = ([np.zeros(n)] + [eye[d] for d in range(n)] + [-eye[d] for d in range(n)]
               + [eye[i] + eye[j] for i, j in pairs])
    offsets = np.array(stencil)
    batch = (centres[:, None, :] + offsets[None, :, :]).reshape(-1, n)
    call = evaluate or (lambda z, what: f(z))
    values = np.asarray(call(batch, "structure probe"), dtype=float)
    if values.ndim == 1:
        values = values[:, None]
    values = values.reshape(len(centres), len(offsets), -1)  # (m, stencil, p)
    f0, plus, minus = values[:, 0], values[:, 1:n + 1], values[:, n + 1:2 * n + 1]
    slope = (plus - minus) / (2 * h[None, :, None])                      # (m, n, p)
    spread = np.max(np.sum(np.abs(slope) * span[None, :, None], axis=1), axis=0)  # (p,)
    spread = np.maximum(spread, 1e-300)
    second = np.max(np.abs(plus - 2 * f0[:, None] + minus), axis=0) / (8 * step ** 2)   # (n, p)
    p = values.shape[2]
    interaction = np.zeros((p, n, n))
    for k, (i, j) in enumerate(pairs):
        mixed = values[:, 2 * n + 1 + k] - plus[:, i] - plus[:, j] + f0
        interaction[:, i, j] = interaction[:, j, i] = np.max(np.abs(mixed), axis=0) / (4 * step ** 2) / spread
    names = tuple(input_names) or tuple(f"z{d}" for d in range(n))
    outputs = tuple(output_names) or tuple(f"f{o}" for o in range(p))
    return Structure(input_names=names, output_names=outputs, curvature=(second / spread).T,
                     interaction=interaction, slope=slope.mean(axis=0).T, tolerance=float(tolerance),
                     evaluations=int(batch.shape[0]))


def structure_from_samples(points, values, bounds, *, tolerance: float = 1e-3, input_names: Sequence[str] = (),
                           output_names: Sequence[str] = ()):
    """The structure of f read from samples (trajectory data): a quadratic least-squares fit.

    In box-scaled variables y in [0, 1]^n, f_o ~ c + b . y + sum_{i <= j} a_ij y_i y_j; the chord error
    along d is a_dd / 4 and the bilinear term of a pair a_ij / 4 (as the probe's), against the spread
    max sum_d |df_o/dy_d| over the samples.

    Returns
    -------
    structure : Structure
    gradient : callable
        z -> df/dz (p, n) of the quadratic fit, in the original variables.
    """
    bounds = np.asarray(bounds, dtype=float)
    lo, span = bounds[:, 0], np.ptp(bounds, axis=1)
    points, values = np.asarray(points, dtype=float), np.asarray(values, dtype=float)
    n, p = bounds.shape[0], values.shape[1]
    pairs = [(i, j) for i in range(n) for j in range(i, n)]

    def features(y):
        return np.column_stack([np.ones(len(y)), y] + [y[:, i] * y[:, j] for i, j in pairs])

    y = (points - lo) / span
    theta = np.linalg.lstsq(features(y), values, rcond=None)[0]       # (1 + n + pairs, p)
    b, quadratic = theta[1:n + 1], theta[n + 1:]
    a = np.zeros((p, n, n))
    for k, (i, j) in enumerate(pairs):
        a[:, i, j] = a[:, j, i] = quadratic[k] / (1.0 if i != j else 0.5)  # a[., d, d] = f_dd

    def scaled_gradient(y):
        return b.T[None] + np.einsum("pij,mj->mpi", a, y)           # (m, p, n): df/dy

    gradients = scaled_gradient(y)
    spread = np.maximum(np.max(np.sum(np.abs(gradients), axis=2), axis=0), 1e-300)
    curvature = np.abs(np.einsum("pdd->pd", a)) / 8 / spread[:, None]
    interaction = np.abs(a) / 4 / spread[:, None, None]
    for d in range(n):
        interaction[:, d, d] = 0.0
    structure = Structure(input_names=tuple(input_names) or tuple(f"z{d}" for d in range(n)),
                          output_names=tuple(output_names) or tuple(f"f{o}" for o in range(p)),
                          curvature=curvature, interaction=interaction,
                          slope=gradients.mean(axis=0) / span, tolerance=float(tolerance), evaluations=0)
    return structure, lambda z: scaled_gradient(((np.asarray(z, dtype=float) - lo) / span)[None])[0] / span
