"""One undisturbed cycle of a plan on the FMU, judged by what the plant made (the studies' shared measure)."""

from __future__ import annotations

import dataclasses

from orchestrator.pipeline import Pipeline
from solvers.scheduling import Realized

__all__ = ["realized_cycle"]


def realized_cycle(scenario, model, schedule, cache_dir=None) -> Realized:
    """One undisturbed cycle of `schedule` under both loops on the FMU: the realized figures (no re-plan)."""
    quiet = dataclasses.replace(scenario, disturbances=(), market_events=(),
                                control=dataclasses.replace(scenario.control, threshold=1e9))
    pipeline = Pipeline(quiet, model=model, cache_dir=cache_dir)
    with pipeline.open_plant() as plant:
        return pipeline.run(plant, schedule).realized
