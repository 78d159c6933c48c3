"""Third-party FMUs whose states start from parameters, built here with pythonfmu3: initial states and
identification probes are set through ``start_parameter``, read back after initialization, and
refused in one line when the FMU did not take them; probes are checked against a fresh simulation.
ResetCstr3's time is in minutes: its trajectories and derivatives, converted at the plant's boundary,
equal the reference's in hours."""

import subprocess
from types import SimpleNamespace
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestrator.errors import UserError
from orchestrator.pipeline.identification import check_probes, identification_box
from plant_models import FmuError, FmuPlant, SpecError, load_spec
from reference_models import siso_rhs

DATA = Path(__file__).resolve().parent / "data"
SPEC = Path(__file__).resolve().parent.parent / "plant_models" / "siso_cstr" / "plant.toml"


@pytest.fixture(scope="module")
def third_party(tmp_path_factory):
    """Builds ResetCstr3 and CoarseCstr3; returns a function writing a plant spec for one of them."""
    folder = tmp_path_factory.mktemp("third_party")
    for script in ("reset_cstr_fmi3.py", "coarse_cstr_fmi3.py"):
        subprocess.run([sys.executable, "-m", "pythonfmu3", "build", "-f", str(DATA / script), "-d", str(folder)],
                       check=True, capture_output=True, timeout=300)

    def spec(fmu: str, start_parameter: str | None = None, name: str = "plant.toml"):
        text = SPEC.read_text().replace('fmu = "siso_cstr"', f'fmu = "{fmu}.fmu"')
        if fmu == "ResetCstr3":  # its time is in minutes
            text = text.replace('time_unit = "h"', 'time_unit = "min"')
        if start_parameter:
            text = text.replace('name = "C_R"\n', f'name = "C_R"\nstart_parameter = "{start_parameter}"\n', 1)
        (folder / name).write_text(text)
        return load_spec(folder / name)

    return spec


@pytest.mark.hostile
def test_a_state_the_fmu_resets_is_refused_in_one_line(third_party):
    spec = third_party("ResetCstr3")
    with pytest.raises(FmuError, match=r"state 'C_R' is 0.5 after initialization, 0.2 was set; the FMU sets it itself: "
                                       r"name the parameter it starts from with start_parameter") as error:
        FmuPlant(spec.fmu_file(), spec, x0=spec.product("B").x, u0=spec.product("B").u)
    assert "\n" not in str(error.value)


def test_a_start_parameter_sets_the_state_and_every_probe(third_party):
    spec = third_party("ResetCstr3", start_parameter="C_R0", name="started.toml")
    start, target = spec.product("B"), spec.product("E")
    with FmuPlant(spec.fmu_file(), spec, x0=start.x, u0=start.u) as plant:
        np.testing.assert_array_equal(plant.x, start.x)
        x = [plant.step(target.u, 0.02)[0] for _ in range(10)]
        f = plant.derivatives(np.array([[0.3], [0.7]]), np.array([[400.0], [2000.0]]))
        check_probes(plant, identification_box(plant))  # passes: probes and simulation agree
    from scipy.integrate import solve_ivp

    t = 0.02 * np.arange(1, 11)
    reference = solve_ivp(lambda _, y: siso_rhs(y, target.u), (0, t[-1]), start.x, method="Radau", rtol=1e-11,
                          atol=1e-13, t_eval=t).y[0]
    np.testing.assert_allclose(x, reference, rtol=1e-6)
    np.testing.assert_allclose(f[:, 0], [siso_rhs([0.3], [400.0])[0], siso_rhs([0.7], [2000.0])[0]], rtol=1e-4)


@pytest.mark.hostile
def test_a_start_parameter_that_is_no_parameter_is_named(third_party):
    spec = third_party("ResetCstr3", start_parameter="Q", name="wrong.toml")
    with pytest.raises(FmuError, match=r"start_parameter of state 'C_R' 'Q' has causality 'input', expected parameter"):
        FmuPlant(spec.fmu_file(), spec)


@pytest.mark.hostile
def test_a_probe_that_disagrees_with_simulation_stops_identification(third_party):
    spec = third_party("CoarseCstr3", name="coarse.toml")
    with FmuPlant(spec.fmu_file(), spec) as plant:
        with pytest.raises(UserError, match=r"CoarseCstr3.fmu: probed dC_R/dt = .* a fresh simulation gives .*: the "
                                            r"FMU's response to a short step is not its dynamics") as error:
            check_probes(plant, identification_box(plant))
    assert "\n" not in str(error.value)


