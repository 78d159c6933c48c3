"""Command-line interface: ``orchestrator <command> [SCENARIO] ...``.

Every command prints a human summary; user errors print one line to stderr and exit with
status 2 (no traceback).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from contextlib import nullcontext
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np

from plant_models import PlantModelError, export_all, open_plant
from solvers.errors import SolverFailure, SolverInputError
from viz.inspect import RecordingError

from ..errors import UserError, one_line
from .live import DEFAULT_LINGER, DEFAULT_SPEED, live_session, viewer_sink
from .steering import Steering
from ..config.scenario import DEFAULT_SCENARIO, load_scenario
from ..output import check_writable, confined, jsonable, write_atomically
from .render import (fit_report_lines, loop_lines, plant_check_text, realized_lines)
from ..loops.simulate import read_input_csv, simulate_open_loop

__all__ = ["main", "build_parser", "cache_dir_argument", "COMMANDS_GROUP"]

EXIT_USER_ERROR = 2


def _cmd_new_plant(args: argparse.Namespace) -> int:
    from ..pipeline.plant_setup import new_plant_spec

    out = args.out or args.fmu.parent / "plant.toml"
    if out.exists() and not args.force:
        raise UserError(f"--out {out}: exists; choose another path or add --force")
    check_writable(out)
    disturbances = dict(_pair(item, "--disturbance", "INPUT=STATE") for item in args.disturbance)
    text = new_plant_spec(args.fmu, inputs=_names(args.inputs), disturbances=disturbances, name=args.name,
                          time_unit=args.time_unit)
    write_atomically(out, lambda handle: handle.write(text))
    print(text)
    print(f"written to {out}; next: orchestrator steady-states {out} --at NAME:INPUT=VALUE ... --write")
    return 0


def _names(text: str | None) -> list[str] | None:
    return [n.strip() for n in text.split(",") if n.strip()] if text else None


def _pair(item: str, option: str, form: str) -> tuple[str, str]:
    key, sep, value = item.partition("=")
    if not sep or not key.strip() or not value.strip():
        raise UserError(f"{option} {item!r}: expected {form}")
    return key.strip(), value.strip()


def _cmd_steady_states(args: argparse.Namespace) -> int:
    from plant_models import builtin_plants, builtin_spec, load_spec

    from ..pipeline.plant_setup import find_steady_state, product_offsets, products_toml

    spec = builtin_spec(args.spec) if args.spec in builtin_plants() else load_spec(args.spec)
    if args.write and spec.is_builtin():
        raise UserError(f"--write: {args.spec} is a built-in plant; copy its spec to write products")
    points = [_operating_point(spec, item) for item in args.at]
    with open_plant(spec) as plant:
        if not points:
            return _check_products(spec, product_offsets(plant))
        found = []
        for name, u in points:
            found.append(find_steady_state(plant, name, u))
    for point in found:
        print(f"{point.name}: x = {dict(zip(spec.state_names, np.round(point.x, 6).tolist()))} at "
              f"u = {dict(zip(spec.input_names, point.u.tolist()))}; |f| = {np.max(np.abs(point.residual)):.2g}; "
              f"{'stable' if point.stable else 'UNSTABLE'} (eigenvalues {np.round(point.eigenvalues, 4).tolist()})")
    table = products_toml(spec, found)
    if args.write:
        existing = {p.name for p in spec.products}
        clash = [p.name for p in found if p.name in existing]
        if clash:
            raise UserError(f"--write: {spec.path} already has product '{clash[0]}'")
        text = spec.path.read_text()
        write_atomically(spec.path, lambda handle: handle.write(text.rstrip("\n") + "\n\n" + table))
        print(f"{len(found)} product(s) added to {spec.path}")
    else:
        print(table)
    return 0


def _operating_point(spec, item: str) -> tuple[str, np.ndarray]:
    """``NAME:INPUT=VALUE[,INPUT=VALUE]`` -> (NAME, u), every manipulated input given."""
    name, sep, assignments = item.partition(":")
    if not sep or not name.strip():
        raise UserError(f"--at {item!r}: expected NAME:INPUT=VALUE[,INPUT=VALUE...]")
    values = _parse_assignments([a for a in assignments.split(",") if a.strip()])
    missing = [n for n in spec.input_names if n not in values]
    unknown = [n for n in values if n not in spec.input_names]
    if unknown or missing:
        raise UserError(f"--at {item!r}: " + (f"'{unknown[0]}' is not an input of plant {spec.name}" if unknown
                                              else f"input '{missing[0]}' has no value")
                        + f" (inputs: {', '.join(spec.input_names)})")
    return name.strip(), np.array([values[n] for n in spec.input_names])


def _check_products(spec, offsets: list[dict]) -> int:
    texts = [", ".join(f"{n} {v:+.3g}" for n, v in row["offset"].items()) for row in offsets]
    for row, text in zip(offsets, texts):
        print(f"product {row['product']}: the plant rests at an offset of {text} under its inputs"
              + ("" if row["steady"] else "  <- not a steady state"))
    bad = [(row, text) for row, text in zip(offsets, texts) if not row["steady"]]
    if bad:
        row, text = bad[0]
        raise UserError(f"{spec.path}: products.{row['product']}: not a steady state of the plant (it rests "
                        f"{text} away, more than 1 % of the range); find it with steady-states --at")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    for path in export_all(args.out):
        print(path)
    return 0


#: Most plant steps one command simulates (about an hour of wall time here at 40 us a step).
MAX_STEPS = 10_000_000


def _check_step_count(what: str, hours: float, step: float) -> None:
    """Refuse a run whose step count would take hours or exhaust memory, before any work."""
    if not (step > 0 and hours > 0):
        raise UserError(f"{what}: expected a positive time and step, got {hours:g} and {step:g}")
    steps = hours / step
    if steps > MAX_STEPS:
        raise UserError(f"{what}: {steps:.3g} steps, above the limit {MAX_STEPS:.0e}; run fewer or longer steps")


def _parse_assignments(items: list[str]) -> dict[str, float]:
    values = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise UserError(f"--input {item!r}: expected NAME=VALUE")
        try:
            values[name.strip()] = float(text)
        except ValueError:
            raise UserError(f"--input {item!r}: '{text}' is not a number") from None
    return values


def _cmd_simulate(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    spec = scenario.plant
    product_name = args.product or scenario.simulation.initial_product
    product = spec.product(product_name) if product_name else None
    constants = _parse_assignments(args.input)
    schedule = read_input_csv(args.input_csv) if args.input_csv else None
    step = args.step if args.step is not None else scenario.control.sample_time
    _check_step_count("--t-end / --step", args.t_end, step)
    for path in (args.csv, args.json):
        if path:
            check_writable(path)  # fail before the run, not after it
    started = time.perf_counter()
    from ..pipeline import Pipeline

    with Pipeline(scenario).open_plant(x0=None if product is None else product.x,
                                       u0=None if product is None else product.u) as plant:
        trajectory = simulate_open_loop(plant, t_end=args.t_end, step=step, constants=constants, schedule=schedule)
    wall = time.perf_counter() - started
    if args.csv:
        trajectory.write_csv(args.csv)
    final = {name: float(series[-1]) for name, series in trajectory.columns.items()}
    print(f"{scenario.name}: plant {spec.name}, {len(trajectory.time) - 1} steps of {step:g} h "
          f"from {'product ' + product_name if product_name else 'the FMU start values'} ({wall:.3f} s wall)")
    for name in spec.state_names:
        series = trajectory.columns[name]
        print(f"  {name}: start {series[0]:.6g}, end {series[-1]:.6g}, min {np.min(series):.6g}, max {np.max(series):.6g}")
    if args.csv:
        print(f"  trajectory written to {args.csv}")
    if args.json:
        summary = {"scenario": scenario.name, "plant": spec.name, "steps": len(trajectory.time) - 1, "step": step,
                   "t_end": float(trajectory.time[-1]), "final": final, "wall_time_s": wall}
        write_atomically(args.json, lambda handle: json.dump(jsonable(summary), handle, indent=2))
    return 0


def _cmd_identify(args: argparse.Namespace) -> int:
    from ..pipeline.identification import fit_report, with_trajectory_data
    from ..pipeline import Pipeline

    scenario = load_scenario(args.scenario)
    if args.from_data:
        scenario = with_trajectory_data(scenario, args.from_data)
    for path in (args.json, args.plot):
        if path:
            check_writable(path)
    pipeline = Pipeline(scenario, cache_dir=args.cache_dir, use_cache=not args.no_cache)
    with pipeline.open_plant() as plant:
        model = pipeline.identify(plant)
        result = pipeline.identification
        margin = scenario.scheduling.quality_margin if scenario.scheduling else None
        report = fit_report(model, scenario.control.sample_time, scenario.plant.products, margin)
        if args.plot:
            from viz.figures import plot_pwa_fit

            nx = plant.n_states
            plot_pwa_fit(model, lambda z: plant.derivatives(z[:, :nx], z[:, nx:]), args.plot,
                         title=f"{scenario.name}: right-hand side and its PWA", units=scenario.plant.units())
    print("\n".join(fit_report_lines(scenario, model, report, result)))
    if args.json:
        document = {"scenario": scenario.name, "report": report, "cached": result.cached, "model": model.to_dict()}
        write_atomically(args.json, lambda handle: json.dump(document, handle, indent=1))
    return 0


def _cmd_experiment(args: argparse.Namespace) -> int:
    from ..pipeline.experiment import record_step_tests

    scenario = load_scenario(args.scenario)
    check_writable(args.out)
    summary = record_step_tests(scenario, args.out, levels=args.levels, hold=args.hold, amplitude=args.amplitude,
                                step=args.step, seed=args.seed)
    print(f"{scenario.name}: {len(summary['runs'])} step-test runs, {summary['hours']:.3g} h, {summary['rows']} rows "
          f"written to {summary['file']} (the last, {summary['held_out']}, is the one identify holds out)")
    return 0


def _cmd_track(args: argparse.Namespace) -> int:
    from viz.recording import RunRecorder

    from ..loops.track import track_campaign
    from ..pipeline import Pipeline

    scenario = load_scenario(args.scenario)
    spec = scenario.plant
    if not scenario.campaign:
        raise UserError(f"{scenario.path}: no [[campaign]] entries to track")
    save = args.save or confined("runs", scenario.name, "_track.rrd")
    if args.save is None:
        save.parent.mkdir(parents=True, exist_ok=True)
    for path in (save, args.json):
        if path:
            check_writable(path)
    first = spec.product(scenario.campaign[0].product)
    session = _live_session(args, scenario.control.sample_time)
    with session or nullcontext():
        pipeline = Pipeline(scenario)
        with pipeline.open_plant(x0=first.x, u0=first.u) as plant:
            pipeline.identify(plant)
            controller = pipeline.controller(args.controller)
            with RunRecorder(save, state_names=spec.state_names, input_names=spec.input_names,
                             product_names=[p.name for p in spec.products], live=session and session.sink,
                             duration_h=sum(step.hours for step in scenario.campaign)) as recorder:
                recorder.log_schedule(_campaign_markdown(scenario))
                result = track_campaign(scenario, plant, controller, recorder=recorder, pacer=session and session.pacer)
        code = _track_summary(args, scenario, result, controller, save)
        return session.exit_status(code, result.interrupted) if session else code


def _track_summary(args, scenario, result, controller, save) -> int:
    """`track`'s text, its JSON and its exit status."""
    hours = result.hours
    print(f"{scenario.name}: tracked {len(result.time_h)} steps ({hours:g} h) with {args.controller} MPC in "
          f"{result.wall_time_s:.2f} s wall ({hours / max(result.wall_time_s, 1e-9):.0f} simulated h per s)"
          + (" - interrupted" if result.interrupted else ""))
    for index, slot in enumerate(result.slots, start=1):
        held = (f"in band from {slot.reached_h:.3g} h to the slot's end" if slot.reached
                else "not in band at the slot's end")
        print(f"  slot {index} ({slot.product}, {slot.start_h:g}-{slot.end_h:g} h): {held}; "
              f"{slot.in_band_h:.3g} h in band (band +/- {', '.join(f'{b:g}' for b in slot.band)})")
    inner = _explicit_summary(controller)
    print("\n".join(loop_lines(result, inner, f"controller solve time: median {np.median(result.solve_time_s) * 1e6:.3g} "
                                             f"us; recording: {save}")))
    if args.json:
        summary = {"scenario": scenario.name, **result.to_dict(), "recording": str(save), "explicit_mpc": inner}
        write_atomically(args.json, lambda handle: json.dump(summary, handle, indent=2))
    return 130 if result.interrupted else 0


