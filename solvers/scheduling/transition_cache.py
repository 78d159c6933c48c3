"""The pair table on disk: every p -> q transition planned once per problem, model and settings.

A table (:func:`~.decomposition.plan_transitions`) depends only on the scheduling problem, the PWA
model, the pair MILPs' settings and the code that plans them, so a file named by a digest of all
four holds it for every later process: ``run siso_fig11`` after ``schedule siso_paper`` (the same
problem) reads the 20 SISO transitions instead of solving 40 MILPs again.  The code's part of the
digest is the text of the modules that plan a table, so any change to them plans afresh.  Files
are written atomically (a reader sees a whole table or none) and one that cannot be read is
planned again.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from ..pwa.model import PWAModel
from .highs import HIGHS_VERSION
from .problem import MILPSettings, SchedulingProblem
from .transitions import TransitionResult

__all__ = ["table_file", "load_table", "save_table"]

#: The modules whose code plans a pair table (their text is part of the cache key).
PLANNING_MODULES = ("decomposition.py", "integrated.py", "transition_milp.py", "level.py", "encoding.py",
                    "highs.py", "transitions.py", "linear.py", "problem.py", "../pwa/model.py")

#: Parts of a model's file that describe how it was made, not what it is (fit timings, the FMU's path).
_MODEL_RECORDS = ("metrics", "provenance")

#: MILPSettings fields that do not change a pair table (the cycle MILP's limits, the log, the pool's size:
#: the pairs' HiGHS threads enter the key as they are used).
_NOT_IN_KEY = ("time_limit", "mip_gap", "verbose", "workers", "threads", "inventory_segments")


def _plain(value):
    """`value` as JSON data: dataclasses as dicts of their fields, arrays and tuples as lists."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    return value


def _code_digest() -> str:
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for name in PLANNING_MODULES:
        digest.update((here / name).read_bytes())
    return digest.hexdigest()


def table_file(folder: Path, problem: SchedulingProblem, model: PWAModel, settings: MILPSettings) -> Path:
    """The cache file of the pair table of (`problem`, `model`, `settings`) in `folder`."""
    settings = settings.for_model(model)  # what the pairs are solved with
    pair_settings = {k: v for k, v in _plain(settings).items() if k not in _NOT_IN_KEY}
    pair_settings["pair_threads"] = 1 if settings.workers > 1 else settings.threads
    numbers = {k: v for k, v in model.to_dict().items() if k not in _MODEL_RECORDS}
    key = {"problem": _plain(problem), "model": numbers, "settings": pair_settings, "highs": HIGHS_VERSION,
           "code": _code_digest(), "format": 1}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:20]
    return Path(folder) / f"transitions_{digest}.json"


def _result(data: dict) -> TransitionResult:
    arrays = {name: None if data[name] is None else np.asarray(data[name], float)
              for name in ("x", "u", "grid_times")}
    return TransitionResult(prev=data["prev"], nxt=data["nxt"], status=data["status"], end_index=data["end_index"],
                            transition_time=data["transition_time"], input_cost=data["input_cost"],
                            time_bound=data["time_bound"], objective_bound=data["objective_bound"],
                            solve_time=data["solve_time"], **arrays)


def load_table(path: Path) -> dict[tuple[int, int], TransitionResult] | None:
    """The pair table in `path`, or None when there is none or it cannot be read (it is then planned again)."""
    try:
        rows = json.loads(Path(path).read_text())["pairs"]
        return {(row["prev"], row["nxt"]): _result(row) for row in rows}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def save_table(path: Path, table: dict[tuple[int, int], TransitionResult]) -> None:
    """Write `table` (as planned on the model: no plant-check measurement) to `path`, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = [{name: _plain(getattr(result, name)) for name in ("prev", "nxt", "status", "x", "u", "end_index",
                                                              "transition_time", "input_cost", "time_bound",
                                                              "objective_bound", "solve_time", "grid_times")}
            for result in table.values()]
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w") as out:
            json.dump({"pairs": rows}, out)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
