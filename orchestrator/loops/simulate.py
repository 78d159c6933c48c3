"""Open-loop simulation of a plant: constant inputs or a piecewise-constant schedule."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plant_models import FmuPlant

from ..errors import UserError
from ..inputs import read_csv_rows
from ..output import write_atomically

__all__ = ["InputSchedule", "Trajectory", "read_input_csv", "simulate_open_loop"]


@dataclass(frozen=True)
class InputSchedule:
    """Piecewise-constant inputs: row k holds from ``times[k]`` until the next row."""

    names: tuple[str, ...]
    """FMU input names (columns)."""
    times: np.ndarray
    """Switching times, strictly increasing, shape (k,)."""
    values: np.ndarray
    """Input values, shape (k, len(names))."""

    def row(self, t: float) -> int | None:
        """Index of the row in force at time t, or None before the first row."""
        index = int(np.searchsorted(self.times, t + 1e-12, side="right")) - 1
        return index if index >= 0 else None


@dataclass
class Trajectory:
    """Time series at the communication points."""

    time: np.ndarray
    """Times t_0 ... t_n."""
    columns: dict[str, np.ndarray]
    """Series by variable name (states, then inputs in force over the following step)."""

    def write_csv(self, path: str | Path) -> None:
        """Write ``time_h`` (hours) and every column as CSV (atomically)."""
        names = list(self.columns)

        def write(handle):
            writer = csv.writer(handle)
            writer.writerow(["time_h", *names])
            for k, t in enumerate(self.time):
                writer.writerow([repr(float(t)), *(repr(float(self.columns[n][k])) for n in names)])

        write_atomically(path, write)


def read_input_csv(path: str | Path) -> InputSchedule:
    """Read a piecewise-constant input schedule: a ``time_h`` (or ``time``) column in hours, then one column per
    input."""
    path = Path(path)
    rows = [r for r in read_csv_rows(path, "input schedule") if any(cell.strip() for cell in r)]
    if not rows or rows[0][0].strip() not in ("time", "time_h") or len(rows[0]) < 2:
        raise UserError(f"{path}: the first row must be a header 'time_h,NAME,...' (hours) naming at least one input")
    names = tuple(cell.strip() for cell in rows[0][1:])
    if len(rows) < 2:
        raise UserError(f"{path}: no data rows")
    data = np.empty((len(rows) - 1, len(rows[0])))
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(rows[0]):
            raise UserError(f"{path}: row {i}: expected {len(rows[0])} values, got {len(row)}")
        for j, cell in enumerate(row):
            column = "time" if j == 0 else names[j - 1]
            try:
                value = float(cell)
            except ValueError:
                raise UserError(f"{path}: row {i}, column {column}: '{cell}' is not a number") from None
            if not math.isfinite(value):
                raise UserError(f"{path}: row {i}, column {column}: value must be finite")
            data[i - 2, j] = value
    if np.any(np.diff(data[:, 0]) <= 0):
        raise UserError(f"{path}: times must be strictly increasing")
    return InputSchedule(names=names, times=data[:, 0], values=data[:, 1:])


def simulate_open_loop(
    plant: FmuPlant,
    *,
    t_end: float,
    step: float,
    constants: dict[str, float] | None = None,
    schedule: InputSchedule | None = None,
) -> Trajectory:
    """Step `plant` from its current time to `t_end` with piecewise-constant inputs.

    Parameters
    ----------
    plant : FmuPlant
        An initialized plant.
    t_end : float
        Final time (a multiple of `step` after the plant's current time).
    step : float
        Communication step h.
    constants : dict, optional
        Inputs held constant for the whole run (applied first).
    schedule : InputSchedule, optional
        Inputs that change at given times (override `constants` from their first row on).

    Returns
    -------
    Trajectory
        The spec's states at every communication point, and the manipulated inputs in
        force over each step (the last row repeats the final inputs).
    """
    if not step > 0:
        raise UserError(f"--step: expected a positive step, got {step:g}")
    n_steps = (t_end - plant.t) / step
    if n_steps < 1 - 1e-9 or abs(n_steps - round(n_steps)) > 1e-6:
        raise UserError(f"--t-end: {t_end:g} must be a positive multiple of --step {step:g} after t = {plant.t:g}")
    n_steps = int(round(n_steps))
    for name, value in (constants or {}).items():
        plant.set_input(name, value)
    spec = plant.spec
    times = plant.t + step * np.arange(n_steps + 1)
    x = np.empty((n_steps + 1, plant.n_states))
    u = np.empty((n_steps + 1, plant.n_inputs))
    x[0] = plant.x
    current_row = None
    for k in range(n_steps):
        if schedule is not None:
            row = schedule.row(times[k])
            if row is not None and row != current_row:
                for name, value in zip(schedule.names, schedule.values[row]):
                    plant.set_input(name, value)
                current_row = row
        u[k] = plant.values(spec.input_names)
        x[k + 1] = plant.do_step(step)
    u[-1] = u[-2]
    columns = {name: x[:, i] for i, name in enumerate(spec.state_names)}
    columns.update({name: u[:, j] for j, name in enumerate(spec.input_names)})
    return Trajectory(time=times, columns=columns)
