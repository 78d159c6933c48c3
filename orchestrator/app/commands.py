"""The application: one function per ``orchestrator`` command, called by the CLI with its parsed options.

Each function checks its options (a :class:`~orchestrator.errors.UserError` naming the option, before
any work), does the command's work through the pipeline and the loops, prints the text that
:mod:`~orchestrator.app.render` composes, writes its files atomically and returns the exit status.
"""

from __future__ import annotations

import json as jsonlib
import sys
import time
from contextlib import nullcontext
from pathlib import Path

from plant_models import builtin_plants, builtin_spec, export_all, load_spec, open_plant

from ..config.scenario import RunEvents, load_run_events, load_scenario, with_events
from ..errors import UserError
from ..output import check_writable, confined, jsonable, write_atomically
from . import render
from .live import live_session, viewer_sink

__all__ = ["new_plant", "steady_states", "export", "simulate", "identify", "experiment", "track", "schedule", "run",
           "sweep", "inspect", "MAX_STEPS", "EXIT_USER_ERROR"]

EXIT_USER_ERROR = 2
"""The exit status of a user error (and of a run a plant fault stopped)."""

MAX_STEPS = 10_000_000
"""Most plant steps one command simulates (about an hour of wall time here at 40 us a step)."""


def new_plant(*, fmu: Path, inputs: str | None, disturbance: list[str], name: str | None, time_unit: str | None,
              out: Path | None, force: bool) -> int:
    """Write a plant spec from an FMU's model description."""
    from ..pipeline.plant_setup import new_plant_spec

    out = out or fmu.parent / "plant.toml"
    if out.exists() and not force:
        raise UserError(f"--out {out}: exists; choose another path or add --force")
    check_writable(out)
    disturbances = dict(_pair(item, "--disturbance", "INPUT=STATE") for item in disturbance)
    text = new_plant_spec(fmu, inputs=_names(inputs), disturbances=disturbances, name=name, time_unit=time_unit)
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


def steady_states(*, spec: str, at: list[str], write: bool) -> int:
    """Find a plant's steady states at given inputs or output targets (and append them as products), or check
    its products."""
    from ..pipeline.plant_setup import product_offsets, products_toml, steady_state_at

    plant_spec = builtin_spec(spec) if spec in builtin_plants() else load_spec(spec)
    if write and plant_spec.is_builtin():
        raise UserError(f"--write: {spec} is a built-in plant; copy its spec to write products")
    points = [_operating_point(plant_spec, item) for item in at]
    with open_plant(plant_spec) as plant:
        if not points:
            return _check_products(plant_spec, product_offsets(plant))
        found = [steady_state_at(plant, point) for point in points]
    print("\n".join(render.steady_state_lines(plant_spec, found)))
    table = products_toml(plant_spec, found)
    if not write:
        print(table)
        return 0
    clash = [p.name for p in found if p.name in {q.name for q in plant_spec.products}]
    if clash:
        raise UserError(f"--write: {plant_spec.path} already has product '{clash[0]}'")
    text = plant_spec.path.read_text()
    write_atomically(plant_spec.path, lambda handle: handle.write(text.rstrip("\n") + "\n\n" + table))
    print(f"{len(found)} product(s) added to {plant_spec.path}")
    return 0


def _operating_point(spec, item: str):
    """``NAME:INPUT=VALUE,...`` (every input given), or with output targets ``NAME:OUTPUT=TARGET,...`` (the inputs
    not given are free; ``INPUT~VALUE`` is a free input's guess) -> an OperatingPoint."""
    from ..pipeline.plant_setup import OperatingPoint

    name, sep, assignments = item.partition(":")
    form = "NAME:INPUT=VALUE[,...] or NAME:OUTPUT=TARGET[,INPUT=VALUE,INPUT~GUESS...]"
    if not sep or not name.strip():
        raise UserError(f"--at {item!r}: expected {form}")
    parts = [a for a in assignments.split(",") if a.strip()]
    guesses = _parse_assignments([a.replace("~", "=", 1) for a in parts if "~" in a], option="--at")
    values = _parse_assignments([a for a in parts if "~" not in a], option="--at")
    known = spec.input_names + spec.output_names
    unknown = [n for n in [*values, *guesses] if n not in known]
    if unknown:
        raise UserError(f"--at {item!r}: '{unknown[0]}' is not an input or output of plant {spec.name} (inputs: "
                        f"{', '.join(spec.input_names)}; outputs: {', '.join(spec.output_names) or 'none'})")
    targets = {n: v for n, v in values.items() if n in spec.output_names}
    fixed = {n: v for n, v in values.items() if n in spec.input_names}
    missing = [n for n in spec.input_names if n not in fixed]
    if missing and not targets:
        raise UserError(f"--at {item!r}: input '{missing[0]}' has no value (inputs: {', '.join(spec.input_names)}; "
                        f"or give an output target)")
    bad_guess = [n for n in guesses if n not in missing]
    if bad_guess:
        raise UserError(f"--at {item!r}: '{bad_guess[0]}~': a guess is for a free input ("
                        f"{', '.join(missing) or 'none is free'})")
    return OperatingPoint(name.strip(), fixed, targets, guesses)


