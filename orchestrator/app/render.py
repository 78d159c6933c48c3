"""Text rendering of what the commands did: the lines ``orchestrator`` prints (and the schedule's Markdown).

Every function returns text; the CLI prints it.  One topic: nothing here computes a result.
"""

from __future__ import annotations

from solvers.scheduling import Realized

__all__ = ["fit_report_lines", "steady_state_line", "loop_lines", "plant_check_text", "controller_line",
           "explicit_summary_line", "realized_lines", "SHORT_SHARE"]


def fit_report_lines(scenario, model, report, result) -> list[str]:
    """`identify`'s text: the partition, the fit per equation, stability and the model's steady states."""
    lines = []
    source = f"read from the cache {result.cache_file}" if result.cached else f"fitted in {report['wall_time_s']:.2f} s"
    cells = " x ".join(str(c) for c in model.cells_shape)
    lines.append(f"{scenario.name}: PWA of plant {scenario.plant.name} ({source})")
    lines.append(f"  {model.partition} partition, {cells} cells on {', '.join(report['partitioned'])} "
          f"({model.n_pieces} pieces, continuity {model.continuity}, max vertex jump {report['continuity_error']:.1e})")
    if report["ipopt_status"]:
        kept = "" if report["optimized_breakpoints_accepted"] else " (uniform breakpoints kept: optimizing did not help)"
        lines.append(f"  IPOPT: {report['ipopt_status']}, {report['ipopt_iterations']} iterations{kept}")
    if report["method"] == "adaptive":
        lines.append(f"  structure found on the {'data' if report['source'] == 'data' else 'plant'} "
              f"({report['evaluations']} evaluations of f, peak memory {report['peak_rss_mb']:.0f} MB): "
              f"split {', '.join(report['partitioned'])}")
        for line in report["structure"]:
            lines.append(f"    {line}")
        if report["path_defect_margins"] is not None:
            lines.append(f"  refinement: {report['stopped']}; model steady states along the product paths within "
                  f"{report['path_defect_margins']:.2f} margins of the plant's")
        else:
            lines.append(f"  refinement: {report['stopped']}")
    if report.get("data"):
        data = report["data"]
        lines.append(f"  from data: {data['samples']} derivative samples of {data['runs']} run(s) in {data['file']}")
    if report.get("prediction"):
        prediction = report["prediction"]
        lines.append(f"  held-out run(s) {', '.join(prediction['runs'])} predicted {prediction['steps']} steps from their "
              f"first state: RMS error {', '.join(f'{e:.3g}' for e in prediction['rms_margins'])} margins per state, "
              f"worst {prediction['worst_margins']:.3g}")
    lines.append(f"  {'equation':<12} {'pieces':>6} {'RMS error':>11} {'max |error|':>12} {'uniform RMS':>12}")
    for row in report["equations"]:
        uniform = f"{row['uniform_rms']:.4g}" if row["uniform_rms"] is not None else "-"
        lines.append(f"  {row['equation']:<12} {row['pieces']:>6} {row['rms']:>11.4g} {row['max_abs']:>12.4g} {uniform:>12}")
    stability = report["stability"]
    lines.append(f"  discrete pieces at h = {stability['sample_time']:g}: max spectral radius "
          f"{stability['max_spectral_radius']:.4f}")
    if stability["unstable_pieces"]:
        lines.append(f"  warning: {len(stability['unstable_pieces'])} piece(s) unstable at this sample step: "
              f"{stability['unstable_pieces'][:10]}")
    if stability["pieces_failing_eq54"]:
        lines.append(f"  warning: {len(stability['pieces_failing_eq54'])} piece(s) fail the necessary condition (eq. 54)")
    for row in report["steady_states"]:
        lines.append("  " + steady_state_line(row, scenario.plant.units()))
    return lines


def steady_state_line(row: dict, units: dict) -> str:
    """One product's steady-state error of the PWA model, flagged when it exceeds the quality margin."""
    if row["error"] is None:
        return f"product {row['product']}: the model has no steady state there (singular A on piece {row['piece']})"
    parts = []
    for name, error in row["error"].items():
        margin = (row["margin"] or {}).get(name)
        parts.append(f"{name} {error:+.3g} {units.get(name, '')}".rstrip()
                     + (f" (margin {margin:g})" if margin is not None else ""))
    flag = "" if row["within"] is not False else "  <- exceeds the quality margin (refine the partition near it?)"
    return f"steady state of the model at product {row['product']}: " + ", ".join(parts) + flag


