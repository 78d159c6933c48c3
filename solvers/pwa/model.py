"""The piecewise-affine model every other part uses: grid, pieces, locate, evaluate, discretize.

A `PWAModel` approximates f: R^n -> R^p by affine pieces
``f_i(z) = W_i z + w_i`` (paper eq. 4, ``a_ij x1 + b_ij x2 + c_ij``) on a partition of a box:

- ``"rectangular"``: the paper's grid; cell (i_1, ..., i_k) covers
  ``[b_{d, i_d}, b_{d, i_d + 1}]`` in every partitioned dimension d (eq. 3) and the whole
  range of the other dimensions.  Pieces are cells, numbered in C order.
- ``"simplicial"``: every grid cell is split into n! simplices (Kuhn triangulation) so that
  the interpolant of vertex values is continuous and not separable.  Piece index is
  ``cell * n! + rank of the permutation that sorts the cell-local coordinates``.
"""

from __future__ import annotations

import bisect
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.linalg import expm

from ..errors import SolverInputError
from .output_map import OutputMap

__all__ = ["PWAModel", "DiscretePWA", "check_model_dict"]

PARTITIONS = ("rectangular", "simplicial")
#: ``"none"``: every piece its own affine fit (the adaptive per-cell fit); the others as below.
CONTINUITIES = ("full", "reference", "none")


