"""One object that builds the chain scenario -> plant -> PWA model -> scheduling problem -> controllers.

Each part is built once, on first use, from the parts before it: the commands (`identify`,
`simulate`, `track`, `schedule`, `run`), the sweep's workers, the studies and the benchmarks take
their plant, model, problem, settings, controllers and runs from a :class:`Pipeline` instead of
assembling them by hand.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from plant_models import FmuPlant, open_plant
from solvers.pwa import PWAModel
from solvers.scheduling import MILPSettings, Schedule, SchedulingProblem

from ..errors import UserError
from ..config.scenario import Scenario, load_scenario

__all__ = ["Pipeline", "PipelineTimings"]


@dataclass
class PipelineTimings:
    """Seconds a :class:`Pipeline` spent on each part (None: it did not do that part)."""

    identification: float | None = None
    """Identifying the PWA model, or reading it from the cache (None: the model was given)."""
    first_schedule: float | None = None
    """Planning the first cycle, with its plant check."""


class Pipeline:
    """The parts of one scenario, each built once.

    Parameters
    ----------
    scenario : Scenario or str or Path
        The scenario (or its name or file, loaded and checked here).
    cache_dir : Path, optional
        The PWA models' cache (default: :func:`~orchestrator.pipeline.identification.default_cache_dir`).
    use_cache : bool
        Read the PWA model from the cache when it holds it (False: identify it again).
    model : PWAModel, optional
        The scenario's PWA model, already identified (a sweep's worker receives it).
    time_limit, gap : float, optional
        Command-line overrides of the MILP's time limit and gap.
    threads : int, optional
        HiGHS's threads (a sweep's worker uses 1: its processes share the cores).
    """

    def __init__(self, scenario: Scenario | str | Path, *, cache_dir: Path | None = None, use_cache: bool = True,
                 model: PWAModel | None = None, time_limit: float | None = None, gap: float | None = None,
                 threads: int | None = None):
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.cache_dir = cache_dir
        self.use_cache = use_cache
        self._overrides = {"time_limit": time_limit, "gap": gap, "threads": threads}
        self._model: PWAModel | None = model
        self.identification = None
        """The :class:`~orchestrator.pipeline.identification.IdentificationResult` (None: not identified here)."""
        self._controllers: dict[str, object] = {}
        self.timings = PipelineTimings()
        """Seconds spent building each part."""

    def open_plant(self, **kwargs) -> FmuPlant:
        """A new instance of the scenario's plant (``open_plant`` keyword arguments: x0, u0, ...)."""
        return open_plant(self.scenario.plant, **kwargs)

    def identify(self, plant: FmuPlant | None = None) -> PWAModel:
        """The PWA model, identified on `plant` (default: an instance opened for it) or read from the cache."""
        if self._model is None:
            from .identification import identify_plant

            started = time.perf_counter()
            with self.open_plant() if plant is None else contextlib.nullcontext(plant) as sampled:
                self.identification = identify_plant(self.scenario, sampled, cache_dir=self.cache_dir,
                                                     use_cache=self.use_cache)
            self._model = self.identification.model
            self.timings.identification = time.perf_counter() - started
        return self._model

    @property
    def model(self) -> PWAModel:
        """The PWA model of the plant (:meth:`identify`)."""
        return self.identify()

    @cached_property
    def problem(self) -> SchedulingProblem:
        """The integrated problem (43) on the model (the plant's bounds within its domain)."""
        from .planning import scheduling_problem

        if self.scenario.scheduling is None:
            raise UserError(f"{self.scenario.path}: no [scheduling] table (needed by the outer loop)")
        return scheduling_problem(self.scenario, self.model)

    @cached_property
    def milp_settings(self) -> MILPSettings:
        """The scenario's MILP settings with the command-line overrides."""
        from .planning import milp_settings

        return milp_settings(self.scenario, **self._overrides)

    def controller(self, kind: str = "fast"):
        """The inner loop's MPC of `kind` (``"fast"`` or ``"explicit"``), built once per kind."""
        if kind not in self._controllers:
            from .controllers import inner_controller

            self._controllers[kind] = inner_controller(kind, self.scenario, self.model, cache_dir=self.cache_dir,
                                                       estimator=not self.scenario.measurements.state_feedback)
        return self._controllers[kind]

    @cached_property
    def _observer(self):
        from solvers.scheduling.realized import band_arrays

        from ..loops.observer import observer_for

        if self.scenario.measurements.state_feedback:
            return None
        return observer_for(self.scenario, self.model, band_arrays(self.problem)[1])

    def observer(self):
        """The plant's instruments and the state estimator of the scenario's ``[measurements]``, designed once (None
        without them: the loops read the plant's state); every loop starts it afresh."""
        return self._observer

    def plan(self, *, check=None, progress=None) -> Schedule:
        """The cycle's plan on :attr:`problem` (checked on the plant with `check`, a PlantCheck); the pair table is
        kept in the cache folder's ``transitions`` (planned once per problem, model and settings)."""
        from .identification import default_cache_dir
        from .planning import plan_cycle

        started = time.perf_counter()
        schedule = plan_cycle(self.scenario, self.model, settings=self.milp_settings, progress=progress, check=check,
                              problem=self.problem, cache_dir=self.cache_dir or default_cache_dir())
        self.timings.first_schedule = time.perf_counter() - started
        return schedule

    def run(self, plant: FmuPlant, nominal: Schedule, *, controller: str = "fast", check=None, **options):
        """Both loops on `plant` from the plan `nominal` (:func:`~orchestrator.loops.run.run_cycles`), with the
        controller of kind `controller`, the problem and the MILP settings of this pipeline; the re-plans
        reuse the nominal plan's transitions.  `options`: run_cycles' (cycles, recorder, progress, ...)."""
        from ..loops.run import run_cycles

        return run_cycles(self.scenario, plant, self.model, self.controller(controller), nominal, self.problem,
                          self.milp_settings, known_transitions=nominal.transitions, check=check,
                          observer=self.observer(), **options)
