"""The linear model the MILPs are written on: rows in bulk equal rows one by one."""

import numpy as np


def test_linear_model_rows_in_bulk_equal_rows_one_by_one():
    from solvers.scheduling.linear import INF, LinearModel

    rng = np.random.default_rng(5)
    cols, vals = rng.integers(0, 6, size=(4, 3)), rng.normal(size=(4, 3))
    lo, hi = np.array([0.0, -INF, 1.0, -2.0]), np.array([INF, 0.0, 1.0, 3.0])
    one, bulk = LinearModel(), LinearModel()
    for model in (one, bulk):
        model.variables(6)
    for r in range(4):
        one.row(cols[r], vals[r], lo[r], hi[r], "g")
    bulk.rows(cols, vals, lo, hi, "g")
    assert (one.matrix() != bulk.matrix()).nnz == 0
    assert (one.row_lo, one.row_hi, one.row_group) == (bulk.row_lo, bulk.row_hi, bulk.row_group)


