"""Step tests on the FMU and identification from trajectory data (orchestrator.pipeline.experiment, identify
--from-data):
the SISO plant's runs recorded on its FMU, a model fitted from them alone, a full cycle run on it."""

import subprocess
import sys

import pytest

from orchestrator.errors import UserError
from orchestrator.pipeline.experiment import read_runs
from viz.inspect import read_recording, realized_from_recording
from test_identification import ROOT


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          timeout=900, cwd=cwd)


def _scenario(folder, identification: str):
    import re

    text = re.sub(r"\n\[identification\]\n(?:(?!\[).*\n)*", "\n", (ROOT / "scenarios" / "siso_paper.toml").read_text())
    path = folder / "siso_data.toml"
    path.write_text(text.replace('name = "siso_paper"',
                                 'name = "siso_data"') + f"\n[identification]\n{identification}\n")
    return path


def test_from_step_tests_to_a_delivered_cycle(tmp_path):
    """The runs: the default design (multi-level steps around every product, held from two fastest to three
    slowest time constants); identified from them alone, the model predicts the held-out run within 0.3 of
    the margin, and one cycle on it delivers every demand on spec, judged from the recording."""
    scenario = _scenario(tmp_path, 'data = "runs.csv"')
    done = _cli("experiment", scenario, "--out", tmp_path / "runs.csv", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    runs = read_runs(tmp_path / "runs.csv", ["C_R"], ["Q"])
    assert len(runs) == 6  # one per product, and the held-out one
    fit = _cli("identify", scenario, "--cache-dir", tmp_path / "pwa", "--json", tmp_path / "fit.json", cwd=tmp_path)
    assert fit.returncode == 0, fit.stderr
    import json

    report = json.loads((tmp_path / "fit.json").read_text())["report"]
    assert report["source"] == "data" and report["prediction"]["rms_margins"][0] < 0.3
    run = _cli("run", scenario, "--cache-dir", tmp_path / "pwa", "--save", tmp_path / "run.rrd", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    realized = realized_from_recording(read_recording(tmp_path / "run.rrd"))
    assert realized.worst_delivery >= 0.999


@pytest.mark.parametrize("text, message", [
    ("", "empty"),
    ("run,time_h,C_R\n1,0,0.5\n", "column 'Q' missing"),
    ("run,time_h,C_R,Q\n1,0,0.5,x\n", "row 2: expected numbers"),
    ("run,time_h,C_R,Q\n1,0,0.5,1\n1,0,0.5,1\n1,1,0.5,1\n",
     "run '1': expected at least 3 rows with strictly increasing"),
    ("run,time_h,C_R,Q\n1,0,0.5\n", "row 2: 3 fields, the header has 4"),
    ("run,time_h,C_R,Q\n1,0,nan,1\n", "row 2: a value is not finite"),
])
@pytest.mark.hostile
def test_a_malformed_trajectory_file_is_one_line(tmp_path, text, message):
    (tmp_path / "runs.csv").write_text(text)
    with pytest.raises(UserError, match=message):
        read_runs(tmp_path / "runs.csv", ["C_R"], ["Q"])


@pytest.mark.hostile
def test_from_data_refuses_a_missing_file_and_a_grid_scenario(tmp_path):
    missing = _cli("identify", "siso_paper", "--from-data", tmp_path / "none.csv", cwd=tmp_path)
    assert missing.returncode == 2 and "--from-data: no trajectory file" in missing.stderr
    (tmp_path / "runs.csv").write_text("run,time_h,C_R,Q\n")
    grid = _cli("identify", "siso_paper", "--from-data", tmp_path / "runs.csv", cwd=tmp_path)
    assert grid.returncode == 2 and "identifies on a grid (cells)" in grid.stderr
    bad = _cli("experiment", "siso_paper", "--out", tmp_path / "x.csv", "--hold", 0.01, "--step", 0.02, cwd=tmp_path)
    assert bad.returncode == 2 and "--step: 0.02 h is longer than --hold 0.01 h" in bad.stderr


def test_the_default_design_follows_the_plants_time_scales():
    """Record step: a fifth of the fastest time constant at the products; holds from two fastest to three
    slowest: eq. 55's df/dC_R = -Q/V - 3 k C_R^2 at Table 2's products, written out."""
    import numpy as np

    from orchestrator import load_scenario
    from orchestrator.pipeline.experiment import step_test, time_scales
    from plant_models import open_plant

    scenario = load_scenario("siso_paper")
    rates = [q / 5000.0 + 6.0 * p.x[0] ** 2 for p in scenario.plant.products for q in p.u]
    with open_plant(scenario.plant) as plant:
        fast, slow = time_scales(plant)
        assert fast == pytest.approx(1 / max(rates), rel=1e-5) and slow == pytest.approx(1 / min(rates), rel=1e-5)
        run = step_test(plant, levels=2, seed=1)[0]
    steps = np.diff(run.t)
    assert steps == pytest.approx(np.full(len(steps), fast / 5))
    changes = np.flatnonzero(np.any(np.diff(run.u, axis=0) != 0, axis=1))
    assert (changes[0] + 1) * fast / 5 == pytest.approx(2 * fast, abs=fast / 5) or \
        (changes[0] + 1) * fast / 5 == pytest.approx(3 * slow, abs=fast / 5)  # the first level holds one of the two


def test_a_data_model_gets_the_filtered_bias_estimate_unless_the_scenario_sets_one(tmp_path):
    """`[identification] data` without `[control] bias_gain`: DATA_BIAS_GAIN; a given bias_gain is kept; probes: 1."""
    from orchestrator import load_scenario
    from orchestrator.config.scenario import DATA_BIAS_GAIN

    (tmp_path / "runs.csv").write_text("run,time_h,C_R,Q\n")
    assert load_scenario(_scenario(tmp_path, 'data = "runs.csv"')).control.mpc.bias_gain == DATA_BIAS_GAIN < 1.0
    given = _scenario(tmp_path, 'data = "runs.csv"')
    given.write_text(given.read_text().replace("[control]\n", "[control]\nbias_gain = 0.7\n", 1))
    assert load_scenario(given).control.mpc.bias_gain == 0.7
    assert load_scenario("siso_paper").control.mpc.bias_gain == 1.0
