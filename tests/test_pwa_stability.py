"""Stability per discrete piece: eq. 54's necessary condition and the spectral radius, against numpy's
eigenvalues on pieces written out."""

import numpy as np

from small_models import two_piece_tank
from solvers.pwa.model import DiscretePWA
from solvers.pwa.stability import stability_report


def test_the_figures_of_each_piece_are_its_matrix_s():
    """A stable piece (diagonal 0.5 but an eigenvalue 1.1: eq. 54 holds, stability fails) and a stable one."""
    A = np.array([[[0.5, 1.0], [0.6, 0.5]], [[0.9, 0.0], [0.0, -0.2]]])
    discrete = DiscretePWA(A=A, B=np.zeros((2, 2, 1)), C=np.zeros((2, 2)), sample_time=0.1, model=None)
    first, second = stability_report(discrete)
    assert first.max_abs_diagonal == 0.5 and first.necessary_condition
    assert first.spectral_radius == np.max(np.abs(np.linalg.eigvals(A[0]))) and not first.stable
    assert second.stable and second.spectral_radius == 0.9


def test_a_continuous_piece_with_a_pole_at_minus_one_is_e_to_the_minus_h():
    report = stability_report(two_piece_tank().discretize(0.1))
    np.testing.assert_allclose([r.spectral_radius for r in report], [np.exp(-0.1), np.exp(-0.2)], rtol=1e-12)
