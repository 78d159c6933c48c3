"""Stability of every discrete piece: the paper's necessary condition (eq. 54) and the spectral radius."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import DiscretePWA

__all__ = ["PieceStability", "stability_report"]


@dataclass(frozen=True)
class PieceStability:
    """Stability figures of one discrete piece x(k+1) = A_i x(k) + ..."""

    piece: int
    """Piece index."""
    max_abs_diagonal: float
    """max_i |A_ii|; eq. 54 requires every |A_ii| < 1 (necessary for BIBO stability)."""
    spectral_radius: float
    """max |eigenvalue of A_i| (python-control's poles of the discrete system)."""

    @property
    def necessary_condition(self) -> bool:
        return self.max_abs_diagonal < 1.0

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0


def stability_report(discrete: DiscretePWA) -> list[PieceStability]:
    """Eq. 54 and the spectral radius for every piece of a discretized PWA model."""
    import control as ct

    report = []
    nx = discrete.A.shape[1]
    for i, A in enumerate(discrete.A):
        system = ct.ss(A, discrete.B[i], np.eye(nx), 0, dt=discrete.sample_time)
        radius = float(np.max(np.abs(ct.poles(system))))
        report.append(PieceStability(piece=i, max_abs_diagonal=float(np.max(np.abs(np.diag(A)))),
                                     spectral_radius=radius))
    return report
