"""Where a scenario's files are found and written: a base scenario's relative plant spec stays relative
to the base, and every command that identifies takes --cache-dir."""

import subprocess
import sys
from pathlib import Path

from orchestrator import load_scenario

ROOT = Path(__file__).resolve().parent.parent


def test_a_base_scenarios_relative_spec_is_resolved_against_the_base(tmp_path):
    (tmp_path / "plants").mkdir()
    (tmp_path / "studies").mkdir()
    spec = (ROOT / "plant_models" / "mimo_cstr" / "plant.toml").read_text().replace('name = "mimo_cstr"',
                                                                                    'name = "relocated"', 1)
    (tmp_path / "plants" / "plant.toml").write_text(spec)
    base = (ROOT / "scenarios" / "mimo_paper.toml").read_text().replace('spec = "mimo_cstr"', 'spec = "plant.toml"')
    (tmp_path / "plants" / "base.toml").write_text(base)
    (tmp_path / "studies" / "derived.toml").write_text('[scenario]\nname = "derived"\nbase = "../plants/base.toml"\n')
    scenario = load_scenario(tmp_path / "studies" / "derived.toml")
    assert scenario.plant.name == "relocated" and scenario.plant.path == tmp_path / "plants" / "plant.toml"


def test_every_command_that_identifies_takes_a_cache_folder(tmp_path):
    cache = tmp_path / "models"
    result = subprocess.run([sys.executable, "-m", "orchestrator", "schedule", "mimo_paper", "--cache-dir", str(cache)],
                            capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert [p.name.split("_")[0] for p in cache.glob("*.json")] == ["mimo"]
    again = subprocess.run([sys.executable, "-m", "orchestrator", "identify", "mimo_paper", "--cache-dir", str(cache)],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert again.returncode == 0 and "read from the cache" in again.stdout, again.stderr


def test_every_milp_setting_is_a_key_of_scheduling(tmp_path):
    """[scheduling] reads every MILPSettings field by its type; the defaults are MILPSettings' own."""
    import re

    import pytest

    from orchestrator.pipeline.planning import milp_settings
    from plant_models import SpecError
    from solvers.scheduling import MILPSettings

    # the file sets time_limit and the encoding
    assert load_scenario("mimo_paper").scheduling.milp == MILPSettings(time_limit=30.0, encoding="hull")
    path = tmp_path / "tuned.toml"
    path.write_text('[scenario]\nbase = "mimo_paper"\n\n[scheduling]\nthreads = 1\ntransition_cuts = false\n'
                    'inventory_segments = 8\nencoding = "bigm"\n')
    settings = milp_settings(load_scenario(path), gap=0.02)
    assert (settings.threads, settings.transition_cuts, settings.inventory_segments, settings.encoding,
            settings.mip_gap) == (1, False, 8, "bigm", 0.02)
    for line, message in (("inventory_segments = 0", "scheduling.inventory_segments: expected at least 1, got 0"),
                          ('encoding = "sos"', "scheduling.encoding: expected 'auto', 'hull' or 'bigm', got 'sos'"),
                          ("threads = 0.5", "scheduling.threads: expected an integer, got float 0.5")):
        path.write_text(f'[scenario]\nbase = "mimo_paper"\n\n[scheduling]\n{line}\n')
        with pytest.raises(SpecError, match=re.escape(message)):
            load_scenario(path)


def test_every_minlp_setting_is_a_key_of_scheduling_minlp(tmp_path):
    """[scheduling.minlp] reads every MINLPSettings field; Bonmin's gap defaults to the MILP's."""
    import re

    import pytest

    from orchestrator.pipeline.planning import minlp_settings
    from plant_models import SpecError
    from solvers.scheduling import MINLPSettings

    assert load_scenario("mimo_paper").scheduling.minlp == MINLPSettings(mip_gap=0.01)
    path = tmp_path / "tuned.toml"
    path.write_text('[scenario]\nbase = "mimo_paper"\n\n[scheduling]\nmip_gap = 0.05\n\n[scheduling.minlp]\n'
                    'elements = 12\ndegree = 2\nnode_limit = 50\nalgorithm = "B-Hyb"\n')
    minlp = load_scenario(path).scheduling.minlp
    assert (minlp.elements, minlp.degree, minlp.node_limit, minlp.algorithm, minlp.mip_gap) == (12, 2, 50, "B-Hyb",
                                                                                                0.05)
    assert minlp_settings(load_scenario(path), time_limit=9.0, gap=0.02) == MINLPSettings(
        elements=12, degree=2, node_limit=50, algorithm="B-Hyb", mip_gap=0.02, time_limit=9.0)
    for line, message in (("degree = 12", "scheduling.minlp.degree: expected 1 to 9 collocation points, got 12"),
                          ("elemnts = 3", "scheduling.minlp.elemnts: unknown field (did you mean 'elements'?)")):
        path.write_text(f'[scenario]\nbase = "mimo_paper"\n\n[scheduling.minlp]\n{line}\n')
        with pytest.raises(SpecError, match=re.escape(message)):
            load_scenario(path)


def test_every_identification_setting_is_a_key_of_identification(tmp_path):
    """[identification] reads every IdentificationSettings field by its type (cells, bounds and reference by name)."""
    import re

    import pytest

    from plant_models import SpecError
    from solvers.pwa import IdentificationSettings

    assert load_scenario("siso_paper").identification.settings == IdentificationSettings(continuity="reference")
    path = tmp_path / "tuned.toml"
    path.write_text('[scenario]\nbase = "siso_paper"\n\n[identification]\nmax_iter = 50\nhessian = "gauss-newton"\n'
                    'seed = 3\noptimize_breakpoints = false\n')
    settings = load_scenario(path).identification.settings
    assert (settings.max_iter, settings.hessian, settings.seed, settings.optimize_breakpoints) == (50, "gauss-newton",
                                                                                                   3,
                                                                                                    False)
    path.write_text('[scenario]\nbase = "siso_paper"\n\n[identification]\nhessian = "bfgs"\n')
    with pytest.raises(SpecError,
                       match=re.escape("identification.hessian: expected 'exact' or 'gauss-newton', got 'bfgs'")):
        load_scenario(path)


def test_a_replan_may_plan_short_only_when_the_scenario_says_so(tmp_path):
    """``[scheduling] replan_shortfall``: off by default (a re-plan that cannot make every demand fails, the plan in
    force stays), a boolean when given."""
    import pytest

    from plant_models import SpecError

    assert load_scenario("mimo_paper").scheduling.replan_shortfall is False
    path = tmp_path / "short.toml"
    path.write_text('[scenario]\nbase = "mimo_paper"\n\n[scheduling]\nreplan_shortfall = true\n')
    assert load_scenario(path).scheduling.replan_shortfall is True
    path.write_text('[scenario]\nbase = "mimo_paper"\n\n[scheduling]\nreplan_shortfall = "yes"\n')
    with pytest.raises(SpecError, match="scheduling.replan_shortfall: expected"):
        load_scenario(path)
