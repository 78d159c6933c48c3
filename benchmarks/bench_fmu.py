"""Cost of one set-input / doStep / get-state cycle: FmuPlant's hot path against FMPy's convenience API.

Both run in the same process on the same FMU instance type, interleaved in rounds so that
machine noise hits both; the result is the median over rounds and the ratio between them.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from plant_models import FmuPlant, builtin_spec, ensure_fmu
from plant_models.fmu_archive import open_fmu

STEP = 0.02
CYCLES = 2000
ROUNDS = 7
TARGET_US = 10.0


def _fmpy_convenience(fmu_path, spec, product):
    """An FMU2Slave driven through FMPy's setReal/doStep/getReal methods."""
    from fmpy.fmi2 import FMU2Slave

    opened = open_fmu(fmu_path)
    description = opened.model_description
    variables = {v.name: v.valueReference for v in description.modelVariables}
    slave = FMU2Slave(guid=description.guid, unzipDirectory=str(opened.unzipdir),
                      modelIdentifier=description.coSimulation.modelIdentifier)
    slave.instantiate()
    slave.setupExperiment(tolerance=1e-8)
    slave.enterInitializationMode()
    slave.setReal([variables[n] for n in spec.parameters], list(spec.parameters.values()))
    slave.setReal([variables[n] for n in spec.state_names], list(product.x))
    slave.exitInitializationMode()
    u_vr = [variables[n] for n in spec.input_names]
    x_vr = [variables[n] for n in spec.state_names]
    return slave, opened, u_vr, x_vr


def _time_plant(plant, u, cycles):
    start = time.perf_counter()
    for _ in range(cycles):
        plant.set_inputs(u)
        plant.do_step(STEP)
    return (time.perf_counter() - start) / cycles * 1e6


def _time_fmpy(slave, u_vr, x_vr, u, t0, cycles):
    start = time.perf_counter()
    t = t0
    for _ in range(cycles):
        slave.setReal(u_vr, u)
        slave.doStep(t, STEP)
        slave.getReal(x_vr)
        t += STEP
    return (time.perf_counter() - start) / cycles * 1e6, t


def bench_plant(name: str) -> dict:
    spec = builtin_spec(name)
    fmu = ensure_fmu(name)
    product = spec.products[0]
    u = [float(v) for v in product.u]
    plant = FmuPlant(fmu, spec, x0=product.x, u0=product.u)
    slave, opened, u_vr, x_vr = _fmpy_convenience(fmu, spec, product)
    ours, theirs, t = [], [], 0.0
    try:
        _time_plant(plant, u, 200)  # warm-up
        for _ in range(ROUNDS):
            ours.append(_time_plant(plant, u, CYCLES))
            elapsed, t = _time_fmpy(slave, u_vr, x_vr, u, t, CYCLES)
            theirs.append(elapsed)
        assert np.isfinite(plant.x).all()
    finally:
        plant.close()
        slave.terminate()
        slave.freeInstance()
        opened.tempdir.cleanup()
    median_ours, median_theirs = statistics.median(ours), statistics.median(theirs)
    return {
        "plant": name,
        "cycles_per_round": CYCLES,
        "rounds": ROUNDS,
        "fmuplant_us_per_cycle": median_ours,
        "fmpy_convenience_us_per_cycle": median_theirs,
        "speedup_vs_fmpy_convenience": median_theirs / median_ours,
        "target_us": TARGET_US,
        "meets_target": median_ours <= TARGET_US,
    }


def run() -> dict:
    """Run the FMU stepping benchmark for both plants."""
    return {"fmu_step": [bench_plant(name) for name in ("siso_cstr", "mimo_cstr")]}
