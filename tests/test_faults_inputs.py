"""Hostile input built here: files that are not UTF-8, products outside their bounds, names that try to
leave their folder, outputs that cannot be written. Each gives one line and exit 2, or stays in its place."""

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from plant_models import SpecError, load_spec

pytestmark = pytest.mark.hostile

ROOT = Path(__file__).resolve().parent.parent


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def _one_line_error(result, text):
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and text in lines[0], result.stderr


def test_a_scenario_that_is_not_utf8(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes('[scenario]\nname = "caf\xe9"\n'.encode("latin-1"))
    _one_line_error(_cli("run", path), "not UTF-8 text")


def test_a_product_outside_its_bounds_is_refused(tmp_path):
    text = (ROOT / "plant_models" / "siso_cstr" / "plant.toml").read_text()
    assert "x = { C_R = 0.0967 }" in text
    (tmp_path / "plant.toml").write_text(text.replace('fmu = "siso_cstr"', f'fmu = "{ROOT}/x.fmu"')
                                         .replace("x = { C_R = 0.0967 }", "x = { C_R = 1.5 }"))
    with pytest.raises(SpecError, match=r"products\[0\]\.x\.C_R: 1.5 lies outside its bounds \[0, 1\]"):
        load_spec(tmp_path / "plant.toml")


def test_a_name_from_a_file_cannot_leave_the_runs_folder(tmp_path):
    (tmp_path / "escape.toml").write_text('[scenario]\nname = "../../escaped"\nbase = "mimo_paper"\n')
    result = _cli("run", "escape.toml", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    written = [p for p in tmp_path.rglob("*.rrd")]
    assert written == [tmp_path / "runs" / "_.._escaped.rrd"]
    assert not list(tmp_path.parent.glob("escaped*")) and not list(tmp_path.parent.parent.glob("escaped*"))
    mode = stat.S_IMODE(written[0].stat().st_mode)
    mask = os.umask(0)
    os.umask(mask)
    assert mode == 0o666 & ~mask  # an ordinary file's mode, as the JSON files have


@pytest.mark.parametrize("where", ["/proc/run.rrd", "/sys/run.rrd"])
def test_an_output_that_cannot_be_written_is_refused_before_any_work(where):
    result = _cli("run", "mimo_paper", "--save", where)
    _one_line_error(result, "is not writable")
    assert "identification" not in result.stdout


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace("sample_time = 0.02        # h, the paper's sample step",
                         "sample_time = 0.02\nhorizon = 1000"), "control.horizon: 1000 is above the limit 200"),
    (lambda s: s.replace("cells = { C_R = 40 }", "cells = { C_R = 100, Q = 100 }"), "100 x 100 = 10000 cells, above"),
    (lambda s: s.replace("transition_steps = 40 ", "transition_steps = 100000 "), "above the limit 400"),
])
def test_sizes_that_scale_work_are_limited_with_a_suggestion(tmp_path, edit, message):
    text = (ROOT / "scenarios" / "siso_paper.toml").read_text()
    edited = edit(text)
    assert edited != text
    (tmp_path / "big.toml").write_text(edited)
    _one_line_error(_cli("run", tmp_path / "big.toml"), message)


@pytest.mark.parametrize("args, message", [
    (["simulate", "--t-end", "1e9"], "5e+10 steps, above the limit 1e+07"),
    (["run", "mimo_paper", "--cycles", "100000"], "5e+07 steps, above the limit 1e+07"),
])
def test_step_counts_are_limited_before_any_work(args, message):
    _one_line_error(_cli(*args), message)


def test_built_fmus_have_an_ordinary_file_mode(tmp_path):
    from plant_models.export import build_fmu

    fmu = build_fmu("siso_cstr", tmp_path)
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(fmu.stat().st_mode) == 0o666 & ~mask  # not mkstemp's 0600
    assert [p.name for p in tmp_path.iterdir()] == [fmu.name]  # no partial file beside it
