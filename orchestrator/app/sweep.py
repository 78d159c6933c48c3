"""`orchestrator sweep`: many closed-loop runs on Dask distributed, local by default.

A sweep file names a base scenario, the scenario fields to vary (grids, zipped grids, seeded
uniform draws) and the controllers; every case is a full `run` on the FMU (plan checked on the
plant, both loops, realized accounting).  The engine is Dask distributed: an embedded
``LocalCluster`` by default, or any scheduler (``dask scheduler`` / ``dask worker``,
dask-jobqueue, dask-kubernetes) through ``--scheduler ADDRESS``.

Data flow: the client reads the FMU (its bytes) and identifies the PWA model (from the cache),
and scatters both once; one *plan* task per distinct planning configuration solves and checks
the nominal schedule on a worker; every *case* task runs one scenario with that plan and returns
a row.  Workers need only the installed package: the FMU is written to the worker's temporary
folder from the bytes it receives.

Rows are appended to ``OUT/rows.csv`` as cases finish (a case that fails is a row with its
one-line error; a worker that dies has its tasks retried by Dask); rerunning the same sweep skips
the finished cases.  At the end (or on Ctrl-C) ``results.parquet``, ``summary.md`` and
``summary.png`` are written atomically.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import logging
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from plant_models import PlantModelError, SpecError, ensure_fmu
from solvers.errors import SolverFailure, SolverInputError

from ..errors import UserError, one_line
from ..output import write_atomically
from ..config.scenario import Scenario, scenario_source
from ..config.sweep import Case, SweepSpec, case_scenario, expand

__all__ = ["SweepOutcome", "run_sweep", "run_case", "plan_task", "summary_markdown", "fmu_blob", "identified_model",
           "ROW_FIELDS"]

#: Dask settings of the local cluster (on a cluster, the same through the workers' and the
#: scheduler's environment, ``DASK_DISTRIBUTED__...``): Dask's profiler, watchdog and monitors off or
#: slowed, so that they leave the cores to the cases, and a saturation of 1.0, so that a worker gets
#: its next case only when it is free (why: docs/architecture.md, "Sweeps on Dask").
WORKER_CONFIG = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
                 "distributed.scheduler.worker-saturation": 1.0, "distributed.admin.system-monitor.interval": "5s",
                 "distributed.worker.memory.monitor-interval": "5s"}

#: Columns of every row besides the varied fields.
ROW_FIELDS = ("index", "key", "controller", "sample", "seed", "status", "error", "realized_profit", "planned_profit",
              "worst_delivery", "shortfall", "reschedules", "max_deviation", "steps", "case_wall_s", "replan_s",
              "worker")


def _planning_key(scenario: Scenario, controller: str) -> str:
    """What the nominal plan depends on: all but disturbances, market events, re-plan requests and what re-plans (the
    threshold,
    the re-planning policy and its tolerance)."""
    scheduling = scenario.scheduling and dataclasses.replace(scenario.scheduling, replan="", delivery_tolerance=0.0)
    parts = dataclasses.replace(scenario, disturbances=(), market_events=(), replans=(), campaign=(), path=None,
                                name="", description="", control=dataclasses.replace(scenario.control, threshold=1.0),
                                scheduling=scheduling)
    return hashlib.sha256(f"{parts!r}|{controller}".encode()).hexdigest()[:16]


# ---------------------------------------------------------------------- worker side


@dataclass(frozen=True)
class FmuBlob:
    """An FMU as bytes (travels to the workers once)."""

    name: str
    sha256: str
    data: bytes

    def materialize(self) -> Path:
        """The FMU as a file in this machine's temporary folder (written once per content)."""
        folder = Path(tempfile.gettempdir()) / "cstr-orchestrator-fmus"
        folder.mkdir(exist_ok=True)
        path = folder / f"{self.sha256[:16]}-{self.name}"
        if not path.is_file():
            handle, temporary = tempfile.mkstemp(dir=folder, suffix=".partial")
            with os.fdopen(handle, "wb") as out:
                out.write(self.data)
            os.replace(temporary, path)
        return path


def _on_worker(scenario: Scenario, fmu: FmuBlob) -> Scenario:
    return dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant, fmu=str(fmu.materialize())))


def plan_task(fmu: FmuBlob, scenario: Scenario, model, controller: str, cache_dir: Path | None = None):
    """The nominal schedule of a planning configuration, checked on the plant (a worker task; the caches in
    `cache_dir`, default the library's)."""
    from ..pipeline import Pipeline
    from ..pipeline.plant_check import plant_check

    pipeline = Pipeline(_on_worker(scenario, fmu), model=model, threads=1, cache_dir=cache_dir)
    with plant_check(pipeline.scenario, model, controller, cache_dir=cache_dir) as check:
        return pipeline.plan(check=check)


