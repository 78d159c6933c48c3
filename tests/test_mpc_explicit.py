"""ExplicitMPC: one law per piece for every reference, all offline and cached, FastMPC's moves, honest fallbacks."""

import dataclasses

import numpy as np
import pytest

from orchestrator.pipeline.identification import default_cache_dir
from orchestrator.pipeline.controllers import EXPLICIT_SETTINGS
from plant_models import open_plant
from solvers.errors import SolverFailure
from solvers.mpc import ExplicitMPC, FastMPC, MPCSettings

from explicit_cases import controller_arguments
from reference_models import exact_input

#: The tight reference solve: PIQP from Python without the screening, at the tightest tolerance it reaches on
#: each case within 2000 iterations (MIMO: 1e-11 ends at the iteration limit for half the points).
TOLERANCE = {"siso_paper": 1e-11, "mimo_paper": 1e-10}


def _tight(scenario, arguments):
    return FastMPC(*arguments, MPCSettings(horizon=4, control_horizon=2, tolerance=TOLERANCE[scenario.name],
                                           max_iter=2000, backend="piqp", screen_state_bounds=False))


@pytest.fixture(scope="module", params=["siso_paper", "mimo_paper"])
def case(request):
    """(scenario, controller arguments, the explicit MPC of the run with every law prepared from the shared cache)."""
    scenario, arguments = controller_arguments(request.param)
    explicit = ExplicitMPC(*arguments, EXPLICIT_SETTINGS)
    explicit.prepare(cache_dir=default_cache_dir() / "explicit", workers=2)
    return scenario, arguments, explicit


def _random_point(rng, explicit):
    box = np.vstack([explicit.fast.x_bounds, explicit.fast.u_bounds])
    return box[:, 0] + rng.random(len(box)) * (box[:, 1] - box[:, 0])


def _random_reference(rng, explicit, rows):
    bounds = explicit.fast.x_bounds
    return bounds[:, 0] + rng.random((rows, len(bounds))) * (bounds[:, 1] - bounds[:, 0])


def test_every_law_is_offline_and_one_per_piece(case):
    _, arguments, explicit = case
    assert sorted(explicit.laws) == list(range(len(arguments[0].A)))
    assert all(law.n_regions >= 2 for law in explicit.laws.values())
    rng = np.random.default_rng(0)
    for _ in range(50):
        z = _random_point(rng, explicit)
        explicit.control(z[:explicit.fast.nx], z[explicit.fast.nx:], _random_reference(rng, explicit, 3))
    assert explicit.counts.law_solves_in_loop == 0


@pytest.mark.parametrize("rows", [0, 1, 3, 4, 7])
def test_moves_equal_an_exact_solve(case, rows):
    """At random (x, u_prev) across the domain and random targets (rows = 0: one row) or previews of `rows` rows,
    against the same QP solved exactly (quadprog)."""
    scenario, arguments, explicit = case
    exact = FastMPC(*arguments, MPCSettings(horizon=4, control_horizon=2, backend="piqp"))  # builds the QPs
    nx, scale = explicit.fast.nx, explicit.fast.u_scale
    rng = np.random.default_rng(rows)
    for _ in range(150):
        z = _random_point(rng, explicit)
        reference = _random_reference(rng, explicit, max(rows, 1))
        reference = reference[0] if rows == 0 else reference
        explicit.reset()
        u, info = explicit.control(z[:nx], z[nx:], reference)
        assert info.fallback is None
        u_exact = exact_input(exact, z[:nx], z[nx:], reference)
        assert np.all(np.abs(u - u_exact) <= 1e-6 * scale), (z, reference, u, u_exact)


def test_moves_along_a_closed_loop_transition_equal_fast_mpc_s(case):
    """On the FMU, both controllers from the same states along an explicit closed-loop transition, with bias: the
    moves, and the predictions over the horizon (the region's whole input sequence against the tight QP's)."""
    scenario, arguments, explicit = case
    spec, h = scenario.plant, scenario.control.sample_time
    tight = _tight(scenario, arguments)  # its bias estimate too (gain 1)
    start, target = spec.products[0], spec.products[-1]
    window = np.linspace(start.x, target.x, 12)[1:]
    explicit.reset()
    with open_plant(spec, x0=start.x, u0=start.u) as plant:
        x, u = start.x.copy(), start.u.copy()
        for step in range(30):
            reference = window[step:step + 4] if step < len(window) else target.x
            u_next, info = explicit.control(x, u, reference)
            u_tight, _ = tight.control(x, u, reference)
            assert np.all(np.abs(explicit.bias - tight.bias) <= 1e-6 * explicit.fast.x_scale)
            assert info.fallback is None
            assert np.all(np.abs(u_next - u_tight) <= 1e-6 * explicit.fast.u_scale), step
            predicted, reference_prediction = explicit.prediction(), tight.prediction()
            assert predicted.piece == reference_prediction.piece == info.piece
            assert np.all(np.abs(predicted.u - reference_prediction.u) <= 1e-6 * explicit.fast.u_scale), step
            assert np.all(np.abs(predicted.x - reference_prediction.x) <= 1e-6 * explicit.fast.x_scale), step
            u = u_next
            x = plant.step(u, h).copy()


