"""Bad input reaches the user as one line naming the file or variable, with exit status 2."""

import dataclasses
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from plant_models import FmuError, FmuPlant, PlantStepError
from plant_models.spec import InputSpec, StateSpec

pytestmark = pytest.mark.hostile

SISO_SPEC = Path(__file__).resolve().parent.parent / "plant_models" / "siso_cstr" / "plant.toml"


def _rezip(source: Path, target: Path, rename=None, extra=()):
    """Copy an FMU archive, renaming or dropping entries, and adding (name, bytes) entries."""
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w") as dst:
        for item in src.infolist():
            name = rename(item.filename) if rename else item.filename
            if name:
                dst.writestr(name, src.read(item))
        for name, data in extra:
            dst.writestr(name, data)
    return target


@pytest.fixture
def bad_fmus(tmp_path, siso_fmu):
    text = tmp_path / "text.fmu"
    text.write_text("not a zip")
    slip = _rezip(siso_fmu, tmp_path / "slip.fmu", extra=[("../../evil.txt", b"x")])
    win_only = _rezip(siso_fmu, tmp_path / "win_only.fmu",
                      rename=lambda n: n.replace("linux64", "win64").replace(".so", ".dll"))
    return {"text": text, "slip": slip, "win_only": win_only}


@pytest.mark.parametrize("case, message", [
    ("text", "not an FMU (not a ZIP archive)"),
    ("slip", "archive entry '../../evil.txt' would be extracted outside the FMU folder"),
    ("win_only", "no binary for this platform (linux64); binaries present: win64"),
])
def test_bad_archives(bad_fmus, siso_spec, case, message):
    with pytest.raises(FmuError, match=re.escape(message)):
        FmuPlant(bad_fmus[case], siso_spec)


def test_slip_entry_is_not_extracted(bad_fmus, siso_spec, tmp_path):
    with pytest.raises(FmuError):
        FmuPlant(bad_fmus["slip"], siso_spec)
    assert not (tmp_path.parent / "evil.txt").exists()


def test_missing_fmu(siso_spec, tmp_path):
    with pytest.raises(FmuError, match="FMU file not found"):
        FmuPlant(tmp_path / "absent.fmu", siso_spec)


def test_spec_variable_missing(siso_spec, siso_fmu):
    spec = dataclasses.replace(siso_spec, states=(StateSpec("C_X", 0.0, 1.0),))
    with pytest.raises(FmuError, match="state 'C_X' is not a variable of the FMU"):
        FmuPlant(siso_fmu, spec)


def test_spec_variable_wrong_causality(siso_spec, siso_fmu):
    spec = dataclasses.replace(siso_spec, inputs=(InputSpec("V", 0.0, 1.0),))
    with pytest.raises(FmuError, match="input 'V' has causality 'parameter', expected input"):
        FmuPlant(siso_fmu, spec)


def test_non_finite_input(siso_spec, siso_fmu):
    with FmuPlant(siso_fmu, siso_spec) as plant:
        for bad in (np.nan, np.inf, -np.inf):
            with pytest.raises(PlantStepError, match="input 'Q' = .* is not finite"):
                plant.step([bad], 0.02)
        plant.step([100.0], 0.02)  # the plant is still usable


def test_failing_do_step_reports_the_fmu_message(siso_spec, siso_fmu):
    """k < 0 makes dC/dt = |k| C^3 blow up within the step: the FMU's integrator gives up."""
    spec = dataclasses.replace(siso_spec, parameters={"k": -1.0e4})
    with FmuPlant(siso_fmu, spec, x0=[1.0]) as plant:
        with pytest.raises(PlantStepError, match=r"fmi2DoStep returned Error at t = 0: .*integration failed"):
            plant.step([100.0], 0.02)


def _run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


def _scenario_with_fmu(tmp_path: Path, fmu: Path, *, input_name="Q") -> Path:
    spec_text = SISO_SPEC.read_text().replace('fmu = "siso_cstr"', f'fmu = "{fmu}"')
    spec_text = spec_text.replace('[[inputs]]\nname = "Q"', f'[[inputs]]\nname = "{input_name}"')
    spec_text = spec_text.replace("u = { Q =", f"u = {{ {input_name} =")
    (tmp_path / "plant.toml").write_text(spec_text)
    scenario = tmp_path / "scenario.toml"
    scenario.write_text('[plant]\nspec = "plant.toml"\n')
    return scenario


@pytest.mark.parametrize("case, input_name, message", [
    ("text", "Q", "not an FMU"),
    ("slip", "Q", "would be extracted outside the FMU folder"),
    ("win_only", "Q", "no binary for this platform"),
    ("good", "Q_feed", "input 'Q_feed' is not a variable of the FMU"),
    ("good", "k", "input 'k' has causality 'parameter'"),
])
def test_cli_reports_bad_fmus_in_one_line(tmp_path, bad_fmus, siso_fmu, case, input_name, message):
    fmu = siso_fmu if case == "good" else bad_fmus[case]
    result = _run_cli("simulate", _scenario_with_fmu(tmp_path, fmu, input_name=input_name))
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr


@pytest.mark.parametrize("args, message", [
    (["--input", "Q=nan"], "input 'Q' = nan is not finite"),
    (["--input", "Qx=1"], "'Qx' is not an input of the FMU"),
    (["--input", "Q"], "expected NAME=VALUE"),
    (["--t-end", "0.03"], "must be a positive multiple of --step"),
    (["--product", "Z"], "no product 'Z'"),
])
def test_cli_bad_arguments(args, message):
    result = _run_cli("simulate", *args)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr and message in result.stderr


def test_cli_failing_step(tmp_path, siso_fmu):
    scenario = _scenario_with_fmu(tmp_path, siso_fmu)
    spec = tmp_path / "plant.toml"
    spec.write_text(spec.read_text().replace('[[states]]', '[parameters]\nk = -1.0e4\n\n[[states]]', 1))
    result = _run_cli("simulate", scenario, "--product", "E", "--input", "C_0=1")
    # from E (C_R = 0.5) the blow-up takes longer than one step; the run must still fail cleanly
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "fmi2DoStep returned Error" in result.stderr


def test_large_finite_inputs_are_not_taken_for_non_finite_ones(mimo_spec, mimo_fmu):
    """The finiteness check sums the inputs first: 1.5e308 + 1.5e308 overflows, yet both are finite."""
    with FmuPlant(mimo_fmu, mimo_spec) as plant:
        plant.set_inputs([1.5e308, 1.5e308])
        with pytest.raises(PlantStepError, match="input 'F_c' = inf is not finite"):
            plant.set_inputs([1.0, np.inf])
