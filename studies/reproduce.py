"""`orchestrator reproduce`: the paper's tables and figures regenerated beside its numbers.

Writes DIR/report.md (tables: paper, this project, ratio or difference, note), PNG figures and
DIR/report.json with every number.  ``quick`` shrinks the expensive parts (Table 1's largest
grid, the length of the disturbance runs) so that it fits in the test suite.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from solvers.pwa import PWAModel, identify
from solvers.scheduling import Realized

from orchestrator.output import jsonable, write_atomically
from orchestrator.pipeline import Pipeline
from orchestrator.pipeline.planning import plan_cycle_original
from orchestrator.pipeline.plant_check import plant_check
from orchestrator.config.scenario import load_scenario
from viz.figures import plot_cubic_fit, plot_run, plot_transition

from .tables import row, table_markdown
from .cycle_study import free_cycle_study
from .undisturbed import realized_cycle
from .policy_study import policy_section
from .threshold_study import threshold_study
from .transition_study import PAPER_TABLE9, compare_controllers

__all__ = ["reproduce", "locate_study"]

# The paper's numbers (cases.md): Table 3 (PWA MILP column), Table 6.
PAPER_TABLE3 = {"sequence": "D-E-A-B-C", "cycle_time": 116.52, "transition_total": 54.9, "production_total": 61.62,
                "revenue": 4639.03, "raw material": 1174.48, "profit": 3464.55, "gap": 0.0119, "time_s": 334.64}
PAPER_TABLE6 = {"sequence": "C-A-B", "cycle_time": 10.0, "transition_total": 0.32, "production_total": 9.68,
                "revenue": 29211.73, "raw material": 12222.46, "utility": 829.03, "inventory": 3513.85,
                "profit": 12646.39, "gap": 0.0, "time_s": 14.1}
PAPER_TABLE3_MINLP = {"sequence": "D-E-C-A-B", "cycle_time": 116.02, "transition_total": 60.54,
                      "production_total": 55.46,
                      "revenue": 4458.95, "raw material": 993.12, "profit": 3465.83, "gap": 0.0116, "time_s": 785.72}
PAPER_TABLE1 = {10: (0.016, 0.016), 100: (0.036, 1.922), 200: (0.047, 14.266)}


# ---------------------------------------------------------------------- Fig. 2


def fig2(out: Path) -> dict:
    """The 3-piece continuous PWA of x^3 on [-2, 2] with free inner breakpoints (problem 1, formula 2)."""
    model = identify(lambda z: z[:, :1] ** 3, [[-2.0, 2.0]], [3])
    inner = model.breakpoints[0][1:-1]
    slopes = model.coefficients[:, 0, 0]
    intercepts = model.coefficients[:, 0, 1]
    plot_cubic_fit(model, out / "fig2_cubic_pwa.png")
    rows = [row("inner breakpoints", "-1.123, 1.123", f"{inner[0]:.4f}, {inner[1]:.4f}"),
            row("outer slope", 7.431, float(slopes[0])), row("middle slope", 0.757, float(slopes[1])),
            row("left intercept", 7.495, float(intercepts[0])),
            row("right intercept", -7.459, float(intercepts[2]),
                 "the paper's -7.459 is a slip: continuity at 1.123 needs -7.495")]
    return {"title": "Fig. 2 / formula 2", "rows": rows, "figures": ["fig2_cubic_pwa.png"]}


# ---------------------------------------------------------------------- Fig. 7 and Table 1


def fig7(out: Path, scenario_name: str = "siso_paper", cache_dir: Path | None = None) -> dict:
    """The SISO right-hand side (from the FMU) and the scenario's PWA."""
    from viz.figures import plot_pwa_fit

    pipeline = Pipeline(scenario_name, cache_dir=cache_dir)
    scenario = pipeline.scenario
    with pipeline.open_plant() as plant:
        model = pipeline.identify(plant)
        nx = plant.n_states
        plot_pwa_fit(model, lambda z: plant.derivatives(z[:, :nx], z[:, nx:]), out / "fig7_siso_pwa.png",
                     title="Fig. 7: SISO right-hand side and its PWA", units=scenario.plant.units())
    rows = [row("pieces", 100, model.n_pieces, "40 cells on C_R, affine in Q (docs/scheduling.md)"),
            row("RMS error of dC_R/dt", None, float(model.metrics["rms"][0]), "the paper gives none")]
    return {"title": "Fig. 7", "rows": rows, "figures": ["fig7_siso_pwa.png"]}