@pytest.mark.hostile
def test_laws_are_cached_and_a_damaged_file_is_solved_again(tmp_path):
    _, arguments = controller_arguments("mimo_paper")
    settings = MPCSettings(horizon=2, control_horizon=1)
    first = ExplicitMPC(*arguments, settings)
    report = first.prepare([0, 1], cache_dir=tmp_path)
    assert report.solved == 2 and report.loaded == 0 and report.solve_s > 0
    second = ExplicitMPC(*arguments, settings)
    report = second.prepare([0, 1], cache_dir=tmp_path)
    assert report.solved == 0 and report.loaded == 2
    np.testing.assert_array_equal(second.laws[1].E, first.laws[1].E)
    assert second.laws[1].offline_time_s == first.laws[1].offline_time_s  # the time it took, kept with the law
    (tmp_path / f"explicit_{second.law_key(0)}.npz").write_bytes(b"not a law")
    other = ExplicitMPC(*arguments, MPCSettings(horizon=2, control_horizon=1, move_weight=(1e-2, 1e-2)))
    assert other.law_key(0) != second.law_key(0)  # the settings are part of the key
    third = ExplicitMPC(*arguments, settings)
    report = third.prepare([0, 1], cache_dir=tmp_path)
    assert report.solved == 1 and report.loaded == 1




def test_a_law_that_misses_part_of_its_box_is_solved_again(monkeypatch):
    """PPOPT can stop short with no gap the gap filling samples: a solution covering 99.925 % of the coverage
    check's points is solved again, and the complete one is kept (also when it came second)."""
    _, arguments = controller_arguments("mimo_paper")
    explicit = ExplicitMPC(*arguments, MPCSettings(horizon=2, control_horizon=1))
    problem = explicit.mpqp(0)
    complete = explicit._solve_all([(0, problem)], 1)[0]  # the real solve, as the retry loop gets it
    short = dataclasses.replace(complete, coverage=0.99925)
    calls = []

    def solve_all(problems, workers):
        calls.append(len(problems))
        return [short if len(calls) == 1 else complete for _ in problems]

    monkeypatch.setattr(explicit, "_solve_all", solve_all)
    law = explicit._solve_laws([(0, problem)], 1)[0]
    assert calls == [1, 1] and law.coverage == complete.coverage == 1.0


def test_a_law_missing_from_prepare_is_solved_in_the_loop_and_counted():
    scenario, arguments = controller_arguments("mimo_paper")
    explicit = ExplicitMPC(*arguments, MPCSettings(horizon=2, control_horizon=1))
    product = scenario.plant.products[0]
    u, info = explicit.control(product.x, product.u, product.x)
    assert explicit.counts.law_solves_in_loop == 1 and info.piece in explicit.laws
    explicit.control(product.x, u, product.x)
    assert explicit.counts.law_solves_in_loop == 1


@pytest.mark.hostile
def test_a_parameter_outside_every_region_gets_the_nearest_region_clipped_and_counted(case):
    """A bias far beyond its box (a plant far from the model's prediction): flagged, counted, inside the bounds."""
    scenario, _, explicit = case
    product = scenario.plant.products[0]
    fast = explicit.fast
    explicit.reset()
    explicit.control(product.x, product.u, product.x)
    jumped = np.clip(product.x + 0.5 * fast.x_scale, fast.x_bounds[:, 0], fast.x_bounds[:, 1])
    u, info = explicit.control(jumped, product.u, product.x)
    assert info.fallback == "nearest region" and info.status == "outside every region"
    assert explicit.counts.fallbacks >= 1
    assert np.all(u >= fast.u_bounds[:, 0]) and np.all(u <= fast.u_bounds[:, 1])
    assert np.all(np.abs(u - product.u) <= fast.du_max + 1e-12)


