"""Typed reports of a solved schedule: its economics and what the solvers did.

Every report is a dataclass with ``to_dict()`` for JSON; nothing here solves anything.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

__all__ = ["CycleEconomics", "SolverReport", "PairReport", "PlantCheckReport", "cycle_totals"]


def cycle_totals(revenue: float, costs: dict, inventory: float, profit: float, cycle_time: float,
                 shortfall: float = 0.0) -> dict:
    """Revenue, costs, inventory, shortfall and profit of one whole cycle from their rates per hour (times T_c)."""
    return {"revenue": revenue * cycle_time, "costs": {k: v * cycle_time for k, v in costs.items()},
            "inventory": inventory * cycle_time, "shortfall": shortfall * cycle_time, "profit": profit * cycle_time}


@dataclass
class CycleEconomics:
    """A plan's economics per hour of cycle (eqs. 39-42, Table 6's inventory)."""

    revenue: float
    """sum_p P_p W_p / T_c ($/h)."""
    costs: dict[str, float]
    """Input costs per cost category ($/h)."""
    inventory: float
    """Inventory cost rate sum_p c_p (G_p - W_p / T_c) Theta_p / 2 ($/h)."""
    profit: float
    """(revenue - costs) - inventory - shortfall ($/h, eq. 39 with the shortfall priced)."""
    amounts: dict[str, float]
    """W_p: amount planned per product in a cycle."""
    demands: dict[str, float]
    """D_p = d_p T_c: demand per product in a cycle."""
    cycle_time: float
    """T_c (h) the rates are per hour of."""
    shortfall: float = 0.0
    """sum_p s_p max(0, D_p - W_p) / T_c ($/h): the demand the plan leaves undelivered, at its shortfall price."""

    @property
    def per_cycle(self) -> dict:
        """Revenue, costs, inventory, shortfall and profit of one whole cycle (:func:`cycle_totals`)."""
        return cycle_totals(self.revenue, self.costs, self.inventory, self.profit, self.cycle_time, self.shortfall)

    def without(self, product: str) -> "CycleEconomics":
        """The same economics with `product` left out of the amounts and demands (a re-plan's start)."""
        return dataclasses.replace(self, amounts={k: v for k, v in self.amounts.items() if k != product},
                                   demands={k: v for k, v in self.demands.items() if k != product})

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "per_cycle": self.per_cycle}


@dataclass
class PairReport:
    """One p -> q transition of the decomposition's pair table."""

    source: str
    """The product it leaves (p)."""
    target: str
    """The product it enters (q)."""
    status: str
    """HiGHS's status of the pair MILP (or ``"Heuristic"``, ``"Unreachable: <why>"``, ``"virtual"``)."""
    theta: float
    """theta: the transition time (h; inf when unreachable)."""
    theta_bound: float
    """A valid lower bound on theta."""
    input_cost: float
    """Priced inputs used in the transition."""
    solve_time: float
    """Seconds spent on the pair."""
    plant_check: dict | None = None
    """What the plant check measured of it (None: not checked)."""


@dataclass
class PlantCheckReport:
    """What checking a plan on the plant did (:func:`~.decomposition.realizable_schedule`)."""

    rounds: int
    """Sequencing rounds run."""
    confirmed: bool
    """True when every transition of the final plan kept its time on the plant."""
    check_time_s: float
    """Seconds spent in closed-loop checks."""
    time_s: float
    """Seconds spent in the whole check (checks and sequencing)."""
    planned_profit: float
    """Profit ($/h) of the unchecked plan on the model."""
    planned_gap: float
    """Its certified gap."""
    planned_bound: float
    """Its profit bound ($/h)."""
    planned_sequence: list[str]
    """Its sequence."""
    not_completed: list[str]
    """Transitions the plant did not complete in band."""
    still_late: list[str]
    """Transitions still longer on the plant than planned in the last round."""
    history: list[dict]
    """Every round's sequence, profit and late transitions."""
    certifies: str
    """What the certified gap of the accepted plan means."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class SolverReport:
    """How a schedule was found: the solver, its status and gap, times and model size."""

    name: str
    """Solver and version, e.g. ``"HiGHS 1.12.0"``."""
    status: str
    """The solver's status (HiGHS's model status, or Bonmin's return status)."""
    method: str
    """``"integrated MILP"``, ``"sequencing MILP"``, ``"decomposition"``, ``"re-plan"`` or ``"original MINLP"``."""
    objective: float | None
    """The solver's objective value."""
    solve_time: float
    """Seconds in the (last) solver call."""
    model_size: dict
    """Variables, binaries and constraints."""
    time_limited: bool
    """True when a time limit stopped the solver (the schedule is the best found)."""
    mip_gap: float | None = None
    """Certified relative gap of the profit (None: none certified, as for a nonconvex MINLP)."""
    bound: float | None = None
    """The solver's objective bound."""
    nodes: int | None = None
    """Branch-and-bound nodes."""
    wall_time: float = 0.0
    """Seconds of the whole solve (every MILP, Dinkelbach iteration, transition and check)."""
    build_time: float | None = None
    """Seconds to build the model."""
    encoding: str | None = None
    """The MILP's PWA encoding (``"hull"`` or ``"bigm"``)."""
    dinkelbach: list = field(default_factory=list)
    """Dinkelbach's iterations (free cycle time)."""
    profit_bound: float | None = None
    """Upper bound on the profit ($/h) that certifies `mip_gap`."""
    sequencing_gap: float | None = None
    """The sequencing MILP's own gap (decomposition)."""
    transition_time: float | None = None
    """Seconds spent planning the pair table (decomposition)."""
    transition_cache: str | None = None
    """The cache file the pair table was read from (None: planned in this solve)."""
    time_value: float | None = None
    """mu: the value of an hour of transition that the pair MILPs weigh (decomposition)."""
    transitions: list[PairReport] = field(default_factory=list)
    """Every pair of the decomposition's table."""
    plant_check: PlantCheckReport | None = None
    """What checking the plan on the plant did (None: not checked)."""
    start_state: list[float] | None = None
    """A re-plan's measured start state."""
    elements: int | None = None
    """The MINLP's finite elements per transition."""
    degree: int | None = None
    """The MINLP's collocation points per element."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
