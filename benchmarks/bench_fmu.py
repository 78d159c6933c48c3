"""Cost of one set-input / doStep / get-state cycle: FmuPlant's hot path against FMPy's FMU2Slave.

Three contenders in the same process on the same FMU, interleaved in rounds so that machine
noise hits all of them: ``FmuPlant.step`` (inputs checked finite, statuses and states checked),
FMPy's convenience methods (``setReal``/``doStep``/``getReal``), and the floor: the FMU2Slave's
raw ctypes functions on preallocated buffers, nothing checked.  Medians over rounds, and ratios.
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
        plant.step(u, STEP)
    return (time.perf_counter() - start) / cycles * 1e6


def _time_raw(slave, u_vr, x_vr, u, t0, cycles):
    """The FMU2Slave's own ctypes functions (fmi2SetReal, fmi2DoStep, fmi2GetReal), nothing checked."""
    import ctypes

    vr_u, vr_x = (ctypes.c_uint * len(u_vr))(*u_vr), (ctypes.c_uint * len(x_vr))(*x_vr)
    values, states = (ctypes.c_double * len(u))(), (ctypes.c_double * len(x_vr))()
    set_real, do_step, get_real, c = slave.fmi2SetReal, slave.fmi2DoStep, slave.fmi2GetReal, slave.component
    n_u, n_x = len(u), len(x_vr)
    start = time.perf_counter()
    t = t0
    for _ in range(cycles):
        for i in range(n_u):
            values[i] = u[i]
        set_real(c, vr_u, n_u, values)
        do_step(c, t, STEP, 1)
        get_real(c, vr_x, n_x, states)
        t += STEP
    return (time.perf_counter() - start) / cycles * 1e6, t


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
    u_array = np.array(u)  # as a controller hands it over
    plant = FmuPlant(fmu, spec, x0=product.x, u0=product.u)
    slave, opened, u_vr, x_vr = _fmpy_convenience(fmu, spec, product)
    raw_slave, raw_opened, _, _ = _fmpy_convenience(fmu, spec, product)
    ours, theirs, raw, t, t_raw = [], [], [], 0.0, 0.0
    try:
        _time_plant(plant, u_array, 200)  # warm-up
        for _ in range(ROUNDS):
            ours.append(_time_plant(plant, u_array, CYCLES))
            elapsed, t = _time_fmpy(slave, u_vr, x_vr, u, t, CYCLES)
            theirs.append(elapsed)
            elapsed, t_raw = _time_raw(raw_slave, u_vr, x_vr, u_array, t_raw, CYCLES)
            raw.append(elapsed)
        assert np.isfinite(plant.x).all()
    finally:
        plant.close()
        for instance, unpacked in ((slave, opened), (raw_slave, raw_opened)):
            instance.terminate()
            instance.freeInstance()
            unpacked.tempdir.cleanup()
    median_ours, median_theirs, median_raw = statistics.median(ours), statistics.median(theirs), statistics.median(raw)
    return {
        "plant": name,
        "cycles_per_round": CYCLES,
        "rounds": ROUNDS,
        "fmuplant_us_per_cycle": median_ours,
        "fmpy_convenience_us_per_cycle": median_theirs,
        "speedup_vs_fmpy_convenience": median_theirs / median_ours,
        "raw_ctypes_us_per_cycle": median_raw,
        "fmuplant_over_raw_ctypes": median_ours / median_raw,
        "within_1_2_of_raw_ctypes": median_ours <= 1.2 * median_raw,
        "target_us": TARGET_US,
        "meets_target": median_ours <= TARGET_US,
    }


def run() -> dict:
    """Run the FMU stepping benchmark for both plants."""
    return {"fmu_step": [bench_plant(name) for name in ("siso_cstr", "mimo_cstr")]}
