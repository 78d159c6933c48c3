"""The inner loop over one SISO cycle's length (116 h, about 5,800 control steps) on the FMU.

Identification and set-up are timed apart from the loop; after a warm-up run the loop runs
with the recording on and off, alternating over rounds (medians), so the logging overhead is a
ratio.  Targets: one full cycle in 3 s or less, 10 us or less per step with the
recording.  The loop steps the controller and the FMU in one compiled call per step
(FastMPC.link); the same rounds run the loop with the two calls from Python instead (checked to
give the same states, bit for bit), the plant alone on the loop's inputs (FmuPlant.step) and
the controller alone on the loop's states, so that the two calls' step splits into plant,
controller and the loop with its recording.  The campaign follows the
paper's sequence D-E-A-B-C with the hold times of its Table 3 (transition + production per slot).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from orchestrator import load_scenario
from orchestrator.loops.track import track_campaign
from orchestrator.pipeline import Pipeline
from orchestrator.config.scenario import CampaignStep
from viz.recording import RunRecorder

# Table 3 (PWA column): transition + production hours per slot, sequence D-E-A-B-C
CAMPAIGN = (("D", 0.600 + 0.198), ("E", 1.000 + 0.880), ("A", 52.200 + 44.282), ("B", 0.500 + 13.750),
            ("C", 0.600 + 2.511))


def _loop(pipeline, recorder_path=None, compiled_cycle=True):
    scenario, spec = pipeline.scenario, pipeline.scenario.plant
    first = spec.product(scenario.campaign[0].product)
    with pipeline.open_plant(x0=first.x, u0=first.u) as plant:
        controller = pipeline.controller("fast")
        if recorder_path is None:
            result = track_campaign(scenario, plant, controller, compiled_cycle=compiled_cycle)
        else:
            with RunRecorder(recorder_path, state_names=spec.state_names, input_names=spec.input_names) as recorder:
                result = track_campaign(scenario, plant, controller, recorder=recorder, compiled_cycle=compiled_cycle)
    return result


def _parts(pipeline, result) -> tuple[float, float]:
    """Seconds of the plant alone on the loop's inputs, and of the controller alone on its states."""
    scenario = pipeline.scenario
    spec, h = scenario.plant, scenario.control.sample_time
    first = spec.product(scenario.campaign[0].product)
    with pipeline.open_plant(x0=first.x, u0=first.u) as plant:
        started = time.perf_counter()
        for u in result.u:
            plant.step(u, h)
        plant_s = time.perf_counter() - started
    controller = pipeline.controller("fast")
    controller.reset()
    states, inputs = np.vstack([first.x, result.x[:-1]]), np.vstack([first.u, result.u[:-1]])
    started = time.perf_counter()
    for x, u_prev, x_ref in zip(states, inputs, result.x_ref):
        controller.step(x, u_prev, x_ref)
    return plant_s, time.perf_counter() - started


