"""A fixed-lag Rauch-Tung-Striebel smoother over the steps the Kalman filter keeps.

When a late sample arrives, :class:`~.kalman.PiecewiseKalman` filters again from the step it was
taken, so its estimates of that step and later ones use it; those before it do not.  The smoother
revises them too, back to the filter's lag (the longest dead time plus its instrument's period):

    x_t|k = x_t|t + G_t (x_t+1|k - x_t+1|t),   G_t = P_t|t A_t' P_t+1|t^-1,

on the filter's own designed covariances, P_t|t = (I - K_t H_t) P_phi and P_t+1|t = A_t P_t|t A_t'
+ Q (A_t the piece used over step t); each G_t is designed once per design, phase, piece and gain,
and kept.  With every sample at its own time it is the textbook smoother with its own covariance
recursion (to 1e-9, ``tests/test_estimation_smoother.py``).
"""

from __future__ import annotations

import numpy as np

from .kalman import KeptSteps, PiecewiseKalman

__all__ = ["FixedLagSmoother"]


class FixedLagSmoother:
    """The smoother of the module docstring over `kf`'s kept steps.

    Parameters
    ----------
    kf : PiecewiseKalman
    """

    def __init__(self, kf: PiecewiseKalman):
        self.kf = kf
        self._gains: dict = {}

    def smoothed(self, first: int) -> np.ndarray:
        """[x_hat; d_hat] of the steps `first`..k given every sample in hand now, shape (k - first + 1, n_a).

        Raises
        ------
        SolverInputError
            When `first` is not one of the steps the filter keeps.
        """
        kept = self.kf.kept(first)
        out = kept.posteriors  # x_t|t, overwritten backwards by x_t|k
        for i in range(len(out) - 2, -1, -1):
            out[i] += self._gain(kept, i) @ (out[i + 1] - kept.priors[i + 1])
        return out

    def _gain(self, kept: KeptSteps, i: int) -> np.ndarray:
        """G_t of the kept step i."""
        kf = self.kf
        K, used, g = kept.corrections[i]
        piece, phase = int(kept.pieces[i]), int(kept.steps[i]) % kf.period
        key = (g, phase, piece, 0 if K is None else id(K))  # the gains live in the filter's cache: ids stay theirs
        G = self._gains.get(key)
        if G is None:
            n_a = kf.n_a
            P = kf.prior[g, phase]
            if K is not None:
                P = (np.eye(n_a) - K @ kf.H[g % kf.n_modes][used]) @ P
            A = kf.transition[piece, :, :n_a]
            G = self._gains[key] = np.linalg.solve(A @ P @ A.T + kf.Q, A @ P).T
        return G