def locate_study(points_per_axis: int, n_points: int = 100000, n_enumerated: int = 20, seed: int = 0) -> dict:
    """Table 1: locating points in a 3-D grid by binary search against testing every cell."""
    rng = np.random.default_rng(seed)
    bounds = np.array([[0.0, 1.0]] * 3)
    breakpoints = tuple(np.sort(np.concatenate([[0.0, 1.0],
                                                rng.uniform(0.0, 1.0, points_per_axis - 2)])) for _ in range(3))
    model = PWAModel(bounds=bounds, partitioned=(0, 1, 2), breakpoints=breakpoints,
                     coefficients=np.zeros(((points_per_axis - 1) ** 3, 1, 4)))
    points = rng.random((n_points, 3)) * 0.999999
    started = time.perf_counter()
    located = model.locate(points)
    binary_us = (time.perf_counter() - started) / n_points * 1e6
    cells = np.array(np.meshgrid(*(np.arange(len(b) - 1) for b in breakpoints), indexing="ij")).reshape(3, -1).T
    lo = np.column_stack([b[cells[:, d]] for d, b in enumerate(breakpoints)])
    hi = np.column_stack([b[cells[:, d] + 1] for d, b in enumerate(breakpoints)])
    started = time.perf_counter()
    enumerated = [int(np.flatnonzero(np.all((lo <= z) & (z < hi), axis=1))[0]) for z in points[:n_enumerated]]
    enumeration_us = (time.perf_counter() - started) / n_enumerated * 1e6
    if enumerated != located[:n_enumerated].tolist():
        raise AssertionError("binary search and enumeration disagree")
    return {"points_per_axis": points_per_axis, "cells": model.n_cells, "binary_search_us_per_point": binary_us,
            "enumeration_us_per_point": enumeration_us, "speedup": enumeration_us / binary_us}


def table1(quick: bool) -> dict:
    rows, numbers = [], []
    for n in ((10, 50) if quick else (10, 100, 200)):
        result = locate_study(n, n_points=20000 if quick else 100000)
        numbers.append(result)
        paper = PAPER_TABLE1.get(n)
        note = "paper: seconds for an unstated number of points; here us per point" if paper else "(quick grid)"
        rows.append(row(f"{n} points per axis: enumeration / binary search",
                         paper[1] / paper[0] if paper else None, result["speedup"], note))
    return {"title": "Table 1: locating the LTI of a 3-D PWA", "rows": rows, "numbers": numbers, "figures": []}


# ---------------------------------------------------------------------- Tables 3 and 6


def _schedule_rows(schedule, paper: dict, realized: dict | None = None) -> list[dict]:
    """The schedule against the paper's table; with `realized` (one cycle on the FMU), what the plant made of it."""
    econ = schedule.economics
    rows = [row("sequence", paper.get("sequence"), "-".join(schedule.sequence),
                "cyclic: rotations are the same schedule"),
            row("cycle time (h)", paper.get("cycle_time"), schedule.cycle_time),
            row("total transition time (h)", paper.get("transition_total"),
                sum(s.transition_time for s in schedule.slots)),
            row("total production time (h)", paper.get("production_total"),
                sum(s.production_time for s in schedule.slots)),
            row("revenue ($/h)", paper.get("revenue"), econ.revenue, "economics: docs/scheduling.md")]
    for label, value in econ.costs.items():
        rows.append(row(f"{label} ($/h)", paper.get(label), value))
    if "inventory" in paper:
        rows.append(row("inventory ($/h)", paper.get("inventory"), econ.inventory))
    rows += [row("profit ($/h)", paper.get("profit"), econ.profit),
             row("gap", paper.get("gap"), schedule.solver.mip_gap, "this project's gap is certified"),
             row("solve time (s)", paper.get("time_s"), schedule.solver.wall_time, "paper: 1.86 GHz PC; here 2 cores")]
    if realized is not None:
        cycle = realized.cycles[0]
        made = {"total production time (h)": sum(p.hours_in_band for p in cycle.products.values()),
                "revenue ($/h)": cycle.revenue, "inventory ($/h)": cycle.inventory, "profit ($/h)": cycle.profit,
                **{f"{label} ($/h)": value for label, value in cycle.costs.items()}}
        for r in rows:
            if r["quantity"] in made:
                r["realized"] = made[r["quantity"]]
    return rows


