"""Plant specs: the built-in ones load with the paper's data; malformed ones name the field."""

from pathlib import Path

import numpy as np
import pytest

from plant_models import SpecError, builtin_plants, builtin_spec, load_spec

SISO = Path(__file__).resolve().parent.parent / "plant_models" / "siso_cstr" / "plant.toml"


def test_builtin_plants():
    assert builtin_plants() == ["mimo_cstr", "siso_cstr"]


def test_siso_spec_has_table_2(siso_spec):
    assert [p.name for p in siso_spec.products] == list("ABCDE")
    assert siso_spec.product("C").x.tolist() == [0.3032] and siso_spec.product("C").u.tolist() == [400.0]
    assert siso_spec.du_max.tolist() == [200.0]
    assert siso_spec.disturbances[0].state == "C_R"
    assert siso_spec.outputs == ()  # no quality output: the grades are on the state


def test_mimo_spec_has_table_4(mimo_spec):
    assert mimo_spec.state_names == ["C_b", "T_l"] and mimo_spec.input_names == ["F_l", "F_c"]
    np.testing.assert_array_equal(mimo_spec.product("B").x, [1.3, 310.0])
    np.testing.assert_array_equal(mimo_spec.product("B").u, [1266.0, 264.0])
    assert np.all(np.isinf(mimo_spec.du_max))
    assert mimo_spec.parameters == {"k": 25.4}


def _write(tmp_path, text):
    path = tmp_path / "plant.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace("max_move = 200.0", "max_mvoe = 200.0"),
     "inputs[0].max_mvoe: unknown field (did you mean 'max_move'?)"),
    (lambda s: s.replace("max = 3000.0", 'max = "lots"'), "inputs[0].max: expected a number, got a string 'lots'"),
    (lambda s: s.replace("min = 0.0            # problem (57): 0 <= u", "min = 5000.0  #"),
     "inputs[0]: min must be below max, got min = 5000, max = 3000"),
    (lambda s: s.replace('state = "C_R"', 'state = "C_Q"'), "disturbances[0].state: 'C_Q' is not a state"),
    (lambda s: s.replace("x = { C_R = 0.0967 }", "x = { C_Q = 0.0967 }"),
     "products[0].x: expected values for exactly C_R, got C_Q"),
    (lambda s: s.replace('fmu = "siso_cstr"', ""), "plant.fmu: missing required field"),
    (lambda s: s + "\n[extra]\n", "extra: unknown field"),
    (lambda s: s.replace("max_move = 200.0", "max_move = -1.0"), "inputs[0].max_move: expected a number > 0"),
    (lambda s: s.replace("[plant]", "[plant"), "invalid TOML"),
])
@pytest.mark.hostile
def test_bad_specs_name_the_field(tmp_path, edit, message):
    path = _write(tmp_path, edit(SISO.read_text()))
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert str(path) in str(info.value) and message in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.hostile
def test_missing_spec_file(tmp_path):
    with pytest.raises(SpecError, match="file not found"):
        load_spec(tmp_path / "nope.toml")


@pytest.mark.hostile
def test_unknown_builtin():
    with pytest.raises(SpecError, match="unknown plant 'pfr'"):
        builtin_spec("pfr")


def test_fmu_path_is_relative_to_the_spec(tmp_path):
    path = _write(tmp_path, SISO.read_text().replace('fmu = "siso_cstr"', 'fmu = "models/x.fmu"'))
    spec = load_spec(path)
    assert not spec.is_builtin() and spec.fmu_file() == tmp_path.resolve() / "models" / "x.fmu"


def test_units_of_states_inputs_and_derivatives():
    from plant_models.spec import builtin_spec

    units = builtin_spec("mimo_cstr").units()
    assert units["C_b"] == "mol/L" and units["F_l"] == "m3/h" and units["der(T_l)"] == "K/h"