@dataclass
class PWAModel:
    """A continuous piecewise-affine approximation on a rectangular or simplicial partition.

    Attributes
    ----------
    bounds : ndarray, shape (n, 2)
        The domain box [lo, hi] of every input dimension.
    partitioned : tuple of int
        Input dimensions split by the grid (the others are not partitioned).
    breakpoints : tuple of ndarray
        For each partitioned dimension, the grid points x_int,0 < ... < x_int,N including the
        bounds (paper's "intermediate points").
    coefficients : ndarray, shape (n_pieces, p, n + 1)
        ``coefficients[i, o, :n] @ z + coefficients[i, o, n]`` is output o on piece i.
    partition : str
        ``"rectangular"`` or ``"simplicial"``.
    continuity : str
        ``"full"`` (continuous everywhere), ``"reference"`` (continuous at the grid vertices
        with the unpartitioned inputs at `reference`, as the paper's MIMO model) or ``"none"``
        (every cell its own affine fit: the adaptive identification's, see
        :func:`solvers.pwa.identify_adaptive`).
    reference : ndarray, shape (n,)
        Point of the unpartitioned inputs used by ``"reference"`` continuity.
    input_names, output_names : tuple of str
        Names of z's components and of the outputs.
    n_states : int or None
        When the model is the right-hand side of dx/dt = f(x, u), the number of leading
        inputs that are states (then p == n_states and :meth:`discretize` applies).
    metrics : dict
        Fit metrics (RMS and maximum error per output, solver status, wall time).
    provenance : dict
        Where the model came from (e.g. the source FMU's sha256 and the settings).
    output_map : OutputMap or None
        The plant's quality outputs y = g(x), identified with the dynamics (None: the plant has none).
    """

    bounds: np.ndarray
    partitioned: tuple[int, ...]
    breakpoints: tuple[np.ndarray, ...]
    coefficients: np.ndarray
    partition: str = "rectangular"
    continuity: str = "full"
    reference: np.ndarray | None = None
    input_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()
    n_states: int | None = None
    metrics: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)
    output_map: OutputMap | None = None

    def __post_init__(self):
        self.bounds = np.asarray(self.bounds, dtype=float)
        self.breakpoints = tuple(np.asarray(b, dtype=float) for b in self.breakpoints)
        self.coefficients = np.asarray(self.coefficients, dtype=float)
        self.partitioned = tuple(int(d) for d in self.partitioned)
        if self.reference is None:
            self.reference = self.bounds.mean(axis=1)
        self.reference = np.asarray(self.reference, dtype=float)
        if self.partition not in PARTITIONS:
            raise SolverInputError(f"partition: expected one of {PARTITIONS}, got {self.partition!r}")
        if self.partition == "simplicial" and len(self.partitioned) != self.n_inputs:
            raise SolverInputError("partition: a simplicial partition must split every input dimension")
        if self.coefficients.shape[0] != self.n_pieces or self.coefficients.shape[2] != self.n_inputs + 1:
            raise SolverInputError(f"coefficients: expected shape ({self.n_pieces}, p, {self.n_inputs + 1}), "
                                   f"got {self.coefficients.shape}")
        self._inner = [b[1:-1] for b in self.breakpoints]
        strides = np.cumprod((self.cells_shape[1:] + (1,))[::-1])[::-1] if self.breakpoints else []
        self.locate_tables = [(inner.tolist(), d, int(stride))
                              for inner, d, stride in zip(self._inner, self.partitioned, strides)]
        """Per partitioned dimension: its inner breakpoints, its input index and its stride in the piece
        index (a rectangular piece is the sum of stride times the interval index; for compiled locators)."""
        self._bounds_list = [(d, float(lo), float(hi)) for d, (lo, hi) in enumerate(self.bounds)]
        self._discretized: dict[float, DiscretePWA] = {}
        if self.partition == "simplicial":
            self._rank_table = _permutation_rank_table(self.n_inputs)

    # ------------------------------------------------------------------ sizes

    @property
    def n_inputs(self) -> int:
        return self.bounds.shape[0]

    @property
    def n_outputs(self) -> int:
        return self.coefficients.shape[1]

    @property
    def cells_shape(self) -> tuple[int, ...]:
        """Number of intervals N_d of every partitioned dimension."""
        return tuple(len(b) - 1 for b in self.breakpoints)

    @property
    def n_cells(self) -> int:
        return int(np.prod(self.cells_shape))

    @property
    def pieces_per_cell(self) -> int:
        return math.factorial(self.n_inputs) if self.partition == "simplicial" else 1

    @property
    def n_pieces(self) -> int:
        return self.n_cells * self.pieces_per_cell

    # ------------------------------------------------------------------ locating and evaluating

    def _as_points(self, z) -> tuple[np.ndarray, bool]:
        z = np.asarray(z, dtype=float)
        single = z.ndim == 1
        z = np.atleast_2d(z)
        if z.shape[1] != self.n_inputs:
            raise SolverInputError(f"z: expected points with {self.n_inputs} coordinates, got shape {z.shape}")
        return z, single

    def interval_indices(self, z) -> np.ndarray:
        """Interval index i_d of every point in every partitioned dimension (binary search), shape (m, k).

        Points outside the domain are clamped to the boundary cells.
        """
        z, _ = self._as_points(z)
        return np.column_stack(
            [np.searchsorted(inner, z[:, d], side="right") for inner, d in zip(self._inner, self.partitioned)]
        )

    def locate_cells(self, z) -> np.ndarray:
        """Grid cell of every point (C-order flat index), shape (m,)."""
        return np.ravel_multi_index(self.interval_indices(z).T, self.cells_shape)

    def locate(self, z) -> np.ndarray | int:
        """Piece index of every point (an int for a single point).

        A point on a breakpoint belongs to the cell above it; points outside the domain are
        located in the nearest boundary cell (use :meth:`contains` to detect them).
        """
        z, single = self._as_points(z)
        intervals = self.interval_indices(z)
        cells = np.ravel_multi_index(intervals.T, self.cells_shape)
        if self.partition == "rectangular":
            pieces = cells
        else:
            local = self.local_coordinates(z, intervals)
            pieces = cells * self.pieces_per_cell + self._simplex_rank(local)
        return int(pieces[0]) if single else pieces

    def locate_point(self, z) -> tuple[int, bool]:
        """Piece of one point and whether it lies in the domain: the hot-path version of :meth:`locate`.

        Binary search with :mod:`bisect` on Python lists, which is several times cheaper than
        NumPy for a single point; simplicial partitions use :meth:`locate`.
        """
        if self.partition != "rectangular":
            point = np.asarray(z, dtype=float)[None, :]
            return int(self.locate(point)[0]), bool(self.contains(point)[0])
        index = 0
        inside = True
        for inner, d, stride in self.locate_tables:
            value = z[d]
            index += bisect.bisect_right(inner, value) * stride
        for d, lo, hi in self._bounds_list:
            value = z[d]
            if value < lo or value > hi:
                inside = False
        return index, inside

    def within_domain(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """The box [lo, hi] over the model's inputs (the states, then the inputs) narrowed to its domain.

        The one place where a plant's (or a problem's) bounds meet the PWA model's box: the MPC's
        and the scheduling problem's bounds, and the MILP's check, come from it.
        """
        return (np.maximum(np.asarray(lo, dtype=float), self.bounds[:, 0]),
                np.minimum(np.asarray(hi, dtype=float), self.bounds[:, 1]))

    def piece_box(self, piece: int) -> np.ndarray:
        """The box of the grid cell holding `piece` over every coordinate of z, shape (n_inputs, 2).

        A simplicial piece lies inside its cell's box.
        """
        if not 0 <= piece < self.n_pieces:
            raise SolverInputError(f"piece: expected an index in [0, {self.n_pieces}), got {piece}")
        box = self.bounds.astype(float).copy()
        cell = np.unravel_index(piece // self.pieces_per_cell, self.cells_shape)
        for index, d, points in zip(cell, self.partitioned, self.breakpoints):
            box[d] = points[index], points[index + 1]
        return box

    def contains(self, z) -> np.ndarray:
        """Whether each point lies inside the domain box."""
        z, _ = self._as_points(z)
        return np.all((z >= self.bounds[:, 0]) & (z <= self.bounds[:, 1]), axis=1)

    def evaluate(self, z) -> np.ndarray:
        """The PWA value at every point, shape (m, p), or (p,) for a single point."""
        z, single = self._as_points(z)
        pieces = np.atleast_1d(self.locate(z))
        W = self.coefficients[pieces]
        values = np.einsum("mon,mn->mo", W[:, :, :-1], z) + W[:, :, -1]
        return values[0] if single else values

    def local_coordinates(self, z, intervals) -> np.ndarray:
        """Coordinates of the points `z` (m, n) in their grid cells (`intervals`, from :meth:`interval_indices`),
        in [0, 1]."""
        lo = np.column_stack([b[intervals[:, j]] for j, b in enumerate(self.breakpoints)])
        hi = np.column_stack([b[intervals[:, j] + 1] for j, b in enumerate(self.breakpoints)])
        return np.clip((z[:, list(self.partitioned)] - lo) / (hi - lo), 0.0, 1.0)

    def _simplex_rank(self, local) -> np.ndarray:
        order = np.argsort(-local, axis=1, kind="stable")
        code = (order * (self.n_inputs ** np.arange(self.n_inputs))).sum(axis=1)
        return self._rank_table[code]

    # ------------------------------------------------------------------ checks

    def continuity_error(self) -> float:
        """Largest difference between the pieces that meet at any grid vertex.

        For ``"full"`` continuity the unpartitioned inputs are taken at every corner of their
        bounds; for ``"reference"`` continuity at the reference point.  Simplicial models are
        checked at the vertices of every simplex.
        """
        vertex_points = self._vertex_points()
        worst = 0.0
        for vertex_index in itertools.product(*(range(len(b)) for b in self.breakpoints)):
            adjacent = self._adjacent_pieces(vertex_index)
            vertex = [b[i] for b, i in zip(self.breakpoints, vertex_index)]
            for z in vertex_points(vertex):
                values = self.coefficients[adjacent, :, :-1] @ z + self.coefficients[adjacent, :, -1]
                worst = max(worst, float(np.max(values.max(axis=0) - values.min(axis=0))))
        return worst

    def _vertex_points(self):
        unpartitioned = [d for d in range(self.n_inputs) if d not in self.partitioned]
        if self.continuity == "full":
            corners = list(itertools.product(*(self.bounds[d] for d in unpartitioned)))
        else:
            corners = [tuple(self.reference[d] for d in unpartitioned)]

        def points(vertex):
            for corner in corners:
                z = np.empty(self.n_inputs)
                z[list(self.partitioned)] = vertex
                z[unpartitioned] = corner
                yield z

        return points

    def _adjacent_pieces(self, vertex_index) -> list[int]:
        """Pieces that contain the grid vertex with this index."""
        choices = [[i for i in (j - 1, j) if 0 <= i < n] for j, n in zip(vertex_index, self.cells_shape)]
        pieces = []
        for cell in itertools.product(*choices):
            flat = int(np.ravel_multi_index(cell, self.cells_shape))
            if self.partition == "rectangular":
                pieces.append(flat)
                continue
            corner = {d for d, (j, i) in enumerate(zip(vertex_index, cell)) if j == i + 1}
            for rank, perm in enumerate(itertools.permutations(range(self.n_inputs))):
                if set(perm[: len(corner)]) == corner:  # Kuhn simplex `perm` has this corner
                    pieces.append(flat * self.pieces_per_cell + rank)
        return pieces

    # ------------------------------------------------------------------ dynamics

    def discretize(self, sample_time: float) -> "DiscretePWA":
        """Exact zero-order-hold discretization of every piece of dx/dt = A_i x + B_i u + c_i.

        Parameters
        ----------
        sample_time : float
            Sample step.

        Returns
        -------
        DiscretePWA
            x(k+1) = A_d x(k) + B_d u(k) + C_d on each piece, with
            [A_d B_d C_d] the top rows of expm([[A, B, c], [0, 0, 0]] h).  Kept per h (the
            transition MILPs discretize at the same grid steps again and again): the same
            object is returned for the same h, so treat its arrays as read-only.
        """
        if self.n_states is None or self.n_outputs != self.n_states:
            raise SolverInputError("discretize: the model is not a state-space right-hand side (n_states unset)")
        if not sample_time > 0:
            raise SolverInputError(f"sample_time: expected a positive sample step, got {sample_time}")
        key = float(sample_time)
        cached = self._discretized.get(key)
        if cached is not None:
            return cached
        nx, n = self.n_states, self.n_inputs
        augmented = np.zeros((self.n_pieces, n + 1, n + 1))
        augmented[:, :nx, :] = self.coefficients
        Phi = expm(augmented * sample_time)  # every piece in one batched call
        discrete = DiscretePWA(A=Phi[:, :nx, :nx].copy(), B=Phi[:, :nx, nx:n].copy(), C=Phi[:, :nx, n].copy(),
                               sample_time=key, model=self)
        self._discretized[key] = discrete
        return discrete

    # ------------------------------------------------------------------ persistence

    def to_dict(self) -> dict:
        """A JSON-ready description of the model (the schema :func:`check_model_dict` reads)."""
        data = {
            "format": FORMAT,
            "partition": self.partition,
            "continuity": self.continuity,
            "bounds": self.bounds.tolist(),
            "partitioned": list(self.partitioned),
            "breakpoints": [b.tolist() for b in self.breakpoints],
            "coefficients": self.coefficients.tolist(),
            "reference": self.reference.tolist(),
            "input_names": list(self.input_names),
            "output_names": list(self.output_names),
            "n_states": self.n_states,
            "metrics": self.metrics,
            "provenance": self.provenance,
        }
        if self.output_map is not None:  # only then: the files of plants without quality outputs stay as they were
            data["output_map"] = self.output_map.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: dict) -> "PWAModel":
        """The inverse of :meth:`to_dict`, after :func:`check_model_dict`."""
        check_model_dict(data)
        return cls(
            bounds=np.array(data["bounds"], dtype=float),
            partitioned=tuple(data["partitioned"]),
            breakpoints=tuple(np.array(b, dtype=float) for b in data["breakpoints"]),
            coefficients=np.array(data["coefficients"], dtype=float),
            partition=data["partition"],
            continuity=data["continuity"],
            reference=np.array(data["reference"], dtype=float),
            input_names=tuple(data["input_names"]),
            output_names=tuple(data["output_names"]),
            n_states=data["n_states"],
            metrics=data["metrics"],
            provenance=data["provenance"],
            output_map=OutputMap.from_dict(data["output_map"]) if "output_map" in data else None,
        )

    def save(self, path: str | Path) -> None:
        """Write the model as JSON (atomically: a temporary file renamed into place)."""
        path = Path(path)
        temporary = path.with_name(f".{path.name}.partial")
        temporary.write_text(json.dumps(self.to_dict()))
        temporary.replace(path)

    @classmethod
    def load(cls, path: str | Path) -> "PWAModel":
        """Read a model written by :meth:`save`."""
        path = Path(path)
        try:
            return cls.from_dict(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError, SolverInputError) as error:
            raise SolverInputError(f"{path}: cannot read PWA model: {error}") from None


@dataclass
class DiscretePWA:
    """Discrete-time PWA dynamics x(k+1) = A_i x(k) + B_i u(k) + C_i (paper eq. 19)."""

    A: np.ndarray
    """State matrices, shape (n_pieces, n_x, n_x)."""
    B: np.ndarray
    """Input matrices, shape (n_pieces, n_x, n_u)."""
    C: np.ndarray
    """Offsets, shape (n_pieces, n_x)."""
    sample_time: float
    """h: the sample step it was discretized at."""
    model: PWAModel
    """The continuous-time model it came from (its partition locates the pieces)."""

    def locate(self, x, u) -> np.ndarray | int:
        """Piece index of (x, u) (rows of x and u for many points)."""
        x, u = np.asarray(x, float), np.asarray(u, float)
        return self.model.locate(np.concatenate([x, u], axis=-1))

    def step(self, x, u) -> np.ndarray:
        """One step of the PWA dynamics from (x, u)."""
        i = self.locate(x, u)
        return self.A[i] @ x + self.B[i] @ u + self.C[i]


#: The model file's format tag (``to_dict``); files of the earlier tag read the same way.
FORMAT = "pwa-model/1"


def _is_number_array(value, ndim: int) -> bool:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return array.ndim == ndim and bool(np.all(np.isfinite(array)))


def check_model_dict(data) -> None:
    """Check a model file's content against the schema of :meth:`PWAModel.to_dict`.

    Checked: the top-level shape and format tag, the partition and continuity names, bounds
    (n, 2) with lo < hi, partitioned dimensions distinct and in range, breakpoints strictly
    increasing from lo to hi of their dimension, finite coefficients of shape
    (pieces, p, n + 1) with as many pieces as the grid has, the names' counts and n_states.

    Raises
    ------
    SolverInputError
        Naming the first field that does not match.
    """
    if not isinstance(data, dict):
        raise SolverInputError(f"expected a JSON object, got {type(data).__name__}")
    if data.get("format") != FORMAT:
        raise SolverInputError(f"not a PWA model file (format {data.get('format')!r})")
    required = ("partition", "continuity", "bounds", "partitioned", "breakpoints", "coefficients", "reference",
                "input_names", "output_names", "n_states", "metrics", "provenance")
    missing = [key for key in required if key not in data]
    if missing:
        raise SolverInputError(f"{missing[0]}: missing")
    if data["partition"] not in PARTITIONS:
        raise SolverInputError(f"partition: expected one of {PARTITIONS}, got {data['partition']!r}")
    if data["continuity"] not in CONTINUITIES:
        raise SolverInputError(f"continuity: expected one of {CONTINUITIES}, got {data['continuity']!r}")
    if not _is_number_array(data["bounds"], 2) or np.shape(data["bounds"])[1:] != (2,):
        raise SolverInputError("bounds: expected an (n, 2) array of finite numbers")
    bounds = np.asarray(data["bounds"], dtype=float)
    n = len(bounds)
    if not np.all(bounds[:, 0] < bounds[:, 1]):
        raise SolverInputError("bounds: expected lo < hi in every dimension")
    partitioned = data["partitioned"]
    if (not isinstance(partitioned, list) or not all(isinstance(d, int) and 0 <= d < n for d in partitioned)
            or len(set(partitioned)) != len(partitioned)):
        raise SolverInputError(f"partitioned: expected distinct dimensions among 0..{n - 1}")
    breakpoints = data["breakpoints"]
    expected = len(partitioned)
    if not isinstance(breakpoints, list) or len(breakpoints) != expected:
        raise SolverInputError(f"breakpoints: expected {expected} arrays")
    for j, (b, d) in enumerate(zip(breakpoints, partitioned)):
        if not _is_number_array(b, 1) or len(b) < 2 or not np.all(np.diff(b) > 0):
            raise SolverInputError(f"breakpoints[{j}]: expected at least two strictly increasing finite values")
        if not np.allclose([b[0], b[-1]], bounds[d]):
            raise SolverInputError(f"breakpoints[{j}]: expected to run from {bounds[d, 0]:g} to {bounds[d, 1]:g}")
    if not _is_number_array(data["coefficients"], 3) or np.shape(data["coefficients"])[2] != n + 1:
        raise SolverInputError(f"coefficients: expected a (pieces, p, {n + 1}) array of finite numbers")
    cells = int(np.prod([len(b) - 1 for b in breakpoints]))
    per_cell = math.factorial(n) if data["partition"] == "simplicial" else 1
    if np.shape(data["coefficients"])[0] != cells * per_cell:
        raise SolverInputError(f"coefficients: expected {cells * per_cell} pieces for the grid, "
                               f"got {np.shape(data['coefficients'])[0]}")
    if not _is_number_array(data["reference"], 1) or len(data["reference"]) != n:
        raise SolverInputError(f"reference: expected {n} finite numbers")
    p = np.shape(data["coefficients"])[1]
    for key, count in (("input_names", n), ("output_names", p)):
        names = data[key]
        if not isinstance(names, list) or not all(isinstance(x, str) for x in names) or len(names) not in (0, count):
            raise SolverInputError(f"{key}: expected {count} names")
    n_states = data["n_states"]
    if n_states is not None and not (isinstance(n_states, int) and 0 < n_states <= n):
        raise SolverInputError(f"n_states: expected an integer in 1..{n} or null")
    if not isinstance(data["metrics"], dict) or not isinstance(data["provenance"], dict):
        raise SolverInputError("metrics, provenance: expected JSON objects")


def _permutation_rank_table(n: int) -> np.ndarray:
    """Lookup from a permutation's base-n code to its rank among the n! permutations."""
    table = np.full(n**n, -1, dtype=np.int64)
    weights = n ** np.arange(n)
    for rank, perm in enumerate(itertools.permutations(range(n))):
        table[int(np.dot(perm, weights))] = rank
    return table
