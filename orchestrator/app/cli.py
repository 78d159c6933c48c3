"""Command-line interface: ``orchestrator <command> [SCENARIO] ...``: parse, call the command's function, exit.

Every command is a function of :mod:`orchestrator.app.commands`, called with the parsed options; user
errors print one line to stderr and exit with status 2 (no traceback).
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points
from pathlib import Path

from plant_models import PlantModelError
from solvers.errors import SolverFailure, SolverInputError
from viz.inspect import RecordingError

from ..config.scenario import DEFAULT_SCENARIO
from ..errors import UserError, one_line
from . import commands
from .live import DEFAULT_LINGER, DEFAULT_SPEED

__all__ = ["main", "build_parser", "cache_dir_argument", "cache_dir", "COMMANDS_GROUP", "CACHE_DIR_VARIABLE"]


def _live_arguments(command) -> None:
    command.add_argument("--live", nargs="?", const="127.0.0.1:9090", metavar="HOST:PORT",
                         help="serve Rerun's web viewer (page on PORT, the stream on PORT + 1; default 127.0.0.1:9090) "
                              "and pace the loop; prints the URL to open")
    command.add_argument("--speed", metavar="X", help=f"with --live: simulated hours per wall second (default "
                                                      f"{DEFAULT_SPEED:g}: a SISO cycle in about two minutes) or 'max'")
    command.add_argument("--linger", type=float, metavar="S", help=f"with --live: keep serving S seconds after the "
                                                                   f"loop (default {DEFAULT_LINGER:g}; Ctrl-C stops)")


COMMANDS_GROUP = "orchestrator.commands"
"""The entry-point group of commands other packages add: each entry is ``add(subparsers)``, given the
sub-parsers, which adds its parser and sets its ``handler`` (the studies own ``reproduce`` this way)."""


#: Environment variable naming the folder of cached PWA models (``--cache-dir`` wins; read here only).
CACHE_DIR_VARIABLE = "ORCHESTRATOR_PWA_CACHE"


def cache_dir_argument(command) -> None:
    """The ``--cache-dir`` option of a command that identifies (its handler gets ``cache_dir``: :func:`cache_dir`)."""
    command.add_argument("--cache-dir", type=Path, default=None,
                         help="folder of cached PWA models (default: $ORCHESTRATOR_PWA_CACHE or build/pwa)")


def cache_dir(given: Path | None) -> Path | None:
    """The PWA cache folder of a command: `given` (``--cache-dir``), else ``$ORCHESTRATOR_PWA_CACHE``, else None (the
    library's :func:`~orchestrator.pipeline.identification.default_cache_dir`); absolute, so that workers started
    elsewhere find it.

    Raises
    ------
    UserError
        The folder names an existing file.
    """
    import os

    folder = given if given is not None else os.environ.get(CACHE_DIR_VARIABLE)
    if not folder:
        return None
    if Path(folder).exists() and not Path(folder).is_dir():
        where = "--cache-dir" if given is not None else f"${CACHE_DIR_VARIABLE}"
        raise UserError(f"{where} {folder}: exists and is not a folder (the PWA models' cache)")
    return Path(folder).resolve()


class _OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (the command, what was wrong, where the help is) and status 2,
    as every other user error; its subcommands' parsers are of this class too."""

    def error(self, message: str):
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``orchestrator`` command."""
    parser = _OneLineParser(
        prog="orchestrator",
        description="Integrated scheduling and control of continuous processes against FMU plants.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    new_plant = subparsers.add_parser("new-plant", help="write a plant spec from an FMU's model description")
    new_plant.add_argument("fmu", type=Path, help="the .fmu file")
    new_plant.add_argument("--inputs", metavar="A,B", help="the manipulated inputs (default: every real input)")
    new_plant.add_argument("--disturbance", action="append", default=[], metavar="INPUT=STATE",
                           help="an input that adds to a state's derivative (repeatable)")
    new_plant.add_argument("--name", help="the plant's name (default: the FMU's model name)")
    new_plant.add_argument("--time-unit", choices=("s", "min", "h"),
                           help="the unit of the FMU's time (default: the one it declares, else h)")
    new_plant.add_argument("--out", type=Path, help="the spec to write (default: plant.toml beside the FMU)")
    new_plant.add_argument("--force", action="store_true", help="replace an existing spec")
    new_plant.set_defaults(handler=commands.new_plant)

    steady = subparsers.add_parser("steady-states", help="find a plant's steady states and write its [[products]]")
    steady.add_argument("spec", help="a plant spec file or a built-in plant's name")
    steady.add_argument("--at", action="append", default=[], metavar="NAME:INPUT=VALUE[,...]",
                        help="a product's inputs, or its output targets (OUTPUT=TARGET: the inputs not given are "
                             "solved for, INPUT~GUESS their guess); repeatable; without --at the spec's products are "
                             "checked")
    steady.add_argument("--write", action="store_true", help="append the products found to the spec file")
    steady.set_defaults(handler=commands.steady_states)

    export = subparsers.add_parser("export", help="build every plant's FMU from its C sources and validate it")
    export.add_argument("--out", type=Path, default=None, help="output folder (default: build/fmus)")
    export.set_defaults(handler=commands.export)

    simulate = subparsers.add_parser("simulate", help="run the plant open loop and write the trajectory")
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
    simulate.set_defaults(handler=commands.simulate)

    identify = subparsers.add_parser("identify", help="fit the PWA model of the plant's right-hand side")
    identify.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                          help=f"scenario file or name (default: {DEFAULT_SCENARIO})")
    identify.add_argument("--json", type=Path, help="write the fit report and the model as JSON")
    identify.add_argument("--plot", type=Path, help="write the original surface and the PWA as PNG (Fig. 7)")
    identify.add_argument("--no-cache", action="store_true", help="fit again even when a cached model exists")
    identify.add_argument("--from-data", type=Path, metavar="RUNS.csv",
                          help="fit from recorded runs (run,time_h,states,inputs; the last run held out) instead of "
                               "probing the FMU")
    identify.set_defaults(handler=commands.identify)

    experiment = subparsers.add_parser("experiment", help="run multi-level step tests around the products on the FMU "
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
    experiment.set_defaults(handler=commands.experiment)

    track = subparsers.add_parser("track", help="run the inner loop (MPC) on the FMU along the scenario's campaign")
    track.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                       help=f"scenario file or name (default: {DEFAULT_SCENARIO})")
    track.add_argument("--controller", choices=("fast", "explicit"), default="fast", help="inner-loop controller")
    track.add_argument("--save", type=Path, help="recording to write (default: runs/<scenario>_track.rrd)")
    track.add_argument("--json", type=Path, help="write a JSON summary")
    _live_arguments(track)
    track.add_argument("--serve-public", action="store_true",
                       help="allow --live on an address other machines can reach (the stream has no authentication)")
    track.set_defaults(handler=commands.track)

    schedule = subparsers.add_parser("schedule",
                                     help="solve the integrated scheduling and control problem (outer loop)")
    schedule.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                          help=f"scenario file or name (default: {DEFAULT_SCENARIO})")
    schedule.add_argument("--json", type=Path,
                          help="write the schedule (with x_ref, u_ref on the control grid) as JSON")
    schedule.add_argument("--time-limit", type=float, default=None,
                          help="solver time limit, s (default: the scenario's time_limit, or [scheduling.minlp] "
                               "time_limit with --original)")
    schedule.add_argument("--gap", type=float, default=None, help="relative MIP gap (default: the scenario's)")
    schedule.add_argument("--original", action="store_true",
                          help="solve the original MINLP on the FMU's nonlinear f (CasADi + Bonmin) instead of the "
                               "PWA MILP")
    schedule.add_argument("--controller", choices=("fast", "explicit"), default="fast",
                          help="inner-loop controller of the plant check (default fast)")
    schedule.set_defaults(handler=commands.schedule)

    run = subparsers.add_parser("run", help="co-simulate both loops against the FMU: schedule, MPC, rescheduling")
    run.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                     help=f"scenario file or name (default: {DEFAULT_SCENARIO})")
    run.add_argument("--cycles", type=int, default=1, help="production cycles to run (default 1)")
    run.add_argument("--controller", choices=("fast", "explicit"), default="fast", help="inner-loop controller")
    run.add_argument("--save", type=Path, help="recording to write (default: runs/<scenario>.rrd)")
    run.add_argument("--spawn", action="store_true", help="also stream to a spawned Rerun viewer (needs a display)")
    run.add_argument("--connect", metavar="URL",
                     help="also stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    run.add_argument("--serve", nargs="?", const="127.0.0.1:9876", metavar="HOST:PORT",
                     help="also serve the stream over gRPC (default 127.0.0.1:9876; loopback only, see --serve-public)")
    run.add_argument("--serve-public", action="store_true",
                     help="allow --serve on an address other machines can reach (the stream has no authentication)")
    run.add_argument("--json", type=Path, help="write a JSON summary")
    run.add_argument("--events", type=Path, metavar="RUN.events.toml",
                     help="add the events of this file (a live run's operator commands, or any [[disturbances]], "
                          "[[market_events]] and [[replans]]) to the scenario's")
    _live_arguments(run)
    run.set_defaults(handler=commands.run)

    sweep = subparsers.add_parser("sweep", help="run many cases of a scenario on Dask (local workers or a cluster)")
    sweep.add_argument("sweep", type=Path, help="the sweep file (TOML)")
    sweep.add_argument("--workers", type=int, default=2, help="local worker processes (default 2)")
    sweep.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786")
    sweep.add_argument("--out", type=Path, help="results folder (default runs/sweeps/<name>)")
    sweep.add_argument("--resume", action="store_true",
                       help="add to a folder holding another definition's rows (its finished cases are skipped)")
    sweep.set_defaults(handler=commands.sweep)

    for command in (identify, track, schedule, run, sweep):
        cache_dir_argument(command)
    for entry in entry_points(group=COMMANDS_GROUP):  # the studies' commands (``reproduce``)
        entry.load()(subparsers)

    inspect = subparsers.add_parser("inspect", help="summarize a run's Rerun recording (read from the .rrd itself)")
    inspect.add_argument("recording", type=Path, help="the .rrd file")
    inspect.add_argument("--json", action="store_true", help="print the summary as JSON")
    inspect.add_argument("--csv", type=Path, metavar="DIR", help="export every series as CSV into DIR")
    inspect.add_argument("--partial", action="store_true",
                         help="read a recording that was cut short (no closing record) up to its last complete message")
    inspect.set_defaults(handler=commands.inspect)
    return parser


#: The signals that stop a command cleanly, with the exit status and the word it ends with.
STOP_SIGNALS = {"SIGINT": (130, "interrupted"), "SIGTERM": (143, "terminated"), "SIGHUP": (129, "hung up")}


class _StopSignals:
    """Ctrl-C, SIGTERM and SIGHUP (the terminal closed) as one clean stop: the first raises KeyboardInterrupt where
    the command is (a run ends its loop there and keeps every step, its recording and JSON); the later ones only
    note themselves, so that pressing Ctrl-C again, or a SIGTERM after a SIGHUP, never cuts the clean exit short
    (the recording's rename into place, the JSON, the viewer's stop). The handlers are the process's until
    :meth:`restore`."""

    def __init__(self):
        import signal

        self.received: list[int] = []
        self.numbers = {getattr(signal, name): name for name in STOP_SIGNALS if hasattr(signal, name)}
        self.previous = {number: signal.signal(number, self._on_signal) for number in self.numbers}

    def _on_signal(self, signum, frame) -> None:
        self.received.append(signum)
        if len(self.received) == 1:
            raise KeyboardInterrupt()

    def status(self) -> tuple[int, str]:
        """The exit status and word of the first stop signal (Ctrl-C's when none came: a KeyboardInterrupt)."""
        name = self.numbers[self.received[0]] if self.received else "SIGINT"
        return STOP_SIGNALS[name]

    def restore(self, *, ignore: bool = False) -> None:
        """The handlers there were before (`ignore`: none at all, the signals ignored to the process's end)."""
        import signal

        for number, handler in self.previous.items():
            signal.signal(number, signal.SIG_IGN if ignore else handler)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (see :func:`_main`).

    A process that loaded an FMU running Python inside it (pythonfmu, pythonfmu3) ends here with
    ``os._exit`` once its output is flushed: those FMUs' runtimes free Python objects after the
    interpreter has shut down and corrupt the heap at exit now and then (every file is written
    and closed by then). The exit status is the same either way. As the program, the stop signals are
    ignored once the command is done: Python resets its handlers to the default while it shuts down, and
    a Ctrl-C pressed again then would end the process by the signal instead of with its status.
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
    """Run the command line; returns the exit status (130 after Ctrl-C, 143 after SIGTERM, 129 after SIGHUP)."""
    import threading

    import os

    args = build_parser().parse_args(argv)
    # Rerun's reader logs a truncated file's last message as a warning line of its own; the
    # closing-record check reports it instead, in one line (a user's RUST_LOG wins)
    os.environ.setdefault("RUST_LOG", "warn,re_log_encoding=error")
    stops = _StopSignals() if threading.current_thread() is threading.main_thread() else None
    try:
        return _handled(args, stops)
    finally:
        if stops is not None:  # a caller's handlers back; the program ignores the stop signals from here on
            stops.restore(ignore=argv is None)


def _handled(args, stops) -> int:
    """The command's status: its own, a user error's, or the first stop signal's (see :class:`_StopSignals`)."""
    import os

    options = {key: value for key, value in vars(args).items() if key not in ("command", "handler")}
    try:
        if "cache_dir" in options:  # every command that identifies takes the folder as an argument
            options["cache_dir"] = cache_dir(options["cache_dir"])
        status = args.handler(**options)
    except (UserError, PlantModelError, SolverInputError, SolverFailure, RecordingError) as error:
        print(f"error: {one_line(error)}", file=sys.stderr)
        return commands.EXIT_USER_ERROR
    except KeyboardInterrupt:
        code, word = stops.status() if stops is not None else STOP_SIGNALS["SIGINT"]
        print(word, file=sys.stderr)
        return code
    except BrokenPipeError:  # the reader of our output went away (for instance `| head`)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 141
    return stops.status()[0] if stops is not None and stops.received and status == 130 else status
