"""The re-planning policy study: drawn disturbances and market events on both paper cases, every draw run
under each ``[scheduling] replan`` policy on the FMU (the sweep engine, :mod:`orchestrator.app.sweep`).

Six families of draws, each a sweep whose policy axis is paired (every policy meets the same draws):

- SISO: a pulse on C_R of size U(-0.1, 0.1) mol/L at U(0.5, 40) h (siso_paper's disturbance moved);
- MIMO, C_b: a pulse of U(-0.3, 0.3) mol/L at U(0.1, 9) h (scenario mimo_pulse);
- MIMO, T_l: a pulse of U(-15, 15) K at U(0.1, 9) h (mimo_pulse, the input switched to d_T_l);
- MIMO, market: A's demand rate set to U(55, 330) L/h at U(0.5, 8) h (mimo_market's event moved);
- MIMO through its instruments (T_l every step, C_b from an analyzer 0.4 h late: the loop works from its
  estimate), unmeasured: a feed upset, C_a0 stepped by U(-0.3, -0.05) mol/L (1.25-7.5 % low) at U(0.5, 8) h
  (scenario mimo_analyzer_upset), and a pulse on C_b of U(-0.3, 0.3) mol/L at U(0.1, 9) h (mimo_analyzer_pulse).

Every case is one cycle, judged from what the plant did (:func:`solvers.scheduling.realized_accounting`):
the least-delivered product's share of its demand on spec, the realized profit with the shortfall priced
(default: at the product's price), the re-plans and their planning time.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from orchestrator.pipeline import Pipeline
from orchestrator.pipeline.planning import plan_cycle_original
from orchestrator.pipeline.plant_check import plant_check
from orchestrator.config.scenario import scenario_source
from orchestrator.app.sweep import run_sweep
from orchestrator.config.sweep import Axis, RandomField, SweepSpec, case_scenario, expand
from solvers.errors import SolverFailure
from viz.figures import plot_policy_pareto

from .tables import row

__all__ = ["POLICIES", "policy_sweeps", "policy_study", "policy_table", "policy_section", "optimum_share"]

POLICIES = ("threshold", "delivery", "both", "none")
#: A case delivers when its least-delivered product has at least this share of its demand on spec.
DELIVERED = 0.995


def policy_sweeps(draws: dict[str, int], seed: int = 0) -> list[SweepSpec]:
    """The families of the module docstring with `draws[family]` draws each, the policies paired."""
    paired = (Axis(("scheduling.replan",), tuple((p,) for p in POLICIES)),)
    pulse = (RandomField("disturbances[0].size", -0.3, 0.3), RandomField("disturbances[0].time", 0.1, 9.0))
    families = {
        "siso": ("siso_paper", (), (RandomField("disturbances[0].size", -0.1, 0.1),
                                    RandomField("disturbances[0].time", 0.5, 40.0))),
        "mimo_c_b": ("mimo_pulse", (), pulse),
        "mimo_t_l": ("mimo_pulse", (Axis(("disturbances[0].input",), (("d_T_l",),)),),
                     (RandomField("disturbances[0].size", -15.0, 15.0), pulse[1])),
        "mimo_market": ("mimo_market", (), (RandomField("market_events[0].demand_rate", 55.0, 330.0),
                                            RandomField("market_events[0].time", 0.5, 8.0))),
        "analyzer_feed": ("mimo_analyzer_upset", (), (RandomField("disturbances[0].size", -0.3, -0.05),
                                                      RandomField("disturbances[0].time", 0.5, 8.0))),
        "analyzer_pulse": ("mimo_analyzer_pulse", (), pulse),
    }
    return [SweepSpec(name=f"policy_{name}", base=base, grid=grid, random=random, samples=draws[name], seed=seed,
                      paired=paired) for name, (base, grid, random) in families.items() if draws.get(name)]


def policy_study(out: Path, draws: dict[str, int], *, workers: int = 2, resume: bool = True, progress=None,
                 cache_dir: Path | None = None) -> dict:
    """Run the sweeps of :func:`policy_sweeps` into ``out/<sweep>`` (resumable), then the table and the figure.

    Returns
    -------
    dict
        ``rows`` (every case), ``table`` (per policy and family: cases, delivered share, mean worst delivery,
        mean realized profit, re-plans and planning time per case), ``wall_s``, ``figure``.
    """
    out = Path(out)
    rows, wall = [], 0.0
    for spec in policy_sweeps(draws):
        outcome = run_sweep(spec, out / spec.name, workers=workers, resume=resume, progress=progress,
                            cache_dir=cache_dir)
        wall += outcome.wall_s
        failed = [r for r in outcome.rows if r["status"] != "ok"]
        if failed:
            raise SolverFailure(f"policy study: {spec.name} case {failed[0]['index']} failed: {failed[0]['error']}",
                                "failed")
        rows += [{**r, "family": spec.name.removeprefix("policy_")} for r in outcome.rows]
    table = policy_table(rows)
    figure = out / "policy_pareto.png"
    plot_policy_pareto(table, figure)
    return {"rows": rows, "table": table, "wall_s": wall, "figure": str(figure)}


def policy_table(rows: list[dict]) -> list[dict]:
    """Per policy (and per family within it): what the plant delivered and earned, and what re-planning cost."""
    table = []
    for policy in POLICIES:
        for family in ["all"] + sorted({r["family"] for r in rows}):
            mine = [r for r in rows if r["scheduling.replan"] == policy and family in ("all", r["family"])]
            if not mine:
                continue
            worst = np.array([r["worst_delivery"] for r in mine])
            table.append({"policy": policy, "family": family, "cases": len(mine),
                          "delivered_share": float(np.mean(worst >= DELIVERED)), "worst_delivery": float(worst.mean()),
                          "realized_profit": float(np.mean([r["realized_profit"] for r in mine])),
                          "replans": float(np.mean([r["reschedules"] for r in mine])),
                          "replan_s": float(np.mean([r["replan_s"] for r in mine]))})
    return table


def policy_rows_markdown(table: list[dict]) -> list[dict]:
    """The report's rows of the table (one per policy and family)."""
    return [row(f"{t['policy']}, {t['family']} ({t['cases']} cases): delivered >= {DELIVERED:.1%} / mean worst "
                "delivery / realized profit ($/h)", None,
                f"{t['delivered_share']:.1%} / {t['worst_delivery']:.2%} / {t['realized_profit']:.0f}",
                f"{t['replans']:.2f} re-plans per case, {t['replan_s']:.2f} s planning") for t in table]


