"""Grades on a quality output, as a plant engineer specifies them: a free-radical polymerization CSTR whose four states
span five orders of magnitude (D0 about 5e-4, D1 about 80), graded by the number-average molecular weight
MW = D1 / D0 that the FMU computes (15, 25, 35 and 45 kg/mol, each +-3 %), walked from the FMU to a closed loop with
its products given by their output targets only and no cells; judged from the recording on the FMU's own output."""

import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import fsolve

from plant_models import load_spec
from reference_models import polymer_rhs
from viz.inspect import estimation_summary, read_recording, realized_from_recording

DATA = Path(__file__).resolve().parent / "data"
GRADES = {"MW15": 15000.0, "MW25": 25000.0, "MW35": 35000.0, "MW45": 45000.0}
#: The bounds a user gives after new-plant (those it marks 'assumed' hold the start, not every grade).
BOUNDS = (("C_m", 4.0, 7.0), ("C_I", 0.0, 0.6), ("D0", 0.0, 0.008), ("D1", 10.0, 100.0), ("F_I", 0.002, 0.08),
          ("MW", 10000.0, 60000.0))

SCENARIO = """
[scenario]
name = "polymer"

[plant]
spec = "plant.toml"

[control]
sample_time = 0.01

[scheduling]
slots = 4
cycle_time = 10.0
quality_margin = { MW = "3 %" }
transition_steps = 20
max_transition_time = 1.0

[economics.inputs.F_I]
price = 100.0
""" + "".join(f"\n[economics.products.{name}]\nproduction_rate = 1.0\ndemand_rate = 0.2\nprice = {price}\n"
              for name, price in zip(GRADES, (30.0, 32.0, 34.0, 36.0))) + "".join(
    f'\n[[campaign]]\nproduct = "{name}"\nhours = 1.0\n' for name in ("MW25", "MW45", "MW15"))


def _cli(*args, cwd, status=0):
    result = subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                            timeout=600, cwd=cwd)
    assert result.returncode == status, result.stderr
    return result


@pytest.fixture(scope="module")
def polymer(tmp_path_factory):
    """The FMU built with pythonfmu, its spec written by new-plant (bounds widened as the spec asks), the grades
    found by steady-states from their MW targets."""
    folder = tmp_path_factory.mktemp("polymer")
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(DATA / "polymer_cstr_fmi2.py"), "-d",
                    str(folder)], check=True, capture_output=True, timeout=300)
    _cli("new-plant", "PolymerCstr2.fmu", "--inputs", "F_I", "--name", "polymer", "--time-unit", "h", cwd=folder)
    written = load_spec(folder / "plant.toml")
    text = (folder / "plant.toml").read_text()
    for name, lo, hi in BOUNDS:
        text = re.sub(rf'(name = "{name}"[^\n]*\n)min = .*\nmax = .*\n', rf"\g<1>min = {lo}\nmax = {hi}\n", text)
    (folder / "plant.toml").write_text(text)
    _cli("steady-states", "plant.toml", *[a for name, mw in GRADES.items() for a in ("--at", f"{name}:MW={mw}")],
         "--write", cwd=folder)
    (folder / "scenario.toml").write_text(SCENARIO)
    return folder, written


def test_new_plant_tells_the_computed_output_from_the_states(polymer):
    _, spec = polymer
    assert spec.state_names == ["C_m", "C_I", "D0", "D1"] and spec.output_names == ["MW"]
    assert [s.start_parameter for s in spec.states] == ["C_m_start", "C_I_start", "D0_start", "D1_start"]
    mw = spec.outputs[0]  # no declared range: from its value after initialization, which it holds
    assert mw.min <= 25000.5 <= mw.max and mw.max == pytest.approx(2 * 25000.5, rel=1e-4)
    d0 = next(s for s in spec.states if s.name == "D0")
    assert d0.max == pytest.approx(2 * 0.0019752)  # the start's own scale, not [0, 1]


