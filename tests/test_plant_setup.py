"""Setting a plant up: a steady state found on the FMU against the SISO balance solved independently (SciPy's
brentq on eq. 55), its Jacobian against the analytic one, and the products' offsets."""

import numpy as np
import pytest
from scipy.optimize import brentq

from orchestrator.pipeline.plant_setup import find_steady_state, product_offsets, state_jacobian
from plant_models import builtin_spec, open_plant

from reference_models import siso_rhs


def test_the_siso_steady_state_and_its_jacobian_are_eq_55_s():
    spec = builtin_spec("siso_cstr")
    u = np.array([spec.product("C").u[0] * 1.1])
    exact = brentq(lambda c: siso_rhs([c], u)[0], 1e-6, 1.0, xtol=1e-14)
    with open_plant(spec) as plant:
        found = find_steady_state(plant, "C+10%", u)
        jacobian = state_jacobian(plant, found.x, u, spec.x_max - spec.x_min)
    assert found.x[0] == pytest.approx(exact, rel=1e-8) and found.stable
    assert abs(found.residual[0]) < 1e-8
    np.testing.assert_allclose(jacobian, [[-u[0] / 5000.0 - 3 * 2.0 * exact ** 2]], rtol=1e-5)


def test_every_product_of_a_built_in_plant_is_its_own_steady_state():
    spec = builtin_spec("siso_cstr")
    with open_plant(spec) as plant:
        rows = product_offsets(plant)
    assert [row.product for row in rows] == [p.name for p in spec.products]
    assert all(row.steady and not row.unsolved for row in rows), rows
