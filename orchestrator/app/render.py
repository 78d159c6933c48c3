"""Text rendering of what the commands did: the lines ``orchestrator`` prints (and the schedule's Markdown).

Every function returns text (the commands print it), or shows progress on a terminal.  One topic:
nothing here computes a result.
"""

from __future__ import annotations

import sys

import numpy as np

from solvers.mpc.info import ExplicitSummary
from solvers.scheduling import Realized
from solvers.scheduling.progress import BonminProgress, TransitionProgress

from ..pipeline.chain import PipelineTimings
from ..pipeline.fit_report import FitReport, SteadyStateError

__all__ = ["fit_report_lines", "steady_state_line", "loop_lines", "plant_check_text", "controller_line",
           "explicit_summary_line", "realized_lines", "steady_state_lines", "product_offset_lines", "simulation_lines",
           "campaign_markdown", "track_lines", "run_lines", "sweep_lines", "inspect_lines", "progress_printer",
           "end_progress_line", "step_printer", "sweep_printer", "SHORT_SHARE"]


def fit_report_lines(scenario, model, report: FitReport, result) -> list[str]:
    """`identify`'s text: the partition, the fit per equation, stability and the model's steady states."""
    lines = []
    source = f"read from the cache {result.cache_file}" if result.cached else f"fitted in {report.wall_time_s:.2f} s"
    cells = " x ".join(str(c) for c in model.cells_shape)
    lines.append(f"{scenario.name}: PWA of plant {scenario.plant.name} ({source})")
    lines.append(f"  {model.partition} partition, {cells} cells on {', '.join(report.partitioned)} "
          f"({model.n_pieces} pieces, continuity {model.continuity}, max vertex jump {report.continuity_error:.1e})")
    if report.ipopt_status:
        kept = ("" if report.optimized_breakpoints_accepted
                else " (uniform breakpoints kept: optimizing did not help)")
        lines.append(f"  IPOPT: {report.ipopt_status}, {report.ipopt_iterations} iterations{kept}")
    if report.method == "adaptive":
        lines.append(f"  structure found on the {'data' if report.source == 'data' else 'plant'} "
              f"({report.evaluations} evaluations of f, peak memory {report.peak_rss_mb:.0f} MB): "
              f"split {', '.join(report.partitioned)}")
        for line in report.structure:
            lines.append(f"    {line}")
        if report.path_defect_margins is not None:
            lines.append(f"  refinement: {report.stopped}; model steady states along the product paths within "
                  f"{report.path_defect_margins:.2f} margins of the plant's")
        else:
            lines.append(f"  refinement: {report.stopped}")
    if report.data:
        data = report.data
        lines.append(f"  from data: {data.samples} derivative samples of {data.runs} run(s) in {data.file}")
    if report.prediction:
        prediction = report.prediction
        lines.append(f"  held-out run(s) {', '.join(prediction.runs)} predicted {prediction.steps} steps from "
                     f"their "
              f"first state: RMS error {', '.join(f'{e:.3g}' for e in prediction.rms_margins)} margins per state, "
              f"worst {prediction.worst_margins:.3g}")
    lines.append(f"  {'equation':<12} {'pieces':>6} {'RMS error':>11} {'max |error|':>12} {'uniform RMS':>12}")
    for row in report.equations:
        uniform = f"{row.uniform_rms:.4g}" if row.uniform_rms is not None else "-"
        lines.append(f"  {row.equation:<12} {row.pieces:>6} {row.rms:>11.4g} {row.max_abs:>12.4g} "
                     f"{uniform:>12}")
    stability = report.stability
    lines.append(f"  discrete pieces at h = {stability.sample_time:g}: max spectral radius "
          f"{stability.max_spectral_radius:.4f}")
    if stability.unstable_pieces:
        lines.append(f"  warning: {len(stability.unstable_pieces)} piece(s) unstable at this sample step: "
              f"{stability.unstable_pieces[:10]}")
    if stability.pieces_failing_eq54:
        lines.append(f"  warning: {len(stability.pieces_failing_eq54)} piece(s) fail the necessary condition (eq. "
                     f"54)")
    for row in report.steady_states:
        lines.append("  " + steady_state_line(row, scenario.plant.units()))
    return lines


