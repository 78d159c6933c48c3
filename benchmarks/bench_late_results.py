"""Late results on the instrumented MIMO case (``python -m benchmarks --only late_results``).

``mimo_analyzer`` (T_l every step, C_b from an analyzer every 0.2 h whose result comes 0.4 h late), every
case one cycle on the FMU with the default policy, judged on the plant's true state (the run's realized
figures).  Three families:

- ``feed``: a feed upset nobody measures, C_a0 stepped by U(-0.3, -0.05) mol/L (1.25-7.5 % low) at
  U(0.5, 8) h;
- ``pulse``: a pulse on C_b of U(-0.3, 0.3) mol/L at U(0.1, 9) h, seen only through the instruments;
- ``undisturbed``: the thermometer's and the analyzer's noise 1, 2 and 4 times the scenario's (0.2 K and
  0.01 mol/L), noise seeds 1-5, four cycles each (a grade's disturbance estimate carries into the next
  cycle's grades): every re-plan is a false trigger, every shortfall the estimate's.

Per family: the share of cases that deliver every demand (>= 99.5 % on spec), the mean worst delivery, the
mean realized profit, the re-plans per case and the runs that re-planned (docs/estimation.md, "Late
results").
"""

from __future__ import annotations

import numpy as np

from orchestrator.config.scenario import scenario_from_data, scenario_source
from orchestrator.pipeline import Pipeline
from orchestrator.pipeline.plant_check import plant_check

DRAWS = {"feed": 40, "pulse": 12, "undisturbed": 15}
CYCLES = {"feed": 1, "pulse": 1, "undisturbed": 4}
NOISE_SCALES = (1.0, 2.0, 4.0)
DELIVERED = 0.995


def case_data(family: str, i: int, rng) -> dict:
    """The scenario data of case `i` of `family` (its draw from `rng`)."""
    data, _ = scenario_source("mimo_analyzer")
    if family == "feed":
        data["disturbances"] = [{"input": "C_a0", "kind": "step", "size": float(rng.uniform(-0.3, -0.05)),
                                 "time": float(rng.uniform(0.5, 8.0))}]
    elif family == "pulse":
        data["disturbances"] = [{"input": "d_C_b", "kind": "pulse", "size": float(rng.uniform(-0.3, 0.3)),
                                 "time": float(rng.uniform(0.1, 9.0))}]
    else:
        scale = NOISE_SCALES[i % len(NOISE_SCALES)]
        measurements = data["measurements"]
        measurements["seed"] = 1 + i // len(NOISE_SCALES)
        measurements["T_l"]["noise"] = 0.2 * scale
        measurements["C_b"]["noise"] = 0.01 * scale
    return data


def run_case(data: dict, cycles: int = 1) -> dict:
    """`cycles` cycles on the FMU, the plan checked on the plant: re-plans, worst delivery (over the cycles) and
    realized profit."""
    _, path = scenario_source("mimo_analyzer")
    scenario = scenario_from_data(data, path)
    pipeline = Pipeline(scenario)
    with pipeline.open_plant() as plant:
        model = pipeline.identify(plant)
        with plant_check(scenario, model, "fast") as check:
            nominal = pipeline.plan(check=check)
            result = pipeline.run(plant, nominal, check=check, cycles=cycles)
    return {"replans": len(result.reschedules), "worst_delivery": result.realized.worst_delivery,
            "realized_profit": result.realized.profit}


def run() -> dict:
    families = {}
    for seed, (family, draws) in enumerate(DRAWS.items()):
        rng = np.random.default_rng(seed)
        rows = []
        for i in range(draws):
            data = case_data(family, i, rng)
            rows.append({"case": i, "disturbance": data.get("disturbances", [None])[0],
                         "noise": data["measurements"]["C_b"]["noise"], **run_case(data, CYCLES[family])})
        worst = np.array([r["worst_delivery"] for r in rows])
        families[family] = {"cases": draws, "cycles": CYCLES[family],
                            "delivered_share": float(np.mean(worst >= DELIVERED)),
                            "mean_worst_delivery": float(worst.mean()),
                            "mean_realized_profit": float(np.mean([r["realized_profit"] for r in rows])),
                            "replans_per_case": float(np.mean([r["replans"] for r in rows])),
                            "runs_replanned": int(sum(r["replans"] > 0 for r in rows)), "rows": rows}
    return families
