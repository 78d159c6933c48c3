"""Plant specs: which FMU variables play which role, their bounds, and the products.

A plant spec is a TOML file (see ``plant_models/siso_cstr/plant.toml``) that maps the roles
the controllers need (states x, manipulated inputs u, state-disturbance inputs, feed
conditions, outputs) to variable names of an FMU, with bounds and the nominal operating
points (the products).  Swapping in another process means writing another spec.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tomlcheck import TomlTable, read_toml

from .errors import SpecError

__all__ = [
    "StateSpec",
    "OutputSpec",
    "InputSpec",
    "DisturbanceSpec",
    "FeedSpec",
    "Product",
    "PlantSpec",
    "load_spec",
    "read_spec_toml",
    "SpecTable",
    "builtin_spec",
    "builtin_plants",
    "TIME_UNITS",
]

#: FMU time units a plant spec may declare, as FMU time units per hour (the project's unit).
TIME_UNITS = {"s": 3600.0, "min": 60.0, "h": 1.0}

PLANTS_DIR = Path(__file__).resolve().parent


class SpecTable(TomlTable):
    """A TOML table of a plant spec, scenario or sweep file: its errors are :class:`SpecError`."""

    error = SpecError


def read_spec_toml(path: str | Path) -> SpecTable:
    """The root table of a spec, scenario or sweep file (:class:`SpecError` on an unreadable or invalid file)."""
    return SpecTable(read_toml(path, SpecError), f"{path}:")


@dataclass(frozen=True)
class StateSpec:
    """A continuous state x_i of the plant."""

    name: str
    """FMU variable holding the state (it must be readable after every step)."""
    min: float
    """Lower bound used for identification and as a (soft) control constraint."""
    max: float
    """Upper bound."""
    unit: str = ""
    """Unit shown on plots and reports (free text, e.g. ``"mol/L"``)."""
    start_parameter: str | None = None
    """The FMU parameter the state starts from, for FMUs that set their states from parameters
    when initialization ends (a common pattern of other tools): initial states and every probe
    of identification are set through it. None: the state variable itself is set."""


@dataclass(frozen=True)
class OutputSpec:
    """A quality output y_j = g_j(x) the FMU computes from its state (molecular weight, purity): no state of
    its own; the grades may be defined on it."""

    name: str
    """FMU variable holding the output (readable after every step)."""
    min: float
    """Lower end of its range (scales its errors and plots)."""
    max: float
    """Upper end."""
    unit: str = ""
    """Unit shown on plots and reports."""


@dataclass(frozen=True)
class InputSpec:
    """A manipulated input u_j."""

    name: str
    """FMU input variable."""
    min: float
    """Lower bound u_min (eq. 25)."""
    max: float
    """Upper bound u_max (eq. 25)."""
    max_move: float | None = None
    """Largest |u(k) - u(k-1)| per control step (eq. 26), or None for no move bound."""
    unit: str = ""
    """Unit shown on plots and reports."""


@dataclass(frozen=True)
class DisturbanceSpec:
    """An input that adds to one state's time derivative (a state disturbance)."""

    name: str
    """FMU input variable."""
    state: str
    """Name of the state whose derivative it enters."""


@dataclass(frozen=True)
class FeedSpec:
    """A feed condition: an FMU input held at a value unless an event changes it."""

    name: str
    """FMU input variable."""
    value: float
    """Nominal value."""


@dataclass(frozen=True)
class Product:
    """A product: a steady operating point (x_p, u_p) of the plant (Tables 2 and 4), and the quality outputs
    y_p there that define it."""

    name: str
    """Product label, e.g. ``"A"``."""
    x: np.ndarray | None
    """Steady state, ordered as the spec's states (None: given by its outputs only, not solved yet)."""
    u: np.ndarray | None
    """Steady input, ordered as the spec's inputs (None with `x`)."""
    y: np.ndarray = field(default_factory=lambda: np.empty(0))
    """Output targets y_p, ordered as the spec's outputs (NaN where the product names none)."""

    @property
    def solved(self) -> bool:
        """Whether its steady state (x_p, u_p) is known (else ``orchestrator steady-states --write`` finds it)."""
        return self.x is not None