def _realized_rows(schedule, realized: Realized, label: str) -> list[dict]:
    """The plan's profit beside what the plant made of it (and, for a checked MILP, the model's unchecked plan)."""
    rows = []
    check = schedule.solver.plant_check
    if check is not None:
        rows += [row(f"{label}: profit of the model's plan, unchecked ($/h)", None, check.planned_profit,
                      f"sequence {'-'.join(check.planned_sequence)}, certified gap {check.planned_gap:.2%} "
                      "on the PWA model"),
                 row(f"{label}: plant check ({check.rounds} round(s)) time (s)", None, check.check_time_s,
                      "every transition closed loop on the FMU, then the cycle replayed; "
                      + ("confirmed" if check.confirmed else "NOT confirmed"))]
    cycle = realized.cycles[0]
    worst = min(cycle.products.items(), key=lambda item: item[1].delivered)
    rows += [row(f"{label}: profit planned / realized on the FMU ($/h)", None,
                  f"{schedule.profit:.2f} / {cycle.profit:.2f}",
                  f"one cycle, no disturbance, fast MPC; realized "
                  f"{(cycle.profit - schedule.profit) / abs(schedule.profit):+.2%}"),
             row(f"{label}: least-delivered product on spec (share of demand)", None, worst[1].delivered,
                  f"{worst[0]}; off spec in all: {sum(p.off_spec for p in cycle.products.values()):.4g}")]
    return rows


def comparison_rows(milp, minlp, paper_minlp: dict | None, minlp_realized: Realized | None = None) -> list[dict]:
    """The original MINLP's column beside the paper's, and the MILP against it (same data, same run)."""
    rows = [{**r, "quantity": "MINLP: " + r["quantity"],
             "note": "Bonmin B-BB on a nonconvex MINLP certifies no gap" if r["quantity"] == "gap" else r["note"]}
            for r in _schedule_rows(minlp, paper_minlp or {}, minlp_realized)
            if paper_minlp is not None or r["quantity"] in ("sequence", "profit ($/h)", "solve time (s)")]
    difference = (minlp.profit - milp.profit) / abs(minlp.profit)
    paper_difference = ((PAPER_TABLE3_MINLP["profit"] - PAPER_TABLE3["profit"]) / PAPER_TABLE3_MINLP["profit"]
                        if paper_minlp is not None else None)
    speed = minlp.solver.wall_time / milp.solver.wall_time
    return rows + [
        row("MILP profit below the MINLP's (relative)", paper_difference, difference,
             ("the MILP's long transitions end on its geometric grid (steps of about 2 h near 16 h) and its PWA "
              "model differs from f; the MINLP's transition times are free (docs/scheduling.md)")
             if paper_minlp is not None else
             "the MINLP's elements (0.001 h) are shorter than the control step that the MILP's grid starts at"),
        row("MINLP time over MILP time", 785.72 / 334.64 if paper_minlp is not None else None, speed,
             "target: 10 or more; the MINLP's f is the FMU through CasADi, derivatives by finite differences")]


def _finer_model_rows(minlp, numbers: dict, cache_dir: Path | None) -> list[dict]:
    """The SISO MILP planned on the finer model (scenario siso_fine) against the same MINLP."""
    pipeline = Pipeline("siso_fine", cache_dir=cache_dir)
    with plant_check(pipeline.scenario, pipeline.model, cache_dir=cache_dir) as check:
        fine = pipeline.plan(check=check)
    numbers["milp_siso_fine"] = fine.to_dict()
    note = "siso_fine: 64 PWA cells, transition ends refined, transition MILPs in 2 processes (docs/scheduling.md)"
    return [row("MILP on the finer model: profit ($/h)", None, fine.profit, note),
            row("MILP on the finer model: profit below the MINLP's (relative)", None,
                 (minlp.profit - fine.profit) / abs(minlp.profit), "target: within 1 %"),
            row("MILP on the finer model: certified gap", None, fine.solver.mip_gap),
            row("MINLP time over the finer MILP's", None, minlp.solver.wall_time / fine.solver.wall_time,
                 "target: 10 or more")]


