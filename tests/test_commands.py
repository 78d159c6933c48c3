"""The application functions behind the commands, called as the command line calls them: steady-states on a
built-in plant (its products checked, a new point solved and printed as a products table) and its refusals."""

import pytest

from orchestrator.app import commands
from orchestrator.errors import UserError
from plant_models import builtin_spec

from reference_models import siso_rhs


def test_steady_states_checks_the_products_and_solves_a_new_point(capsys):
    assert commands.steady_states(spec="siso_cstr", at=[], write=False) == 0
    out = capsys.readouterr().out
    products = builtin_spec("siso_cstr").products
    assert all(f"product {p.name}: the plant rests at an offset of C_R" in out for p in products)
    assert commands.steady_states(spec="siso_cstr", at=["X:Q=3000"], write=False) == 0
    table = capsys.readouterr().out
    assert '[[products]]\nname = "X"' in table and "u = { Q = 3000.0 }" in table
    value = float(table.split("x = { C_R = ")[1].split()[0])
    assert abs(siso_rhs([value], [3000.0])[0]) < 1e-12  # the printed state is at rest under Q = 3000


@pytest.mark.parametrize("at, write, message", [
    (["X"], False, r"--at 'X': expected NAME:INPUT=VALUE"),
    (["X:F=1"], False, r"--at 'X:F=1': 'F' is not an input or output of plant siso_cstr"),
    (["X:Q=3000"], True, "--write: siso_cstr is a built-in plant; copy its spec to write products"),
])
def test_bad_steady_states_requests_are_one_line(at, write, message):
    with pytest.raises(UserError, match=message):
        commands.steady_states(spec="siso_cstr", at=at, write=write)