def run_case(fmu: FmuBlob, scenario: Scenario, model, nominal, case: Case, cycles: int,
             cache_dir: Path | None = None) -> dict:
    """One case: both loops on the FMU with the nominal plan; its row (failures become rows too)."""
    row = {"index": case.index, "key": case.key, "controller": case.controller, "sample": case.sample,
           "seed": case.seed,
           **case.assignments, "worker": f"{os.uname().nodename}:{os.getpid()}"}
    started = time.perf_counter()
    try:
        row.update(_run(_on_worker(scenario, fmu), model, nominal, case.controller, cycles, cache_dir))
        row.update(status="ok", error="")
    except (UserError, PlantModelError, SolverInputError, SolverFailure) as error:
        row.update(status="failed", error=one_line(error))
    except Exception as error:  # a case's bug must not stop the sweep: it is recorded
        row.update(status="failed", error=one_line(error, type(error).__name__))
    row["case_wall_s"] = time.perf_counter() - started
    return row


def _run(scenario: Scenario, model, nominal, controller_kind: str, cycles: int, cache_dir: Path | None) -> dict:
    from ..pipeline import Pipeline
    from ..pipeline.plant_check import plant_check

    pipeline = Pipeline(scenario, model=model, threads=1, cache_dir=cache_dir)
    with pipeline.open_plant() as plant, plant_check(scenario, model, controller_kind, cache_dir=cache_dir) as check:
        result = pipeline.run(plant, nominal, controller=controller_kind, check=check, cycles=cycles)
    short = {name: p.undelivered for c in result.realized.cycles for name, p in c.products.items()
             if p.undelivered > 1e-6}
    return {"realized_profit": result.realized.profit, "planned_profit": float(nominal.profit),
            "worst_delivery": result.realized.worst_delivery,
            "shortfall": ", ".join(f"{name} {amount:.3g}" for name, amount in short.items()),
            "reschedules": len(result.reschedules),
            "max_deviation": result.max_deviation, "steps": len(result.time_h), "replan_s": result.plan_time_s}


# ---------------------------------------------------------------------- the client


@dataclass
class SweepOutcome:
    """What a sweep did (the rows are in its folder)."""

    out: Path
    cases: int
    ran: int
    skipped: int
    failed: int
    wall_s: float
    plan_phase_s: float = 0.0
    """Time from the start until every nominal plan was solved (cluster start-up included)."""
    ready_s: float = 0.0
    """Time from the start until the workers were up and warm."""
    cases_done_s: float = 0.0
    """Time from the start until the last case's row was written (before the summary and shutdown)."""
    interrupted: bool = False
    rows: list = field(default_factory=list)


def run_sweep(spec: SweepSpec, out, *, workers: int = 2, scheduler: str | None = None, resume: bool = False,
              progress=None, cases: list[Case] | None = None, cache_dir: Path | None = None) -> SweepOutcome:
    """Run every case of `spec` not already in `out` (see the module docstring).

    Parameters
    ----------
    workers : int
        Local worker processes (ignored with `scheduler`).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``).
    resume : bool
        Accept a folder holding another sweep definition's rows (same varied fields): cases
        whose key is already there are skipped.
    progress : callable, optional
        Called with (done, failed, total, elapsed_s) as cases finish.
    cases : list of Case, optional
        A subset of ``expand(spec)`` to run (default: all).
    cache_dir : Path, optional
        The PWA models' cache, on the client and every worker (default: the library's).
    """
    out = Path(out)
    cases = expand(spec) if cases is None else cases
    data, base_path = scenario_source(spec.base_path())
    finished = _prepare_folder(out, spec, resume)
    todo = [c for c in cases if c.key not in finished]
    scenarios = [_checked_scenario(data, base_path, c, spec) for c in todo]
    started = time.perf_counter()
    outcome = SweepOutcome(out, len(cases), 0, len(cases) - len(todo), 0, 0.0)
    rows_path = out / "rows.csv"
    try:
        if todo:
            with _client(workers, scheduler) as client:
                _dispatch(client, spec, todo, scenarios, rows_path, outcome, progress, started, cache_dir)
    except KeyboardInterrupt:
        outcome.interrupted = True
    outcome.wall_s = time.perf_counter() - started
    outcome.rows = _finish(out, spec, cases)
    return outcome


def _checked_scenario(data, base_path, case: Case, spec: SweepSpec):
    """The case's scenario; a structural error (an unknown field) stops the sweep, a bad value fails the case."""
    try:
        return case_scenario(data, base_path, case)
    except SpecError as error:
        text = str(error)
        if "unknown field" in text or "expected a table" in text:
            raise UserError(f"{spec.path}: a varied field is not a scenario field: {text}") from None
        return error
    except UserError as error:
        raise UserError(f"{spec.path}: {error}") from None