@pytest.mark.hostile
def test_the_command_line_refuses_a_reset_state_before_simulating(third_party, tmp_path):
    spec = third_party("ResetCstr3", name="cli.toml")
    scenario = tmp_path / "reset.toml"
    scenario.write_text(f'[scenario]\nname = "reset"\nbase = "siso_paper"\n[plant]\nspec = "{spec.path}"\n')
    result = subprocess.run([sys.executable, "-m", "orchestrator", "simulate", str(scenario), "--t-end", "0.1"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "after initialization" in lines[0], result.stderr


def test_the_time_unit_is_converted_at_the_plant_boundary(third_party, tmp_path):
    """The same minute-based FMU declared in hours runs 60 times slower: the unit is not a label."""
    right = third_party("ResetCstr3", start_parameter="C_R0", name="minutes.toml")
    wrong_text = right.path.read_text().replace('time_unit = "min"', 'time_unit = "h"')
    (right.path.parent / "hours.toml").write_text(wrong_text)
    wrong = load_spec(right.path.parent / "hours.toml")
    start, target = right.product("B"), right.product("E")
    with FmuPlant(right.fmu_file(), right, x0=start.x, u0=start.u) as plant:
        f_right = plant.derivatives(start.x, target.u)
    with FmuPlant(wrong.fmu_file(), wrong, x0=start.x, u0=start.u) as plant:
        f_wrong = plant.derivatives(start.x, target.u)
    np.testing.assert_allclose(f_right, siso_rhs(start.x, target.u), rtol=1e-4)
    np.testing.assert_allclose(f_wrong * 60, f_right, rtol=1e-4)


@pytest.mark.hostile
def test_a_time_unit_other_than_s_min_h_is_refused(tmp_path):
    (tmp_path / "plant.toml").write_text(SPEC.read_text().replace('time_unit = "h"', 'time_unit = "days"'))
    with pytest.raises(SpecError, match=r'plant.time_unit: expected one of s, min, h .*got \'days\''):
        load_spec(tmp_path / "plant.toml")


def test_a_step_of_a_tunable_parameter_is_a_disturbance(third_party, tmp_path):
    """k: 2 -> 1.5 at 0.5 h (catalyst decay) under constant Q: the plant follows eq. 55 with the new k
    (Radau on the reference model); a fixed parameter is refused before the run, in one line."""
    from scipy.integrate import solve_ivp

    from orchestrator.loops.engine import Disturbances
    from orchestrator.config.scenario import Disturbance

    spec = third_party("ResetCstr3", start_parameter="C_R0", name="tunable.toml")
    start = spec.product("C")
    step = Disturbance(input="k", time=0.5, size=-0.5, kind="step", parameter=True)
    scenario = SimpleNamespace(disturbances=(step,))
    events, x = [], []
    with FmuPlant(spec.fmu_file(), spec, x0=start.x, u0=start.u) as plant:
        disturbances = Disturbances(scenario.disturbances, plant)
        for k in range(50):
            disturbances.apply(k * 0.02, 0.02, k, lambda *e: events.append(e))
            x.append(plant.step(start.u, 0.02)[0])
        with pytest.raises(FmuError, match=r"parameter 'V' has causality 'parameter' and variability 'fixed'; only "
                                           r"tunable parameters change during a run \(tunable: k\)"):
            Disturbances((Disturbance("V", 0.5, 1.0, "step", parameter=True),), plant)
    assert events == [(pytest.approx(0.5), "WARN", "step disturbance on parameter k: -0.5")]
    rhs = lambda k: (lambda _, y: start.u[0] / 5000 * (1 - y) - k * y ** 3)
    t = 0.02 * np.arange(1, 26)
    before = solve_ivp(rhs(2.0), (0.0, 0.5), start.x, method="Radau", rtol=1e-11, atol=1e-13, t_eval=t).y[0]
    after = solve_ivp(rhs(1.5), (0.5, 1.0), [before[-1]], method="Radau", rtol=1e-11, atol=1e-13, t_eval=0.5 + t).y[0]
    np.testing.assert_allclose(x, np.r_[before, after], rtol=1e-6)
    assert after[-1] - before[-1] > 0.005  # the step moved the plant (far beyond the tolerance)


@pytest.mark.hostile
def test_a_product_that_is_not_a_steady_state_is_named(tmp_path):
    text = SPEC.read_text()
    assert "x = { C_R = 0.2 }" in text
    (tmp_path / "plant.toml").write_text(text.replace("x = { C_R = 0.2 }", "x = { C_R = 0.25 }"))
    result = subprocess.run([sys.executable, "-m", "orchestrator", "steady-states", str(tmp_path / "plant.toml")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "products.B: not a steady state of the plant (it rests C_R -0.04" in lines[0], lines