@dataclass(frozen=True)
class PlantSpec:
    """Everything the controllers need to know about a plant, and where its FMU is."""

    name: str
    """Short name of the plant."""
    fmu: str
    """Built-in plant name (built by ``orchestrator export``) or a path to a ``.fmu``."""
    states: tuple[StateSpec, ...]
    """States, in the order of x."""
    inputs: tuple[InputSpec, ...]
    """Manipulated inputs, in the order of u."""
    disturbances: tuple[DisturbanceSpec, ...] = ()
    """State-disturbance inputs."""
    feeds: tuple[FeedSpec, ...] = ()
    """Feed-condition inputs and their nominal values."""
    outputs: tuple[OutputSpec, ...] = ()
    """Quality outputs computed from the state (``[[outputs]]``)."""
    parameters: dict[str, float] = field(default_factory=dict)
    """FMU parameter values that override the FMU's start values."""
    products: tuple[Product, ...] = ()
    """Nominal operating points."""
    description: str = ""
    """Free text."""
    time_unit: str = "h"
    """Unit of the FMU's own time: ``"s"``, ``"min"`` or ``"h"``. The plant converts at its
    boundary: every time, rate and derivative in this project is in hours."""
    path: Path | None = None
    """File the spec was read from (relative FMU paths are resolved against it)."""

    @property
    def state_names(self) -> list[str]:
        return [s.name for s in self.states]

    def units(self) -> dict[str, str]:
        """Unit of every state, input and state derivative ``der(x)`` that has one."""
        units = {v.name: v.unit for v in (*self.states, *self.inputs, *self.outputs) if v.unit}
        units.update({f"der({s.name})": f"{s.unit}/h" for s in self.states if s.unit})
        return units

    @property
    def input_names(self) -> list[str]:
        return [u.name for u in self.inputs]

    @property
    def output_names(self) -> list[str]:
        return [y.name for y in self.outputs]

    @property
    def x_min(self) -> np.ndarray:
        return np.array([s.min for s in self.states])

    @property
    def x_max(self) -> np.ndarray:
        return np.array([s.max for s in self.states])

    @property
    def u_min(self) -> np.ndarray:
        return np.array([u.min for u in self.inputs])

    @property
    def u_max(self) -> np.ndarray:
        return np.array([u.max for u in self.inputs])

    @property
    def du_max(self) -> np.ndarray:
        """Move bounds per control step (inf where none)."""
        return np.array([np.inf if u.max_move is None else u.max_move for u in self.inputs])

    def product(self, name: str) -> Product:
        """The product called `name`."""
        for product in self.products:
            if product.name == name:
                return product
        known = ", ".join(p.name for p in self.products) or "none"
        raise SpecError(f"plant {self.name}: no product '{name}' (products: {known})")

    def is_builtin(self) -> bool:
        """True when the FMU is one of the project's own plants, built from C sources."""
        return self.fmu in builtin_plants()

    def fmu_file(self) -> Path:
        """Path of a user-supplied FMU (resolved against the spec's folder)."""
        path = Path(self.fmu)
        if not path.is_absolute() and self.path is not None:
            path = self.path.parent / path
        return path


def builtin_plants() -> list[str]:
    """Names of the plants that live in this package (a folder with model.c and a model description)."""
    return sorted(
        d.name for d in PLANTS_DIR.iterdir() if (d / "model.c").is_file() and (d / "modelDescription.xml").is_file()
    )


def builtin_spec(name: str) -> PlantSpec:
    """The plant spec of a built-in plant (``siso_cstr`` or ``mimo_cstr``)."""
    if name not in builtin_plants():
        raise SpecError(f"unknown plant '{name}' (built-in plants: {', '.join(builtin_plants())})")
    return load_spec(PLANTS_DIR / name / "plant.toml")


def load_spec(path: str | Path) -> PlantSpec:
    """Read and check a plant spec TOML file.

    Parameters
    ----------
    path : str or Path
        The spec file.

    Returns
    -------
    PlantSpec

    Raises
    ------
    SpecError
        On any malformed field; the message names the file and the field.
    """
    path = Path(path)
    root = read_spec_toml(path)
    spec = _parse(root, path)
    root.finish()
    return spec