def steady_state_line(row: SteadyStateError, units: dict) -> str:
    """One product's steady-state error of the PWA model, flagged when it exceeds the quality margin."""
    if row.error is None:
        return f"product {row.product}: the model has no steady state there (singular A on piece {row.piece})"
    parts = []
    for name, error in row.error.items():
        margin = (row.margin or {}).get(name)
        parts.append(f"{name} {error:+.3g} {units.get(name, '')}".rstrip()
                     + (f" (margin {margin:g})" if margin is not None else ""))
    flag = "" if row.within is not False else "  <- exceeds the quality margin (refine the partition near it?)"
    return f"steady state of the model at product {row.product}: " + ", ".join(parts) + flag


def loop_lines(result, explicit_summary: ExplicitSummary | None, line: str) -> list[str]:
    """A loop's warnings and errors, `line`, the controller's counts and the explicit law's summary (None for
    the fast MPC)."""
    lines = [f"  {e.time:9.3f} h  {e.level:<5} {e.text}" for e in result.events if e.level != "INFO"]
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
             f"{check.planned_gap * 100:.2f} %; accepted plan {change:+.2%} against it (gap "
             f"{schedule.solver.mip_gap * 100:.2f} % "
             "over the checked transitions)"]
    if check.not_completed:
        lines.append("  not completed on the plant: " + "; ".join(check.not_completed))
    return "\n".join(lines)


def controller_line(counts) -> str:
    """One line of a run's controller counts (``RunResult.controller``, ``TrackResult.controller``)."""
    level = "  ERROR" if counts.fallbacks else " "
    return (f"{level} controller: {counts.steps} steps, {counts.fallbacks} with the previous input (no QP "
            f"solution), {counts.qp_fallbacks} QPs solved by PIQP after DAQP reported failure")


def explicit_summary_line(summary: ExplicitSummary) -> str:
    """One line of :meth:`ExplicitMPC.summary`: laws, regions, memory, offline time, fallbacks, laws solved in
    the loop."""
    offline = summary.offline
    line = (f"  explicit MPC: {summary.laws} laws, {summary.regions_total} regions (at most "
            f"{summary.regions_max}, {summary.trees} with a search tree), {summary.memory_bytes / 1e6:.2f} "
            f"MB; "
            f"offline {offline.wall_s:.2f} s ({offline.solved} solved, {offline.loaded} from the cache); "
            f"{summary.fallbacks} nearest-region fallbacks in {summary.steps} steps")
    if summary.law_solves_in_loop:
        line += f"; ERROR: {summary.law_solves_in_loop} law(s) solved inside the loop"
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


def steady_state_lines(spec, found) -> list[str]:
    """``steady-states --at``'s text: each point found, its residual and stability."""
    def values(names, array):
        return "{" + ", ".join(f"{n}: {v:.6g}" for n, v in zip(names, array)) + "}"

    return [f"{point.name}: x = {values(spec.state_names, point.x)} at u = {values(spec.input_names, point.u)}"
            + (f", y = {values(spec.output_names, point.y)}" if spec.outputs else "")
            + f"; |f| = {np.max(np.abs(point.residual)):.2g}; {'stable' if point.stable else 'UNSTABLE'} "
            f"(eigenvalues {np.round(point.eigenvalues, 4).tolist()})" for point in found]


def product_offset_lines(offsets) -> tuple[list[str], tuple | None]:
    """``steady-states``'s check of the products (:class:`~orchestrator.pipeline.plant_setup.ProductOffset` rows): a
    line each, and the first one not at rest (with its offset's text)."""
    texts = [", ".join(f"{n} {v:+.3g}" for n, v in row.offset.items()) if not row.unsolved
             else "no steady state yet (output targets only)" for row in offsets]
    lines = [f"product {row.product}: " + (text if row.unsolved else
                                           f"the plant rests at an offset of {text} under its inputs")
             + ("" if row.steady else "  <- not a steady state") for row, text in zip(offsets, texts)]
    bad = next(((row, text) for row, text in zip(offsets, texts) if not row.steady), None)
    return lines, bad