def _check_products(spec, offsets) -> int:
    lines, bad = render.product_offset_lines(offsets)
    print("\n".join(lines))
    if bad:
        row, text = bad
        if row.unsolved:
            raise UserError(f"{spec.path}: products.{row.product}: given by its output targets only; find its "
                            f"steady state with steady-states --at {row.product}:OUTPUT=TARGET")
        raise UserError(f"{spec.path}: products.{row.product}: not a steady state of the plant (it rests "
                        f"{text} away, more than 1 % of the range); find it with steady-states --at")
    return 0


def export(*, out: Path | None) -> int:
    """Build every plant's FMU from its C sources and validate it."""
    for path in export_all(out):
        print(path)
    return 0


def _check_cycle_steps(loaded, cycles: int | None) -> None:
    """Refuse `cycles` cycles (None: the one the plant check replays; a free cycle time: its longest) of more steps
    than :data:`MAX_STEPS`."""
    config = loaded.scheduling
    field, hours = (("scheduling.cycle_time", config.cycle_time) if config.cycle_time is not None
                    else ("scheduling.cycle_time_bounds[1]", config.cycle_time_bounds[1]))
    _check_step_count(f"{'--cycles x ' if cycles else ''}{field} / control.sample_time", (cycles or 1) * hours,
                      loaded.control.sample_time)


def _check_step_count(what: str, hours: float, step: float) -> None:
    """Refuse a run whose step count would take hours or exhaust memory, before any work."""
    if not (step > 0 and hours > 0):
        raise UserError(f"{what}: expected a positive time and step, got {hours:g} and {step:g}")
    steps = hours / step
    if steps > MAX_STEPS:
        raise UserError(f"{what}: {steps:.3g} steps, above the limit {MAX_STEPS:.0e}; run fewer or longer steps")


def _parse_assignments(items: list[str], option: str = "--input") -> dict[str, float]:
    values = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise UserError(f"{option} {item!r}: expected NAME=VALUE")
        try:
            values[name.strip()] = float(text)
        except ValueError:
            raise UserError(f"{option} {item!r}: '{text}' is not a number") from None
    return values


def simulate(*, scenario: str, input: list[str], input_csv: Path | None, product: str | None, t_end: float,
             step: float | None, csv: Path | None, json: Path | None) -> int:
    """Run the plant open loop (held inputs or a CSV schedule) and write the trajectory."""
    from ..loops.simulate import read_input_csv, simulate_open_loop
    from ..pipeline import Pipeline

    loaded = load_scenario(scenario)
    product_name = product or loaded.simulation.initial_product
    start = loaded.plant.product(product_name) if product_name else None
    constants = _parse_assignments(input)
    schedule = read_input_csv(input_csv) if input_csv else None
    step = step if step is not None else loaded.control.sample_time
    _check_step_count("--t-end / --step", t_end, step)
    for path in (csv, json):
        if path:
            check_writable(path)  # fail before the run, not after it
    started = time.perf_counter()
    with Pipeline(loaded).open_plant(x0=None if start is None else start.x,
                                     u0=None if start is None else start.u) as plant:
        trajectory = simulate_open_loop(plant, t_end=t_end, step=step, constants=constants, schedule=schedule)
    wall = time.perf_counter() - started
    if csv:
        trajectory.write_csv(csv)
    print("\n".join(render.simulation_lines(loaded, trajectory, step, product_name, wall, csv)))
    if json:
        summary = {"scenario": loaded.name, "plant": loaded.plant.name, "steps": len(trajectory.time) - 1, "step": step,
                   "t_end": float(trajectory.time[-1]), "wall_time_s": wall,
                   "final": {name: float(series[-1]) for name, series in trajectory.columns.items()}}
        _write_json(json, summary, indent=2)
    return 0