def _parse(root: SpecTable, path: Path) -> PlantSpec:
    plant = root.table("plant", required=True)
    name = plant.string("name", required=True)
    fmu = plant.string("fmu", required=True)
    description = plant.string("description", "")
    time_unit = plant.string("time_unit", "h")
    if time_unit not in TIME_UNITS:
        raise SpecError(f"{plant.where}.time_unit: expected one of {', '.join(TIME_UNITS)} (the FMU's time), "
                        f"got '{time_unit}'")
    plant.finish()

    states = tuple(_state(t) for t in root.tables("states", required=True))
    inputs = tuple(_input(t) for t in root.tables("inputs", required=True))
    disturbances = tuple(_disturbance(t) for t in root.tables("disturbances"))
    feeds = tuple(_feed(t) for t in root.tables("feeds"))
    parameters = root.numbers_by_name("parameters")
    outputs = tuple(_output(t) for t in root.tables("outputs"))
    if not states or not inputs:
        raise SpecError(f"{path}: a plant needs at least one [[states]] and one [[inputs]] entry")
    _check_unique(path, [s.name for s in states] + [u.name for u in inputs] + [d.name for d in disturbances]
                  + [f.name for f in feeds] + [y.name for y in outputs])
    state_names = [s.name for s in states]
    for i, d in enumerate(disturbances):
        if d.state not in state_names:
            raise SpecError(f"{path}: disturbances[{i}].state: '{d.state}' is not a state (states: "
                            f"{', '.join(state_names)})")
    products = tuple(_product(t, states, inputs, outputs) for t in root.tables("products"))
    _check_unique(path, [p.name for p in products], what="product")
    return PlantSpec(
        name=name,
        fmu=fmu,
        states=states,
        inputs=inputs,
        disturbances=disturbances,
        feeds=feeds,
        outputs=outputs,
        parameters=parameters,
        products=products,
        description=description,
        time_unit=time_unit,
        path=path.resolve(),
    )


def _bounded(table: SpecTable, cls):
    name = table.string("name", required=True)
    lo = table.number("min", required=True)
    hi = table.number("max", required=True)
    if not lo < hi:
        raise SpecError(f"{table.where}: min must be below max, got min = {lo:g}, max = {hi:g}")
    return name, lo, hi, cls


def _finish_bounded(parsed, table: SpecTable, **extra):
    name, lo, hi, cls = parsed
    unit = table.string("unit", "")
    table.finish()
    return cls(name=name, min=lo, max=hi, unit=unit, **extra)


def _state(table: SpecTable) -> StateSpec:
    parsed = _bounded(table, StateSpec)
    return _finish_bounded(parsed, table, start_parameter=table.string("start_parameter"))


def _output(table: SpecTable) -> OutputSpec:
    return _finish_bounded(_bounded(table, OutputSpec), table)


def _input(table: SpecTable) -> InputSpec:
    parsed = _bounded(table, InputSpec)
    max_move = table.number("max_move", positive=True)
    return _finish_bounded(parsed, table, max_move=max_move)


def _disturbance(table: SpecTable) -> DisturbanceSpec:
    result = DisturbanceSpec(name=table.string("name", required=True), state=table.string("state", required=True))
    table.finish()
    return result


def _feed(table: SpecTable) -> FeedSpec:
    result = FeedSpec(name=table.string("name", required=True), value=table.number("value", required=True))
    table.finish()
    return result


def _product(table: SpecTable, states, inputs, outputs) -> Product:
    name = table.string("name", required=True)
    given = [key for key in ("x", "y") if key in table.data]
    if not given:
        raise SpecError(f"{table.where}: product '{name}' needs its steady state x (with u), its output targets y "
                        f"(a [[outputs]] name = target), or both")
    y = _targets(table, outputs)
    if "x" in given or "u" in table.data:
        x = _ordered(table, "x", [s.name for s in states])
        u = _ordered(table, "u", [i.name for i in inputs])
    else:
        x = u = None
    table.finish()
    for key, values, items in (("x", x, states), ("u", u, inputs)):
        for value, item in zip(() if values is None else values, items):
            if not item.min <= value <= item.max:
                raise SpecError(f"{table.where}.{key}.{item.name}: {value:g} lies outside its bounds "
                                f"[{item.min:g}, {item.max:g}]")
    return Product(name=name, x=x, u=u, y=y)


def _targets(table: SpecTable, outputs) -> np.ndarray:
    """The product's output targets y_p by output (NaN where it names none)."""
    values = table.numbers_by_name("y")
    names = [o.name for o in outputs]
    for key in values:
        if key not in names:
            raise SpecError(f"{table.where}.y.{key}: not an output of the plant (outputs: "
                            f"{', '.join(names) or 'none: declare it under [[outputs]]'})")
    return np.array([values.get(n, np.nan) for n in names], float)


def _ordered(table: SpecTable, key: str, names: list[str]) -> np.ndarray:
    values = table.numbers_by_name(key, required=True)
    if set(values) != set(names):
        raise SpecError(f"{table.where}.{key}: expected values for exactly {', '.join(names)}, got {', '.join(values)}")
    return np.array([values[n] for n in names])


def _check_unique(path: Path, names: list[str], what: str = "variable") -> None:
    seen = set()
    for n in names:
        if n in seen:
            raise SpecError(f"{path}: {what} '{n}' appears twice")
        seen.add(n)
