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