def simulation_lines(scenario, trajectory, step: float, product: str | None, wall: float, csv) -> list[str]:
    """``simulate``'s text: the steps, and every state's start, end and range."""
    lines = [f"{scenario.name}: plant {scenario.plant.name}, {len(trajectory.time) - 1} steps of {step:g} h from "
             f"{'product ' + product if product else 'the FMU start values'} ({wall:.3f} s wall)"]
    for name in scenario.plant.state_names:
        series = trajectory.columns[name]
        lines.append(f"  {name}: start {series[0]:.6g}, end {series[-1]:.6g}, min {np.min(series):.6g}, "
                     f"max {np.max(series):.6g}")
    if csv:
        lines.append(f"  trajectory written to {csv}")
    return lines


def campaign_markdown(scenario) -> str:
    """The tracked campaign as a Markdown table (the recording's schedule document)."""
    rows = [f"| {i + 1} | {step.product} | {step.hours:g} |" for i, step in enumerate(scenario.campaign)]
    return "\n".join([f"## {scenario.name}: tracked campaign", "", "| slot | product | hours |", "|---|---|---|",
                      *rows])


def track_lines(scenario, result, controller: str, explicit: ExplicitSummary | None, save) -> list[str]:
    """``track``'s text: the loop's speed, every slot's band, the warnings and the controller."""
    hours = result.hours
    lines = [f"{scenario.name}: tracked {len(result.time_h)} steps ({hours:g} h) with {controller} MPC in "
             f"{result.wall_time_s:.2f} s wall ({hours / max(result.wall_time_s, 1e-9):.0f} simulated h per s)"
             + (" - interrupted" if result.interrupted else "")]
    names = scenario.plant.state_names + scenario.plant.output_names
    for index, slot in enumerate(result.slots, start=1):
        held = (f"in band from {slot.reached_h:.3g} h to the slot's end" if slot.reached
                else "not in band at the slot's end")
        band = ", ".join(f"{n} +/- {b:g}" for n, b in zip(names, slot.band) if np.isfinite(b))
        lines.append(f"  slot {index} ({slot.product}, {slot.start_h:g}-{slot.end_h:g} h): {held}; "
                     f"{slot.in_band_h:.3g} h in band (band {band})")
    return lines + loop_lines(result, explicit, f"controller solve time: median "
                                                f"{np.median(result.solve_time_s) * 1e6:.3g} us; recording: {save}")


def run_lines(scenario, cycles: int, timings: PipelineTimings, nominal, result, explicit: ExplicitSummary | None,
              save) -> list[str]:
    """``run``'s text: the nominal plan, its plant check, the timings, the warnings and what the plant made."""
    identified = "model given" if timings.identification is None else f"{timings.identification:.2f} s"
    loop = result.wall_time_s - result.plan_time_s
    lines = [f"{scenario.name}: {cycles} cycle(s) of {nominal.cycle_time:g} h, nominal sequence "
             f"{'-'.join(nominal.sequence)} (profit {nominal.profit:.2f} $/h, "
             f"gap {nominal.solver.mip_gap * 100:.2f} %)",
             plant_check_text(nominal),
             f"  identification {identified}, first schedule {timings.first_schedule:.2f} s, loop {loop:.2f} s for "
             f"{len(result.time_h)} steps ({result.hours / max(loop, 1e-9):.0f} simulated h per s), re-planning "
             f"{result.plan_time_s:.2f} s" + (" - interrupted" if result.interrupted else "")]
    lines += loop_lines(result, explicit, f"reschedules: {len(result.reschedules)}; largest deviation "
                                          f"{result.max_deviation:.3g}; recording: {save}")
    return lines + realized_lines(result.realized, nominal.profit)


def sweep_lines(outcome, out) -> list[str]:
    """``sweep``'s closing text: cases ran, skipped and failed, and the files."""
    lines = [f"  {outcome.ran} ran, {outcome.skipped} already done, {outcome.failed} failed, {outcome.wall_s:.1f} s"
             + (" - interrupted (every finished row kept)" if outcome.interrupted else "")]
    if outcome.rows:
        lines.append(f"  table {out / 'results.parquet'}, summary {out / 'summary.md'}, figure {out / 'summary.png'}")
    return lines


