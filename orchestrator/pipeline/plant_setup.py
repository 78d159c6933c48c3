"""Setting up a new plant: a plant spec written from an FMU's model description, and its steady states.

``orchestrator new-plant FMU.fmu`` reads the description (states, inputs by causality, units,
bounds from min/max, start values) and finds out, by initializing the FMU, which parameter each
state starts from when the FMU sets its states itself (``start_parameter``).
``orchestrator steady-states SPEC`` finds the plant's steady states at given inputs (simulation to
rest, then Newton on f, the Model Exchange derivatives or the probed ones), checks their stability
(eigenvalues of the Jacobian) and writes the ``[[products]]`` table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plant_models import FmuPlant, PlantSpec
from plant_models.fmi_instance import FmiInstance
from plant_models.fmu_archive import open_fmu

from ..errors import UserError

__all__ = ["new_plant_spec", "SteadyState", "find_steady_state", "products_toml", "product_offsets", "state_jacobian"]

_REAL = ("Real", "Float64")


def new_plant_spec(fmu: Path, *, inputs: list[str] | None = None, disturbances: dict[str, str] | None = None,
                   name: str | None = None, time_unit: str | None = None) -> str:
    """A plant spec (TOML text) for `fmu`, to be completed with products (see :func:`find_steady_state`).

    Parameters
    ----------
    fmu : Path
        The FMU; the spec names it relative to the folder the spec is written to, so write the
        spec beside it.
    inputs : list of str, optional
        The manipulated inputs (default: every real input that is not a disturbance); other
        real inputs become feeds held at their start values.
    disturbances : dict, optional
        Disturbance input -> the state whose derivative it adds to.
    name : str, optional
        The plant's name (default: the FMU's model name).
    time_unit : str, optional
        The unit of the FMU's time, ``"s"``, ``"min"`` or ``"h"`` (default: the unit its
        independent variable declares, else hours, marked 'assumed').
    """
    opened = open_fmu(fmu)
    try:
        description = opened.model_description
        variables = [v for v in description.modelVariables if v.type in _REAL]
        states = _state_variables(description, variables)
        real_inputs = [v for v in variables if v.causality == "input"]
        disturbances = dict(disturbances or {})
        names = {v.name for v in real_inputs}
        for item in list(inputs or []) + list(disturbances):
            if item not in names:
                raise UserError(f"{fmu}: '{item}' is not a real input of the FMU (inputs: {', '.join(sorted(names))})")
        for state in disturbances.values():
            if state not in [v.name for v in states]:
                raise UserError(f"{fmu}: disturbance state '{state}' is not a state of the FMU "
                                f"({', '.join(v.name for v in states)})")
        manipulated = [v for v in real_inputs if (v.name in inputs if inputs else v.name not in disturbances)]
        if not manipulated:
            raise UserError(f"{fmu}: no manipulated input "
                            f"(the FMU's real inputs: {', '.join(sorted(names)) or 'none'})")
        starts = _start_parameters(opened, states, variables)
        time_unit = time_unit or _time_unit(description)
        lines = [f"# Plant spec written by `orchestrator new-plant` from {Path(fmu).name}; check the bounds marked",
                 "# 'assumed', then add [[products]] with `orchestrator steady-states`.", "[plant]",
                 f'name = "{name or description.modelName}"', f'fmu = "{Path(fmu).name}"']
        if description.description:
            lines.append(f'description = "{description.description.replace(chr(34), chr(39))}"')
        lines += [f'time_unit = "{time_unit}"' if time_unit else
                  'time_unit = "h"   # assumed: the FMU does not declare the unit of its time (s, min or h)', ""]
        for v in states:
            by_name = {w.name: w for w in variables}
            start = by_name[starts[v.name]].start if v.name in starts else v.start
            lines += ["[[states]]", f'name = "{v.name}"', *_unit(v), *_bounds(v, start)]
            if starts.get(v.name):
                lines.append(f'start_parameter = "{starts[v.name]}"   # the FMU starts {v.name} from it')
            lines.append("")
        for v in manipulated:
            lines += ["[[inputs]]", f'name = "{v.name}"', *_unit(v), *_bounds(v), ""]
        for input_name, state in disturbances.items():
            lines += ["[[disturbances]]", f'name = "{input_name}"', f'state = "{state}"', ""]
        for v in real_inputs:
            if v not in manipulated and v.name not in disturbances:
                lines += ["[[feeds]]", f'name = "{v.name}"', f"value = {_number(v.start, 0.0)}", ""]
        return "\n".join(lines)
    finally:
        opened.tempdir.cleanup()


#: Names of time units in model descriptions, by the unit a plant spec uses.
_TIME_UNIT_NAMES = {"s": ("s", "sec", "second", "seconds"), "min": ("min", "minute", "minutes"),
                    "h": ("h", "hr", "hour", "hours")}


def _time_unit(description) -> str | None:
    """The unit of the FMU's independent variable (time), when it declares one of s, min or h."""
    for variable in description.modelVariables:
        if variable.causality == "independent":
            unit = (variable.unit or (variable.declaredType.unit if variable.declaredType is not None else "") or "")
            return next((key for key, names in _TIME_UNIT_NAMES.items() if unit.strip().lower() in names), None)
    return None


