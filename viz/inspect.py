"""Reading a run's recording back (the ``.rrd`` itself, not a side file): series, events, summary."""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.events import Event, event_dicts

from .recording import APPLICATION_ID, CLOSING_DOCUMENT, SECONDS_PER_HOUR

__all__ = ["Recording", "RecordingError", "Series", "read_recording", "summarize", "export_csv", "estimation_summary",
           "realized_from_recording",
           "prediction_summary", "PREDICTION"]

#: The prefix of the MPC's prediction series (logged at future steps: not rows of the run).
PREDICTION = "prediction/"
#: The suffix of the instruments' samples (logged at the steps they were taken: not rows of the run).
MEASURED = "/measured"


def _is_row_series(entity: str) -> bool:
    """Whether a series holds one value per step of the run (not a prediction or an instrument's samples)."""
    return not entity.startswith(PREDICTION) and not entity.endswith(MEASURED)


@dataclass
class Series:
    """One scalar series: steps, simulated hours and values, sorted by step."""

    step: np.ndarray
    time_h: np.ndarray
    value: np.ndarray


@dataclass
class Recording:
    """What a recording holds, by entity path (without the leading slash)."""

    series: dict[str, Series] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    """The run's events, in time order."""
    documents: dict[str, str] = field(default_factory=dict)
    complete: bool = True
    """False for a recording cut short (no closing record), read with ``partial=True``."""


class RecordingError(ValueError):
    """The file is not a readable Rerun recording."""


def read_recording(path, *, partial: bool = False) -> Recording:
    """Read the series, events and documents of a recording written by :class:`RunRecorder`.

    Parameters
    ----------
    path : path
        The ``.rrd`` file.
    partial : bool
        Read a recording that was cut short (no closing record) up to its last complete
        message, marked ``complete = False``, instead of refusing it.

    Raises
    ------
    RecordingError
        If the file is missing or not a Rerun recording, holds another application's
        recording, was cut short (unless `partial`), or holds fewer or more steps than its
        closing record says.
    """
    import pyarrow as pa

    path = Path(path)
    if path.is_dir():
        raise RecordingError(f"{path}: is a directory, expected a .rrd recording")
    if not path.is_file():
        raise RecordingError(f"{path}: recording not found")
    chunks = _chunks(path)
    gathered: dict[str, list] = {}
    events = []
    recording = Recording()
    for chunk in chunks:
        entity = chunk.entity_path.lstrip("/")
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "TextDocument:text" in names:
            recording.documents[entity] = batch.column("TextDocument:text").to_pylist()[-1][0]
        if chunk.is_static:
            continue
        if "TextLog:text" in names:
            times = _hours(batch.column("sim_time"), pa)
            levels = [v[0] if v else "INFO" for v in batch.column("TextLog:level").to_pylist()]
            texts = [v[0] for v in batch.column("TextLog:text").to_pylist()]
            events.extend(Event(t, level, text) for t, level, text in zip(times.tolist(), levels, texts))
        if "Scalars:scalars" in names and "step" in names:
            values = np.array([v[0] for v in batch.column("Scalars:scalars").to_pylist()])
            gathered.setdefault(entity, []).append(
                (np.asarray(batch.column("step").to_pylist(), dtype=np.int64), _hours(batch.column("sim_time"), pa),
                 values))
    for entity, parts in gathered.items():
        step = np.concatenate([p[0] for p in parts])
        order = np.argsort(step, kind="stable")
        recording.series[entity] = Series(step=step[order], time_h=np.concatenate([p[1] for p in parts])[order],
                                          value=np.concatenate([p[2] for p in parts])[order])
    recording.events = sorted(events, key=lambda event: event.time)
    _check_closed(path, recording, partial)
    return recording