def policy_section(out: Path, quick: bool, cache_dir: Path | None = None) -> dict:
    """The report's section: 8 draws per family (quick: 1 draw of SISO), every policy."""
    import shutil

    folder = out / "policy_study"
    shutil.rmtree(folder, ignore_errors=True)  # a report is computed anew
    draws = {"siso": 1} if quick else {f: 8 for f in ("siso", "mimo_c_b", "mimo_t_l", "mimo_market")}
    study = policy_study(folder, draws, resume=False, cache_dir=cache_dir)
    figure = Path(study["figure"]).name
    Path(study["figure"]).replace(out / figure)
    return {"title": "Re-planning policies (both cases, drawn disturbances and market events)",
            "rows": policy_rows_markdown(study["table"]), "figures": [figure],
            "numbers": {"table": study["table"], "cases": len(study["rows"]), "wall_s": study["wall_s"]}}


def optimum_share(draws: int = 8, families=("siso", "mimo_c_b"), seed: int = 0,
                  cache_dir: Path | None = None) -> list[dict]:
    """The share of the optimum captured: per family, the MILP's plan (plant-checked) and the original MINLP's
    plan (CasADi + Bonmin on the FMU's own f) each run on the plant with the default policy, undisturbed and
    on `draws` of the family's disturbances; a row per case with both realized profits and their ratio."""
    rows = []
    for family in families:
        spec = dataclasses.replace(policy_sweeps({family: draws}, seed)[0], paired=())
        data, path = scenario_source(spec.base_path())
        base = Pipeline(spec.base, cache_dir=cache_dir)
        model = base.model
        with plant_check(base.scenario, model, cache_dir=cache_dir) as check:
            plans = {"milp": base.plan(check=check), "minlp": plan_cycle_original(base.scenario, model)}
        quiet = dataclasses.replace(base.scenario, disturbances=(), market_events=())
        for case, scenario in [(None, quiet)] + [(c, case_scenario(data, path, c)) for c in expand(spec)]:
            row = {"family": family, "case": "undisturbed" if case is None else case.index,
                   **({} if case is None else case.assignments)}
            for label, plan in plans.items():
                pipeline = Pipeline(scenario, model=model, cache_dir=cache_dir)
                with pipeline.open_plant() as plant, plant_check(scenario, model, cache_dir=cache_dir) as check:
                    realized = pipeline.run(plant, plan, check=check).realized
                row.update({f"{label}_planned": plan.profit, f"{label}_realized": realized.profit,
                            f"{label}_worst_delivery": realized.worst_delivery})
            row["share"] = row["milp_realized"] / row["minlp_realized"]
            rows.append(row)
    return rows