def _cmd_schedule(args: argparse.Namespace) -> int:
    from ..pipeline import Pipeline
    from ..pipeline.planning import minlp_settings, plan_cycle_original, replay_plan, schedule_table
    from ..pipeline.plant_check import plant_check

    scenario = load_scenario(args.scenario)
    if scenario.scheduling is None:
        raise UserError(f"{scenario.path}: no [scheduling] table")
    if args.json:
        check_writable(args.json)
    if args.time_limit is not None and not args.time_limit > 0:
        raise UserError(f"--time-limit: expected a positive number of seconds, got {args.time_limit}")
    if args.gap is not None and not 0 <= args.gap < 1:
        raise UserError(f"--gap: expected a relative gap in [0, 1), got {args.gap}")
    spec = scenario.plant
    pipeline = Pipeline(scenario, time_limit=args.time_limit, gap=args.gap)
    with pipeline.open_plant() as plant:
        model = pipeline.identify(plant)
        if args.original:
            print(f"{scenario.name}: solving the original MINLP (CasADi + Bonmin on the FMU's f) ...", flush=True)
            schedule = plan_cycle_original(scenario, model, progress=_progress_printer(),
                                           settings=minlp_settings(scenario, time_limit=args.time_limit, gap=args.gap))
            if sys.stderr.isatty():
                print(file=sys.stderr)  # end the progress line
        else:
            with plant_check(scenario, model, args.controller) as check:
                schedule = pipeline.plan(progress=_progress_printer(), check=check)
        margin = np.array([scenario.scheduling.quality_margin[n] for n in spec.state_names])
        replay = replay_plan(schedule, plant, scenario.control.sample_time, margin)
    print(f"{scenario.name}: integrated schedule ({schedule.solver.method}, {schedule.solver.name})")
    print(schedule_table(schedule, replay))
    if not args.original:
        print(plant_check_text(schedule))
    if args.json:
        data = schedule.to_dict(scenario.control.sample_time)
        data["replay"] = [{"product": r.product, "transition_end_state": r.transition_end_state.tolist(),
                           "transition_end_excess": r.transition_end_excess.tolist(),
                           "slot_end_state": r.production_end_state.tolist(),
                           "slot_end_excess": r.production_end_excess.tolist()} for r in replay]
        write_atomically(args.json, lambda handle: json.dump(jsonable(data), handle, indent=1))
        print(f"  schedule written to {args.json}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from solvers.scheduling import PlanEconomics
    from viz.recording import RunRecorder

    from ..pipeline import Pipeline
    from ..pipeline.plant_check import plant_check

    from ..config.scenario import RunEvents, load_run_events, with_events

    scenario = load_scenario(args.scenario)
    if scenario.scheduling is None:
        raise UserError(f"{scenario.path}: no [scheduling] table (the run needs the outer loop)")
    replayed = load_run_events(args.events, scenario.plant) if args.events else RunEvents()
    scenario = with_events(scenario, replayed)
    if args.cycles < 1:
        raise UserError(f"--cycles: expected at least 1, got {args.cycles}")
    if scenario.scheduling.cycle_time is not None:
        _check_step_count("--cycles x scheduling.cycle_time / control.sample_time",
                          args.cycles * scenario.scheduling.cycle_time, scenario.control.sample_time)
    save = args.save or confined("runs", scenario.name, ".rrd")
    if args.save is None:
        save.parent.mkdir(parents=True, exist_ok=True)
    events_file = save.with_name(save.stem + ".events.toml")
    for path in (save, args.json) + ((events_file,) if args.live is not None else ()):
        if path:
            check_writable(path)
    spec = scenario.plant
    progress = _progress_printer()
    session = _live_session(args, scenario.control.sample_time)  # checked before any work
    steering = Steering(spec, session.pacer) if session else None
    with session or nullcontext():
        live = session.sink if session else viewer_sink(spawn=args.spawn, connect=args.connect, serve=args.serve,
                                                        public=args.serve_public)
        pipeline = Pipeline(scenario)
        with pipeline.open_plant() as plant:
            model = pipeline.identify(plant)
            controller = pipeline.controller(args.controller)  # the explicit laws: all offline, here
            with plant_check(scenario, model, args.controller) as check:
                nominal = pipeline.plan(progress=progress, check=check)
                economics = PlanEconomics.from_problem(pipeline.problem, nominal.cycle_time).to_dict()
                with RunRecorder(save, state_names=spec.state_names, input_names=spec.input_names,
                                 product_names=[p.name for p in spec.products], live=live, economics=economics,
                                 duration_h=args.cycles * nominal.cycle_time) as recorder:
                    recorder.log_schedule(nominal.to_markdown("nominal schedule"))
                    if steering is not None:
                        steering.start()
                    result = pipeline.run(plant, nominal, controller=args.controller, check=check, cycles=args.cycles,
                                          recorder=recorder, progress=_step_printer(scenario.control.sample_time),
                                          pacer=session and session.pacer, steering=steering)
                    if steering is not None:
                        steering.closed = True
        code = _run_summary(args, scenario, pipeline, nominal, result, controller, save)
        if result.operator_events:
            _write_events(events_file, replayed + result.operator_events, scenario.name, len(result.commands))
        return session.exit_status(code, result.interrupted) if session else code


def _write_events(path: Path, events, scenario_name: str, commands: int) -> None:
    """The run's events file (what ``run SCENARIO --events PATH`` replays), written atomically."""
    header = (f"Events of a live run of {scenario_name}: the events it replayed and {commands} operator command(s).\n"
              f"Replay: orchestrator run {scenario_name} --events {path}")
    write_atomically(path, lambda handle: handle.write(events.to_toml(header)))
    print(f"  operator commands: {commands}, saved as events to {path} (replay: orchestrator run {scenario_name} "
          f"--events {path})")


def _run_summary(args, scenario, pipeline, nominal, result, controller, save) -> int:
    """`run`'s text, its JSON and its exit status."""
    identified, planned = pipeline.timings["identification"], pipeline.timings["first_schedule"]
    hours = result.hours
    loop = result.wall_time_s - result.plan_time_s
    print(f"{scenario.name}: {args.cycles} cycle(s) of {nominal.cycle_time:g} h, nominal sequence "
          f"{'-'.join(nominal.sequence)} (profit {nominal.profit:.2f} $/h, gap {nominal.solver.mip_gap * 100:.2f} %)")
    print(plant_check_text(nominal))
    print(f"  identification {identified:.2f} s, first schedule {planned:.2f} s, loop {loop:.2f} s for {len(result.time_h)} "
          f"steps ({hours / max(loop, 1e-9):.0f} simulated h per s), re-planning {result.plan_time_s:.2f} s"
          + (" - interrupted" if result.interrupted else ""))
    inner = _explicit_summary(controller)
    print("\n".join(loop_lines(result, inner, f"reschedules: {len(result.reschedules)}; largest deviation "
                                             f"{result.max_deviation:.3g}; recording: {save}")))
    print("\n".join(realized_lines(result.realized, nominal.profit)))
    if args.json:
        summary = {"scenario": scenario.name, "cycles": args.cycles, **result.to_dict(),
                   "nominal": nominal.to_dict(), "identification_s": identified, "first_schedule_s": planned,
                   "loop_s": loop, "recording": str(save), "explicit_mpc": inner}
        write_atomically(args.json, lambda handle: json.dump(jsonable(summary), handle, indent=1))
    if result.error:
        print(f"error: {result.error}", file=sys.stderr)
        return EXIT_USER_ERROR
    return 130 if result.interrupted else 0


def _explicit_summary(controller) -> dict | None:
    """The explicit MPC's summary (None for the fast MPC)."""
    from solvers.mpc import ExplicitMPC

    return controller.summary() if isinstance(controller, ExplicitMPC) else None


def _live_session(args, sample_time: float):
    """`--live`'s session (None without it), its options checked before any work."""
    others = bool(getattr(args, "spawn", False) or getattr(args, "connect", None) or getattr(args, "serve", None))
    return live_session(args.live, args.speed, args.linger, args.serve_public, sample_time, other_sinks=others)


def _progress_printer():
    """A one-line progress display for long solves (transitions, then HiGHS's bound and gap), on a terminal only."""
    if not sys.stderr.isatty():
        return None

    def show(info: dict) -> None:
        if info.get("stage") == "transitions":
            a, b = info["pair"]
            text = f"transitions {info['done']}/{info['total']} ({a} -> {b}), {info['time']:.1f} s"
        elif info.get("stage") == "bonmin":
            text = f"Bonmin branch and bound, {info['time']:.0f} s"
        else:
            text = f"HiGHS {info['time']:.1f} s: profit {info['objective']:.6g}, bound {info['bound']:.6g}, gap {info['gap'] * 100:.2f} %"
        print(f"\r  {text:<78}", end="", file=sys.stderr, flush=True)
        if info.get("stage") == "transitions" and info["done"] == info["total"]:
            print(file=sys.stderr)
    return show


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep import expand, load_sweep, run_sweep

    spec = load_sweep(args.sweep)
    if args.workers < 1:
        raise UserError(f"--workers: expected at least 1, got {args.workers}")
    out = args.out or confined(Path("runs") / "sweeps", spec.name)
    cases = expand(spec)
    where = f"scheduler {args.scheduler}" if args.scheduler else f"{args.workers} local worker(s)"
    print(f"sweep {spec.name}: {len(cases)} cases on {where}, rows in {out / 'rows.csv'}", flush=True)
    outcome = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                        progress=_sweep_printer())
    print(f"  {outcome.ran} ran, {outcome.skipped} already done, {outcome.failed} failed, {outcome.wall_s:.1f} s"
          + (" - interrupted (every finished row kept)" if outcome.interrupted else ""))
    if outcome.rows:
        print(f"  table {out / 'results.parquet'}, summary {out / 'summary.md'}, figure {out / 'summary.png'}")
    return 130 if outcome.interrupted else 0


