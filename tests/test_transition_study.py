"""The paper's transitions under the inner controllers on the FMU (Table 9's measurements)."""

import numpy as np

from studies.transition_study import TRANSITIONS, closed_loop_transition, discrete_setup
from solvers.mpc import FastMPC, MPCSettings


def test_mimo_transition_run_settles_and_records_its_steps():
    scenario, discrete, bounds = discrete_setup("mimo_paper")
    start, target = (scenario.plant.product(n) for n in TRANSITIONS["mimo_paper"][0])
    controller = FastMPC(discrete, *bounds, MPCSettings(horizon=20))
    controller.prepare()
    run = closed_loop_transition(scenario, controller, start, target, steps=40, naive=True)
    assert run.x.shape == (41, 2) and run.u.shape == (40, 2) and run.time_h[-1] == 40 * scenario.control.sample_time
    np.testing.assert_allclose(run.x[0], start.x)
    assert 0 < run.settle_steps < 20
    band = np.maximum(0.01 * np.abs(target.x), 1e-3)
    assert np.all(np.abs(run.x[run.settle_steps + 1:] - target.x) <= band)
    assert np.all(run.step_times > 0) and np.all(run.solve_times > 0) and np.all(run.solve_times <= run.step_times)
    assert len(run.naive_times) == 40 and np.all(run.naive_rebuild_times >= run.naive_times)
    assert run.transition_time_s == np.sum(run.step_times[:run.settle_steps])
    assert np.all(run.u >= bounds[1][:, 0] - 1e-9) and np.all(run.u <= bounds[1][:, 1] + 1e-9)


def test_explicit_transitions_past_the_pwa_domain_match_fast_mpc():
    """Table 9's explicit runs use the spec's input bounds (MIMO F_l up to 2500 L/h, past the PWA domain's 2000):
    the boundary pieces' laws cover them, as FastMPC extrapolates the boundary piece; no fallback, same moves.
    Laws are solved for the pieces FastMPC's runs visit (4 of 8); none is missing in the explicit runs."""
    from orchestrator.pipeline.identification import default_cache_dir
    from solvers.mpc import ExplicitMPC

    scenario, discrete, bounds = discrete_setup("mimo_paper")
    tight = FastMPC(discrete, *bounds, MPCSettings(horizon=4, control_horizon=2, tolerance=1e-10, max_iter=2000,
                                                   backend="piqp", screen_state_bounds=False))
    pairs = [tuple(scenario.plant.product(n) for n in pair) for pair in TRANSITIONS["mimo_paper"]]
    visited = set()
    for start, target in pairs:
        tight.reset()
        run = closed_loop_transition(scenario, tight, start, target, steps=30)
        visited |= {discrete.model.locate_point(np.concatenate([x, u]))[0]
                    for x, u in zip(run.x[:-1], [start.u, *run.u[:-1]])}
    explicit = ExplicitMPC(discrete, *bounds, MPCSettings(horizon=4, control_horizon=2))
    explicit.prepare(sorted(visited), cache_dir=default_cache_dir() / "explicit", workers=2)
    largest_flow = 0.0
    for start, target in pairs:
        explicit.reset()
        run = closed_loop_transition(scenario, explicit, start, target, steps=30)
        tight.reset()
        for x, u_prev, u in zip(run.x[:-1], [start.u, *run.u[:-1]], run.u):
            expected, _ = tight.control(x, u_prev, target.x)
            assert np.all(np.abs(u - expected) <= 1e-6 * explicit.fast.u_scale)
        assert run.settle_steps < 20
        largest_flow = max(largest_flow, float(np.max(run.u[:, 0])))
    assert explicit.counts.fallbacks == 0 and explicit.counts.law_solves_in_loop == 0
    assert largest_flow > discrete.model.bounds[2, 1]  # the runs did leave the PWA domain