def _state_variables(description, variables) -> list:
    """The continuous states: Model Exchange's derivatives, else the continuous outputs."""
    if description.modelExchange is not None and description.derivatives:
        return [d.variable.derivative for d in description.derivatives if d.variable.derivative is not None]
    return [v for v in variables if v.causality == "output" and v.variability == "continuous"]


def _start_parameters(opened, states, variables) -> dict[str, str]:
    """For each state the FMU does not keep when it is set, the parameter it starts from (found by trying)."""
    parameters = [v for v in variables if v.causality == "parameter"]
    found = {}
    for state in states:
        marker = _number(state.start, 0.0) * 1.37 + 0.113
        if math.isclose(_after_initialization(opened, {state.valueReference: marker}, state), marker, rel_tol=1e-9):
            continue
        for parameter in parameters:
            if math.isclose(_after_initialization(opened, {parameter.valueReference: marker}, state), marker,
                            rel_tol=1e-9):
                found[state.name] = parameter.name
                break
    return found


def _after_initialization(opened, start: dict[int, float], state) -> float:
    instance = FmiInstance(opened, "cs" if opened.has_co_simulation else "me", "new-plant")
    try:
        instance.setup(1e-8, 0.0, start)
        return instance.get_values([state.valueReference])[0]
    finally:
        instance.free()


def _number(value, default: float) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return default


def _unit(variable) -> list[str]:
    unit = variable.unit or (variable.declaredType.unit if variable.declaredType is not None else None)
    return [f'unit = "{unit}"'] if unit else []


def _bounds(variable, start=None) -> list[str]:
    """min/max from the description, else around the start value (marked 'assumed').

    The start value is the variable's, or for a state the FMU starts from a parameter, that
    parameter's (a state written to at initialization has no start of its own worth using).
    """
    start = _number(variable.start if start is None else start, 0.0)
    lo, hi = _number(variable.min, math.nan), _number(variable.max, math.nan)
    lines = []
    for key, value, guess in (("min", lo, min(0.0, 2 * start)), ("max", hi, max(2 * abs(start), 1.0))):
        lines.append(f"{key} = {value!r}" if math.isfinite(value) else f"{key} = {guess!r}   # assumed: not in the FMU")
    return lines


@dataclass
class SteadyState:
    """A steady state (x, u) of the plant and its local stability."""

    name: str
    x: np.ndarray
    u: np.ndarray
    residual: np.ndarray
    """f(x, u) at the point found (per time unit)."""
    eigenvalues: np.ndarray
    """Of the Jacobian df/dx at the point (continuous time)."""

    @property
    def stable(self) -> bool:
        return bool(np.all(self.eigenvalues.real < 0))