def _chunks(path: Path) -> list:
    """The chunks of the file's run recording, after checking that it is one."""
    import warnings

    from rerun.chunk import RrdReader

    try:
        with warnings.catch_warnings():  # a file cut short warns; the closing record decides below
            warnings.simplefilter("ignore")
            reader = RrdReader(str(path))
            stores = reader.recordings()
            if not stores:
                raise RecordingError(f"{path}: holds no recording")
            ours = [store for store in stores if store.application_id == APPLICATION_ID]
            if not ours:
                raise RecordingError(f"{path}: a recording of application '{stores[0].application_id}', "
                                     f"not a run of this project ('{APPLICATION_ID}')")
            return list(reader.stream(store=ours[0]))
    except RecordingError:
        raise
    except Exception as error:  # the reader raises its own exception types for foreign files
        raise RecordingError(f"{path}: not a readable Rerun recording ({' '.join(str(error).split())})") from None


def _check_closed(path: Path, recording: Recording, partial: bool) -> None:
    """Refuse a recording cut short or one whose steps disagree with its closing record."""
    import json

    steps = max((len(s.step) for entity, s in recording.series.items() if _is_row_series(entity)), default=0)
    closing = recording.documents.get(CLOSING_DOCUMENT)
    if closing is None:
        if not partial:
            raise RecordingError(f"{path}: cut short (no closing record; {steps} steps readable); "
                                 "read what it holds with --partial")
        recording.complete = False
        return
    try:
        declared = int(json.loads(closing)["steps"])
    except (ValueError, KeyError, TypeError):
        raise RecordingError(f"{path}: document {CLOSING_DOCUMENT}: expected {{\"steps\": N}}") from None
    if steps != declared:
        raise RecordingError(f"{path}: holds {steps} steps, its closing record says {declared} (damaged?)")


def _hours(column, pa) -> np.ndarray:
    nanoseconds = np.asarray(column.cast(pa.int64()).to_pylist(), dtype=float)
    return nanoseconds * 1e-9 / SECONDS_PER_HOUR


def prediction_summary(recording: Recording) -> dict | None:
    """The MPC's predictions in the recording (None without any): how many, every how many steps, and per
    state the error at the horizon's end, |x predicted at t_k+N - x(t_k+N)|, against the plant's state there.

    Only windows whose last step the plant reached count for the error.
    """
    made = recording.series.get(f"{PREDICTION}made_at")
    if made is None or not len(made.step):
        return None
    origins = np.unique(made.value.astype(np.int64))
    every = int(np.median(np.diff(origins))) if len(origins) > 1 else int(len(made.step))
    last = np.r_[made.value[1:] != made.value[:-1], True]  # the last point of every window
    errors = {}
    for name in sorted({k.split("/")[2] for k in recording.series if k.startswith(f"{PREDICTION}states/")}):
        predicted = recording.series.get(f"{PREDICTION}states/{name}/x")
        plant = recording.series.get(f"states/{name}/plant")
        if predicted is None or plant is None:
            continue
        ends = predicted.step[last]
        reached = np.isin(ends, plant.step)
        error = np.abs(predicted.value[last][reached] - plant.value[np.searchsorted(plant.step, ends[reached])])
        if error.size:
            errors[name] = {"max_abs": float(error.max()), "mean_abs": float(error.mean()), "windows": int(error.size)}
    return {"windows": int(len(origins)), "every_steps": every,
            "horizon_steps": int(np.count_nonzero(made.value == made.value[0])),
            "horizon_error": errors}


