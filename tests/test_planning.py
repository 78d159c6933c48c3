"""`orchestrator schedule` end to end, and the scenario's [scheduling] / [economics] checks."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator import load_scenario
from orchestrator.pipeline.planning import milp_settings
from plant_models import SpecError

ROOT = Path(__file__).resolve().parent.parent


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          timeout=600)


def _scenario(tmp_path, edit, name="mimo_paper"):
    text = edit((ROOT / "scenarios" / f"{name}.toml").read_text())
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def test_schedule_mimo_paper_prints_table_6_form_and_writes_json(tmp_path):
    out = tmp_path / "schedule.json"
    result = _cli("schedule", "mimo_paper", "--json", out)
    assert result.returncode == 0, result.stderr
    for label in ("sequence", "transition times", "production times", "revenue ($/h)", "raw material ($/h)",
                  "utility ($/h)", "inventory ($/h)", "profit ($/h)", "gap", "model size", "replayed open loop"):
        assert label in result.stdout
    assert "Running HiGHS" not in result.stdout
    document = json.loads(out.read_text())
    assert sorted(document["sequence"]) == ["A", "B", "C"]
    refs = document["references"]
    assert len(refs["t"]) == 500 and len(refs["x_ref"][0]) == 2 and len(refs["u_ref"][0]) == 2
    assert document["solver"]["mip_gap"] <= 0.01 and document["solver"]["method"] == "decomposition"
    pairs = {(t["source"], t["target"]) for t in document["solver"]["transitions"]}
    assert pairs == {(a, b) for a in "ABC" for b in "ABC" if a != b}
    economics = document["economics"]
    assert economics["per_cycle"]["profit"] == pytest.approx(economics["profit"] * document["cycle_time"])
    assert len(document["replay"]) == 3


def test_schedule_siso_paper_meets_the_demands(tmp_path):
    out = tmp_path / "schedule.json"
    result = _cli("schedule", "--json", out)
    assert result.returncode == 0, result.stderr
    document = json.loads(out.read_text())
    economics = document["economics"]
    for name, demand in economics["demands"].items():
        assert economics["amounts"][name] >= demand - 1e-6
    assert document["solver"]["mip_gap"] <= 0.01
    # a transition into A (the slow one, low flow) takes tens of hours; the others under ~5 h
    into_a = [s["transition_time"] for s in document["slots"] if s["product"] == "A"][0]
    assert 10 < into_a < 40
    assert document["cycle_time"] == pytest.approx(116.52)


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace("cycle_time = 10.0", "cycle_tme = 10.0"), "did you mean 'cycle_time'"),
    (lambda s: s.replace("slots = 3", "slots = 2"), "scheduling.slots: 2 slots cannot hold the 3 products"),
    (lambda s: s.replace("demand_rate = 110.0", "demand_rate = -110.0"),
     "products.A.demand_rate: expected a number >= 0"),
    (lambda s: s.replace("price = 17.0", "price = -17.0"), "products.A.price: expected a number >= 0"),
    (lambda s: s.replace("[economics.products.C]", "[economics.products.Z]"), "economics.products.Z: unknown product"),
    (lambda s: s.replace("quality_margin = { C_b = 0.05, T_l = 2.0 }", "quality_margin = { C_b = 0.05 }"),
     "quality_margin.T_l: missing"),
    (lambda s: s.replace('first_product = "C"', 'first_product = "Q"'), "first_product: 'Q' is not a product"),
    (lambda s: s.replace("[economics.inputs.F_c]", "[economics.inputs.F_x]"), "economics.inputs.F_x: not an input"),
    (lambda s: s.replace("cycle_time = 10.0", 'cycle_time = "free"'), "cycle_time_bounds: required"),
    (lambda s: s.replace("cycle_time = 10.0", 'cycle_time = "free"\ncycle_time_bounds = [50, inf]'),
     "cycle_time_bounds: expected [min, max] with 0 < min < max, both finite, got [50, inf]"),
    (lambda s: s.replace("cycle_time = 10.0", "cycle_time = 10.0\ncycle_time_bounds = [2.0, 20.0]"),
     'cycle_time_bounds: only with cycle_time = "free" (cycle_time is 10: the bounds would be ignored)'),
    (lambda s: s.replace("slots = 3", 'slots = 3\nreplan = "sometimes"'),
     "scheduling.replan: expected one of 'threshold', 'delivery', 'both', 'none', got 'sometimes'"),
    (lambda s: s.replace("slots = 3", "slots = 3\ndelivery_tolerance = 1.5"),
     "scheduling.delivery_tolerance: expected a share of the demand below 1"),
    (lambda s: s.replace("inventory_cost = 1.7", "inventory_cost = 1.7\nshortfall_price = -1"),
     "products.A.shortfall_price: expected a number >= 0"),
])
@pytest.mark.hostile
def test_bad_scheduling_input_names_the_field(tmp_path, edit, message):
    path = _scenario(tmp_path, edit)
    with pytest.raises(SpecError, match=re.escape(message)):
        load_scenario(path)


@pytest.mark.hostile
def test_infeasible_demand_is_a_one_line_error(tmp_path):
    path = _scenario(tmp_path, lambda s: s.replace("demand_rate = 110.0", "demand_rate = 5000.0"))
    out = tmp_path / "schedule.json"
    result = _cli("schedule", path, "--json", out)
    assert result.returncode == 2
    assert "infeasible" in result.stderr and "production and demand (eqs. 10-11)" in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.hostile
def test_bad_command_line_values(tmp_path):
    for args, text in ((["--gap", "2"], "--gap"), (["--time-limit", "0"], "--time-limit"),
                       (["--json", tmp_path / "missing" / "s.json"], "s.json")):
        result = _cli("schedule", "mimo_paper", *args)
        assert result.returncode == 2 and text in result.stderr.splitlines()[-1]


@pytest.mark.parametrize("path", sorted(Path("scenarios").glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_scenario_loads(path):
    scenario = load_scenario(str(path))
    assert scenario.name == path.stem


def test_siso_fine_refines_the_transition_ends():
    settings = milp_settings(load_scenario("siso_fine"))
    assert settings.refine_transition_ends and not milp_settings(load_scenario("siso_paper")).refine_transition_ends
    assert settings.workers == 2 and settings.transition_time_limit == 0.5
    assert milp_settings(load_scenario("siso_paper")).workers == 0  # automatic: one process for its size
