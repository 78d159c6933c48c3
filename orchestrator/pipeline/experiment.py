"""Step-test data: an experiment design run on the FMU, and trajectory files (CSV) read for identification.

`step_test` starts the plant at each product's steady state and holds a seeded sequence of input
levels around the product's inputs (multi-level steps, `amplitude` of the span of the products' inputs),
then a step to every other product's inputs, recording every `step` hours: the data a plant engineer
takes around the operating points.  By default the times follow the plant (`time_scales`): the
record step is a fifth of the fastest time constant at the products, and the holds grow
geometrically from two fastest to three slowest time constants, so that both the fast modes (a
jacket, say) and the slow ones are excited; a fixed `hold` holds every level as long.  The file has a header
``run,time_h,<states>,<inputs>`` and one row per recorded point; the inputs of a row hold until the next.
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np

from plant_models import FmuPlant, open_plant
from solvers.pwa.data import Run

from ..errors import UserError
from ..inputs import read_csv_rows
from ..output import write_atomically
from .plant_setup import state_jacobian

__all__ = ["step_test", "time_scales", "write_runs", "read_runs", "record_step_tests"]


def time_scales(plant: FmuPlant) -> tuple[float, float]:
    """The fastest and the slowest time constant (h) of the plant at its products: 1 / |Re lambda| of df/dx."""
    spec = plant.spec
    span = np.array([s.max - s.min for s in spec.states])
    rates = np.concatenate([np.abs(np.linalg.eigvals(state_jacobian(plant, p.x, p.u,
                                                                    span)).real) for p in spec.products])
    rates = rates[rates > 0]
    if not rates.size:
        raise UserError(f"{spec.path}: the plant has no decaying mode at its products: give --hold and --step")
    return float(1.0 / rates.max()), float(1.0 / rates.min())


def step_test(plant: FmuPlant, *, levels: int = 6, hold: float | None = None, amplitude: float = 0.3,
              step: float | None = None, seed: int = 0) -> list[Run]:
    """Multi-level step tests around every product of the plant's spec (see the module's docstring)."""
    spec = plant.spec
    products = spec.products
    if not products:
        raise UserError(f"{spec.path}: the step test starts from the products; the spec has none")
    if hold is None or step is None:
        fast, slow = time_scales(plant)
        step = fast / 5 if step is None else step
    holds = (np.geomspace(2 * fast, 3 * slow, levels) if hold is None else np.full(levels, hold))
    inputs = np.array([p.u for p in products])
    lo = np.array([i.min for i in spec.inputs])
    hi = np.array([i.max for i in spec.inputs])
    span = np.maximum(np.ptp(inputs, axis=0), 0.1 * (hi - lo))
    rng = np.random.default_rng(seed)
    runs = []
    for index, product in enumerate(products):
        levels_u = [np.clip(product.u + amplitude * span * rng.uniform(-1, 1, len(span)), lo, hi)
                    for _ in range(levels)]
        levels_u += [other.u for other in products if other is not product]
        level_holds = list(rng.permutation(holds)) + [holds.max()] * (len(levels_u) - levels)
        plant.initialize(x0=product.x, u0=product.u)
        t, xs, us = [0.0], [plant.x.copy()], []
        for u, held in zip(levels_u, level_holds):
            for _ in range(max(1, int(round(held / step)))):
                us.append(u)
                xs.append(plant.step(u, step).copy())
                t.append(t[-1] + step)
        us.append(levels_u[-1])
        runs.append(Run(name=f"{product.name}-{seed}-{index}", t=np.array(t), x=np.array(xs), u=np.array(us)))
    return runs


def write_runs(path: Path, runs: list[Run], state_names, input_names) -> None:
    """The runs as a CSV file (atomically)."""
    def write(handle):
        writer = csv.writer(handle)
        writer.writerow(["run", "time_h", *state_names, *input_names])
        for run in runs:
            for k in range(len(run.t)):
                writer.writerow([run.name, repr(float(run.t[k])), *map(repr, run.x[k].tolist()),
                                 *map(repr, run.u[k].tolist())])
    write_atomically(path, write)


def read_runs(path: Path, state_names, input_names) -> list[Run]:
    """Runs from a CSV file: columns ``run`` (optional), ``time_h``, every state and input by name.

    Raises
    ------
    UserError
        One line naming the file and the column, row or run that does not fit.
    """
    from tqdm import tqdm

    path = Path(path)
    rows = read_csv_rows(path, "trajectory data")
    if not rows:
        raise UserError(f"{path}: empty; expected a header run,time_h,{','.join([*state_names, *input_names])}")
    header = [name.strip() for name in rows[0]]
    needed = ["time_h", *state_names, *input_names]
    missing = [name for name in needed if name not in header]
    if missing:
        raise UserError(f"{path}: column '{missing[0]}' missing (needed: {', '.join(needed)}; "
                        f"header: {', '.join(header)})")
    columns = [header.index(name) for name in needed]
    labels, values = [], []
    rows_read = tqdm(enumerate(rows[1:], start=2), total=len(rows) - 1, desc=f"reading {path.name}", unit="row",
                     file=sys.stderr, delay=2.0, mininterval=0.5 if sys.stderr.isatty() else 10.0, leave=False)
    for number, row in rows_read:
        if len(row) != len(header):
            raise UserError(f"{path}: row {number}: {len(row)} fields, the header has {len(header)}")
        try:
            numbers = [float(row[c]) for c in columns]
        except ValueError:
            raise UserError(f"{path}: row {number}: expected numbers in {', '.join(needed)}") from None
        if not all(math.isfinite(v) for v in numbers):
            raise UserError(f"{path}: row {number}: a value is not finite")
        labels.append(row[header.index("run")] if "run" in header else "1")
        values.append(numbers)
    if not values:
        raise UserError(f"{path}: no data rows")
    data, labels = np.array(values), np.array(labels)
    nx = len(state_names)
    runs = []
    names, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    order = np.argsort(inverse, kind="stable")  # the rows of each run together, in file order (one pass)
    bounds = np.searchsorted(inverse[order], np.arange(len(names) + 1))
    for run in np.argsort(first):  # the runs in the order they first appear
        label = names[run]
        block = data[order[bounds[run]:bounds[run + 1]]]
        if len(block) < 3 or not np.all(np.diff(block[:, 0]) > 0):
            raise UserError(f"{path}: run '{label}': expected at least 3 rows with strictly increasing time_h")
        runs.append(Run(name=str(label), t=block[:, 0], x=block[:, 1:1 + nx], u=block[:, 1 + nx:]))
    return runs


def record_step_tests(scenario, out: Path, *, levels: int = 6, hold: float | None = None, amplitude: float = 0.3,
                      step: float | None = None, seed: int = 0) -> dict:
    """Run :func:`step_test` on the scenario's plant (one run per product, then one more from the first
    product with the next seed, for validation) and write the runs to `out`; a summary."""
    for name, value, low in (("levels", levels, 1), ("hold", hold, 0), ("step", step, 0), ("amplitude", amplitude, 0)):
        if value is not None and (not value > low or (name == "levels" and int(value) != value)):
            raise UserError(f"--{name}: expected a {'whole ' if name == 'levels' else ''}number above {low}, got "
                            f"{value}")
    if step is not None and hold is not None and step > hold:
        raise UserError(f"--step: {step} h is longer than --hold {hold} h")
    with open_plant(scenario.plant) as plant:
        settings = dict(levels=int(levels), hold=hold, amplitude=amplitude, step=step)
        runs = step_test(plant, seed=seed, **settings) + step_test(plant, seed=seed + 1, **settings)[:1]
    spec = scenario.plant
    write_runs(out, runs, spec.state_names, spec.input_names)
    return {"file": str(out), "runs": [r.name for r in runs], "rows": int(sum(len(r.t) for r in runs)),
            "hours": float(sum(r.t[-1] for r in runs)), "held_out": runs[-1].name}