def test_steady_states_by_target_solve_for_the_input(polymer):
    """Every grade's steady state meets its MW target exactly and is the equations' own root (written out)."""
    folder, _ = polymer
    spec = load_spec(folder / "plant.toml")
    assert [p.name for p in spec.products] == list(GRADES)
    for product in spec.products:
        assert product.y[0] == GRADES[product.name]
        at_rest = fsolve(lambda x, u=product.u[0]: polymer_rhs(x, u) / [1, 0.1, 1e-3, 10], product.x, xtol=1e-12)
        np.testing.assert_allclose(product.x, at_rest, rtol=1e-7)
        assert product.x[3] / product.x[2] == pytest.approx(GRADES[product.name], rel=1e-9)
    inputs = [p.u[0] for p in spec.products]
    assert inputs == sorted(inputs, reverse=True)  # less initiator, longer chains
    assert spec.product("MW45").x[2] == pytest.approx(4.966e-4, rel=1e-3)  # D0 of order 1e-4, D1 of order 10


def test_the_walk_through_on_molecular_weight_grades(polymer):
    """identify reaches its targets on MW (no cells); schedule and track; one undisturbed cycle makes every grade
    within +-3 % of its MW, read back from the recording, with no re-plan."""
    folder, _ = polymer
    cache = folder / "pwa"
    _cli("identify", "scenario.toml", "--cache-dir", cache, "--json", "fit.json", cwd=folder)
    report = json.loads((folder / "fit.json").read_text())["report"]
    assert report["method"] == "adaptive" and report["stopped"].startswith("targets reached"), report["stopped"]
    for row in report["steady_states"]:
        assert row["within"] and row["margin"] == {"MW": pytest.approx(0.03 * GRADES[row["product"]])}
    _cli("schedule", "scenario.toml", "--cache-dir", cache, "--json", "plan.json", cwd=folder)
    plan = json.loads((folder / "plan.json").read_text())
    assert sorted(s["product"] for s in plan["slots"]) == sorted(GRADES)
    _cli("track", "scenario.toml", "--cache-dir", cache, "--save", "track.rrd", "--json", "track.json", cwd=folder)
    track = json.loads((folder / "track.json").read_text())
    assert [(s["product"], s["reached"]) for s in track["slots"]] == [(n, True) for n in ("MW25", "MW45", "MW15")]
    _cli("run", "scenario.toml", "--cache-dir", cache, "--save", "run.rrd", "--json", "run.json", cwd=folder)
    recording = read_recording(folder / "run.rrd")
    realized = realized_from_recording(recording)
    for name, made in realized.cycles[0].products.items():
        assert made.on_spec >= 0.995 * made.demand, (name, made)
    assert not json.loads((folder / "run.json").read_text())["reschedules"]
    _check_on_the_output(recording, realized)


def _check_on_the_output(recording, realized):
    """The hours in band recounted from the raw series: the FMU's MW against each slot's target +-3 %; the MW recorded
    is the FMU's D1 / D0 (not a model's)."""
    series = recording.series
    mw, d0, d1 = (series[f"{group}/{name}/plant"].value for group, name in
                  (("outputs", "MW"), ("states", "D0"), ("states", "D1")))
    np.testing.assert_allclose(mw, d1 / d0, rtol=1e-12)
    names = recording.documents["schedule/products"].splitlines()
    product = series["schedule/product"].value.astype(int)
    h = float(np.median(np.diff(series["outputs/MW/plant"].time_h)))
    for p, name in enumerate(names):
        inside = (product == p) & (np.abs(mw - GRADES[name]) <= 0.03 * GRADES[name] * (1 + 1e-9))
        assert realized.cycles[0].products[name].hours_in_band == pytest.approx(inside.sum() * h)


def test_a_written_product_reads_back_to_the_last_digit(tmp_path):
    """products_toml writes every value so that TOML reads back the same double (6 digits lost 0.08 % of D0 and
    all of a state of order 1e-7)."""
    from types import SimpleNamespace

    from orchestrator.pipeline.plant_setup import SteadyState, products_toml

    spec = SimpleNamespace(state_names=["a", "b", "c"], input_names=["u"], output_names=["y"], outputs=[1])
    x = np.array([0.00049661234567891, np.pi * 1e-7, 82.24283045178311])
    point = SteadyState("P", x, np.array([0.0031232044347181275]), np.zeros(3), np.zeros(3), np.array([45000.0]))
    read = tomllib.loads(products_toml(spec, [point]))["products"][0]
    assert [read["x"][n] for n in "abc"] == x.tolist() and read["u"]["u"] == point.u[0] and read["y"]["y"] == 45000.0


