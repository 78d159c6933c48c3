"""PWAModel: zero-order-hold discretization, stability per piece, persistence."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from reference_models import mimo_rhs
from solvers.pwa import PWAModel, identify, stability_report


@pytest.fixture(scope="module")
def mimo_model():
    bounds = [[0.5, 2.5], [280.0, 350.0], [0.0, 2500.0], [0.0, 1000.0]]
    f = lambda z: mimo_rhs(z[:, :2].T, z[:, 2:].T).T
    return identify(f, bounds, 3, partitioned=[0], continuity="reference", n_states=2,
                    input_names=("C_b", "T_l", "F_l", "F_c"), output_names=("C_b", "T_l"), validation_points=2000)


def test_zero_order_hold_matches_integrating_the_affine_piece(mimo_model):
    h = 0.02
    discrete = mimo_model.discretize(h)
    x0, u = np.array([1.3, 310.0]), np.array([1266.0, 264.0])
    piece = discrete.locate(x0, u)
    W = mimo_model.coefficients[piece]
    rhs = lambda t, x: W[:, :2] @ x + W[:, 2:4] @ u + W[:, 4]
    reference = solve_ivp(rhs, (0, h), x0, method="Radau", rtol=1e-12, atol=1e-12).y[:, -1]
    np.testing.assert_allclose(discrete.step(x0, u), reference, rtol=1e-9)


def test_batched_discretization_equals_one_piece_at_a_time_and_is_kept_per_step(mimo_model):
    from scipy.linalg import expm

    for h in (0.02, 1.7):
        discrete = mimo_model.discretize(h)
        assert mimo_model.discretize(h) is discrete  # kept: the MILPs ask for the same steps again
        for piece, W in enumerate(mimo_model.coefficients):
            augmented = np.zeros((5, 5))
            augmented[:2] = W
            Phi = expm(augmented * h)
            np.testing.assert_allclose(discrete.A[piece], Phi[:2, :2], rtol=1e-13, atol=0)
            np.testing.assert_allclose(discrete.B[piece], Phi[:2, 2:4], rtol=1e-13, atol=1e-300)
            np.testing.assert_allclose(discrete.C[piece], Phi[:2, 4], rtol=1e-13, atol=0)
    assert mimo_model.discretize(0.02) is not mimo_model.discretize(1.7)


def test_forward_euler_would_be_unstable_but_zoh_is_not():
    """cases.md section 3: near SS1 the 35 s time constant is shorter than the 72 s step."""
    h = 0.02
    bounds = [[0.8, 1.2], [285.0, 295.0], [1750.0, 1900.0], [700.0, 850.0]]
    f = lambda z: mimo_rhs(z[:, :2].T, z[:, 2:].T).T
    model = identify(f, bounds, 2, partitioned=[0], n_states=2, validation_points=500)
    discrete = model.discretize(h)
    for piece, W in enumerate(model.coefficients):
        euler = np.eye(2) + h * W[:, :2]
        assert np.max(np.abs(np.linalg.eigvals(euler))) > 1
        assert np.max(np.abs(np.linalg.eigvals(discrete.A[piece]))) < 1


def test_stability_report(mimo_model):
    report = stability_report(mimo_model.discretize(0.02))
    assert len(report) == 3
    for item, A in zip(report, mimo_model.discretize(0.02).A):
        assert item.spectral_radius == pytest.approx(np.max(np.abs(np.linalg.eigvals(A))), rel=1e-9)
        assert item.max_abs_diagonal == pytest.approx(np.max(np.abs(np.diag(A))))
        assert item.stable and item.necessary_condition


def test_save_and_load_round_trip(tmp_path, mimo_model):
    mimo_model.provenance["fmu_sha256"] = "abc"
    path = tmp_path / "model.json"
    mimo_model.save(path)
    loaded = PWAModel.load(path)
    np.testing.assert_array_equal(loaded.coefficients, mimo_model.coefficients)
    assert loaded.provenance["fmu_sha256"] == "abc" and loaded.metrics == mimo_model.metrics
    points = np.array([[1.0, 290.0, 1800.0, 700.0], [2.2, 340.0, 600.0, 100.0]])
    np.testing.assert_array_equal(loaded.evaluate(points), mimo_model.evaluate(points))
    assert not list(tmp_path.glob(".*partial"))


def test_points_outside_the_domain_are_clamped_to_boundary_cells(mimo_model):
    inside = np.array([[2.49, 300.0, 100.0, 100.0]])
    outside = np.array([[9.0, 300.0, 100.0, 100.0]])
    assert mimo_model.locate(outside) == mimo_model.locate(inside)
    assert not mimo_model.contains(outside)[0] and mimo_model.contains(inside)[0]


def test_discretize_needs_a_state_space_model():
    model = identify(lambda z: z[:, 0] ** 2, [[0.0, 1.0]], 2)
    with pytest.raises(ValueError, match="n_states"):
        model.discretize(0.02)


@pytest.mark.parametrize("edit, field", [
    (lambda d: d.update(breakpoints=[b[::-1] for b in d["breakpoints"]]), "breakpoints[0]"),
    (lambda d: d.update(coefficients=[[[float("nan")] * 3]] * 2), "coefficients"),
    (lambda d: d.update(bounds=[[1.0, 0.0], [0.0, 1.0]]), "bounds"),
    (lambda d: d.pop("provenance"), "provenance"),
    (lambda d: d.update(output_names=["a", "b"]), "output_names"),
    (lambda d: d.update(partition="hexagonal"), "partition"),
])
@pytest.mark.hostile
def test_a_model_file_is_checked_against_its_schema(edit, field):
    """Every field of a model file is checked on read; the error names the field."""
    from solvers.errors import SolverInputError
    from solvers.pwa import PWAModel

    model = PWAModel(bounds=np.array([[0.0, 1.0], [0.0, 2.0]]), partitioned=(0,),
                     breakpoints=(np.array([0.0, 0.5, 1.0]),),
                     coefficients=np.zeros((2, 1, 3)), n_states=1, input_names=("x", "u"), output_names=("der(x)",))
    data = model.to_dict()
    assert PWAModel.from_dict(data).n_pieces == 2
    edit(data)
    with pytest.raises(SolverInputError, match=field.replace("[", r"\[").replace("]", r"\]")):
        PWAModel.from_dict(data)
