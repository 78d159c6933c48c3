"""Outer loop: the integrated scheduling and control problem (paper problem 43).

`IntegratedMILP` on the PWA model (HiGHS) and `IntegratedMINLP`, the original problem on the
nonlinear dynamics (CasADi + Bonmin), take the same `SchedulingProblem` and return a `Schedule`.
"""

from .decomposition import (START, SequencingMILP, TransitionCheck, plan_transition, plan_transitions,
                            realizable_schedule,
                            replan, sequence_schedule, solve_schedule, time_value)
from .economics import cycle_economics
from .integrated import IntegratedMILP
from .level import GROUPS
from .minlp import IntegratedMINLP, MINLPSettings
from .problem import (InputPrice, MILPSettings, ProductData, ProductEconomics, QualityBand, SchedulingProblem,
                      TransitionGrid)
from .realized import (PlanEconomics, ProductDelivery, Realized, RealizedCycle, RealizedSegment, in_band,
                       realized_accounting)
from .report import CycleEconomics, PairReport, PlantCheckReport, SolverReport
from .schedule import References, Schedule, SlotPlan
from .transition_milp import TransitionMILP

__all__ = ["START", "TransitionCheck", "realizable_schedule", "sequence_schedule", "replan", "plan_transition",
           "SequencingMILP", "plan_transitions", "solve_schedule", "time_value", "GROUPS", "IntegratedMILP",
           "TransitionMILP", "cycle_economics", "IntegratedMINLP", "MINLPSettings", "InputPrice", "ProductEconomics",
           "MILPSettings",
           "ProductData", "QualityBand", "SchedulingProblem", "TransitionGrid", "PlanEconomics", "Realized",
           "RealizedCycle",
           "RealizedSegment", "ProductDelivery", "in_band", "realized_accounting", "References", "Schedule", "SlotPlan",
           "CycleEconomics", "PairReport", "PlantCheckReport", "SolverReport"]