def _refused(folder, *args) -> str:
    """A command that must fail as a user error: status 2, one line on stderr, no traceback."""
    result = _cli(*args, cwd=folder, status=2)
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1, result.stderr
    return result.stderr


def _variant(folder, name, spec=None, scenario=None) -> str:
    """A copy of the spec (and a scenario naming it) with one text replaced."""
    text = (folder / "plant.toml").read_text()
    (folder / f"{name}.toml").write_text(text.replace(*spec) if spec else text)
    scenario_text = SCENARIO.replace('spec = "plant.toml"', f'spec = "{name}.toml"')
    (folder / f"{name}_scenario.toml").write_text(scenario_text.replace(*scenario) if scenario else scenario_text)
    return name


@pytest.mark.hostile
@pytest.mark.parametrize("case, message", [
    ("output", r"output 'Mn' is not a variable of the FMU"),
    ("unreachable", r"MW = 90000 is not reached with F_I in \[0.002, 0.08\]: the steady states there span MW 1\d+"),
    ("no_x_or_y", r"products\[4\]: product 'P' needs its steady state x \(with u\), its output targets y"),
])
def test_bad_plant_input_is_one_line(polymer, case, message):
    folder, _ = polymer
    if case == "output":
        extra = '[[outputs]]\nname = "Mn"\nmin = 0.0\nmax = 1e5\n\n[[inputs]]'
        name = _variant(folder, case, spec=("[[inputs]]", extra))
        error = _refused(folder, "steady-states", f"{name}.toml")
    elif case == "unreachable":
        error = _refused(folder, "steady-states", "plant.toml", "--at", "X:MW=90000")
    else:
        name = _variant(folder, case)
        with (folder / f"{name}.toml").open("a") as spec:  # a fifth product with a name only
            spec.write('\n[[products]]\nname = "P"\n')
        error = _refused(folder, "steady-states", f"{name}.toml")
    assert re.search(message, error), error


@pytest.mark.hostile
@pytest.mark.parametrize("case, scenario, message", [
    ("zero_band", ('{ MW = "3 %" }', '{ MW = "0 %" }'), r"quality_margin.MW: expected a number > 0 or a share"),
    ("negative_band", ('{ MW = "3 %" }', "{ MW = -300.0 }"), r"quality_margin.MW: expected a number > 0"),
    ("not_a_variable", ('{ MW = "3 %" }', '{ Mw = "3 %" }'), r"quality_margin.Mw: not a state, output or product"),
])
def test_bad_bands_are_one_line(polymer, case, scenario, message):
    folder, _ = polymer
    name = _variant(folder, case, scenario=scenario)
    assert re.search(message, _refused(folder, "identify", f"{name}_scenario.toml", "--cache-dir", folder / "pwa"))


@pytest.mark.hostile
def test_a_relative_band_on_a_zero_target_is_one_line(polymer):
    folder, _ = polymer
    name = _variant(folder, "zero_target", spec=("y = { MW = 15000.0 }", "y = { MW = 0.0 }"))
    error = _refused(folder, "identify", f"{name}_scenario.toml", "--cache-dir", folder / "pwa")
    assert "quality_margin.MW: a relative margin needs a nonzero target, product 'MW15' has MW = 0" in error


@pytest.mark.hostile
@pytest.mark.parametrize("case, scenario, message", [
    # every transition needs more than the grid's 0.04 h: named, with the time the model's reachable sets need
    ("short_grid", ("max_transition_time = 1.0", "max_transition_time = 0.04"),
     r"MW15 -> MW45 \(Unreachable: cannot end in MW45's band within max_transition_time 0.04 h \(the model's "
     r"reachable states first meet it at 0\.\d+ h\)"),
    # 4 x 2.4 h of production and the transitions of the fastest order through the grades do not fit in 10 h
    ("demand", ("demand_rate = 0.2", "demand_rate = 0.24"),
     r"the demands need 9\.6 h of production \(MW15 2\.4 h, MW25 2\.4 h, MW35 2\.4 h, MW45 2\.4 h\) and the fastest "
     r"order, MW15 -> (MW\d\d -> ){3}MW15, 0\.\d+ h of transitions \(MW15 -> MW\d\d 0\.\d+ h, .*\): 10\.\d+ h "
     r"in the 10 h of the cycle"),
])
def test_an_infeasible_plan_names_the_product_and_the_number(polymer, case, scenario, message):
    folder, _ = polymer
    text = SCENARIO.replace(*scenario)
    if case == "short_grid":
        text = text.replace("transition_steps = 20", "transition_steps = 4")
    (folder / f"{case}.toml").write_text(text)
    error = _refused(folder, "schedule", f"{case}.toml", "--cache-dir", folder / "pwa")
    assert re.search(message, error), error


