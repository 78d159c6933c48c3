"""A sweep definition: a base scenario, the scenario fields it varies, the controllers; read, checked and expanded.

A sweep file (``orchestrator sweep FILE``) varies fields of its base scenario on grids, zipped grids and seeded
uniform draws; :func:`expand` gives one :class:`Case` per combination and controller, and :func:`case_scenario`
its checked scenario.  Dispatching the cases is ``orchestrator.app.sweep``'s.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from plant_models import SpecError, SpecTable, read_spec_toml

from ..errors import UserError
from .scenario import Scenario, resolve_scenario, scenario_from_data

__all__ = ["SweepSpec", "Axis", "RandomField", "Case", "load_sweep", "expand", "assign", "case_scenario"]


@dataclass(frozen=True)
class Axis:
    """One grid axis: one field, or several fields zipped (every value a tuple of one value per field)."""

    fields: tuple[str, ...]
    values: tuple[tuple, ...]


@dataclass(frozen=True)
class RandomField:
    """A field drawn uniformly from [low, high) for every case (seeded per case)."""

    field: str
    low: float
    high: float


@dataclass(frozen=True)
class SweepSpec:
    """A checked sweep file."""

    name: str
    """Sweep name (default: the file's stem)."""
    base: str
    """Base scenario: a name in ``scenarios/`` or a path (relative to the sweep file)."""
    grid: tuple[Axis, ...] = ()
    """Grid axes; their product gives the grid points."""
    random: tuple[RandomField, ...] = ()
    """Fields drawn per case."""
    samples: int = 1
    """Draws per grid point (with random fields)."""
    controllers: tuple[str, ...] = ("fast",)
    """Inner controllers, each run on every grid point and draw."""
    cycles: int = 1
    """Cycles per run."""
    seed: int = 0
    """Sweep seed: every case's seed derives from it and the case's grid point and draw."""
    seed_field: str | None = None
    """A field that receives the case's seed (for instance ``disturbances[0].seed``)."""
    paired: tuple[Axis, ...] = ()
    """Axes run on the same draws, as the controllers are (``[[paired]]``: for instance the re-planning
    policy, so that every policy meets the same disturbances)."""
    path: Path | None = None

    @property
    def fields(self) -> list[str]:
        """Every varied field, in column order."""
        return [f for axis in self.grid for f in axis.fields] + [r.field for r in self.random] + \
            ([self.seed_field] if self.seed_field else []) + [f for axis in self.paired for f in axis.fields]

    def definition(self) -> str:
        """A hash of what the sweep computes (not where its file is)."""
        data = {"base": str(self.base_path()), "grid": [[a.fields, a.values] for a in self.grid],
                "random": [dataclasses.astuple(r) for r in self.random], "samples": self.samples,
                "controllers": self.controllers, "cycles": self.cycles, "seed": self.seed,
                "seed_field": self.seed_field,
                **({"paired": [[a.fields, a.values] for a in self.paired]} if self.paired else {})}
        return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def base_path(self) -> Path:
        relative = self.path is not None and Path(self.base).suffix == ".toml" and not Path(self.base).is_absolute()
        return resolve_scenario(str(self.path.parent / self.base) if relative else self.base)


@dataclass
class Case:
    """One run of the sweep."""

    index: int
    key: str
    """Stable identity (fields, draw, controller, cycles): what resuming matches on."""
    controller: str
    sample: int
    seed: int
    assignments: dict = field(default_factory=dict)
    """Field path -> value."""


# ---------------------------------------------------------------------- the sweep file


def load_sweep(path) -> SweepSpec:
    """Read and check a sweep file; every error names the file and the field."""
    path = Path(path)
    root = read_spec_toml(path)
    meta = root.table("sweep", required=True)
    controllers = tuple(meta.strings("controllers")) or ("fast",)
    for c in controllers:
        if c not in ("fast", "explicit"):
            raise SpecError(f"{meta.where}.controllers: expected 'fast' or 'explicit', got '{c}'")
    spec = SweepSpec(name=meta.string("name", path.stem), base=meta.string("base", required=True),
                     samples=meta.integer("samples", 1, minimum=1), controllers=controllers,
                     cycles=meta.integer("cycles", 1, minimum=1), seed=meta.integer("seed", 0, minimum=0),
                     seed_field=meta.string("seed_field"), path=path.resolve(),
                     grid=tuple(_axis(t) for t in root.tables("grid")),
                     random=tuple(_random(t) for t in root.tables("random")),
                     paired=tuple(_axis(t) for t in root.tables("paired")))
    meta.finish()
    root.finish()
    if not spec.grid and not spec.random:
        raise SpecError(f"{path}: no [[grid]] or [[random]] field to vary")
    fields = spec.fields
    repeated = sorted({f for f in fields if fields.count(f) > 1})
    if repeated:
        raise SpecError(f"{path}: field '{repeated[0]}' is varied twice")
    for name in fields:
        _parse_field(name, f"{path}: field '{name}'")
    return spec


def _axis(table: SpecTable) -> Axis:
    single = table.string("field")
    fields = tuple(table.strings("fields"))
    if bool(single) == bool(fields):
        raise SpecError(f"{table.where}: expected either field = \"...\" or fields = [...]")
    values = table.data.get("values")
    table.mark_used("values")
    table.finish()
    if not isinstance(values, list) or not values:
        raise SpecError(f"{table.where}.values: expected a non-empty array of values")
    if single:
        return Axis((single,), tuple((v,) for v in values))
    for i, v in enumerate(values):
        if not isinstance(v, list) or len(v) != len(fields):
            raise SpecError(f"{table.where}.values[{i}]: expected {len(fields)} values (one per field), got {v!r}")
    return Axis(fields, tuple(tuple(v) for v in values))


def _random(table: SpecTable) -> RandomField:
    item = RandomField(field=table.string("field", required=True), low=table.number("low", required=True),
                       high=table.number("high", required=True))
    table.finish()
    if not item.low < item.high:
        raise SpecError(f"{table.where}: expected low < high, got [{item.low:g}, {item.high:g}]")
    return item


_FIELD_PART = re.compile(r"^([A-Za-z_][A-Za-z0-9_-]*)(?:\[(\d+)\])?$")


def _parse_field(name: str, where: str) -> list[tuple[str, int | None]]:
    parts = []
    for token in name.split("."):
        match = _FIELD_PART.match(token)
        if not match:
            raise SpecError(f"{where}: expected dotted names with optional [index], e.g. 'disturbances[0].size'")
        parts.append((match.group(1), None if match.group(2) is None else int(match.group(2))))
    return parts


def assign(data: dict, name: str, value) -> None:
    """Set the scenario field `name` (``control.threshold``, ``disturbances[0].size``) in `data`."""
    parts = _parse_field(name, f"field '{name}'")
    node = data
    for i, (key, index) in enumerate(parts):
        last = i == len(parts) - 1
        if index is None:
            if last:
                node[key] = value
                return
            node = node.setdefault(key, {})
            if not isinstance(node, dict):
                raise UserError(f"field '{name}': '{key}' is not a table in the scenario")
            continue
        items = node.get(key)
        if not isinstance(items, list) or index >= len(items):
            count = len(items) if isinstance(items, list) else 0
            raise UserError(f"field '{name}': the scenario has {count} entr{'y' if count == 1 else 'ies'} in '{key}'")
        if last:
            items[index] = value
            return
        node = items[index]


# ---------------------------------------------------------------------- cases


def expand(spec: SweepSpec) -> list[Case]:
    """Every case: grid points x draws x paired points x controllers (in that order).

    A case's seed derives from the sweep seed and its grid point and draw number (not from its
    position in the list): extending a grid keeps every finished case's seed, and every
    controller and every paired point of a grid point sees the same draws.
    """
    points = list(itertools.product(*(axis.values for axis in spec.grid)))
    cases = []
    for point in points:
        fixed = {f: v for axis, values in zip(spec.grid, point) for f, v in zip(axis.fields, values)}
        for sample in range(spec.samples if spec.random else 1):
            identity = json.dumps({"grid": fixed, "sample": sample}, sort_keys=True, default=str)
            entropy = int(hashlib.sha256(identity.encode()).hexdigest()[:16], 16)
            seed = int(np.random.SeedSequence([spec.seed, entropy]).generate_state(1)[0])
            rng = np.random.default_rng(seed)
            assignments = dict(fixed)
            assignments.update({r.field: float(rng.uniform(r.low, r.high)) for r in spec.random})
            if spec.seed_field:
                assignments[spec.seed_field] = seed
            for pair in itertools.product(*(axis.values for axis in spec.paired)):
                paired = {**assignments, **{f: v for axis, values in zip(spec.paired, pair)
                                            for f, v in zip(axis.fields, values)}}
                for controller in spec.controllers:
                    key = hashlib.sha256(json.dumps({"a": paired, "c": controller, "n": spec.cycles}, sort_keys=True,
                                                    default=str).encode()).hexdigest()[:16]
                    cases.append(Case(len(cases), key, controller, sample, seed, paired))
    return cases


def case_scenario(data: dict, path: Path, case: Case) -> Scenario:
    """The base scenario's data with the case's fields set, checked."""
    edited = copy.deepcopy(data)
    for name, value in case.assignments.items():
        assign(edited, name, value)
    return scenario_from_data(edited, path)