def _write_json(path: Path, document, indent: int = 1) -> None:
    write_atomically(path, lambda handle: handle.write(jsonlib.dumps(jsonable(document), indent=indent)))


def identify(*, scenario: str, json: Path | None, plot: Path | None, no_cache: bool, from_data: Path | None,
             cache_dir: Path | None = None) -> int:
    """Fit the PWA model of the plant's right-hand side (or read it from the cache)."""
    from ..pipeline import Pipeline
    from ..pipeline.fit_report import fit_report
    from ..pipeline.identification import with_trajectory_data

    loaded = load_scenario(scenario)
    if from_data:
        loaded = with_trajectory_data(loaded, from_data)
    for path in (json, plot):
        if path:
            check_writable(path)
    pipeline = Pipeline(loaded, use_cache=not no_cache, cache_dir=cache_dir)
    with pipeline.open_plant() as plant:
        model = pipeline.identify(plant)
        bands = loaded.scheduling.quality_margin if loaded.scheduling else None
        report = fit_report(model, loaded.control.sample_time, loaded.plant.products, bands)
        if plot:
            from viz.figures import plot_pwa_fit

            nx = plant.n_states
            plot_pwa_fit(model, lambda z: plant.derivatives(z[:, :nx], z[:, nx:]), plot,
                         title=f"{loaded.name}: right-hand side and its PWA", units=loaded.plant.units())
    print("\n".join(render.fit_report_lines(loaded, model, report, pipeline.identification)))
    if json:
        document = {"scenario": loaded.name, "report": report.to_dict(), "cached": pipeline.identification.cached,
                    "model": model.to_dict()}
        _write_json(json, document)
    return 0


def experiment(*, scenario: str, out: Path, levels: int, hold: float | None, amplitude: float, step: float | None,
               seed: int) -> int:
    """Run multi-level step tests around the products on the FMU and write them as trajectory data."""
    from ..pipeline.experiment import record_step_tests

    loaded = load_scenario(scenario)
    check_writable(out)
    summary = record_step_tests(loaded, out, levels=levels, hold=hold, amplitude=amplitude, step=step, seed=seed)
    print(f"{loaded.name}: {len(summary['runs'])} step-test runs, {summary['hours']:.3g} h, {summary['rows']} rows "
          f"written to {summary['file']} (the last, {summary['held_out']}, is the one identify holds out)")
    return 0


def _recording_path(save: Path | None, name: str, suffix: str) -> Path:
    """`save`, or ``runs/<name><suffix>`` (its folder made)."""
    if save is not None:
        return save
    path = confined("runs", name, suffix)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def track(*, scenario: str, controller: str, save: Path | None, json: Path | None, live: str | None,
          speed: str | None, linger: float | None, serve_public: bool, cache_dir: Path | None = None) -> int:
    """Run the inner loop (MPC) on the FMU along the scenario's campaign."""
    from viz.recording import RunRecorder

    from ..loops.track import track_campaign
    from ..pipeline import Pipeline

    loaded = load_scenario(scenario)
    spec = loaded.plant
    if not loaded.campaign:
        raise UserError(f"{loaded.path}: no [[campaign]] entries to track")
    save = _recording_path(save, loaded.name, "_track.rrd")
    for path in (save, json):
        if path:
            check_writable(path)
    first = spec.product(loaded.campaign[0].product)
    session = live_session(live, speed, linger, serve_public, loaded.control.sample_time)
    with session or nullcontext():
        pipeline = Pipeline(loaded, cache_dir=cache_dir)
        with pipeline.open_plant(x0=first.x, u0=first.u) as plant:
            pipeline.identify(plant)
            inner = pipeline.controller(controller)
            with RunRecorder(save, state_names=spec.state_names, input_names=spec.input_names,
                             product_names=[p.name for p in spec.products], live=session and session.sink,
                             duration_h=sum(step.hours for step in loaded.campaign),
                             output_names=spec.output_names, clock_start=loaded.simulation.clock_start,
                             estimated=not loaded.measurements.state_feedback) as recorder:
                recorder.log_schedule(render.campaign_markdown(loaded))
                result = track_campaign(loaded, plant, inner, recorder=recorder, pacer=session and session.pacer,
                                        observer=pipeline.observer())
        explicit = _explicit_summary(inner)
        print("\n".join(render.track_lines(loaded, result, controller, explicit, save)))
        if json:
            _write_json(json, {"scenario": loaded.name, **result.to_dict(), "recording": str(save),
                               "explicit_mpc": explicit.to_dict() if explicit else None}, indent=2)
        code = 130 if result.interrupted else 0
        return session.exit_status(code, result.interrupted) if session else code