def test_more_free_inputs_than_targets_give_the_point_nearest_the_guesses(polymer):
    """With the initiator's feed concentration C_I_in a second free input, MW = 25000 holds on the curve
    F_I C_I_in = c (the initiator's steady state depends on their product only); the point found is the one nearest
    the guesses in range-scaled inputs (its distance's gradient normal to the curve) and meets the target."""
    folder, _ = polymer
    text = (folder / "plant.toml").read_text().split("\n[[products]]")[0]
    text = text.replace('[[feeds]]\nname = "C_I_in"\nvalue = 8.0', '[[inputs]]\nname = "C_I_in"\nmin = 4.0\nmax = 12.0')
    (folder / "two_inputs.toml").write_text(text)
    out = _cli("steady-states", "two_inputs.toml", "--at", "P:MW=25000,F_I~0.03,C_I_in~10", cwd=folder).stdout
    found = tomllib.loads(out[out.index("[[products]]"):])["products"][0]
    f_i, c_in = found["u"]["F_I"], found["u"]["C_I_in"]
    x = [found["x"][n] for n in ("C_m", "C_I", "D0", "D1")]
    assert x[3] / x[2] == pytest.approx(25000.0, rel=1e-8)
    single = load_spec(folder / "plant.toml").product("MW25").u[0] * 8.0  # the one-input grade's F_I C_I_in
    assert f_i * c_in == pytest.approx(single, rel=1e-6)
    scale = np.array([0.08 - 0.002, 12.0 - 4.0])
    away = (np.array([f_i, c_in]) - [0.03, 10.0]) / scale ** 2  # gradient of the scaled distance
    normal = np.array([c_in, f_i])  # gradient of F_I C_I_in
    assert abs(away[0] * normal[1] - away[1] * normal[0]) <= 1e-6 * np.linalg.norm(away) * np.linalg.norm(normal)


def test_a_grade_made_from_a_late_molecular_weight_analyzer(polymer):
    """MW from a GPC every 0.2 h, 0.1 h late (100 g/mol), and the monomer every step (0.005 mol/L): the filter reads
    MW through the output map's piece nearest its estimate and keeps D0 and D1, which only MW and the dynamics
    reveal, within 1 % of their ranges; every grade is made to 99 % of its demand, judged on the FMU's own MW."""
    folder, _ = polymer
    text = SCENARIO.replace('name = "polymer"', 'name = "polymer_gpc"') + (
        "\n[measurements]\nseed = 2\n[measurements.C_m]\nnoise = 0.005\n"
        "[measurements.MW]\nperiod = 0.2\ndead_time = 0.1\nnoise = 100.0\n")
    (folder / "gpc.toml").write_text(text)
    _cli("run", "gpc.toml", "--cache-dir", folder / "pwa", "--save", "gpc.rrd", cwd=folder)
    recording = read_recording(folder / "gpc.rrd")
    realized = realized_from_recording(recording)
    assert realized.worst_delivery >= 0.99, realized
    samples = recording.series["outputs/MW/measured"]
    assert len(samples.step) == 51 and np.array_equal(samples.step, np.arange(0, 1001, 20))
    errors = estimation_summary(recording)
    spec = load_spec(folder / "plant.toml")
    ranges = dict(zip(spec.state_names, spec.x_max - spec.x_min))
    assert errors["D0"]["rms"] < 0.01 * ranges["D0"] and errors["D1"]["rms"] < 0.01 * ranges["D1"], errors