def _sweep_printer():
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


def _step_printer(h: float):
    """Progress of a co-simulation on a terminal: step count and simulated time."""
    if not sys.stderr.isatty():
        return None

    def show(step: int, total: int) -> None:
        end = "\n" if step >= total else ""
        print(f"\r  co-simulation: step {step}/{total} ({step * h:.1f} h)", end=end, file=sys.stderr, flush=True)
    return show


def _campaign_markdown(scenario) -> str:
    rows = [f"| {i + 1} | {step.product} | {step.hours:g} |" for i, step in enumerate(scenario.campaign)]
    return "\n".join([f"## {scenario.name}: tracked campaign", "", "| slot | product | hours |", "|---|---|---|", *rows])


def _cmd_inspect(args: argparse.Namespace) -> int:
    from viz.inspect import export_csv, read_recording, summarize

    if args.csv:
        _check_csv_folder(args.csv)
    recording = read_recording(args.recording, partial=args.partial)
    summary = summarize(recording)
    if not recording.complete:
        print(f"warning: {args.recording} was cut short; what follows is what it holds", file=sys.stderr)
    if args.csv:
        written = export_csv(recording, args.csv)
        summary["csv_files"] = [str(p) for p in written]
    if args.json:
        print(json.dumps(jsonable(summary), indent=2))
        return 0
    print(f"{args.recording}: {summary['steps']} steps over {summary['duration_h']:.3g} h")
    print(f"  products made, in order: {summary['products_made']}; PWA piece switches: {summary['piece_switches']}")
    for event in summary["events"]:
        print(f"  {event['time_h']:8.3f} h  {event['level']:<5} {event['text']}")
    for name, worst in summary["largest_deviation"].items():
        print(f"  largest |{name} - reference|: {worst['max_abs']:.4g} at {worst['at_h']:.3g} h")
    if summary["realized"] is not None:
        print("  read from the recording:")
        for line in realized_lines(summary["realized"]):
            print(line)
    predictions = summary["predictions"]
    if predictions:
        errors = ", ".join(f"{name} max {e['max_abs']:.3g} (mean {e['mean_abs']:.3g})"
                           for name, e in predictions["horizon_error"].items())
        print(f"  MPC predictions: {predictions['windows']} of {predictions['horizon_steps']} steps, every "
              f"{predictions['every_steps']} steps; error at the horizon's end against the plant: {errors}")
    timing = summary["controller_time_us"]
    if timing:
        print(f"  controller time: median {timing['median']:.1f} us, p99 {timing['p99']:.1f} us")
    if args.csv:
        print(f"  {len(summary['csv_files'])} CSV files written to {args.csv}")
    return 0