def schedule(*, scenario: str, json: Path | None, time_limit: float | None, gap: float | None, original: bool,
             controller: str, cache_dir: Path | None = None) -> int:
    """Solve the integrated scheduling and control problem (the outer loop), checked on the plant."""
    from ..pipeline import Pipeline
    from ..pipeline.planning import minlp_settings, plan_cycle_original, replay_plan, schedule_table
    from ..pipeline.plant_check import plant_check

    loaded = load_scenario(scenario)
    if loaded.scheduling is None:
        raise UserError(f"{loaded.path}: no [scheduling] table")
    if json:
        check_writable(json)
    if time_limit is not None and not time_limit > 0:
        raise UserError(f"--time-limit: expected a positive number of seconds, got {time_limit}")
    if gap is not None and not 0 <= gap < 1:
        raise UserError(f"--gap: expected a relative gap in [0, 1), got {gap}")
    _check_cycle_steps(loaded, None)  # the plant check replays a cycle
    pipeline = Pipeline(loaded, time_limit=time_limit, gap=gap, cache_dir=cache_dir)
    with pipeline.open_plant() as plant:
        model = pipeline.identify(plant)
        if original:
            print(f"{loaded.name}: solving the original MINLP (CasADi + Bonmin on the FMU's f) ...", flush=True)
            plan = plan_cycle_original(loaded, model, progress=render.progress_printer(),
                                       settings=minlp_settings(loaded, time_limit=time_limit, gap=gap))
            render.end_progress_line()
        else:
            with plant_check(loaded, model, controller, cache_dir=cache_dir) as check:
                plan = pipeline.plan(progress=render.progress_printer(), check=check)
        replay = replay_plan(plan, plant, loaded.control.sample_time, pipeline.problem)
    print(f"{loaded.name}: integrated schedule ({plan.solver.method}, {plan.solver.name})")
    print(schedule_table(plan, replay))
    if not original:
        print(render.plant_check_text(plan))
    if json:
        data = plan.to_dict(loaded.control.sample_time)
        data["replay"] = [replayed.to_dict() for replayed in replay]
        _write_json(json, data)
        print(f"  schedule written to {json}")
    return 0


def run(*, scenario: str, cycles: int, controller: str, save: Path | None, spawn: bool, connect: str | None,
        serve: str | None, serve_public: bool, json: Path | None, events: Path | None, live: str | None,
        speed: str | None, linger: float | None, cache_dir: Path | None = None) -> int:
    """Co-simulate both loops against the FMU: the schedule, the MPC, re-planning; the recording and the summary."""
    from solvers.scheduling import PlanEconomics
    from viz.recording import RunRecorder

    from ..pipeline import Pipeline
    from ..pipeline.plant_check import plant_check
    from .steering import Steering

    loaded = load_scenario(scenario)
    if loaded.scheduling is None:
        raise UserError(f"{loaded.path}: no [scheduling] table (the run needs the outer loop)")
    replayed = load_run_events(events, loaded.plant, loaded.products) if events else RunEvents()
    loaded = with_events(loaded, replayed)
    if cycles < 1:
        raise UserError(f"--cycles: expected at least 1, got {cycles}")
    _check_cycle_steps(loaded, cycles)
    save = _recording_path(save, loaded.name, ".rrd")
    events_file = save.with_name(save.stem + ".events.toml")
    for path in (save, json) + ((events_file,) if live is not None else ()):
        if path:
            check_writable(path)
    spec = loaded.plant
    session = live_session(live, speed, linger, serve_public, loaded.control.sample_time,
                           other_sinks=bool(spawn or connect or serve))  # checked before any work
    steering = Steering(spec, session.pacer, economics=loaded.products) if session else None
    with session or nullcontext():
        sink = session.sink if session else viewer_sink(spawn=spawn, connect=connect, serve=serve, public=serve_public)
        pipeline = Pipeline(loaded, cache_dir=cache_dir)
        with pipeline.open_plant() as plant:
            model = pipeline.identify(plant)
            pipeline.controller(controller)  # the explicit laws: all offline, here
            with plant_check(loaded, model, controller, cache_dir=cache_dir) as check:
                nominal = pipeline.plan(progress=render.progress_printer(), check=check)
                economics = PlanEconomics.from_problem(pipeline.problem, nominal.cycle_time).to_dict()
                with RunRecorder(save, state_names=spec.state_names, input_names=spec.input_names,
                                 product_names=[p.name for p in spec.products], live=sink, economics=economics,
                                 duration_h=cycles * nominal.cycle_time, output_names=spec.output_names,
                                 clock_start=loaded.simulation.clock_start,
                                 estimated=not loaded.measurements.state_feedback) as recorder:
                    recorder.log_schedule(nominal.to_markdown("nominal schedule"))
                    with steering or nullcontext():
                        result = pipeline.run(plant, nominal, controller=controller, check=check, cycles=cycles,
                                              recorder=recorder, pacer=session and session.pacer, steering=steering,
                                              progress=render.step_printer(loaded.control.sample_time))
        explicit = _explicit_summary(pipeline.controller(controller))
        print("\n".join(render.run_lines(loaded, cycles, pipeline.timings, nominal, result, explicit, save)))
        if json:
            _write_json(json, {"scenario": loaded.name, "cycles": cycles, **result.to_dict(),
                               "nominal": nominal.to_dict(), "identification_s": pipeline.timings.identification,
                               "first_schedule_s": pipeline.timings.first_schedule,
                               "loop_s": result.wall_time_s - result.plan_time_s, "recording": str(save),
                               "explicit_mpc": explicit.to_dict() if explicit else None})
        code = 0
        if result.error:
            print(f"error: {result.error}", file=sys.stderr)
            code = EXIT_USER_ERROR
        elif result.interrupted:
            code = 130
        if result.operator_events:
            _write_events(events_file, replayed + result.operator_events, scenario, len(result.commands))
        return session.exit_status(code, result.interrupted) if session else code