def find_steady_state(plant: FmuPlant, name: str, u: np.ndarray, *, rest_hours: float = 50.0,
                      step: float = 0.05) -> SteadyState:
    """The steady state the plant comes to rest at under inputs `u`, polished by Newton on f.

    The plant is simulated from its current state for up to `rest_hours` (until a step moves
    no state by more than 1e-9 of its range), then ``scipy.optimize.root`` solves f(x, u) = 0
    from there, f being the FMU's derivatives (Model Exchange) or its probed derivatives
    (accepted when |f| is below 1e-8 of each state's range per time unit).

    Raises
    ------
    UserError
        If the root finder fails or the point leaves the spec's state bounds.
    """
    from scipy.optimize import root

    spec = plant.spec
    span = spec.x_max - spec.x_min
    x = plant.x.copy()
    for _ in range(int(rest_hours / step)):
        new = plant.step(u, step).copy()
        moved = np.max(np.abs(new - x) / span)
        x = new
        if moved < 1e-9:
            break
    solution = root(lambda z: plant.derivatives(z, u) / span, x, method="hybr", options={"xtol": 1e-12})
    x = solution.x
    converged = solution.success or np.max(np.abs(solution.fun)) <= 1e-8  # probed f is exact to about 1e-10
    if not converged or np.any(x < spec.x_min) or np.any(x > spec.x_max):
        raise UserError(f"steady state {name} at {dict(zip(spec.input_names, u.tolist()))}: not found within the "
                        f"state bounds ({solution.message.strip()}; x = {x.tolist()})")
    jacobian = state_jacobian(plant, x, u, span)
    return SteadyState(name, x, np.asarray(u, float), plant.derivatives(x, u), np.linalg.eigvals(jacobian))


def state_jacobian(plant: FmuPlant, x: np.ndarray, u: np.ndarray, span: np.ndarray) -> np.ndarray:
    """df/dx by central differences of 1e-6 of each state's range."""
    columns = []
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i] = 1e-6 * span[i]
        columns.append((plant.derivatives(x + dx, u) - plant.derivatives(x - dx, u)) / (2 * dx[i]))
    return np.column_stack(columns)


def products_toml(spec: PlantSpec, points: list[SteadyState]) -> str:
    """The ``[[products]]`` tables of `points` (values to 6 significant digits)."""
    def table(names, values):
        return "{ " + ", ".join(f"{n} = {float(f'{v:.6g}')!r}" for n, v in zip(names, values)) + " }"

    lines = []
    for point in points:
        lines += ["[[products]]", f'name = "{point.name}"', f"x = {table(spec.state_names, point.x)}",
                  f"u = {table(spec.input_names, point.u)}", ""]
    return "\n".join(lines)


def product_offsets(plant: FmuPlant, margin: dict[str, float] | None = None) -> list[dict]:
    """How far each product of the spec lies from a steady state of the plant.

    One Newton step from the product, dx = -J^-1 f(x_p, u_p), estimates where the plant rests
    under u_p; |dx| above the quality margin (or 1 % of the range without one) means the product
    is not a steady state of this plant.
    """
    spec = plant.spec
    span = spec.x_max - spec.x_min
    limit = np.array([margin[n] for n in spec.state_names]) if margin else 0.01 * span
    rows = []
    for product in spec.products:
        f = plant.derivatives(product.x, product.u)
        try:
            dx = -np.linalg.solve(state_jacobian(plant, product.x, product.u, span), f)
        except np.linalg.LinAlgError:
            dx = np.full(len(f), np.nan)
        rows.append({"product": product.name, "offset": dict(zip(spec.state_names, dx.tolist())),
                     "steady": bool(np.all(np.abs(dx) <= limit))})
    return rows