def _check_csv_folder(folder: Path) -> None:
    """The CSV folder exists or can be made, and can be written (before the recording is read)."""
    if folder.exists() and not folder.is_dir():
        raise UserError(f"--csv {folder}: is a file, expected a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UserError(f"--csv {folder}: cannot create the folder ({error.strerror})") from None
    check_writable(folder / "events.csv")


def _live_arguments(command) -> None:
    command.add_argument("--live", nargs="?", const="127.0.0.1:9090", metavar="HOST:PORT",
                         help="serve Rerun's web viewer (page on PORT, the stream on PORT + 1; default 127.0.0.1:9090) "
                              "and pace the loop; prints the URL to open")
    command.add_argument("--speed", metavar="X", help=f"with --live: simulated hours per wall second (default "
                                                      f"{DEFAULT_SPEED:g}: a SISO cycle in about two minutes) or 'max'")
    command.add_argument("--linger", type=float, metavar="S", help=f"with --live: keep serving S seconds after the "
                                                                   f"loop (default {DEFAULT_LINGER:g}; Ctrl-C stops)")


COMMANDS_GROUP = "orchestrator.commands"
"""The entry-point group of commands other packages add: each entry is ``add(commands)``, given the
sub-parsers, which adds its parser and sets its ``handler`` (the studies own ``reproduce`` this way)."""


def cache_dir_argument(command) -> None:
    """The ``--cache-dir`` option of a command that identifies (``main`` exports it to the environment)."""
    command.add_argument("--cache-dir", type=Path, default=None,
                         help="folder of cached PWA models (default: $ORCHESTRATOR_PWA_CACHE or build/pwa)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``orchestrator`` command."""
    parser = argparse.ArgumentParser(
        prog="orchestrator",
        description="Integrated scheduling and control of continuous processes against FMU plants.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    new_plant = commands.add_parser("new-plant", help="write a plant spec from an FMU's model description")
    new_plant.add_argument("fmu", type=Path, help="the .fmu file")
    new_plant.add_argument("--inputs", metavar="A,B", help="the manipulated inputs (default: every real input)")
    new_plant.add_argument("--disturbance", action="append", default=[], metavar="INPUT=STATE",
                           help="an input that adds to a state's derivative (repeatable)")
    new_plant.add_argument("--name", help="the plant's name (default: the FMU's model name)")
    new_plant.add_argument("--time-unit", choices=("s", "min", "h"),
                           help="the unit of the FMU's time (default: the one it declares, else h)")
    new_plant.add_argument("--out", type=Path, help="the spec to write (default: plant.toml beside the FMU)")
    new_plant.add_argument("--force", action="store_true", help="replace an existing spec")
    new_plant.set_defaults(handler=_cmd_new_plant)

    steady = commands.add_parser("steady-states", help="find a plant's steady states and write its [[products]]")
    steady.add_argument("spec", help="a plant spec file or a built-in plant's name")
    steady.add_argument("--at", action="append", default=[], metavar="NAME:INPUT=VALUE[,...]",
                        help="a product's inputs (repeatable); without --at the spec's products are checked")
    steady.add_argument("--write", action="store_true", help="append the products found to the spec file")
    steady.set_defaults(handler=_cmd_steady_states)

    export = commands.add_parser("export", help="build every plant's FMU from its C sources and validate it")
    export.add_argument("--out", type=Path, default=None, help="output folder (default: build/fmus)")
    export.set_defaults(handler=_cmd_export)

    simulate = commands.add_parser("simulate", help="run the plant open loop and write the trajectory")
    simulate.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                          help=f"scenario file or name (default: {DEFAULT_SCENARIO})")
    simulate.add_argument("--input", action="append", default=[], metavar="NAME=VALUE",
                          help="hold an FMU input at a value (repeatable)")
    simulate.add_argument("--input-csv", type=Path, metavar="CSV",
                          help="piecewise-constant input schedule: columns time,NAME,...")
    simulate.add_argument("--product", help="start at this product's steady state (default: the scenario's)")
    simulate.add_argument("--t-end", type=float, default=1.0, help="final time (default 1)")
    simulate.add_argument("--step", type=float, default=None, help="communication step (default: the sample time)")
    simulate.add_argument("--csv", type=Path, help="write the trajectory to this CSV file")
    simulate.add_argument("--json", type=Path, help="write a JSON summary")
    simulate.set_defaults(handler=_cmd_simulate)

    identify = commands.add_parser("identify", help="fit the PWA model of the plant's right-hand side")
    identify.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                          help=f"scenario file or name (default: {DEFAULT_SCENARIO})")
    identify.add_argument("--json", type=Path, help="write the fit report and the model as JSON")
    identify.add_argument("--plot", type=Path, help="write the original surface and the PWA as PNG (Fig. 7)")
    identify.add_argument("--no-cache", action="store_true", help="fit again even when a cached model exists")
    identify.add_argument("--from-data", type=Path, metavar="RUNS.csv",
                          help="fit from recorded runs (run,time_h,states,inputs; the last run held out) instead of "
                               "probing the FMU")
    identify.set_defaults(handler=_cmd_identify)

    experiment = commands.add_parser("experiment", help="run multi-level step tests around the products on the FMU "
                                                        "and write them as trajectory data")
    experiment.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                            help=f"scenario file or name (default: {DEFAULT_SCENARIO})")
    experiment.add_argument("--out", type=Path, required=True, help="CSV file to write (run,time_h,states,inputs)")
    experiment.add_argument("--levels", type=int, default=6, help="input levels per product (default 6)")
    experiment.add_argument("--hold", type=float,
                            help="hours each level is held (default: from two fastest to three slowest time "
                                 "constants at the products)")
    experiment.add_argument("--amplitude", type=float, default=0.3,
                            help="level spread, as a fraction of the span of the products' inputs (default 0.3)")
    experiment.add_argument("--step", type=float,
                            help="recording step in hours (default: a fifth of the fastest time constant)")
    experiment.add_argument("--seed", type=int, default=0, help="seed of the levels (default 0)")
    experiment.set_defaults(handler=_cmd_experiment)

    track = commands.add_parser("track", help="run the inner loop (MPC) on the FMU along the scenario's campaign")
    track.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                       help=f"scenario file or name (default: {DEFAULT_SCENARIO})")
    track.add_argument("--controller", choices=("fast", "explicit"), default="fast", help="inner-loop controller")
    track.add_argument("--save", type=Path, help="recording to write (default: runs/<scenario>_track.rrd)")
    track.add_argument("--json", type=Path, help="write a JSON summary")
    _live_arguments(track)
    track.add_argument("--serve-public", action="store_true",
                       help="allow --live on an address other machines can reach (the stream has no authentication)")
    track.set_defaults(handler=_cmd_track)

    schedule = commands.add_parser("schedule", help="solve the integrated scheduling and control problem (outer loop)")
    schedule.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                          help=f"scenario file or name (default: {DEFAULT_SCENARIO})")
    schedule.add_argument("--json", type=Path, help="write the schedule (with x_ref, u_ref on the control grid) as JSON")
    schedule.add_argument("--time-limit", type=float, default=None, help="solver time limit, s (default: the scenario's time_limit, or [scheduling.minlp] time_limit with --original)")
    schedule.add_argument("--gap", type=float, default=None, help="relative MIP gap (default: the scenario's)")
    schedule.add_argument("--original", action="store_true",
                          help="solve the original MINLP on the FMU's nonlinear f (CasADi + Bonmin) instead of the PWA MILP")
    schedule.add_argument("--controller", choices=("fast", "explicit"), default="fast",
                          help="inner-loop controller of the plant check (default fast)")
    schedule.set_defaults(handler=_cmd_schedule)

    run = commands.add_parser("run", help="co-simulate both loops against the FMU: schedule, MPC, rescheduling")
    run.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                     help=f"scenario file or name (default: {DEFAULT_SCENARIO})")
    run.add_argument("--cycles", type=int, default=1, help="production cycles to run (default 1)")
    run.add_argument("--controller", choices=("fast", "explicit"), default="fast", help="inner-loop controller")
    run.add_argument("--save", type=Path, help="recording to write (default: runs/<scenario>.rrd)")
    run.add_argument("--spawn", action="store_true", help="also stream to a spawned Rerun viewer (needs a display)")
    run.add_argument("--connect", metavar="URL", help="also stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    run.add_argument("--serve", nargs="?", const="127.0.0.1:9876", metavar="HOST:PORT",
                     help="also serve the stream over gRPC (default 127.0.0.1:9876; loopback only, see --serve-public)")
    run.add_argument("--serve-public", action="store_true",
                     help="allow --serve on an address other machines can reach (the stream has no authentication)")
    run.add_argument("--json", type=Path, help="write a JSON summary")
    run.add_argument("--events", type=Path, metavar="RUN.events.toml",
                     help="add the events of this file (a live run's operator commands, or any [[disturbances]], "
                          "[[market_events]] and [[replans]]) to the scenario's")
    _live_arguments(run)
    run.set_defaults(handler=_cmd_run)

    sweep = commands.add_parser("sweep", help="run many cases of a scenario on Dask (local workers or a cluster)")
    sweep.add_argument("sweep", type=Path, help="the sweep file (TOML)")
    sweep.add_argument("--workers", type=int, default=2, help="local worker processes (default 2)")
    sweep.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786")
    sweep.add_argument("--out", type=Path, help="results folder (default runs/sweeps/<name>)")
    sweep.add_argument("--resume", action="store_true",
                       help="add to a folder holding another definition's rows (its finished cases are skipped)")
    sweep.set_defaults(handler=_cmd_sweep)

    for command in (identify, track, schedule, run, sweep):
        cache_dir_argument(command)
    for entry in entry_points(group=COMMANDS_GROUP):  # the studies' commands (``reproduce``)
        entry.load()(commands)

    inspect = commands.add_parser("inspect", help="summarize a run's Rerun recording (read from the .rrd itself)")
    inspect.add_argument("recording", type=Path, help="the .rrd file")
    inspect.add_argument("--json", action="store_true", help="print the summary as JSON")
    inspect.add_argument("--csv", type=Path, metavar="DIR", help="export every series as CSV into DIR")
    inspect.add_argument("--partial", action="store_true",
                         help="read a recording that was cut short (no closing record) up to its last complete message")
    inspect.set_defaults(handler=_cmd_inspect)
    return parser


