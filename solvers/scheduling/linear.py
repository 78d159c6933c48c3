"""A small column/row store for building a MILP once as arrays and handing it to HiGHS.

Rows carry a constraint-group label (the paper's equation groups) so that an infeasible model
can be diagnosed by relaxing one group at a time.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["LinearModel"]

INF = np.inf


class LinearModel:
    """Columns with bounds and integrality, rows in triplet form, a linear objective."""

    def __init__(self):
        self._lb: list[np.ndarray] = []
        self._ub: list[np.ndarray] = []
        self._integer: list[np.ndarray] = []
        self.n_cols = 0
        self._rows: list[int] = []
        self._cols: list[int] = []
        self._vals: list[float] = []
        self.row_lo: list[float] = []
        self.row_hi: list[float] = []
        self.row_group: list[str] = []
        self.cost = None

    def variables(self, shape, lb=0.0, ub=INF, integer=False) -> np.ndarray:
        """Allocate columns of the given shape; returns their indices in that shape."""
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        size = int(np.prod(shape)) if shape else 1
        index = np.arange(self.n_cols, self.n_cols + size).reshape(shape)
        self.n_cols += size
        self._lb.append(np.broadcast_to(np.asarray(lb, float), shape).ravel().copy())
        self._ub.append(np.broadcast_to(np.asarray(ub, float), shape).ravel().copy())
        self._integer.append(np.full(size, bool(integer)))
        return index

    def binaries(self, shape) -> np.ndarray:
        return self.variables(shape, 0.0, 1.0, integer=True)

    def row(self, cols, vals, lo=-INF, hi=INF, group="") -> int:
        """Add lo <= sum vals * x[cols] <= hi; returns the row index."""
        index = len(self.row_lo)
        cols = np.asarray(cols, dtype=np.int64).ravel()
        vals = np.broadcast_to(np.asarray(vals, float), cols.shape).ravel()
        self._rows.extend([index] * cols.size)
        self._cols.extend(cols.tolist())
        self._vals.extend(vals.tolist())
        self.row_lo.append(float(lo))
        self.row_hi.append(float(hi))
        self.row_group.append(group)
        return index

    def rows(self, cols, vals, lo=-INF, hi=INF, group="") -> None:
        """Add many rows of equal length at once: lo[r] <= sum vals[r] * x[cols[r]] <= hi[r].

        `cols` has shape (m, k); `vals`, `lo` and `hi` broadcast to (m, k), (m,) and (m,).
        """
        cols = np.asarray(cols, dtype=np.int64)
        m, k = cols.shape
        start = len(self.row_lo)
        self._rows.extend(np.repeat(np.arange(start, start + m), k).tolist())
        self._cols.extend(cols.ravel().tolist())
        self._vals.extend(np.broadcast_to(np.asarray(vals, float), (m, k)).ravel().tolist())
        self.row_lo.extend(np.broadcast_to(np.asarray(lo, float), (m,)).tolist())
        self.row_hi.extend(np.broadcast_to(np.asarray(hi, float), (m,)).tolist())
        self.row_group.extend([group] * m)

    def fix(self, cols, value) -> None:
        """Fix columns to a value (through their bounds)."""
        lb, ub = self.bounds()
        lb[np.asarray(cols).ravel()] = value
        ub[np.asarray(cols).ravel()] = value
        self._lb, self._ub = [lb], [ub]

    def tighten(self, cols, lb, ub) -> None:
        """Intersect the bounds of columns with [lb, ub] (arrays shaped like cols)."""
        lower, upper = self.bounds()
        cols = np.asarray(cols).ravel()
        lower[cols] = np.maximum(lower[cols], np.asarray(lb, float).ravel())
        upper[cols] = np.minimum(upper[cols], np.asarray(ub, float).ravel())
        self._lb, self._ub = [lower], [upper]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self._lb), np.concatenate(self._ub)

    @property
    def integrality(self) -> np.ndarray:
        return np.concatenate(self._integer)

    @property
    def n_rows(self) -> int:
        return len(self.row_lo)

    def matrix(self) -> sp.csc_matrix:
        """The constraint matrix (duplicates summed)."""
        return sp.csc_matrix((self._vals, (self._rows, self._cols)), shape=(self.n_rows, self.n_cols))

    def size(self) -> dict:
        integrality = self.integrality
        return {"variables": self.n_cols, "binaries": int(integrality.sum()), "constraints": self.n_rows,
                "nonzeros": int(self.matrix().nnz)}