def summarize(recording: Recording) -> dict:
    """Duration, events, largest deviation per state and quality output, piece switches, controller time
    statistics, the MPC's predictions (:func:`prediction_summary`) and the realized figures (a
    :class:`solvers.scheduling.Realized`, or None; :func:`orchestrator.output.jsonable` turns the summary into
    JSON)."""
    series = recording.series
    deviations = {}
    for group, name in sorted({tuple(k.split("/")[:2]) for k in series if k.startswith(("states/", "outputs/"))}):
        plant, reference = series.get(f"{group}/{name}/plant"), series.get(f"{group}/{name}/reference")
        if plant is not None and reference is not None:
            deviation = np.abs(plant.value - reference.value)
            worst = int(np.argmax(deviation))
            deviations[name] = {"max_abs": float(deviation[worst]), "at_h": float(plant.time_h[worst])}
    piece = series.get("pwa/piece")
    solve = series.get("controller/solve_time_us")
    product = series.get("schedule/product")
    any_series = next((s for entity, s in series.items() if _is_row_series(entity)), None)
    return {
        "complete": recording.complete,
        "steps": int(len(any_series.step)) if any_series is not None else 0,
        "duration_h": float(any_series.time_h[-1] - any_series.time_h[0]) if any_series is not None else 0.0,
        "events": event_dicts(recording.events),
        "reschedules": [{"time_h": e.time, "text": e.text} for e in recording.events if "reschedule" in e.text.lower()],
        "largest_deviation": deviations,
        "piece_switches": int(np.count_nonzero(np.diff(piece.value))) if piece is not None else 0,
        "products_made": _product_names(recording, product),
        "controller_time_us": ({"median": float(np.median(solve.value)), "p99": float(np.percentile(solve.value, 99)),
                                "max": float(np.max(solve.value))} if solve is not None and len(solve.value) else None),
        "predictions": prediction_summary(recording),
        "estimation": estimation_summary(recording),
        "account": account_summary(recording),
        "realized": realized_from_recording(recording),
    }


def account_summary(recording: Recording) -> dict | None:
    """Per product, what an estimated loop believed it had made on spec at the run's last step against what the
    plant made (``production/<product>/believed`` and ``on_spec``, the last cycle's), and how many steps revised the
    account down (a late result finding material off spec); None for a loop that read the state."""
    account = {}
    for entity in sorted(k for k in recording.series if k.startswith("production/") and k.endswith("/believed")):
        name = entity.split("/")[1]
        believed, plant = recording.series[entity], recording.series.get(f"production/{name}/on_spec")
        if plant is None or not len(believed.value):
            continue
        drops = int(np.count_nonzero(np.diff(believed.value) < -1e-9 * max(1.0, float(np.max(believed.value)))))
        account[name] = {"believed": float(believed.value[-1]), "plant": float(plant.value[-1]),
                         "revised_down": drops}
    return account or None


def estimation_summary(recording: Recording) -> dict | None:
    """Per estimated state, the estimate's error against the plant's true state (None for a recording of a loop
    that read the state): RMS, worst and when, the samples taken, and the worst against the band's half-width
    (the narrowest of the run; None where no band bounds the state)."""
    errors = {}
    for entity in sorted(k for k in recording.series if k.startswith(("states/", "outputs/"))
                         and k.endswith("/estimate")):
        group, name = entity.split("/")[:2]
        estimate, plant = recording.series[entity], recording.series.get(f"{group}/{name}/plant")
        if plant is None or not np.array_equal(plant.step, estimate.step) or not np.isfinite(estimate.value).any():
            continue
        error = np.nan_to_num(estimate.value - plant.value)
        worst = int(np.argmax(np.abs(error)))
        low, high = recording.series.get(f"{group}/{name}/band_low"), recording.series.get(f"{group}/{name}/band_high")
        margin = None
        if low is not None and high is not None:
            half = (high.value - low.value) / 2
            half = half[np.isfinite(half) & (half > 0)]
            margin = float(half.min()) if half.size else None
        samples = recording.series.get(f"{group}/{name}{MEASURED}")
        errors[name] = {"rms": float(np.sqrt(np.mean(error ** 2))), "max_abs": float(abs(error[worst])),
                        "at_h": float(plant.time_h[worst]), "margin": margin,
                        "max_margins": float(abs(error[worst]) / margin) if margin else None,
                        "samples": int(len(samples.step)) if samples is not None else 0}
    return errors or None