def loop_lines(result, explicit_summary: dict | None, line: str) -> list[str]:
    """A loop's warnings and errors, `line`, the controller's counts and the explicit law's summary (None for
    the fast MPC)."""
    lines = [f"  {t:9.3f} h  {level:<5} {text}" for t, level, text in result.events if level != "INFO"]
    lines += [f"  {line}", controller_line(result.controller)]
    if explicit_summary is not None:
        lines.append(explicit_summary_line(explicit_summary))
    return lines



def plant_check_text(schedule) -> str:
    """What the plant check did to a plan, in two lines (empty when it was not checked)."""
    check = schedule.solver.plant_check
    if check is None:
        return "  plan not checked on the plant (scheduling.plant_check = false)"
    change = (schedule.profit - check.planned_profit) / abs(check.planned_profit)
    status = "confirmed" if check.confirmed else "NOT confirmed: " + "; ".join(check.still_late)
    lines = [f"  plant check: {check.rounds} round(s), {status}; {check.check_time_s:.2f} s on the plant "
             f"of {check.time_s:.2f} s",
             f"  model's plan {'-'.join(check.planned_sequence)}: profit {check.planned_profit:.2f} $/h, gap "
             f"{check.planned_gap * 100:.2f} %; accepted plan {change:+.2%} against it (gap {schedule.solver.mip_gap * 100:.2f} % "
             "over the checked transitions)"]
    if check.not_completed:
        lines.append("  not completed on the plant: " + "; ".join(check.not_completed))
    return "\n".join(lines)


def controller_line(counts: dict) -> str:
    """One line of a run's controller counts (``RunResult.controller``, ``TrackResult.controller``)."""
    level = "  ERROR" if counts["fallbacks"] else " "
    return (f"{level} controller: {counts['steps']} steps, {counts['fallbacks']} with the previous input (no QP "
            f"solution), {counts['qp_fallbacks']} QPs solved by PIQP after DAQP reported failure")


def explicit_summary_line(summary: dict) -> str:
    """One line of :meth:`ExplicitMPC.summary`: laws, regions, memory, offline time, fallbacks, laws solved in the loop."""
    offline = summary["offline"]
    line = (f"  explicit MPC: {summary['laws']} laws, {summary['regions_total']} regions (at most "
            f"{summary['regions_max']}, {summary['trees']} with a search tree), {summary['memory_bytes'] / 1e6:.2f} MB; "
            f"offline {offline['wall_s']:.2f} s ({offline['solved']} solved, {offline['loaded']} from the cache); "
            f"{summary['fallbacks']} nearest-region fallbacks in {summary['steps']} steps")
    if summary["law_solves_in_loop"]:
        line += f"; ERROR: {summary['law_solves_in_loop']} law(s) solved inside the loop"
    return line


def realized_lines(realized: Realized, plan_profit: float | None = None) -> list[str]:
    """The realized figures as text lines: per cycle the profit (beside the plan's), per product the delivery."""
    lines = []
    for c, cycle in enumerate(realized.cycles):
        against = ""
        if plan_profit:
            against = f" (plan {plan_profit:.2f}, {(cycle.profit - plan_profit) / abs(plan_profit):+.2%})"
        lines.append(f"  realized, cycle {c + 1} ({cycle.hours:g} h): profit {cycle.profit:.2f} $/h{against}, "
                     f"revenue {cycle.revenue:.2f} $/h, shortfall {cycle.shortfall:.2f} $/h")
        for name, p in cycle.products.items():
            lines.append(f"    {name}: on spec {p.on_spec:.6g} of demand {p.demand:.6g} ({p.delivered:.2%}), "
                         f"off spec {p.off_spec:.4g}, undelivered {p.undelivered:.4g} ({p.shortfall_cost:.6g} $), "
                         f"in band {p.hours_in_band:.3f} h, {p.hours_producing:.3f} h planned production")
        lines += [f"  short in cycle {c + 1}: {name} {p.undelivered:.4g} of its demand {p.demand:.6g} "
                  f"({1 - p.delivered:.2%}, {p.shortfall_cost:.6g} $): in its band {p.hours_in_band:.3f} h, the plan "
                  f"called {p.hours_producing:.3f} h production" for name, p in cycle.products.items()
                  if p.undelivered > SHORT_SHARE * p.demand]
    return lines


#: A product delivered below (1 - SHORT_SHARE) of its demand gets its own line in the run's summary.
SHORT_SHARE = 0.005


