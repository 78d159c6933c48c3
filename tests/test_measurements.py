"""The [measurements] table: a bad instrument, period, noise or delay is one line naming the field."""

import pytest

from cli_runs import orchestrator_cli


@pytest.mark.parametrize("table, message", [
    ("[measurements.C_x]\nnoise = 0.1\n",
     "measurements.C_x: not a state or quality output of plant mimo_cstr (states: C_b, T_l)"),
    ("[measurements.T_l]\nnoise = -0.2\n", "measurements.T_l.noise: expected a number >= 0"),
    ("[measurements.C_b]\nperiod = 0.15\n", "measurements.C_b.period: 0.15 h is not a whole number of control "
                                            "steps (sample_time 0.02 h: 0.14 or 0.16 h)"),
    ("[measurements.C_b]\ndead_time = 0.05\n", "measurements.C_b.dead_time: 0.05 h is not a whole number"),
    ('[measurements]\ndisturbance_model = "output"\n', "measurements.disturbance_model: expected one of states, none"),
    ("[control]\nbias_gain = 0.5\n\n[measurements.T_l]\n", "control.bias_gain: not used with [measurements]"),
])
def test_bad_measurements_are_one_line_naming_the_field(tmp_path, table, message):
    path = tmp_path / "measured.toml"
    path.write_text(f'[scenario]\nname = "measured"\nbase = "mimo_paper"\n\n{table}')
    done = orchestrator_cli("run", path, "--save", tmp_path / "run.rrd", cwd=tmp_path)
    assert done.returncode == 2 and message in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr
    assert not (tmp_path / "run.rrd").exists()




def test_an_unseen_state_whose_mode_decays_is_accepted_with_a_note(tmp_path):
    """C_b alone: nothing sees T_l, but its mode decays (the pair is detectable), so the run goes on from the
    model's T_l and says so at its start."""
    path = tmp_path / "c_b_only.toml"
    path.write_text('[scenario]\nname = "c_b_only"\nbase = "mimo_paper"\n\n[measurements.C_b]\nperiod = 0.2\n')
    done = orchestrator_cli("run", path, "--save", tmp_path / "run.rrd", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "measurements: no instrument sees T_l in a mode that decays at" in done.stdout, done.stdout
