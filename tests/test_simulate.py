"""Open-loop simulation: input schedules, CSV output, the `simulate` command."""

import csv
import subprocess
import sys

import numpy as np
import pytest

from orchestrator import UserError
from orchestrator.loops.simulate import read_input_csv, simulate_open_loop
from plant_models import FmuPlant


def test_schedule_equals_the_same_steps_by_hand(tmp_path, siso_spec, siso_fmu):
    schedule_file = tmp_path / "u.csv"
    schedule_file.write_text("time,Q\n0,2500\n0.5,1000\n")
    schedule = read_input_csv(schedule_file)
    start = siso_spec.product("B")
    with FmuPlant(siso_fmu, siso_spec, x0=start.x, u0=start.u) as plant:
        trajectory = simulate_open_loop(plant, t_end=1.0, step=0.02, schedule=schedule)
        plant.initialize(x0=start.x, u0=start.u)
        by_hand = [plant.x[0]] + [plant.step([2500.0 if k < 25 else 1000.0], 0.02)[0] for k in range(50)]
    np.testing.assert_array_equal(trajectory.columns["C_R"], by_hand)
    assert trajectory.columns["Q"][24] == 2500.0 and trajectory.columns["Q"][25] == 1000.0
    np.testing.assert_allclose(trajectory.time[-1], 1.0)


@pytest.mark.parametrize("text, message", [
    ("t,Q\n0,1\n", "first row must be a header"),
    ("time,Q\n0,abc\n", "row 2, column Q: 'abc' is not a number"),
    ("time,Q\n0,1\n0,2\n", "strictly increasing"),
    ("time,Q\n0,1,2\n", "row 2: expected 2 values"),
    ("time,Q\n", "no data rows"),
])
@pytest.mark.hostile
def test_bad_schedules(tmp_path, text, message):
    path = tmp_path / "u.csv"
    path.write_text(text)
    with pytest.raises(UserError, match=message):
        read_input_csv(path)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          timeout=120)


def test_simulate_command_writes_the_trajectory(tmp_path):
    out = tmp_path / "run.csv"
    result = _cli("simulate", "mimo_paper", "--product", "C", "--input", "F_l=1829", "--input", "F_c=774",
                  "--t-end", "0.4", "--csv", out, "--json", tmp_path / "summary.json")
    assert result.returncode == 0, result.stderr
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 21 and list(rows[0]) == ["time_h", "C_b", "T_l", "F_l", "F_c"]
    assert abs(float(rows[-1]["C_b"]) - 1.0) < 5e-3 and abs(float(rows[-1]["T_l"]) - 290.0) < 0.5  # reaches SS1
    assert "C_b: start 2" in result.stdout


@pytest.mark.parametrize("target, message", [
    ("{tmp}", "is a directory"),
    ("{tmp}/missing/run.csv", "does not exist"),
])
@pytest.mark.hostile
def test_simulate_refuses_unusable_output_paths(tmp_path, target, message):
    result = _cli("simulate", "--csv", target.format(tmp=tmp_path))
    assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr
    assert list(tmp_path.iterdir()) == []  # nothing half-written


@pytest.mark.hostile
def test_unknown_scenario():
    result = _cli("simulate", "nosuch")
    assert result.returncode == 2 and "not a known scenario (" in result.stderr and "siso_paper" in result.stderr
