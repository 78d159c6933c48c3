"""Where a plant and its PWA model rest between the products: the plant's steady states along the input paths, the
model's own, and how far apart they are (the path defect, in the grades' margins)."""

from __future__ import annotations

import itertools
from typing import Callable

import numpy as np

from .model import PWAModel
from .structure import sobol_points

__all__ = ["boxes_around", "model_steady_state", "path_defect", "plant_rest", "steady_states_between"]

#: f on a block of points z = (x, u) with a word of what they are (``adaptive.Evaluator``).
Evaluate = Callable[[np.ndarray, str], np.ndarray]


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


def plant_rest(bounds: np.ndarray, evaluate: Evaluate, x0: np.ndarray, u: np.ndarray) -> np.ndarray | None:
    """The plant's steady state at input `u` near `x0` (SciPy's root on f over the states' ranges, `bounds` the
    box of z), or None when the root finder fails or leaves the box."""
    from scipy.optimize import root

    nx = len(x0)
    scale = np.ptp(bounds[:nx], axis=1)

    def scaled_f(x):
        return evaluate(np.concatenate([x, u])[None], "steady states on the paths")[0] / scale

    solved = root(scaled_f, x0, method="hybr")
    inside = np.all(solved.x >= bounds[:nx, 0]) and np.all(solved.x <= bounds[:nx, 1])
    return solved.x if solved.success and inside else None


def steady_states_between(bounds: np.ndarray, anchors: np.ndarray, nx: int, count: int,
                          evaluate: Evaluate) -> np.ndarray:
    """The plant's steady states z = (x, u) at `count` inputs strictly inside every pair of anchors' straight input
    path, each found from the last one's state (the first from the pair's first anchor); the ones not found are
    left out."""
    rests = []
    for a, b in itertools.combinations(range(len(anchors)), 2):
        x = anchors[a][:nx]
        for s in np.linspace(0.0, 1.0, count + 2)[1:-1]:
            u = (1 - s) * anchors[a][nx:] + s * anchors[b][nx:]
            rest = plant_rest(bounds, evaluate, x, u)
            if rest is not None:
                x = rest
                rests.append(np.concatenate([x, u]))
    return np.array(rests).reshape(-1, bounds.shape[0])


def path_defect(model: PWAModel, anchors: np.ndarray, nx: int, in_margins, evaluate: Evaluate,
                steps: int = 7) -> float:
    """Largest distance, in margins (`in_margins(errors, anchor per row)`: of the nearer anchor's grade), between the
    model's steady state and the plant's (one Newton step on f with the piece's A) at `steps` inputs along every
    path between two anchors."""
    points, pieces, nearer = [], [], []
    for a, b in itertools.combinations(range(len(anchors)), 2):
        for s in np.linspace(0.0, 1.0, steps):
            z = (1 - s) * anchors[a] + s * anchors[b]
            x, piece = model_steady_state(model, z[:nx], z[nx:])
            if piece is not None:
                points.append(np.concatenate([x, z[nx:]]))
                pieces.append(piece)
                nearer.append(a if s <= 0.5 else b)
    if not points:
        return float("nan")
    residual = evaluate(np.array(points), "steady states along the product paths")
    step = -np.linalg.solve(model.coefficients[pieces][:, :, :nx], residual[:, :, None])[:, :, 0]
    return float(np.max(in_margins(step, np.array(nearer))))


def boxes_around(bounds: np.ndarray, centres: np.ndarray, count: int, seed: int, radius: float) -> np.ndarray:
    """`count` Sobol points in a box around every centre: `radius` of each range of `bounds`, or of the centre's own
    value where that is smaller (a product at 0.025 of a range of 0.5 is not judged at 0); seeds from `seed` on."""
    span = np.ptp(bounds, axis=1)
    points = []
    for c, centre in enumerate(centres):
        half = radius * np.minimum(span, np.maximum(np.abs(centre), 0.01 * span))
        box = np.column_stack([np.maximum(centre - half, bounds[:, 0]), np.minimum(centre + half, bounds[:, 1])])
        points.append(sobol_points(box, count, seed + c))
    return np.vstack(points)
