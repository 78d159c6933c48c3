"""The quality outputs y = g(x) as affine pieces on their own partition: one piece around every product.

A grade is defined on a quality output (molecular weight, purity) that the plant computes from its
state.  What the plan needs of g is where a product's band lies in state space: near product p,
y ~= C_p x + d_p with C_p = dg/dx at the product's steady state, so that the band
|y - y_p| <= m_p is the pair of linear rows |C_p (x - x_p)| <= m_p (exact to first order inside a
band of a few per cent).  The pieces are the products' neighbourhoods (the nearest product's piece
applies, in range-scaled distance); the map is fitted on the plant with the dynamics and kept in
the model's file.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SolverInputError

__all__ = ["OutputMap"]


@dataclass
class OutputMap:
    """y ~= C_p x + d_p on the piece of product p (the products' steady states are the pieces' centres)."""

    names: tuple[str, ...]
    """The quality outputs y_j."""
    anchors: np.ndarray
    """Shape (P, n_x): the steady state x_p at the centre of each piece."""
    C: np.ndarray
    """Shape (P, n_y, n_x): dg/dx at every anchor."""
    d: np.ndarray
    """Shape (P, n_y): g(x_p) - C_p x_p."""
    scale: np.ndarray
    """Shape (n_x,): the states' ranges (the distance that locates a piece is range-scaled)."""

    def __post_init__(self):
        self.anchors, self.C, self.d, self.scale = (np.asarray(a, float) for a in (self.anchors, self.C, self.d,
                                                                                    self.scale))
        P, nx = self.anchors.shape
        ny = len(self.names)
        if self.C.shape != (P, ny, nx) or self.d.shape != (P, ny) or self.scale.shape != (nx,):
            raise SolverInputError(f"output_map: expected C ({P}, {ny}, {nx}), d ({P}, {ny}), scale ({nx},), got "
                                   f"{self.C.shape}, {self.d.shape}, {self.scale.shape}")
        if not all(np.all(np.isfinite(a)) for a in (self.anchors, self.C, self.d)) or np.any(self.scale <= 0):
            raise SolverInputError("output_map: expected finite pieces and positive scales")

    @classmethod
    def at_points(cls, names, g, anchors, scale, *, step: float = 1e-6) -> "OutputMap":
        """The map from central differences of `g` at every anchor z_p = (x_p, u_p): `g` maps rows of z to rows
        of outputs, and each state is moved by `step` times its range (`scale`, shape (n_x,)); the inputs stay."""
        anchors = np.atleast_2d(np.asarray(anchors, float))
        scale = np.asarray(scale, float)
        nx, n = len(scale), anchors.shape[1]
        h = step * scale
        stencil = np.zeros((2 * nx, n))
        stencil[:nx, :nx], stencil[nx:, :nx] = np.diag(h), -np.diag(h)
        shifted = np.repeat(anchors, 2 * nx, axis=0) + np.tile(stencil, (len(anchors), 1))
        values = np.asarray(g(shifted), float).reshape(len(anchors), 2, nx, -1)
        C = np.transpose((values[:, 0] - values[:, 1]) / (2 * h[None, :, None]), (0, 2, 1))
        centre = np.asarray(g(anchors), float).reshape(len(anchors), -1)
        d = centre - np.einsum("pij,pj->pi", C, anchors[:, :nx])
        return cls(tuple(names), anchors[:, :nx], C, d, scale)

    def piece(self, x) -> np.ndarray | int:
        """The piece (product) nearest to each state (range-scaled)."""
        x = np.asarray(x, float)
        distance = np.linalg.norm((x[..., None, :] - self.anchors) / self.scale, axis=-1)
        return np.argmin(distance, axis=-1)

    def evaluate(self, x) -> np.ndarray:
        """y ~= C_p x + d_p on each state's piece."""
        x = np.asarray(x, float)
        p = self.piece(x)
        return np.einsum("...ij,...j->...i", self.C[p], x) + self.d[p]

    def to_dict(self) -> dict:
        return {"names": list(self.names), "anchors": self.anchors.tolist(), "C": self.C.tolist(),
                "d": self.d.tolist(), "scale": self.scale.tolist()}

    @classmethod
    def from_dict(cls, data) -> "OutputMap":
        """The inverse of :meth:`to_dict`; `SolverInputError` naming the field that is wrong."""
        if not isinstance(data, dict):
            raise SolverInputError("output_map: expected a JSON object")
        missing = [k for k in ("names", "anchors", "C", "d", "scale") if k not in data]
        if missing:
            raise SolverInputError(f"output_map.{missing[0]}: missing")
        names = data["names"]
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise SolverInputError("output_map.names: expected a list of names")
        try:
            arrays = {k: np.asarray(data[k], float) for k in ("anchors", "C", "d", "scale")}
        except (TypeError, ValueError):
            raise SolverInputError("output_map: expected arrays of numbers") from None
        if arrays["anchors"].ndim != 2:
            raise SolverInputError("output_map.anchors: expected a (P, n_x) array")
        return cls(tuple(names), **arrays)