def _stop_ppopt(monkeypatch):
    """PPOPT's geometric algorithm stopping on a singular KKT system (as it does at N = 16 on MIMO piece 7)."""
    import ppopt.mp_solvers.solve_mpqp as ppopt_solve

    def singular(*_args, **_kwargs):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(ppopt_solve, "solve_mpqp", singular)


def test_a_law_ppopt_left_incomplete_is_completed_from_sampled_active_sets(monkeypatch):
    _, arguments = controller_arguments("mimo_paper")
    settings = MPCSettings(horizon=2, control_horizon=1)
    complete = ExplicitMPC(*arguments, settings)
    complete.prepare([3])
    _stop_ppopt(monkeypatch)
    rebuilt = ExplicitMPC(*arguments, settings)
    rebuilt.prepare([3])
    assert rebuilt.laws[3].coverage >= 0.99 and complete.laws[3].coverage >= 0.99
    rng = np.random.default_rng(5)
    for _ in range(200):  # the same moves wherever both laws hold the point
        theta = complete.laws[3].box[:, 0] + rng.random(len(complete.laws[3].box)) * np.ptp(complete.laws[3].box,
                                                                                            axis=1)
        (r1, v1), (r2, v2) = complete.laws[3].locate(theta), rebuilt.laws[3].locate(theta)
        if max(v1, v2) <= 1e-7:
            np.testing.assert_allclose(complete.laws[3].gains[r1] @ theta + complete.laws[3].offsets[r1],
                                       rebuilt.laws[3].gains[r2] @ theta + rebuilt.laws[3].offsets[r2],
                                       rtol=0, atol=1e-6 * complete.fast.u_scale.max())


def test_a_law_ppopt_stopped_short_is_solved_again(monkeypatch):
    """A solve whose gap filling had to add regions (PPOPT stopped short) is repeated; the better law is kept."""
    import solvers.mpc.explicit as explicit_module

    real, calls = explicit_module._solve_mpqp, []

    def stopped_short_once(piece, *args):
        calls.append(piece)
        return dataclasses.replace(real(piece, *args), added=5 if len(calls) == 1 else 0)

    monkeypatch.setattr(explicit_module, "_solve_mpqp", stopped_short_once)
    _, arguments = controller_arguments("mimo_paper")
    explicit = ExplicitMPC(*arguments, MPCSettings(horizon=2, control_horizon=1))
    explicit.prepare([3, 4])
    assert calls == [3, 4, 3] and sorted(explicit.laws) == [3, 4]


@pytest.mark.hostile
def test_an_mpqp_that_cannot_be_solved_names_the_piece(monkeypatch):
    import ppopt.utils.mpqp_utils as ppopt_utils

    _stop_ppopt(monkeypatch)
    monkeypatch.setattr(ppopt_utils, "gen_cr_from_active_set", lambda *_args, **_kwargs: None)
    _, arguments = controller_arguments("mimo_paper")
    with pytest.raises(SolverFailure, match=r"piece 3 .*Singular matrix.*shorter control horizon"):
        ExplicitMPC(*arguments, MPCSettings(horizon=2, control_horizon=1)).prepare([3])


@pytest.mark.hostile
@pytest.mark.parametrize("field, value, message", [
    ("algorithm", "simplex", "algorithm: expected one of geometric"),
    ("bias_bound", 0.0, "bias_bound: expected a positive"),
])
def test_bad_settings_name_the_field(field, value, message):
    from solvers.errors import SolverInputError

    _, arguments = controller_arguments("mimo_paper")
    with pytest.raises(SolverInputError, match=message):
        ExplicitMPC(*arguments, EXPLICIT_SETTINGS, **{field: value})


@pytest.mark.hostile
def test_a_law_with_too_many_parameters_is_refused_before_any_work():
    """Four states and two inputs (the Van de Vusse plant): 14 parameters, refused in one line naming the
    dimensions and the remedy."""
    from solvers.errors import SolverInputError
    from solvers.pwa import PWAModel

    coefficients = np.zeros((1, 4, 7))
    coefficients[0, :, :4] = -np.eye(4)
    coefficients[0, :, 4:6] = 1.0
    model = PWAModel(bounds=np.array([[0.0, 1.0]] * 6), partitioned=(0,), breakpoints=(np.array([0.0, 1.0]),),
                     coefficients=coefficients, n_states=4).discretize(0.01)
    with pytest.raises(SolverInputError, match=r"4 states and 2 inputs has 14 parameters .* use the fast controller"):
        ExplicitMPC(model, np.array([[0.0, 1.0]] * 4), np.array([[0.0, 1.0]] * 2), np.ones(2),
                    MPCSettings(horizon=5, control_horizon=2))