def _write_events(path: Path, events: RunEvents, scenario_name: str, commands: int) -> None:
    """The run's events file (what ``run SCENARIO --events PATH`` replays), written atomically; `scenario_name` is the
    scenario as it was given (a name, or a path, so that the replay line runs as printed)."""
    import shlex

    replay = f"orchestrator run {shlex.quote(str(scenario_name))} --events {shlex.quote(str(path))}"
    header = (f"Events of a live run of {scenario_name}: the events it replayed and {commands} operator command(s).\n"
              f"Replay: {replay}")
    write_atomically(path, lambda handle: handle.write(events.to_toml(header)))
    print(f"  operator commands: {commands}, saved as events to {path} (replay: {replay})")


def _explicit_summary(controller):
    """The explicit MPC's :class:`~solvers.mpc.info.ExplicitSummary` (None for the fast MPC)."""
    from solvers.mpc import ExplicitMPC

    return controller.summary() if isinstance(controller, ExplicitMPC) else None


def sweep(*, sweep: Path, workers: int, scheduler: str | None, out: Path | None, resume: bool,
          cache_dir: Path | None = None) -> int:
    """Run many cases of a scenario on Dask (local workers or a cluster)."""
    from ..config.sweep import expand, load_sweep
    from .sweep import run_sweep

    spec = load_sweep(sweep)
    if workers < 1:
        raise UserError(f"--workers: expected at least 1, got {workers}")
    out = out or confined(Path("runs") / "sweeps", spec.name)
    cases = expand(spec)
    where = f"scheduler {scheduler}" if scheduler else f"{workers} local worker(s)"
    print(f"sweep {spec.name}: {len(cases)} cases on {where}, rows in {out / 'rows.csv'}", flush=True)
    outcome = run_sweep(spec, out, workers=workers, scheduler=scheduler, resume=resume, cache_dir=cache_dir,
                        progress=render.sweep_printer())
    print("\n".join(render.sweep_lines(outcome, out)))
    return 130 if outcome.interrupted else 0


def inspect(*, recording: Path, json: bool, csv: Path | None, partial: bool) -> int:
    """Summarize a run's Rerun recording, read from the .rrd itself (and export its series as CSV)."""
    from viz.inspect import export_csv, read_recording, summarize

    if csv:
        _check_csv_folder(csv)
    read = read_recording(recording, partial=partial)
    summary = summarize(read)
    if not read.complete:
        print(f"warning: {recording} was cut short; what follows is what it holds", file=sys.stderr)
    if csv:
        summary["csv_files"] = [str(p) for p in export_csv(read, csv)]
    if json:
        print(jsonlib.dumps(jsonable(summary), indent=2))
        return 0
    print("\n".join(render.inspect_lines(recording, summary, csv)))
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