def schedules(original: bool = True, cache_dir: Path | None = None) -> dict:
    """Tables 3 and 6: the MILP (and, with `original`, the original MINLP) on both cases (PWA cache: `cache_dir`)."""
    out = {}
    for name, paper, paper_minlp, title in (
            ("siso_paper", PAPER_TABLE3, PAPER_TABLE3_MINLP, "Table 3: SISO integrated problem"),
            ("mimo_paper", PAPER_TABLE6, None, "Table 6: MIMO integrated problem")):
        pipeline = Pipeline(name, cache_dir=cache_dir)
        scenario, model = pipeline.scenario, pipeline.model
        with plant_check(scenario, model, cache_dir=cache_dir) as check:
            schedule = pipeline.plan(check=check)
        realized = realized_cycle(scenario, model, schedule, cache_dir)
        section = {"title": title,
                   "rows": _schedule_rows(schedule, paper, realized) + _realized_rows(schedule, realized, "MILP"),
                   "figures": [], "numbers": {"milp": schedule.to_dict(), "milp_realized": realized.to_dict()}}
        if original:
            minlp = plan_cycle_original(scenario, model)
            minlp_realized = realized_cycle(scenario, model, minlp, cache_dir)
            section["rows"] += (comparison_rows(schedule, minlp, paper_minlp, minlp_realized)
                                + _realized_rows(minlp, minlp_realized, "MINLP"))
            section["numbers"].update(minlp=minlp.to_dict(), minlp_realized=minlp_realized.to_dict())
            if name == "siso_paper":
                section["rows"] += _finer_model_rows(minlp, section["numbers"], cache_dir)
        out[name] = (scenario, model, schedule, section)
    return out


# ---------------------------------------------------------------------- Figs. 10-12: runs of both loops


def runs(out: Path, planned: dict, cache_dir: Path | None = None) -> dict:
    """Figs. 10-12 (the disturbances) and the MIMO cycle, from `run` on the FMU (both loops)."""
    rows, figures, numbers = [], [], {}
    cases = (("siso_fig10", "Fig. 10: -0.04 mol/L at 0.7 h", "absorbed", "siso_paper"),
             ("siso_fig11", "Fig. 11: -0.09 mol/L at 1.2 h", "rescheduled (to D)", "siso_paper"),
             ("siso_fig12", "Fig. 12: +0.05 mol/L at 2.6 h", "absorbed", "siso_paper"),
             ("mimo_paper", "The MIMO cycle C -> A -> B under both loops", "", "mimo_paper"))
    for name, title, paper_outcome, base in cases:
        _, model, nominal, _ = planned[base]
        pipeline = Pipeline(name, model=model, cache_dir=cache_dir)
        scenario = pipeline.scenario
        with pipeline.open_plant() as plant, plant_check(scenario, model, cache_dir=cache_dir) as check:
            result = pipeline.run(plant, nominal, check=check)
        figure = f"{name}.png"
        hours = 6.0 if name.startswith("siso") else 2.0
        plot_run(result, scenario.plant, out / figure, title, hours)
        figures.append(figure)
        outcome = ("rescheduled: " + ", ".join("-".join(r["sequence"]) for r in result.reschedules)
                   if result.reschedules else "absorbed")
        numbers[name] = {"reschedules": result.reschedules, "max_deviation": result.max_deviation,
                         "realized": result.realized.to_dict()}
        cycle = result.realized.cycles[0]
        note = (f"largest deviation {result.max_deviation:.3g}; realized profit {cycle.profit:.2f} $/h "
                f"(plan {nominal.profit:.2f}), least delivered on spec {result.realized.worst_delivery:.2%}")
        rows.append(row(title, paper_outcome or None, outcome, note))
    return {"title": "Figs. 10-12: the two loops on the FMU (and the MIMO cycle)", "rows": rows, "figures": figures,
            "numbers": numbers}


# ---------------------------------------------------------------------- Table 9, Figs. 8-9 and 14-15