def inspect_lines(path, summary: dict, csv) -> list[str]:
    """``inspect``'s text: steps, products, events, deviations, realized figures, predictions, controller time."""
    lines = [f"{path}: {summary['steps']} steps over {summary['duration_h']:.3g} h",
             f"  products made, in order: {summary['products_made']}; PWA piece switches: {summary['piece_switches']}"]
    lines += [f"  {event['time_h']:8.3f} h  {event['level']:<5} {event['text']}" for event in summary["events"]]
    lines += [f"  largest |{name} - reference|: {worst['max_abs']:.4g} at {worst['at_h']:.3g} h"
              for name, worst in summary["largest_deviation"].items()]
    if summary["realized"] is not None:
        lines += ["  read from the recording:", *realized_lines(summary["realized"])]
    predictions = summary["predictions"]
    if predictions:
        errors = ", ".join(f"{name} max {e['max_abs']:.3g} (mean {e['mean_abs']:.3g})"
                           for name, e in predictions["horizon_error"].items())
        lines.append(f"  MPC predictions: {predictions['windows']} of {predictions['horizon_steps']} steps, every "
                     f"{predictions['every_steps']} steps; error at the horizon's end against the plant: {errors}")
    for name, e in (summary["estimation"] or {}).items():
        against = f" ({e['max_margins']:.2f} of its band's half-width {e['margin']:.4g})" if e["margin"] else ""
        lines.append(f"  estimate of {name} against the plant ({e['samples']} samples): RMS {e['rms']:.3g}, worst "
                     f"{e['max_abs']:.3g} at {e['at_h']:.3g} h{against}")
    if summary.get("account"):
        lines.append("  the loop's account at the end (from its estimate, revised by late results) against the plant: "
                     + ", ".join(f"{name} {a['believed']:.4g} believed, {a['plant']:.4g} made"
                                 f"{f' ({n} downward revisions)' if (n := a['revised_down']) else ''}"
                                 for name, a in summary["account"].items()))
    timing = summary["controller_time_us"]
    if timing:
        lines.append(f"  controller time: median {timing['median']:.1f} us, p99 {timing['p99']:.1f} us")
    if csv:
        lines.append(f"  {len(summary['csv_files'])} CSV files written to {csv}")
    return lines


# ------------------------------------------------------------------ progress on a terminal (stderr)

def progress_printer():
    """A one-line progress display for long solves (transitions, then HiGHS's bound and gap), on a terminal only."""
    if not sys.stderr.isatty():
        return None

    def show(info) -> None:
        print(f"\r  {progress_text(info):<78}", end="", file=sys.stderr, flush=True)
        if isinstance(info, TransitionProgress) and info.done == info.total:
            print(file=sys.stderr)
    return show


def progress_text(info) -> str:
    """One line of a solve's progress (:mod:`solvers.scheduling.progress`)."""
    if isinstance(info, TransitionProgress):
        a, b = info.pair
        return f"transitions {info.done}/{info.total} ({a} -> {b}), {info.time:.1f} s"
    if isinstance(info, BonminProgress):
        return f"Bonmin branch and bound, {info.time:.0f} s"
    return f"HiGHS {info.time:.1f} s: profit {info.objective:.6g}, bound {info.bound:.6g}, gap {info.gap * 100:.2f} %"


def end_progress_line() -> None:
    """End the progress line (on a terminal)."""
    if sys.stderr.isatty():
        print(file=sys.stderr)


def step_printer(h: float):
    """Progress of a co-simulation on a terminal: step count and simulated time."""
    if not sys.stderr.isatty():
        return None

    def show(step: int, total: int) -> None:
        end = "\n" if step >= total else ""
        print(f"\r  co-simulation: step {step}/{total} ({step * h:.1f} h)", end=end, file=sys.stderr, flush=True)
    return show


def sweep_printer():
    """Cases done, failed, rate and time left, on a terminal."""
    if not sys.stderr.isatty():
        return None

    def show(done: int, failed: int, total: int, elapsed: float) -> None:
        rate = done / max(elapsed, 1e-9)
        left = (total - done) / rate if rate > 0 else float("nan")
        end = "\n" if done >= total else ""
        print(f"\r  {done}/{total} cases, {failed} failed, {rate:.2f} cases/s, about {left:.0f} s left   ", end=end,
              file=sys.stderr, flush=True)
    return show
