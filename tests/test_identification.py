"""`orchestrator identify`: the plant's PWA sampled from the FMU, the cache, the fit report."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestrator import load_scenario
from orchestrator.pipeline.identification import identify_plant
from plant_models import SpecError, open_plant
from reference_models import siso_rhs

ROOT = Path(__file__).resolve().parent.parent


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


def test_identify_siso_from_the_fmu(tmp_path):
    out = tmp_path / "siso.json"
    result = _cli("identify", "--json", out, "--plot", tmp_path / "fig7.png", "--cache-dir", tmp_path / "cache")
    assert result.returncode == 0, result.stderr
    assert "der(C_R)" in result.stdout and "40 cells on C_R" in result.stdout
    document = json.loads(out.read_text())
    row = document["report"]["equations"][0]
    assert row["pieces"] == 40 and row["rms"] < 0.004 and row["max_abs"] < 0.015
    assert document["model"]["provenance"]["fmu_sha256"] and document["report"]["ipopt_status"] == "Solve_Succeeded"
    assert (tmp_path / "fig7.png").stat().st_size > 10000
    again = _cli("identify", "--cache-dir", tmp_path / "cache")
    assert again.returncode == 0 and "read from the cache" in again.stdout


def test_identified_model_against_the_equations(tmp_path):
    """The PWA built from FMU samples approximates eq. 56 itself (an independent reference)."""
    scenario = load_scenario("siso_paper")
    with open_plant(scenario.plant) as plant:
        model = identify_plant(scenario, plant, cache_dir=tmp_path).model
    rng = np.random.default_rng(5)
    z = np.column_stack([rng.uniform(0, 1, 2000), rng.uniform(0, 3000, 2000)])
    exact = np.array([siso_rhs(p[:1], p[1:]) for p in z])
    error = model.evaluate(z) - exact
    assert np.sqrt(np.mean(error**2)) < 0.004
    # the scenario's partition is continuous where Q = 0 (reference continuity, docs/scheduling.md)
    assert model.continuity == "reference" and model.reference[1] == 0.0
    assert model.n_states == 1 and model.input_names == ("C_R", "Q")


def test_cache_key_follows_the_settings(tmp_path):
    scenario_file = tmp_path / "coarse.toml"
    scenario_file.write_text((ROOT / "scenarios" / "siso_paper.toml").read_text()
                             .replace("cells = { C_R = 40 }", "cells = { C_R = 4, Q = 3 }")
                             .replace("continuity = \"reference\"", "continuity = \"full\""))
    coarse = _cli("identify", scenario_file, "--cache-dir", tmp_path / "cache")
    assert coarse.returncode == 0 and "4 x 3 cells" in coarse.stdout and "fitted" in coarse.stdout
    assert len(list((tmp_path / "cache").glob("*.json"))) == 1


def _scenario_with(tmp_path, scenario_edit=None, spec_edit=None):
    spec_text = (ROOT / "plant_models" / "siso_cstr" / "plant.toml").read_text()
    if spec_edit:
        spec_text = spec_edit(spec_text)
    (tmp_path / "plant.toml").write_text(spec_text)
    scenario_text = (ROOT / "scenarios" / "siso_paper.toml").read_text().replace('spec = "siso_cstr"',
                                                                              'spec = "plant.toml"')
    if scenario_edit:
        scenario_text = scenario_edit(scenario_text)
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_text)
    return path


@pytest.mark.parametrize("scenario_edit, spec_edit, message", [
    (lambda s: s.replace("cells = { C_R = 40 }", "cells = { C_X = 10 }"), None,
     "identification.cells.C_X: not a state or input"),
    (lambda s: s.replace("C_R = 40", "C_R = 0"), None, "identification.cells.C_R: expected an integer >= 1"),
    (lambda s: s.replace('continuity = "reference"', 'continuity = "some"'), None, "identification.continuity"),
    (lambda s: s.replace("reference = { Q = 0.0 }", "reference = { Z = 0.0 }"), None, "identification.reference.Z"),
    (None, lambda s: s.replace("min = 0.0            # problem (57): 0 <= x", "min = -0.5  #"),
     "C_R: sample bound min = -0.5 is below the FMU's min 0"),
])
@pytest.mark.hostile
def test_bad_identification_input(tmp_path, scenario_edit, spec_edit, message):
    scenario = _scenario_with(tmp_path, scenario_edit, spec_edit)
    out = tmp_path / "model.json"
    result = _cli("identify", scenario, "--json", out, "--cache-dir", tmp_path / "cache")
    assert result.returncode == 2, result.stderr
    assert message in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not out.exists() and not (tmp_path / "cache").exists()  # no model file written


@pytest.mark.parametrize("corrupt", [
    lambda text: text[: len(text) // 2],                                   # cut short
    lambda text: text.replace('"format": "pwa-model/1"', '"format": "x"'),  # another file
    lambda text: text.replace('"input_names": ["C_b", "T_l", "F_l", "F_c"]', '"input_names": ["a", "b", "c", "d"]'),
    lambda text: "[1, 2, 3]",                                               # JSON of another shape
    lambda text: json.dumps({**json.loads(text), "breakpoints": [b[::-1] for b in json.loads(text)["breakpoints"]]}),
    # a piece short
    lambda text: json.dumps({**json.loads(text), "coefficients": json.loads(text)["coefficients"][:-1]}),
    lambda text: json.dumps({**json.loads(text), "partitioned": [7]}),      # a dimension the plant lacks
], ids=["cut", "format", "names", "shape", "reversed", "pieces", "dimension"])
@pytest.mark.hostile
def test_a_corrupt_cached_model_is_fitted_again(tmp_path, capsys, corrupt):
    scenario = load_scenario("mimo_paper")
    with open_plant(scenario.plant) as plant:
        first = identify_plant(scenario, plant, cache_dir=tmp_path)
        text = first.cache_file.read_text()
        assert '"input_names": ["C_b", "T_l", "F_l", "F_c"]' in text
        first.cache_file.write_text(corrupt(text))
        again = identify_plant(scenario, plant, cache_dir=tmp_path)
    assert not again.cached and "is unusable" in capsys.readouterr().err
    np.testing.assert_allclose(again.model.coefficients, first.model.coefficients, rtol=1e-6, atol=1e-9)
    with open_plant(scenario.plant) as plant:  # the cache holds a good model again
        assert identify_plant(scenario, plant, cache_dir=tmp_path).cached


def test_the_default_is_adaptive_and_the_piece_limit_is_a_setting(tmp_path):
    from orchestrator.config.scenario import DEFAULT_CELLS_PER_STATE

    base = (ROOT / "scenarios" / "mimo_paper.toml").read_text()
    assert "cells = { F_l = 8 }" in base
    (tmp_path / "default.toml").write_text(base.replace("cells = { F_l = 8 }", ""))
    default = load_scenario(tmp_path / "default.toml").identification
    assert default.method == "adaptive" and default.cells == {}
    (tmp_path / "grid.toml").write_text(base.replace("cells = { F_l = 8 }", 'method = "grid"'))
    grid = load_scenario(tmp_path / "grid.toml").identification
    assert grid.cells == {"C_b": DEFAULT_CELLS_PER_STATE, "T_l": DEFAULT_CELLS_PER_STATE}
    (tmp_path / "both.toml").write_text(base.replace("cells = { F_l = 8 }", 'cells = { F_l = 8 }\nmethod = "adaptive"'))
    with pytest.raises(SpecError, match=r"identification.cells: method 'adaptive' chooses its own cells"):
        load_scenario(tmp_path / "both.toml")
    (tmp_path / "typo.toml").write_text(base.replace("cells = { F_l = 8 }",
                                                     "[identification.adaptive]\npiece_budgett = 9"))
    with pytest.raises(SpecError, match=r"piece_budgett: unknown field \(did you mean 'piece_budget'\?\)"):
        load_scenario(tmp_path / "typo.toml")
    (tmp_path / "budget.toml").write_text(base.replace("cells = { F_l = 8 }",
                                                       "[identification.adaptive]\npiece_budget = 1"))
    with pytest.raises(SpecError, match=r"piece_budget: expected an integer >= 2"):
        load_scenario(tmp_path / "budget.toml")
    (tmp_path / "fine.toml").write_text(base.replace("cells = { F_l = 8 }", "cells = { C_b = 40, T_l = 40 }"))
    with pytest.raises(SpecError, match=r"40 x 40 = 1600 cells, above the limit 1000 .* or raise "
                                        r".*identification.max_pieces"):
        load_scenario(tmp_path / "fine.toml")
    (tmp_path / "raised.toml").write_text(base.replace("cells = { F_l = 8 }",
                                                       "cells = { C_b = 40, T_l = 40 }\nmax_pieces = 2000"))
    assert load_scenario(tmp_path / "raised.toml").identification.max_pieces == 2000


def test_a_changed_margin_product_or_output_refits(tmp_path):
    """The adaptive fit aims at the grades: its cache entry changes with the margins, the products it is anchored at
    and the quality outputs; the same inputs read the entry back."""
    base = (ROOT / "scenarios" / "mimo_paper.toml").read_text().replace("cells = { F_l = 8 }", "")
    spec_text = (ROOT / "plant_models" / "mimo_cstr" / "plant.toml").read_text()
    variants = {"same": (base, spec_text),
                "margin": (base.replace("T_l = 2.0 }", "T_l = 1.0 }"), spec_text),
                "product": (base, spec_text.replace("x = { C_b = 1.0, T_l", "x = { C_b = 1.01, T_l")),
                "output": (base, spec_text.replace("[[inputs]]", '[[outputs]]\nname = "der(C_b)"\nmin = -1.0\n'
                                                                  'max = 1.0\n\n[[inputs]]', 1))}
    files = {}
    for name, (scenario_text, spec) in variants.items():
        folder = tmp_path / name
        folder.mkdir()
        (folder / "plant.toml").write_text(spec)
        (folder / "scenario.toml").write_text(scenario_text.replace('spec = "mimo_cstr"', 'spec = "plant.toml"'))
        scenario = load_scenario(folder / "scenario.toml")
        with open_plant(scenario.plant) as plant:
            files[name] = identify_plant(scenario, plant, cache_dir=tmp_path / "cache")
    assert files["same"].cached is False
    for name in ("margin", "product", "output"):
        assert not files[name].cached and files[name].cache_file != files["same"].cache_file, name
    scenario = load_scenario(tmp_path / "same" / "scenario.toml")
    with open_plant(scenario.plant) as plant:
        assert identify_plant(scenario, plant, cache_dir=tmp_path / "cache").cached
    assert files["output"].model.output_map.names == ("der(C_b)",) and files["same"].model.output_map is None