def realized_from_recording(recording: Recording):
    """The realized figures (a :class:`solvers.scheduling.Realized`) recomputed from the recording alone (None
    for a recording without a plan).

    The plant's states (and the quality outputs the FMU computed, where the bands bound them) and inputs, the
    slot's product and the production flag of every step and the economics document ``run/economics`` go through
    :func:`solvers.scheduling.realized_accounting`: per product the time in band, the on-spec
    and off-spec amounts and the shortfall against demand, and the realized profit.

    Raises
    ------
    RecordingError
        If the economics document is malformed or the series it needs are missing or of
        unequal length.
    """
    import json

    from solvers.scheduling import PlanEconomics, realized_accounting

    text = recording.documents.get("run/economics")
    if text is None:
        return None
    try:
        economics = PlanEconomics.from_dict(json.loads(text))
    except ValueError as error:  # JSONDecodeError is a ValueError
        raise RecordingError(f"document run/economics: {error}") from None
    judged = [f"states/{n}/plant" for n in economics.state_names] + [f"outputs/{n}/plant"
                                                                       for n in economics.output_names]
    paths = (judged + [f"inputs/{n}/plant" for n in economics.input_names]
             + ["schedule/product", "schedule/producing", "schedule/cycle"])
    missing = [p for p in paths if p not in recording.series]
    if missing:
        raise RecordingError(f"series {missing[0]}: missing (needed for the realized figures)")
    steps = recording.series[paths[0]].step
    for path in paths:
        if not np.array_equal(recording.series[path].step, steps):
            raise RecordingError(f"series {path}: its steps differ from {paths[0]}'s (a recording cut short?)")
    if len(steps) < 2:
        return None
    value = {p: recording.series[p].value for p in paths}
    nq = len(judged)
    q = np.column_stack([value[p] for p in paths[:nq]])
    u = np.column_stack([value[p] for p in paths[nq:-3]])
    h = float(np.median(np.diff(recording.series[paths[0]].time_h)))
    return realized_accounting(economics, h, q, u, value["schedule/product"].astype(int),
                               value["schedule/producing"] > 0.5, value["schedule/cycle"].astype(int))


def _product_names(recording: Recording, product: Series | None) -> list:
    """Products in the order they were made (names when the recording lists them, else indices)."""
    if product is None or not len(product.value):
        return []
    names = recording.documents.get("schedule/products", "").splitlines()
    order = [int(product.value[0])] + [int(v) for a, v in zip(product.value[:-1], product.value[1:]) if v != a]
    return [names[i] if i < len(names) else i for i in order]


def export_csv(recording: Recording, folder) -> list[Path]:
    """One CSV per series (step, time_h, value) and ``events.csv`` in `folder`; returns the files written.

    The files are written in a temporary folder inside `folder` first and moved into place
    when all are complete, so that a failure (a full disk) leaves none half-written.
    """
    import shutil
    import tempfile

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=folder, prefix=".csv-", suffix=".partial"))
    try:
        tables = {_file_name(entity) + ".csv": (["step", "time_h", "value"],
                                                       zip(series.step.tolist(), series.time_h.tolist(),
                                                           series.value.tolist()))
                  for entity, series in sorted(recording.series.items())}
        tables["events.csv"] = (["time_h", "level", "text"], [(e.time, e.level, e.text) for e in recording.events])
        for name, (header, rows) in tables.items():
            with (staging / name).open("w", newline="") as handle:
                writer = csv.writer(handle)
                writer.writerow(header)
                writer.writerows(rows)
        written = []
        for name in tables:
            os.replace(staging / name, folder / name)
            written.append(folder / name)
        return written
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _file_name(entity: str) -> str:
    """A file name for an entity path read from the recording: ``/`` as ``__``, nothing that climbs or hides."""
    import re

    return re.sub(r"[^A-Za-z0-9_.-]", "_", entity.replace("/", "__")).lstrip(".") or "unnamed"