def table9(out: Path, cache_dir: Path | None = None) -> dict:
    """Fast against explicit MPC per step and per transition (Table 9), and the transition figures.

    Both cases run the paper's transitions on the FMU under each controller (see
    `studies.transition_study`); FastMPC's trajectories are Figs. 8-9 (SISO 2 -> 5,
    5 -> 4) and 14-15 (MIMO 3 -> 1, 1 -> 2).
    """
    figures, numbers, rows = [], {}, []
    names = {("B", "E"): "Fig. 8", ("E", "D"): "Fig. 9", ("C", "A"): "Fig. 14", ("A", "B"): "Fig. 15"}
    for case in ("siso_paper", "mimo_paper"):
        scenario = load_scenario(case)
        result, trajectories = compare_controllers(case, cache_dir=cache_dir)
        numbers[case] = result
        for (a, b), run in trajectories.items():
            figure = f"{names[a, b].lower().replace('. ', '')}_{case.split('_')[0]}_{a}_to_{b}.png"
            plot_transition(run, scenario.plant, out / figure,
                             f"{names[a, b]}: {case.split('_')[0].upper()} transition {a} -> {b}, fast MPC on the FMU")
            figures.append(figure)
        paper, fast, explicit = PAPER_TABLE9[case], result["fast_mpc_N20"], result["explicit_mpc_N4"]
        label = case.split("_")[0].upper()
        python = result["fast_mpc_N20_python"]
        rows += [row(f"{label} fast MPC, one step (s, median)", paper["fast_step_s"], fast["step"]["median_us"] * 1e-6,
                      "N = 20, compiled step, DAQP warm-started, set up once per piece; paper: 1.86 GHz PC"),
                 row(f"{label} fast MPC, whole transition (s, median)", paper["fast_transition_s"],
                      fast["transition"]["median_us"] * 1e-6,
                      f"until the state stays in a 1 % band: {fast['transition']['settle_steps']} steps"),
                 row(f"{label} fast MPC step over its QP solver's own time", None, fast["step_over_qp_solve"],
                      "the rest: vectors, screening, the Python call (docs/mpc.md)"),
                 row(f"{label} fast MPC stepped from Python, over the compiled step", None,
                      python["step_over_compiled_step"],
                      f"backend 'piqp'; same moves (to 1e-6 of the range): {'yes' if python['same_moves'] else 'NO'}"),
                 row(f"{label} naive step (fresh qpsolvers.solve_qp) over fast MPC", None, fast["naive_over_fast"]),
                 row(f"{label} explicit MPC, one step (s, median)", paper.get("mp_step_s"),
                      explicit["step"]["median_us"] * 1e-6,
                      "N = 4, control horizon 2 (the paper's horizon is not stated); the reference preview is a "
                      "parameter (one law per piece); numba point location"),
                 row(f"{label} explicit MPC, whole transition (s, median)", paper.get("mp_transition_s"),
                      explicit["transition"]["median_us"] * 1e-6, f"{explicit['transition']['settle_steps']} steps"),
                 row(f"{label} explicit MPC regions per law (max)", paper.get("regions_3_to_1"),
                     max(explicit["regions"]),
                      f"{explicit['laws']} laws (one per piece, every reference), {explicit['offline_time_s']:.2g} s "
                      "offline (PPOPT; cached); paper: 38 regions for 3 -> 1 with a fixed target")]
    return {"title": "Table 9: fast against explicit MPC, and the transition profiles (Figs. 8-9, 14-15)",
            "rows": rows, "figures": figures, "numbers": numbers}


# ---------------------------------------------------------------------- the threshold study


# ---------------------------------------------------------------------- the report


QUICK_LEAVES_OUT = ("The original MINLP (Tables 3 and 6, CasADi + Bonmin, about 3 minutes on SISO), Table 1's largest "
                    "grids, most of the threshold sweep and of the policy study; run without --quick for them.")


def reproduce(out: Path, *, quick: bool = False, progress=None, cache_dir: Path | None = None) -> dict:
    """Regenerate the paper's tables and figures into `out` (see the module docstring), the PWA models' cache in
    `cache_dir` (default: the library's)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    sections = []

    def done(section):
        sections.append(section)
        if progress is not None:
            progress(f"{section['title']} ({time.perf_counter() - started:.0f} s)")

    done(fig2(out))
    done(fig7(out, cache_dir=cache_dir))
    done(table1(quick))
    planned = schedules(original=not quick, cache_dir=cache_dir)
    for name in ("siso_paper", "mimo_paper"):
        done(planned[name][3])
    done(table9(out, cache_dir))
    done(runs(out, planned, cache_dir))
    done(free_cycle_study(out, planned, quick, cache_dir))
    done(threshold_study(out, quick, cache_dir=cache_dir))
    done(policy_section(out, quick, cache_dir))
    wall = time.perf_counter() - started
    markdown = ["# Zhuge & Ierapetritou (2015) reproduced", "",
                f"Generated by `orchestrator reproduce{' --quick' if quick else ''}` in {wall:.0f} s. "
                "Ratios are this project over the paper; every assumption is in docs/scheduling.md.", ""]
    for section in sections:
        markdown.append(table_markdown(section["title"], section["rows"]))
        markdown.extend(f"![{f}]({f})\n" for f in section["figures"])
    if quick:
        markdown += ["### Left out of --quick", "", QUICK_LEAVES_OUT, ""]
    data = {"quick": quick, "wall_time_s": wall, "sections": sections}
    write_atomically(out / "report.json", lambda handle: json.dump(jsonable(data), handle, indent=1))
    write_atomically(out / "report.md", lambda handle: handle.write("\n".join(markdown)))
    return data