def _dispatch(client, spec, todo, scenarios, rows_path, outcome, progress, started, cache_dir) -> None:
    from distributed import as_completed

    fmus, models, plans, futures = {}, {}, {}, {}
    client.run(_warm_worker)  # every worker imports the stack now, not inside its first case
    outcome.ready_s = time.perf_counter() - started
    # the cases spread over the workers in turn (a preference only: a worker that dies leaves its cases to the
    # others); left to itself the scheduler keeps every case where their plan was made, its result being data
    workers = sorted(client.scheduler_info()["workers"]) or [None]
    for case, scenario in zip(todo, scenarios):
        if isinstance(scenario, Exception):
            _append(rows_path, spec, _failed_row(case, one_line(scenario)), outcome)
            continue
        fmu = fmus.get(scenario.plant.fmu)
        if fmu is None:
            fmu = fmus[scenario.plant.fmu] = client.scatter(fmu_blob(scenario), broadcast=True)
        model_key = repr((scenario.plant, scenario.identification))
        if model_key not in models:
            models[model_key] = client.scatter(identified_model(scenario, cache_dir), broadcast=True)
        model = models[model_key]
        plan_key = _planning_key(scenario, case.controller)
        if plan_key not in plans:
            plans[plan_key] = client.submit(plan_task, fmu, scenario, model, case.controller, cache_dir, pure=False,
                                            retries=2)
            plans[plan_key].add_done_callback(lambda _: _planned(outcome, plans, started))
        preferred = workers[len(futures) % len(workers)]
        future = client.submit(run_case, fmu, scenario, model, plans[plan_key], case, spec.cycles, cache_dir,
                               pure=False, retries=2, workers=preferred and [preferred], allow_other_workers=True)
        futures[future] = case
    for future in as_completed(list(futures)):
        case = futures[future]
        try:
            row = future.result()
        except Exception as error:  # the plan failed, or the worker died more often than the retries
            row = _failed_row(case, one_line(error, type(error).__name__))
        _append(rows_path, spec, row, outcome)
        if progress is not None:
            progress(outcome.ran + outcome.skipped, outcome.failed, outcome.cases, time.perf_counter() - started)
    outcome.cases_done_s = time.perf_counter() - started


def _planned(outcome: SweepOutcome, plans: dict, started: float) -> None:
    if all(future.done() for future in plans.values()):
        outcome.plan_phase_s = time.perf_counter() - started


def _warm_worker() -> None:
    """Import the run's modules (about 2 s in a fresh process) and load the compiled MPC step."""
    from solvers.mpc.native import load

    from ..loops import run  # noqa: F401
    from ..pipeline import plant_check  # noqa: F401

    load()


def _failed_row(case: Case, error: str) -> dict:
    return {"index": case.index, "key": case.key, "controller": case.controller, "sample": case.sample,
            "seed": case.seed, **case.assignments, "status": "failed", "error": error}


def fmu_blob(scenario: Scenario) -> FmuBlob:
    """The scenario's FMU file as bytes with its name and SHA-256 (scattered once to every worker)."""
    spec = scenario.plant
    path = ensure_fmu(spec.fmu) if spec.is_builtin() else spec.fmu_file()
    data = Path(path).read_bytes()
    return FmuBlob(Path(path).name, hashlib.sha256(data).hexdigest(), data)


def identified_model(scenario: Scenario, cache_dir: Path | None = None):
    """The scenario's PWA model, identified on its FMU (or read from the cache in `cache_dir`)."""
    from ..pipeline import Pipeline

    return Pipeline(scenario, cache_dir=cache_dir).model


class _client:
    """A Dask client: on `scheduler`, or on an embedded LocalCluster of `workers` processes."""

    def __init__(self, workers: int, scheduler: str | None):
        self.workers, self.scheduler = workers, scheduler
        self.cluster = self.client = None

    def __enter__(self):
        import dask
        from distributed import Client, LocalCluster

        from solvers.parallel import THREAD_VARIABLES

        if self.scheduler is not None:
            try:
                self.client = Client(self.scheduler, timeout="10s")
            except (OSError, TimeoutError) as error:
                raise UserError(f"--scheduler {self.scheduler}: no Dask scheduler answered within 10 s "
                                f"({one_line(error)})") from None
            return self.client
        # the workers start with one thread per native library (as solvers.parallel's pools do) and
        # without Dask's sampling profiler
        saved = {name: os.environ.get(name) for name in THREAD_VARIABLES}
        os.environ.update({name: "1" for name in THREAD_VARIABLES})
        try:
            with dask.config.set(WORKER_CONFIG):
                self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                            dashboard_address=None, silence_logs=logging.ERROR)
        finally:
            for name, value in saved.items():
                os.environ.pop(name, None) if value is None else os.environ.__setitem__(name, value)
        self.client = Client(self.cluster)
        return self.client

    def __exit__(self, *exc):
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()


