"""Output feedback's cost and accuracy (``python -m benchmarks --only estimation``), on the MIMO case.

Cost: the two-loop run of ``mimo_analyzer`` (T_l every step, C_b from a late analyzer: the Kalman
filter in the loop) against ``mimo_paper`` (state feedback, the controller and the FMU in one
compiled call) and against state feedback in two calls, over the same cycles, in alternating
rounds (medians); the loop's wall time per step from each run's result.  Target: the estimator's
step at most twice state feedback's.

Accuracy: the estimate's RMS error per state and the worst delivery (judged on the plant's true
state) as the thermometer's and the analyzer's noise grow together (multiples of the issue's
0.2 K and 0.01 mol/L).
"""

from __future__ import annotations

import json
import statistics
import time

import numpy as np

from orchestrator import load_scenario
from orchestrator.config.scenario import scenario_from_data, scenario_source
from orchestrator.pipeline import Pipeline

ROUNDS = 5
CYCLES = 4
NOISE_SCALES = (0.0, 0.5, 1.0, 2.0, 4.0)


def _pipeline(scenario) -> tuple[Pipeline, object]:
    pipeline = Pipeline(scenario)
    pipeline.identify()
    return pipeline, pipeline.plan()


def _loop(pipeline, nominal, *, compiled_cycle=True):
    with pipeline.open_plant() as plant:
        return pipeline.run(plant, nominal, cycles=CYCLES, compiled_cycle=compiled_cycle)


def _per_step_us(result) -> float:
    return (result.wall_time_s - result.plan_time_s) / len(result.time_h) * 1e6


def _with_noise(scale: float):
    data, path = scenario_source("mimo_analyzer")
    data["measurements"]["T_l"]["noise"] = 0.2 * scale
    data["measurements"]["C_b"]["noise"] = 0.01 * scale
    return scenario_from_data(data, path)


def run() -> dict:
    state, state_plan = _pipeline(load_scenario("mimo_paper"))
    measured, measured_plan = _pipeline(load_scenario("mimo_analyzer"))
    for pipeline, plan in ((state, state_plan), (measured, measured_plan)):
        _loop(pipeline, plan)  # warm-up: compiled steps, solver set-ups
    rounds = []
    for _ in range(ROUNDS):
        linked = _per_step_us(_loop(state, state_plan))
        two_calls = _per_step_us(_loop(state, state_plan, compiled_cycle=False))
        started = time.perf_counter()
        estimated = _per_step_us(_loop(measured, measured_plan))
        rounds.append({"state_feedback_us": linked, "state_feedback_two_calls_us": two_calls,
                       "estimator_us": estimated, "ratio": estimated / linked,
                       "ratio_two_calls": estimated / two_calls, "wall_s": time.perf_counter() - started})
    accuracy = []
    for scale in NOISE_SCALES:
        pipeline, plan = _pipeline(_with_noise(scale))
        result = _loop(pipeline, plan)
        error = result.x_hat - result.x
        accuracy.append({"noise_T_l_K": 0.2 * scale, "noise_C_b": 0.01 * scale,
                         "rms_error": dict(zip(pipeline.scenario.plant.state_names,
                                               np.sqrt(np.mean(error ** 2, axis=0)).tolist())),
                         "worst_delivery": result.realized.worst_delivery})
    return {"cycles": CYCLES, "steps": CYCLES * 500, "rounds": rounds,
            "median_ratio": statistics.median(r["ratio"] for r in rounds),
            "median_ratio_two_calls": statistics.median(r["ratio_two_calls"] for r in rounds),
            "target_ratio": 2.0, "accuracy": accuracy}


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