def run() -> dict:
    scenario = load_scenario("siso_paper")
    scenario = dataclasses.replace(scenario, campaign=tuple(CampaignStep(p, h) for p, h in CAMPAIGN))
    pipeline = Pipeline(scenario)
    pipeline.identify()
    identification = pipeline.timings.identification
    _loop(pipeline)  # warm-up: compiled kernels, solver set-ups, imports
    recorded_s, plain_s, unlinked_s, plant_s, controller_s, setup_s = [], [], [], [], [], []
    with tempfile.TemporaryDirectory() as folder:
        for round_ in range(ROUNDS):
            started = time.perf_counter()
            recorded = _loop(pipeline, Path(folder) / f"cycle{round_}.rrd")
            setup_s.append(time.perf_counter() - started - recorded.wall_time_s)
            recorded_s.append(recorded.wall_time_s)
            plain_s.append(_loop(pipeline).wall_time_s)
            unlinked = _loop(pipeline, Path(folder) / f"unlinked{round_}.rrd", compiled_cycle=False)
            unlinked_s.append(unlinked.wall_time_s)
            if not np.array_equal(unlinked.x, recorded.x):
                raise AssertionError("the compiled cycle's states differ from the two calls'")
            plant_alone, controller_alone = _parts(pipeline, recorded)
            plant_s.append(plant_alone)
            controller_s.append(controller_alone)
        size = (Path(folder) / "cycle0.rrd").stat().st_size
    steps = len(recorded.time_h)
    loop, bare = float(np.median(recorded_s)), float(np.median(plain_s))
    per_step = {name: float(np.median(values)) / steps * 1e6 for name, values in
                (("loop_with_recording", recorded_s), ("loop_without_recording", plain_s),
                 ("two_calls_with_recording", unlinked_s), ("plant_alone", plant_s),
                 ("controller_alone", controller_s))}
    hours = float(recorded.time_h[-1])
    return {
        "steps": steps, "simulated_h": hours, "rounds": ROUNDS,
        "identification_s": identification,
        "loop_with_recording_s": loop, "loop_without_recording_s": bare,
        "loop_with_recording_all_s": recorded_s, "loop_without_recording_all_s": plain_s,
        "setup_and_close_with_recording_s": float(np.median(setup_s)),
        "us_per_step": per_step,
        "two_calls_rest_us_per_step": per_step["two_calls_with_recording"] - per_step["plant_alone"]
        - per_step["controller_alone"],
        "loop_over_two_calls": per_step["loop_with_recording"] / per_step["two_calls_with_recording"],
        "loop_over_plant_alone": per_step["loop_with_recording"] / per_step["plant_alone"],
        "simulated_h_per_wall_s": hours / loop,
        "logging_overhead_fraction": loop / bare - 1,
        "recording_bytes": size, "slots_reached": [slot.reached for slot in recorded.slots],
        "target_cycle_s": 3.0, "meets_target": loop <= 3.0,
        "target_us_per_step": 10.0, "meets_step_target": per_step["loop_with_recording"] <= 10.0,
    }


ROUNDS = 5


def _two_loop(pipeline, nominal, recorder_path=None):
    spec = pipeline.scenario.plant
    with pipeline.open_plant() as plant:
        if recorder_path is None:
            return pipeline.run(plant, nominal)
        with RunRecorder(recorder_path, state_names=spec.state_names, input_names=spec.input_names,
                         product_names=[p.name for p in spec.products]) as recorder:
            return pipeline.run(plant, nominal, recorder=recorder)


def run_two_loops() -> dict:
    """`orchestrator run` on siso_paper: one full cycle of both loops against the FMU.

    Identification and the first schedule are timed apart; after a warm-up the cycle runs with
    the recording on and off in the same run (logging overhead as a ratio).
    """
    pipeline = Pipeline("siso_paper")
    nominal = pipeline.plan()
    identification, first_schedule = pipeline.timings.identification, pipeline.timings.first_schedule
    _two_loop(pipeline, nominal)  # warm-up
    with_recording, without = [], []
    with tempfile.TemporaryDirectory() as folder:
        for round_ in range(ROUNDS):  # alternate, then take medians: single runs differ by +-15 % here
            recorded = _two_loop(pipeline, nominal, Path(folder) / f"cycle{round_}.rrd")
            with_recording.append(recorded.wall_time_s - recorded.plan_time_s)
            plain = _two_loop(pipeline, nominal)
            without.append(plain.wall_time_s - plain.plan_time_s)
        size = (Path(folder) / "cycle0.rrd").stat().st_size
    hours = float(recorded.time_h[-1])
    loop, bare = float(np.median(with_recording)), float(np.median(without))
    return {
        "steps": int(len(recorded.time_h)), "simulated_h": hours, "identification_s": identification,
        "first_schedule_s": first_schedule, "reschedules": len(recorded.reschedules),
        "rounds": ROUNDS, "cycle_with_recording_s": loop, "cycle_without_recording_s": bare,
        "cycle_with_recording_all_s": with_recording, "cycle_without_recording_all_s": without,
        "simulated_h_per_wall_s": hours / loop, "logging_overhead_fraction": loop / bare - 1,
        "recording_bytes": size, "target_cycle_s": 3.0, "meets_target": bool(loop <= 3.0),
    }