# ---------------------------------------------------------------------- the folder


def _columns(spec: SweepSpec) -> list[str]:
    return list(ROW_FIELDS[:5]) + spec.fields + list(ROW_FIELDS[5:])


def _prepare_folder(out: Path, spec: SweepSpec, resume: bool) -> set[str]:
    """Create or check `out`; the keys of the cases already finished there."""
    manifest = out / "sweep.json"
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    if manifest.is_file():
        try:
            previous = json.loads(manifest.read_text())
        except (OSError, ValueError) as error:
            raise UserError(f"{manifest}: not a sweep manifest ({one_line(error)})") from None
        if previous.get("definition") != spec.definition() and not resume:
            raise UserError(f"--out {out}: holds the results of sweep '{previous.get('name')}' (another definition); "
                            "choose another folder, or pass --resume to add this sweep's cases to it")
        if previous.get("columns") != _columns(spec):
            raise UserError(f"--out {out}: its rows have other columns ({', '.join(previous.get('columns', []))}); "
                            "choose another folder")
    elif out.is_dir() and any(out.iterdir()):
        raise UserError(f"--out {out}: is not empty and holds no sweep")
    out.mkdir(parents=True, exist_ok=True)
    write_atomically(manifest, lambda handle: json.dump({"format": "sweep/1", "name": spec.name,
                                                          "definition": spec.definition(), "columns": _columns(spec),
                                                          "sweep_file": str(spec.path)}, handle, indent=1))
    return {row["key"] for row in _read_rows(out / "rows.csv") if row.get("status") == "ok"}


def _read_rows(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _append(path: Path, spec: SweepSpec, row: dict, outcome: SweepOutcome) -> None:
    """One row at the end of rows.csv, flushed (a crash keeps every finished row)."""
    columns = _columns(spec)
    new = not path.is_file() or path.stat().st_size == 0
    with path.open("a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore")
        if new:
            writer.writeheader()
        writer.writerow({k: _cell(row.get(k)) for k in columns})
        handle.flush()
        os.fsync(handle.fileno())
    outcome.ran += 1
    outcome.failed += row.get("status") != "ok"


def _cell(value):
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if isinstance(value, np.integer):
        return int(value)
    return "" if value is None else value


def _finish(out: Path, spec: SweepSpec, cases: list[Case]) -> list[dict]:
    """results.parquet, summary.md and summary.png from rows.csv (the last row per case)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    wanted = {c.key for c in cases}
    latest = {}
    for row in _read_rows(out / "rows.csv"):
        latest[row["key"]] = row
    rows = [_typed(r) for r in sorted(latest.values(), key=lambda r: int(r["index"])) if r["key"] in wanted]
    if not rows:
        return rows
    table = pa.Table.from_pylist(rows)
    write_atomically(out / "results.parquet", lambda handle: pq.write_table(table, handle), binary=True)
    write_atomically(out / "summary.md", lambda handle: handle.write(summary_markdown(spec, rows)))
    from viz.figures import plot_sweep_profit

    plot_sweep_profit(spec, rows, out / "summary.png")
    return rows


def _typed(row: dict) -> dict:
    out = {}
    for key, value in row.items():
        if value in ("", None):
            out[key] = None
            continue
        try:
            number = float(value)
            out[key] = int(number) if key in ("index", "sample", "seed", "reschedules", "steps") else number
        except ValueError:
            out[key] = value
    return out


def summary_markdown(spec: SweepSpec, rows: list[dict]) -> str:
    """Per controller: cases, failures, realized profit and delivery; then per value of the first field."""
    lines = [f"# Sweep {spec.name}", "", f"Base scenario `{spec.base}`, {len(rows)} cases, fields varied: "
             + ", ".join(f"`{f}`" for f in spec.fields), "",
             "| controller | cases | failed | realized profit ($/h): mean / min / max | worst delivery (min) | "
             "reschedules (mean) |", "|---|---|---|---|---|---|"]
    for controller in spec.controllers:
        mine = [r for r in rows if r["controller"] == controller]
        ok = [r for r in mine if r["status"] == "ok"]
        if ok:
            profit = np.array([r["realized_profit"] for r in ok])
            lines.append(f"| {controller} | {len(mine)} | {len(mine) - len(ok)} | {profit.mean():.2f} / "
                         f"{profit.min():.2f} / "
                         f"{profit.max():.2f} | {min(r['worst_delivery'] for r in ok):.2%} | "
                         f"{np.mean([r['reschedules'] for r in ok]):.2f} |")
        else:
            lines.append(f"| {controller} | {len(mine)} | {len(mine)} | - | - | - |")
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        lines += ["", "Failed cases:", ""] + [f"- case {r['index']}: {r['error']}" for r in failed[:20]]
    return "\n".join(lines) + "\n"


