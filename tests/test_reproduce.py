"""`orchestrator reproduce --quick`: the report, its figures and its numbers.

The report's test is a study (about two minutes on two cores, the suite's longest test by far): `make
test` leaves it out (``-m "not study"``) and the wheel check runs it, on the report the installed
wheel wrote (``$QUICK_REPORT``), so CI reproduces once and checks every number. Without
``$QUICK_REPORT`` it runs the command itself (``pytest -m study``).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

#: A folder holding `reproduce --quick`'s report (the wheel check's); unset: the test writes one.
QUICK_REPORT = "QUICK_REPORT"


@pytest.mark.study
def test_reproduce_quick_writes_the_report(tmp_path):
    out = Path(os.environ[QUICK_REPORT]) if os.environ.get(QUICK_REPORT) else tmp_path / "report"
    if not os.environ.get(QUICK_REPORT):
        result = subprocess.run([sys.executable, "-m", "orchestrator", "reproduce", "--quick", "--out", str(out)],
                                capture_output=True, text=True, timeout=600)
        assert result.returncode == 0, result.stderr
    markdown = (out / "report.md").read_text()
    for title in ("Fig. 2", "Fig. 7", "Table 1", "Table 3", "Table 6", "Figs. 10-12", "Threshold study",
                  "Left out of --quick", "Table 9", "fig8_siso_B_to_E.png"):
        assert title in markdown
    for figure in ("fig2_cubic_pwa.png", "fig7_siso_pwa.png", "siso_fig10.png", "siso_fig11.png", "siso_fig12.png",
                   "mimo_paper.png"):
        assert (out / figure).stat().st_size > 10000 and f"]({figure})" in markdown
    data = json.loads((out / "report.json").read_text())
    sections = {s["title"]: s for s in data["sections"]}
    fig2 = {r["quantity"]: r["project"] for r in sections["Fig. 2 / formula 2"]["rows"]}
    assert fig2["outer slope"] == pytest.approx(7.431, abs=2e-3) and fig2["middle slope"] == pytest.approx(0.757,
                                                                                                           abs=2e-3)
    runs = sections["Figs. 10-12: the two loops on the FMU (and the MIMO cycle)"]["numbers"]
    assert not runs["siso_fig10"]["reschedules"] and runs["siso_fig11"]["reschedules"]
    table6 = sections["Table 6: MIMO integrated problem"]
    mimo = {r["quantity"]: r["project"] for r in table6["rows"]}
    assert sorted(mimo["sequence"].split("-")) == ["A", "B", "C"]
    assert table6["numbers"]["milp"]["solver"]["plant_check"]["planned_sequence"] == ["C", "A", "B"]  # the model's
    realized = table6["numbers"]["milp_realized"]["cycles"][0]
    assert realized["profit"] == pytest.approx(table6["numbers"]["milp"]["economics"]["profit"], rel=0.01)
    for table in ("Table 3: SISO integrated problem", "Table 6: MIMO integrated problem"):  # planned beside realized
        profit = next(r for r in sections[table]["rows"] if r["quantity"] == "profit ($/h)")
        assert profit["realized"] == pytest.approx(profit["project"], rel=0.01)
    assert "| quantity | paper | this project (plan) | realized on the FMU | ratio | note |" in markdown
    free = sections["Free cycle time: profit per hour against T_c (MIMO)"]  # the free optimum, planned and realized
    assert (out / "free_cycle_time.png").stat().st_size > 10000 and "](free_cycle_time.png)" in markdown
    curve = free["numbers"]["curve"]
    assert 2.0 < curve["free"]["cycle_time"] < 20.0 and len(curve["free"]["dinkelbach"]) > 1
    assert curve["free"]["profit"] >= max(p for p in curve["profit"] if p is not None) - 1e-6
    plan, made = free["numbers"]["mimo_free_cycle"]["plan"], free["numbers"]["mimo_free_cycle"]["realized"]
    assert made["cycles"][0]["profit"] == pytest.approx(plan["economics"]["profit"], rel=0.01)
    assert made["worst_delivery"] >= 0.999
    assert plan["economics"]["profit"] > free["numbers"]["mimo_paper"]["plan"]["economics"]["profit"]
    policies = sections["Re-planning policies (both cases, drawn disturbances and market events)"]  # one SISO draw
    assert policies["numbers"]["cases"] == 4 and (out / "policy_pareto.png").stat().st_size > 10000
    assert {t["policy"] for t in policies["numbers"]["table"]} == {"threshold", "delivery", "both", "none"}
    cases = sections["Threshold study (SISO)"]["numbers"]["cases"]
    assert len(cases) == 2 and all(c["rescheduled_reschedules"] >= 1 and c["mpc_only_reschedules"] == 0 for c in cases)


@pytest.mark.hostile
def test_reproduce_refuses_a_file_as_folder(tmp_path):
    target = tmp_path / "file"
    target.write_text("x")
    result = subprocess.run([sys.executable, "-m", "orchestrator", "reproduce", "--quick", "--out", str(target)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "not a folder" in result.stderr
