"""Setting up a new plant: a plant spec written from an FMU's model description, and its steady states.

``orchestrator new-plant FMU.fmu`` reads the description (states, inputs by causality, units,
bounds from min/max, start values) and finds out, by initializing the FMU, which parameter each
state starts from when the FMU sets its states itself (``start_parameter``).
Co-Simulation outputs are told apart: an output that keeps a value written to it, or that a parameter
starts, is a state; one that does neither is a quality output the FMU computes from its state
(``[[outputs]]``).
``orchestrator steady-states SPEC`` finds the plant's steady states at given inputs, or at given output
targets with the other inputs free (simulation to rest, then Newton on f and g, the Model Exchange
derivatives or the probed ones), checks their stability (eigenvalues of the Jacobian) and writes the
``[[products]]`` table, every value as the shortest decimal that reads back to the same double.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from plant_models import FmuPlant, PlantModelError, PlantSpec
from plant_models.fmi_instance import FmiInstance
from plant_models.fmu_archive import open_fmu

from ..errors import UserError

__all__ = ["new_plant_spec", "SteadyState", "OperatingPoint", "find_steady_state", "steady_state_at",
           "products_toml", "ProductOffset", "product_offsets", "state_jacobian"]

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
        states, computed = _split_computed(description, states, starts)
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
            start = by_name[starts[v.name]].start if starts.get(v.name) else v.start
            lines += ["[[states]]", f'name = "{v.name}"', *_unit(v), *_bounds(v, start)]
            if starts.get(v.name):
                lines.append(f'start_parameter = "{starts[v.name]}"   # the FMU starts {v.name} from it')
            lines.append("")
        for v in computed:
            lines += ["[[outputs]]", f'name = "{v.name}"   # computed by the FMU from its state', *_unit(v),
                      *_bounds(v, _after_initialization(opened, {}, v), fmu=fmu), ""]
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


def _start_parameters(opened, states, variables) -> dict[str, str | None]:
    """For each state, the parameter the FMU starts it from (found by trying), None when it keeps a value written
    to it; a Co-Simulation output that does neither is not in the result (it is computed)."""
    parameters = [v for v in variables if v.causality == "parameter"]
    found = {}
    for state in states:
        marker = _number(state.start, 0.0) * 1.37 + 0.113
        if math.isclose(_after_initialization(opened, {state.valueReference: marker}, state), marker, rel_tol=1e-9):
            found[state.name] = None
            continue
        for parameter in parameters:
            if math.isclose(_after_initialization(opened, {parameter.valueReference: marker}, state), marker,
                            rel_tol=1e-9):
                found[state.name] = parameter.name
                break
    return found


def _split_computed(description, states, starts) -> tuple[list, list]:
    """(states, computed outputs): with Model Exchange every derivative's variable is a state; a Co-Simulation
    output is a state when it keeps a value written to it or a parameter starts it, else computed."""
    if description.modelExchange is not None and description.derivatives:
        return states, []
    return [v for v in states if v.name in starts], [v for v in states if v.name not in starts]


def _after_initialization(opened, start: dict[int, float], state) -> float:
    """The value of `state` after initializing the FMU with `start` (NaN when the FMU refuses the start values)."""
    instance = FmiInstance(opened, "cs" if opened.has_co_simulation else "me", "new-plant")
    try:
        instance.setup(1e-8, 0.0, start)
        return instance.get_values([state.valueReference])[0]
    except PlantModelError:  # a computed output refuses to be set
        return math.nan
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


def _bounds(variable, start=None, *, fmu=None) -> list[str]:
    """min/max from the description, else around the start value (marked 'assumed'): [min(0, 2 s), 2 |s|] for a
    start s (1 for s = 0), which always holds it and keeps its scale.

    The start value is the variable's, or for a state the FMU starts from a parameter, that
    parameter's (a state written to at initialization has no start of its own worth using), or for a
    computed output its value after initialization.  A computed output with neither a declared range
    nor a finite value there is refused (`fmu` names the file).
    """
    lo, hi = _number(variable.min, math.nan), _number(variable.max, math.nan)
    start = _number(variable.start if start is None else start, math.nan if fmu is not None else 0.0)
    if fmu is not None and not (math.isfinite(start) or (math.isfinite(lo) and math.isfinite(hi))):
        raise UserError(f"{fmu}: output '{variable.name}' declares no min/max and has no finite value after "
                        f"initialization; give its range in the spec by hand")
    lines = []
    for key, value, guess in (("min", lo, min(0.0, 2 * start)), ("max", hi, 2 * abs(start) or 1.0)):
        lines.append(f"{key} = {value!r}" if math.isfinite(value) else f"{key} = {guess!r}   # assumed: not in the FMU")
    return lines


@dataclass(frozen=True)
class OperatingPoint:
    """What ``steady-states --at NAME:...`` asks for: inputs held at values, output targets, guesses for the
    inputs left free (as many free inputs as targets at least)."""

    name: str
    fixed: dict[str, float]
    """Manipulated inputs held at these values."""
    targets: dict[str, float]
    """Quality outputs y_j = target at the steady state."""
    guesses: dict[str, float]
    """Free inputs: the point nearest these values (range-scaled) when more inputs than targets are free."""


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
    y: np.ndarray = field(default_factory=lambda: np.empty(0))
    """The quality outputs there, ordered as the spec's outputs: g(x) as the FMU computes it, the target where the
    point was solved for one."""

    @property
    def stable(self) -> bool:
        return bool(np.all(self.eigenvalues.real < 0))


def find_steady_state(plant: FmuPlant, name: str, u: np.ndarray, *, rest_hours: float = 50.0,
                      step: float = 0.05, bounded: bool = True) -> SteadyState:
    """The steady state the plant comes to rest at under inputs `u`, polished by Newton on f.

    The plant is simulated from its current state for up to `rest_hours` (until a step moves
    no state by more than 1e-9 of its range), then ``scipy.optimize.root`` solves f(x, u) = 0
    from there, f being the FMU's derivatives (Model Exchange) or its probed derivatives
    (accepted when |f| is below 1e-8 of each state's range per time unit).

    Raises
    ------
    UserError
        If the root finder fails or (`bounded`) the point leaves the spec's state bounds.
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
    if not converged or (bounded and (np.any(x < spec.x_min) or np.any(x > spec.x_max))):
        raise UserError(f"steady state {name} at {dict(zip(spec.input_names, u.tolist()))}: not found within the "
                        f"state bounds ({solution.message.strip()}; x = {x.tolist()})")
    jacobian = state_jacobian(plant, x, u, span)
    return SteadyState(name, x, np.asarray(u, float), plant.derivatives(x, u), np.linalg.eigvals(jacobian),
                       _outputs_at(plant, x, u))


def _outputs_at(plant: FmuPlant, x, u) -> np.ndarray:
    return plant.output_values(x, u)[0] if plant.spec.outputs else np.empty(0)


def steady_state_at(plant: FmuPlant, point: OperatingPoint) -> SteadyState:
    """The steady state at which the quality outputs meet `point`'s targets, with its fixed inputs held.

    With no target every input is fixed (:func:`find_steady_state`).  Otherwise the free inputs and the
    state solve f(x, u) = 0, g(x) = y* together (``scipy.optimize.root`` on the range-scaled residuals when
    as many inputs are free as there are targets), or, with more free inputs than targets, the solution
    nearest the guesses in range-scaled inputs (SLSQP); both start from the plant at rest under the guesses
    (free inputs without a guess: the middle of their bounds).

    Raises
    ------
    UserError
        A target no input in its bounds reaches (named, with the range the steady states at the free inputs'
        bounds span), or no solution within the spec's bounds.
    """
    spec = plant.spec
    if not point.targets:
        return find_steady_state(plant, point.name, np.array([point.fixed[n] for n in spec.input_names]))
    free = [i for i, n in enumerate(spec.input_names) if n not in point.fixed]
    outputs = [spec.output_names.index(n) for n in point.targets]
    target = np.array(list(point.targets.values()))
    u0 = np.array([point.fixed.get(n, point.guesses.get(n, 0.5 * (lo + hi)))
                   for n, lo, hi in zip(spec.input_names, spec.u_min, spec.u_max)])
    _check_reachable(plant, point, free, outputs, u0)
    nx = len(spec.states)
    x_span, u_span = spec.x_max - spec.x_min, (spec.u_max - spec.u_min)[free]
    y_scale = np.maximum(np.abs(target), 1e-300)

    def unpack(z):
        u = u0.copy()
        u[free] = z[nx:] * u_span
        return z[:nx] * x_span, u

    def residual(z):
        x, u = unpack(z)
        return np.concatenate([plant.derivatives(x, u) / x_span,
                               (plant.output_values(x, u)[0][outputs] - target) / y_scale])

    start = find_steady_state(plant, point.name, u0)
    z0 = np.concatenate([start.x / x_span, u0[free] / u_span])
    x, u = unpack(_solve_targets(residual, z0, nx, square=len(free) == len(outputs)))
    where = f"steady state {point.name} at {point.targets}"
    if np.any(x < spec.x_min) or np.any(x > spec.x_max) or np.any(u < spec.u_min) or np.any(u > spec.u_max):
        raise UserError(f"{where}: the solution x = {x.tolist()}, u = {u.tolist()} leaves the spec's bounds")
    if np.max(np.abs(residual(np.concatenate([x / x_span, u[free] / u_span])))) > 1e-8:
        raise UserError(f"{where}: not found (the solver stopped with a residual above 1e-8 of the ranges; give "
                        f"the free inputs a guess, INPUT~VALUE)")
    jacobian = state_jacobian(plant, x, u, x_span)
    y = _outputs_at(plant, x, u)
    y[outputs] = target  # the grade is its target (met to 1e-8 relative; the FMU's value is in the residual)
    return SteadyState(point.name, x, u, plant.derivatives(x, u), np.linalg.eigvals(jacobian), y)


def _solve_targets(residual, z0, nx: int, *, square: bool) -> np.ndarray:
    """The root of the residual (`square`: as many unknowns as equations), else the root nearest z0's inputs
    (z[nx:])."""
    from scipy.optimize import minimize, root

    if square:
        return root(residual, z0, method="hybr", options={"xtol": 1e-14}).x
    result = minimize(lambda z: float(np.sum((z[nx:] - z0[nx:]) ** 2)), z0, method="SLSQP",
                      constraints=[{"type": "eq", "fun": residual}], options={"ftol": 1e-15, "maxiter": 300})
    return result.x


def _check_reachable(plant: FmuPlant, point: OperatingPoint, free: list[int], outputs: list[int], u0) -> None:
    """Refuse a target outside the range of the outputs' steady values at the free inputs' bounds (every corner)."""
    spec = plant.spec
    if len(free) < len(outputs):
        raise UserError(f"--at {point.name}: {len(outputs)} output target(s) need as many free inputs, "
                        f"{len(free)} free ({', '.join(spec.input_names[i] for i in free) or 'none'}): leave out "
                        f"the value of an input")
    values = []
    for corner in itertools.product(*[(spec.u_min[i], spec.u_max[i]) for i in free]):
        u = u0.copy()
        u[free] = corner
        values.append(find_steady_state(plant, point.name, u, bounded=False).y[outputs])
    lo, hi = np.min(values, axis=0), np.max(values, axis=0)
    for j, name in enumerate(point.targets):
        if not lo[j] <= point.targets[name] <= hi[j]:
            inputs = ", ".join(f"{spec.input_names[i]} in [{spec.u_min[i]:g}, {spec.u_max[i]:g}]" for i in free)
            raise UserError(f"--at {point.name}: {name} = {point.targets[name]:g} is not reached with {inputs}: "
                            f"the steady states there span {name} {lo[j]:.6g} to {hi[j]:.6g}")


def state_jacobian(plant: FmuPlant, x: np.ndarray, u: np.ndarray, span: np.ndarray) -> np.ndarray:
    """df/dx by central differences of 1e-6 of each state's range."""
    columns = []
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i] = 1e-6 * span[i]
        columns.append((plant.derivatives(x + dx, u) - plant.derivatives(x - dx, u)) / (2 * dx[i]))
    return np.column_stack(columns)


