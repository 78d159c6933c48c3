"""Late results on the instrumented MIMO case (``python -m benchmarks --only late_results``).

Two families, each a full run on the FMU judged on the plant's true state (the run's realized figures):

- undisturbed, the thermometer's and the analyzer's noise scaled together (multiples of
  ``mimo_analyzer``'s 0.2 K and 0.01 mol/L), several noise seeds: how many re-plans fire (each one a
  false trigger: nothing happened to the plant);
- a feed upset nobody measures (C_a0 5 % low from 1 h on, an FMU input step), several seeds: the worst
  delivery, the re-plans, the realized profit.

Each for several disturbance times tau (``[measurements] disturbance_time``; None: the default rule),
so that the default is chosen from the table (docs/estimation.md).
"""

from __future__ import annotations

import statistics

from orchestrator.config.scenario import scenario_from_data, scenario_source
from orchestrator.pipeline import Pipeline
from orchestrator.pipeline.plant_check import plant_check

SEEDS = (1, 2, 3)
NOISE_SCALES = (1.0, 2.0, 4.0)
TAUS = (None, 1.2, 0.6, 0.4)
UPSET = {"input": "C_a0", "kind": "step", "time": 1.0, "size": -0.2}


def case_scenario(*, seed: int, noise_scale: float = 1.0, tau: float | None = None, upset: bool = False):
    """``mimo_analyzer`` with the noise seed, the noise scaled, tau set (None: default) and the upset."""
    data, path = scenario_source("mimo_analyzer")
    measurements = data["measurements"]
    measurements["seed"] = seed
    measurements["T_l"]["noise"] = 0.2 * noise_scale
    measurements["C_b"]["noise"] = 0.01 * noise_scale
    if tau is not None:
        measurements["disturbance_time"] = tau
    if upset:
        data["disturbances"] = [dict(UPSET)]
    return scenario_from_data(data, path)


def run_case(scenario) -> dict:
    """One cycle on the FMU: re-plans, worst delivery and realized profit (from the plant's true state)."""
    pipeline = Pipeline(scenario)
    with pipeline.open_plant() as plant:
        model = pipeline.identify(plant)
        with plant_check(scenario, model, "fast") as check:
            nominal = pipeline.plan(check=check)
            result = pipeline.run(plant, nominal, check=check)
    return {"replans": len(result.reschedules), "worst_delivery": result.realized.worst_delivery,
            "realized_profit": result.realized.profit, "plan_profit": nominal.profit}


def run() -> dict:
    rows = []
    for tau in TAUS:
        for scale in NOISE_SCALES:
            for seed in SEEDS:
                rows.append({"family": "undisturbed", "tau_h": tau, "noise_scale": scale, "seed": seed,
                             **run_case(case_scenario(seed=seed, noise_scale=scale, tau=tau))})
        for seed in SEEDS:
            rows.append({"family": "feed upset", "tau_h": tau, "noise_scale": 1.0, "seed": seed,
                         **run_case(case_scenario(seed=seed, tau=tau, upset=True))})
    summary = []
    for tau in TAUS:
        for family in ("undisturbed", "feed upset"):
            picked = [r for r in rows if r["tau_h"] == tau and r["family"] == family]
            summary.append({"tau_h": tau, "family": family, "cases": len(picked),
                            "runs_that_replanned": sum(r["replans"] > 0 for r in picked),
                            "replans": sum(r["replans"] for r in picked),
                            "delivered_all": sum(r["worst_delivery"] >= 0.995 for r in picked),
                            "median_realized_profit": statistics.median(r["realized_profit"] for r in picked)})
    return {"rows": rows, "summary": summary}
