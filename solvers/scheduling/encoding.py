"""The encodings the scheduling MILPs share: a slot's columns, the PWA pieces (hull or big-M), squares as PWL.

:class:`PiecewiseDynamics` writes x_k+1 = A_i x_k + B_i u_k + C_i on the piece i of (x_k, u_k) for every step of
a slot's grid (eqs. 19-23), in one of two encodings: ``"hull"`` (a binary lam and a copy xi of z per piece and
step; tight, many columns) or ``"bigm"`` (a binary per interval of every partitioned axis; compact, weaker LP).
:class:`SquarePWL` is the incremental PWL of v^2 the inventory term uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..pwa.model import PWAModel
from .linear import INF, LinearModel

__all__ = ["PiecewiseDynamics", "SlotVariables", "SquarePWL"]


@dataclass
class SlotVariables:
    """The columns of one slot: states and inputs on the grid, end binaries, transition time, priced inputs."""

    x: np.ndarray       # (K + 1, nx)
    u: np.ndarray       # (K, nu)
    y4: np.ndarray      # (K,) end at grid point k + 1
    y5: np.ndarray      # (nx, 2) which state left which side of the band last
    theta: int
    w: np.ndarray       # (K, nu) or empty
    selection: list = None  # per step: (lam, xi) for "hull", list of interval binaries for "bigm"
    y5_out: list = None  # per product, (rows, 2): which of its output rows left which side of its band last


@dataclass
class SquarePWL:
    """v^2 ~ start^2 + slopes @ delta for v = start + width sum(delta) = cols @ vals, delta in [0, 1]
    (incremental form; `order` binaries fill the segments in order, needed where v^2 is rewarded)."""

    cols: np.ndarray
    vals: np.ndarray
    start: float
    width: float
    delta: np.ndarray
    slopes: np.ndarray
    order: np.ndarray

    @classmethod
    def build(cls, lm: LinearModel, cols, vals, lo: float, hi: float, segments: int, *, ordered: bool = True):
        width = (hi - lo) / segments
        delta = lm.variables(segments, 0.0, 1.0)
        order = lm.binaries(segments - 1) if ordered else np.empty(0, int)
        for j in range(len(order)):
            lm.row([delta[j + 1], order[j]], [1.0, -1.0], -INF, 0.0, "inventory")
            lm.row([order[j], delta[j]], [1.0, -1.0], -INF, 0.0, "inventory")
        cols, vals = np.asarray(cols), np.asarray(vals, float)
        lm.row(np.append(cols, delta), np.append(vals, -width * np.ones(segments)), lo, lo, "inventory")
        points = lo + width * np.arange(segments + 1)
        return cls(cols=cols, vals=vals, start=lo, width=width, delta=delta, slopes=np.diff(points ** 2), order=order)

    def fill(self, values: np.ndarray) -> None:
        filled = np.clip((values[self.cols] @ self.vals - self.start) / self.width - np.arange(len(self.delta)), 0, 1)
        values[self.delta] = filled
        values[self.order] = (filled[1:] > 0).astype(float)



class PiecewiseDynamics:
    """The PWA dynamics of a slot on its grid, in the ``"hull"`` or ``"bigm"`` encoding.

    Parameters
    ----------
    model : PWAModel
        Rectangular PWA right-hand side.
    discrete : list
        The model discretized at every step length of the grid.
    z_lo, z_hi : ndarray
        The bounds of z = [x, u] (the model's domain within the problem's bounds).
    x_min, x_max : ndarray
        The problem's state bounds (the big-M rows' constants).
    encoding : str
        ``"hull"`` or ``"bigm"``.
    """

    def __init__(self, model: PWAModel, discrete: list, z_lo: np.ndarray, z_hi: np.ndarray, x_min: np.ndarray,
                 x_max: np.ndarray, encoding: str):
        self.model, self.discrete, self.encoding = model, discrete, encoding
        self.z_lo, self.z_hi, self.x_min, self.x_max = z_lo, z_hi, x_min, x_max
        self.piece_lo, self.piece_hi = self._piece_boxes()
        """[lo, hi] of every piece in every dimension of z, within the bounds (lo > hi: the piece is outside)."""

    def rows(self, lm: LinearModel, slot: SlotVariables) -> None:
        """The dynamics rows of `slot` on every grid step (its ``selection`` filled)."""
        if self.encoding == "hull":
            self._hull_rows(lm, slot)
        else:
            self._bigm_rows(lm, slot)

    def start(self, values: np.ndarray, slot: SlotVariables, x: np.ndarray, u: np.ndarray) -> None:
        """The selection columns of a start vector along the states `x` and inputs `u` of `slot`."""
        m = self.model
        for k, selection in enumerate(slot.selection):
            z = np.concatenate([x[k], u[k]])
            if self.encoding == "hull":
                lam, xi, pieces = selection
                values[lam] = 0.0
                values[xi] = 0.0
                j = int(np.searchsorted(pieces, m.locate(z)))
                values[lam[j]] = 1.0
                values[xi[j]] = z
            else:
                index = m.interval_indices(z)[0]
                for axis, binaries in enumerate(selection):
                    values[binaries] = 0.0
                    values[binaries[index[axis]]] = 1.0

    def _piece_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """[lo, hi] of every piece in every dimension of z, intersected with the problem's bounds."""
        m = self.model
        lo = np.tile(self.z_lo, (m.n_pieces, 1))
        hi = np.tile(self.z_hi, (m.n_pieces, 1))
        for piece, cell in enumerate(np.ndindex(*m.cells_shape)):
            for axis, d in enumerate(m.partitioned):
                lo[piece, d] = max(lo[piece, d], m.breakpoints[axis][cell[axis]])
                hi[piece, d] = min(hi[piece, d], m.breakpoints[axis][cell[axis] + 1])
        return lo, hi

    def _hull_rows(self, lm: LinearModel, slot: SlotVariables) -> None:
        """Convex hull (disaggregated) selection of one piece per grid step: lam, xi and the dynamics on xi."""
        nx = self.model.n_states
        lo, hi = self.piece_lo, self.piece_hi
        valid = np.all(lo <= hi, axis=1)
        pieces = np.flatnonzero(valid)
        n = self.model.n_inputs
        for k, disc in enumerate(self.discrete):
            lam = lm.binaries(len(pieces))
            xi = lm.variables((len(pieces), n), np.minimum(lo[pieces], 0.0), np.maximum(hi[pieces], 0.0))
            slot.selection.append((lam, xi, pieces))
            lm.row(lam, 1.0, 1.0, 1.0, "dynamics")
            z = np.concatenate([slot.x[k], slot.u[k]])
            J = len(pieces)
            # per piece j, in this order: lam_j lo_j <= xi_j,d (>= 0) and xi_j,d <= lam_j hi_j (<= 0)
            box_lo = np.tile([0.0, -INF], J)
            box_hi = np.tile([INF, 0.0], J)
            for d in range(n):
                lm.row(np.append(xi[:, d], z[d]), np.append(-np.ones(J), 1.0), 0.0, 0.0, "dynamics")
                cols = np.repeat(np.column_stack([xi[:, d], lam]), 2, axis=0)
                vals = np.column_stack([np.ones(2 * J), -np.column_stack([lo[pieces, d], hi[pieces, d]]).ravel()])
                lm.rows(cols, vals, box_lo, box_hi, "dynamics")
            blocks = np.column_stack([xi, lam])  # per piece j: xi_j (n columns), lam_j
            for i in range(nx):
                coefficients = np.column_stack([disc.A[pieces, i], disc.B[pieces, i], disc.C[pieces, i]])
                lm.row(np.append(slot.x[k + 1, i], blocks.ravel()), np.append(1.0, -coefficients.ravel()),
                       0.0, 0.0, "dynamics")

    def _bigm_rows(self, lm: LinearModel, slot: SlotVariables) -> None:
        """Interval binaries per partitioned axis and big-M rows of every piece's dynamics."""
        m = self.model
        nx = m.n_states
        n_part = len(m.partitioned)
        z_lo, z_hi = self.z_lo, self.z_hi
        for k, disc in enumerate(self.discrete):
            z = np.concatenate([slot.x[k], slot.u[k]])
            intervals = []
            for axis, d in enumerate(m.partitioned):
                bp = m.breakpoints[axis]
                b = lm.binaries(len(bp) - 1)
                intervals.append(b)
                lm.row(b, 1.0, 1.0, 1.0, "dynamics")
                lm.row(np.append(b, z[d]), np.append(-bp[:-1], 1.0), 0.0, INF, "dynamics")
                lm.row(np.append(b, z[d]), np.append(-bp[1:], 1.0), -INF, 0.0, "dynamics")
            slot.selection.append(intervals)
            for piece, cell in enumerate(np.ndindex(*m.cells_shape)):
                if np.any(self.piece_lo[piece] > self.piece_hi[piece]):
                    lm.row([intervals[a][cell[a]] for a in range(n_part)], 1.0, -INF, n_part - 1, "dynamics")
                    continue
                selectors = [intervals[a][cell[a]] for a in range(n_part)]
                for i in range(nx):
                    a = np.concatenate([disc.A[piece, i], disc.B[piece, i]])
                    c = disc.C[piece, i]
                    low = c + np.minimum(a * z_lo, a * z_hi).sum()
                    high = c + np.maximum(a * z_lo, a * z_hi).sum()
                    m_up = self.x_max[i] - low      # max of x' - a z - c
                    m_down = high - self.x_min[i]   # max of a z + c - x'
                    cols = np.concatenate([[slot.x[k + 1, i]], z, selectors])
                    lm.row(cols, np.concatenate([[1.0], -a, np.full(n_part, m_up)]), -INF, c + n_part * m_up,
                           "dynamics")
                    lm.row(cols, np.concatenate([[1.0], -a, np.full(n_part, -m_down)]), c - n_part * m_down, INF,
                           "dynamics")