class _Terminated(KeyboardInterrupt):
    """SIGTERM, delivered like Ctrl-C: runs keep what they did and close their recordings."""


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (see :func:`_main`).

    A process that loaded an FMU running Python inside it (pythonfmu, pythonfmu3) ends here with
    ``os._exit`` once its output is flushed: those FMUs' runtimes free Python objects after the
    interpreter has shut down and corrupt the heap at exit now and then (every file is written
    and closed by then). The exit status is the same either way.
    """
    import os

    from plant_models.fmu_archive import embedded_python_loaded

    status = _main(argv)
    if embedded_python_loaded() and argv is None:  # only as the program itself, never inside a caller
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


def _main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (130 after Ctrl-C, 143 after SIGTERM)."""
    import signal
    import threading

    import os

    args = build_parser().parse_args(argv)
    # Rerun's reader logs a truncated file's last message as a warning line of its own; the
    # closing-record check reports it instead, in one line (a user's RUST_LOG wins)
    os.environ.setdefault("RUST_LOG", "warn,re_log_encoding=error")
    if getattr(args, "cache_dir", None) is not None:  # for every command that identifies (workers inherit it)
        from ..pipeline.identification import CACHE_DIR_VARIABLE

        os.environ[CACHE_DIR_VARIABLE] = str(args.cache_dir.resolve())
    terminated = []
    if threading.current_thread() is threading.main_thread():
        def on_sigterm(signum, frame):
            terminated.append(signum)
            raise _Terminated()

        signal.signal(signal.SIGTERM, on_sigterm)
    try:
        status = args.handler(args)
    except (UserError, PlantModelError, SolverInputError, SolverFailure, RecordingError) as error:
        print(f"error: {one_line(error)}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("terminated" if terminated else "interrupted", file=sys.stderr)
        return 143 if terminated else 130
    except BrokenPipeError:  # the reader of our output went away (for instance `| head`)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 141
    return 143 if terminated and status == 130 else status