def products_toml(spec: PlantSpec, points: list[SteadyState]) -> str:
    """The ``[[products]]`` tables of `points`: x, u and the outputs y there, each value the shortest decimal that
    reads back as the same double (Python's repr), so that a product written is exactly the point found."""
    def table(names, values):
        return "{ " + ", ".join(f"{n} = {float(v)!r}" for n, v in zip(names, values)) + " }"

    lines = []
    for point in points:
        lines += ["[[products]]", f'name = "{point.name}"', f"x = {table(spec.state_names, point.x)}",
                  f"u = {table(spec.input_names, point.u)}"]
        if spec.outputs:
            lines.append(f"y = {table(spec.output_names, point.y)}")
        lines.append("")
    return "\n".join(lines)


@dataclass(frozen=True)
class ProductOffset:
    """How far a product of the spec lies from where the plant rests under its inputs (:func:`product_offsets`)."""

    product: str
    """The product."""
    offset: dict[str, float]
    """Per state, the Newton estimate of the rest point minus the product's state (empty: not solved yet)."""
    steady: bool
    """Every offset within the margin."""
    unsolved: bool = False
    """The product is given by its output targets only (no steady state yet)."""


def product_offsets(plant: FmuPlant, margin: dict[str, float] | None = None) -> list[ProductOffset]:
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
        if not product.solved:
            rows.append(ProductOffset(product.name, {}, steady=False, unsolved=True))
            continue
        f = plant.derivatives(product.x, product.u)
        try:
            dx = -np.linalg.solve(state_jacobian(plant, product.x, product.u, span), f)
        except np.linalg.LinAlgError:
            dx = np.full(len(f), np.nan)
        rows.append(ProductOffset(product.name, dict(zip(spec.state_names, dx.tolist())),
                                  steady=bool(np.all(np.abs(dx) <= limit))))
    return rows
