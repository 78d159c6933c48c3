"""The scheduling problem's data: the transition grid, checks that name the field, the MILP settings' choices."""

import dataclasses

import numpy as np
import pytest

from solvers.errors import SolverInputError
from solvers.scheduling import (MILPSettings, TransitionGrid)


def test_grid_spans_max_time_geometrically():
    grid = TransitionGrid(0.02, 40, 40.0)
    h = grid.step_lengths
    assert h[0] == pytest.approx(0.02)
    assert np.allclose(h[1:] / h[:-1], grid.ratio)
    assert grid.times[-1] == pytest.approx(40.0, rel=1e-9)
    uniform = TransitionGrid(0.02, 20, 0.4)
    assert uniform.ratio == 1.0 and np.allclose(uniform.step_lengths, 0.02)


def test_grid_split_keeps_the_points_and_adds_parts():
    grid = TransitionGrid(0.02, 10, 4.0)
    fine = grid.split(6, 4, last=8)
    assert fine.steps == 8 - 1 + 4 and fine.sample_time == 0.02
    assert np.allclose(fine.times[:7], grid.times[:7]) and fine.times[-1] == pytest.approx(grid.times[8])
    assert np.allclose(np.diff(fine.times[6:11]), grid.step_lengths[6] / 4)
    with pytest.raises(SolverInputError, match="lengths"):
        TransitionGrid(0.02, 2, 1.0, (0.5, 0.4))


def _change(problem, **fields):
    return dataclasses.replace(problem, **fields)


@pytest.mark.hostile
def test_bad_data_names_the_field(mimo_paper_case):
    _, _, problem = mimo_paper_case
    first = problem.products[0]
    cases = [
        (dict(products=(dataclasses.replace(first, price=-1.0),) + problem.products[1:]), "products.A.price"),
        (dict(products=(dataclasses.replace(first, demand_rate=-5.0),) + problem.products[1:]),
         "products.A.demand_rate"),
        (dict(n_slots=2), "slots"),
        (dict(first_product="Z"), "first_product"),
        (dict(quality_margin=np.array([0.0, 1.0])), "quality_margin"),
        (dict(cycle_time=None, cycle_time_bounds=None), "cycle_time_bounds: needed"),
        (dict(cycle_time=None, cycle_time_bounds=(5.0, 5.0)), "cycle_time_bounds: expected 0 < min < max"),
        (dict(cycle_time=-1.0), "cycle_time"),
    ]
    for fields, text in cases:
        with pytest.raises(SolverInputError, match=text):
            _change(problem, **fields)


@pytest.mark.hostile
def test_bad_settings():
    for fields, text in ((dict(encoding="sos"), "encoding"), (dict(time_limit=0), "time_limit"),
                         (dict(mip_gap=1.5), "mip_gap"), (dict(workers=-1), "workers")):
        with pytest.raises(SolverInputError, match=text):
            MILPSettings(**fields).check()


def test_a_large_model_gets_big_m_and_two_processes_unless_the_settings_say_otherwise():
    """"auto" and 0 workers: the hull and one process while the hull's dynamics coefficients per step are at most
    LARGE_HULL_SIZE (the paper's cases: SISO 40 pieces x 1 x 2, MIMO 8 x 2 x 4; the four-state test plants), big-M
    and two processes above; given values are kept."""
    import os
    from types import SimpleNamespace

    from solvers.scheduling.problem import LARGE_HULL_SIZE

    def model(pieces, states, inputs):
        return SimpleNamespace(n_pieces=pieces, n_outputs=states, n_inputs=states + inputs)

    for small in (model(40, 1, 1), model(8, 2, 2), model(10, 4, 2), model(15, 4, 1)):
        assert (MILPSettings().for_model(small).encoding, MILPSettings().for_model(small).workers) == ("hull", 1)
    large = MILPSettings().for_model(model(36, 6, 2))
    assert (large.encoding, large.workers) == ("bigm", min(2, os.cpu_count() or 1)) and 36 * 6 * 8 > LARGE_HULL_SIZE
    given = MILPSettings(encoding="hull", workers=1).for_model(model(100, 6, 3))
    assert (given.encoding, given.workers) == ("hull", 1)


