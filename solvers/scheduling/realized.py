"""What the plant made: the plan's economics applied to a measured trajectory.

The plan (:func:`.economics.cycle_economics`) sells every planned hour of production at G_p per
hour.  Here the same prices, production rates, input prices and inventory term are applied to
what the plant did, step by step:

- a control step [t_j, t_j + h) belongs to the slot of the plan that was in force over it; the
  step is **on spec** when what the grade bounds at its end lies within the slot's product's band:
  every state x(t_j + h) within the quality margin of its steady state (|x - x_ss,p| <= x_margin,
  eqs. 27-29), and every quality output the FMU computed then within its target's margin
  (|y - y_p| <= y_margin); a free variable (infinite margin) never takes a step off spec.  An on-spec step
  makes G_p h of product p (eq. 10), whether the plan called it transition or production;
- a step the plan called production that is not on spec is **off spec**: G_p h the plan
  counted as sold and the plant did not make in band;
- revenue = sum_p P_p W_p with W_p the on-spec amount; input costs are the applied inputs,
  sum_j c . u_j h (eqs. 41-42); inventory c_p (G_p - W_p / T_c) Theta_p / 2 with
  Theta_p = W_p / G_p (Table 6's term); profit per hour = (revenue - input costs) / T_c -
  inventory - shortfall (eq. 39, with the shortfall priced);
- undelivered demand max(0, D_p - W_p) with D_p = d_p T_c (eq. 11), at the product's shortfall price
  s_p per unit (default its price P_p): shortfall = sum_p s_p max(0, D_p - W_p) / T_c.

Nothing here knows about FMUs or recordings: the run and ``orchestrator inspect`` (which reads
the recording back) hand in plain arrays.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .problem import SchedulingProblem
from .report import cycle_totals

__all__ = ["PlanEconomics", "realized_accounting", "in_band", "within_band", "band_arrays", "BAND_TOLERANCE",
           "Realized",
           "RealizedCycle", "ProductDelivery",
           "RealizedSegment"]


@dataclass(frozen=True)
class PlanEconomics:
    """The plan's economics and quality bands, as plain arrays (the recording stores this)."""

    products: tuple[str, ...]
    """Product names p = 0..P-1."""
    x_ss: np.ndarray
    """Steady state of every product, shape (P, n_x)."""
    quality_margin: np.ndarray
    """x_margin per state, shape (n_x,) (every product alike); or per product the margins on the states and
    then the outputs, shape (P, n_x + n_y) (inf: not bounded)."""
    production_rate: np.ndarray
    """G_p: amount per hour made in band, shape (P,)."""
    price: np.ndarray
    """P_p: price per unit amount, shape (P,)."""
    demand_rate: np.ndarray
    """d_p: demand per hour of cycle, shape (P,)."""
    inventory_cost: np.ndarray
    """c_p of the inventory term, shape (P,)."""
    input_price: np.ndarray
    """Cost per unit input and hour, shape (n_u,) (0: unpriced)."""
    input_label: tuple[str, ...]
    """Cost category of every input ('' when unpriced)."""
    cycle_time: float
    """T_c (h)."""
    state_names: tuple[str, ...] = ()
    """Names of x's components."""
    input_names: tuple[str, ...] = ()
    """Names of u's components."""
    shortfall_price: np.ndarray | None = None
    """s_p: cost per unit of demand undelivered in a cycle, shape (P,) (None: the price)."""
    output_names: tuple[str, ...] = ()
    """The quality outputs y the bands may bound (judged on the FMU's own values)."""
    y_target: np.ndarray | None = None
    """y_p: every product's output targets, shape (P, n_y) (None without outputs)."""

    def __post_init__(self):
        if self.shortfall_price is None:
            object.__setattr__(self, "shortfall_price", np.asarray(self.price, float).copy())
        if self.y_target is None:
            object.__setattr__(self, "y_target", np.zeros((len(self.products), len(self.output_names))))

    @property
    def targets(self) -> np.ndarray:
        """The band centres of q = (x, y) per product, shape (P, n_x + n_y)."""
        return np.hstack([self.x_ss, self.y_target])

    @property
    def margins(self) -> np.ndarray:
        """The band half-widths of q per product, shape (P, n_x + n_y)."""
        margin = np.asarray(self.quality_margin, float)
        return margin if margin.ndim == 2 else np.broadcast_to(margin, (len(self.products), len(margin)))

    @classmethod
    def from_problem(cls, problem: SchedulingProblem, cycle_time: float | None = None) -> "PlanEconomics":
        """The economics of a scheduling problem (`cycle_time` overrides a free or re-planned T_c)."""
        made = [q for q in problem.products if q.makeable]
        labels = tuple(problem.input_prices[n].label if n in problem.input_prices and problem.input_prices[n].price > 0
                       else "" for n in problem.input_names)
        own = any(q.band is not None for q in made)
        targets, margins = band_arrays(problem, made)
        nx = len(problem.state_names)
        return cls(products=tuple(q.name for q in made), x_ss=np.array([q.x_ss for q in made], float),
                   quality_margin=margins if own else np.asarray(problem.quality_margin, float),
                   output_names=tuple(problem.output_names) if own else (), y_target=targets[:, nx:],
                   production_rate=np.array([q.production_rate for q in made]), price=np.array([q.price for q in made]),
                   demand_rate=np.array([q.demand_rate for q in made]),
                   inventory_cost=np.array([q.inventory_cost for q in made]),
                   shortfall_price=np.array([q.shortfall_cost for q in made]),
                   input_price=problem.input_price_vector, input_label=labels,
                   cycle_time=float(cycle_time if cycle_time is not None else problem.max_cycle_time),
                   state_names=tuple(problem.state_names), input_names=tuple(problem.input_names))

    def to_dict(self) -> dict:
        return {"format": "plan-economics/1", "products": list(self.products), "x_ss": self.x_ss.tolist(),
                "quality_margin": self.quality_margin.tolist(), "production_rate": self.production_rate.tolist(),
                "price": self.price.tolist(), "demand_rate": self.demand_rate.tolist(),
                "inventory_cost": self.inventory_cost.tolist(), "shortfall_price": self.shortfall_price.tolist(),
                "input_price": self.input_price.tolist(),
                "input_label": list(self.input_label), "cycle_time": self.cycle_time,
                "state_names": list(self.state_names), "input_names": list(self.input_names),
                **({"output_names": list(self.output_names), "y_target": self.y_target.tolist()}
                   if self.output_names else {})}

    @classmethod
    def from_dict(cls, data: dict) -> "PlanEconomics":
        """The inverse of :meth:`to_dict`; raises ValueError naming the field that is wrong."""
        if data.get("format") != "plan-economics/1":
            raise ValueError(f"format: expected 'plan-economics/1', got {data.get('format')!r}")
        try:
            products = tuple(str(p) for p in data["products"])
            arrays = {name: np.asarray(data[name], float) for name in
                      ("x_ss", "quality_margin", "production_rate", "price", "demand_rate", "inventory_cost",
                       "input_price")}
            if "shortfall_price" in data:  # recordings before the shortfall was priced: the price
                arrays["shortfall_price"] = np.asarray(data["shortfall_price"], float)
            if "output_names" in data:  # bands on quality outputs
                arrays["y_target"] = np.asarray(data["y_target"], float)
                arrays["output_names"] = tuple(map(str, data["output_names"]))
            economics = cls(products=products, input_label=tuple(str(v) for v in data["input_label"]),
                            cycle_time=float(data["cycle_time"]), state_names=tuple(map(str, data["state_names"])),
                            input_names=tuple(map(str, data["input_names"])), **arrays)
        except KeyError as missing:
            raise ValueError(f"{missing.args[0]}: missing") from None
        except (TypeError, ValueError) as error:
            raise ValueError(f"not a plan economics document ({error})") from None
        P = len(products)
        for name in ("production_rate", "price", "demand_rate", "inventory_cost", "shortfall_price"):
            if np.shape(getattr(economics, name)) != (P,):
                raise ValueError(f"{name}: expected {P} values, got shape {np.shape(getattr(economics, name))}")
        nx, nu, ny = len(economics.state_names), len(economics.input_names), len(economics.output_names)
        if arrays["quality_margin"].shape not in ((nx,), (P, nx + ny)):
            raise ValueError(f"quality_margin: expected {nx} values (one per state) or shape ({P}, {nx + ny}) (per "
                             f"product, states then outputs), got shape {arrays['quality_margin'].shape}")
        if economics.y_target.shape != (P, ny):
            raise ValueError(f"y_target: expected shape ({P}, {ny}), got {economics.y_target.shape}")
        if arrays["x_ss"].shape != (P, nx):
            raise ValueError(f"x_ss: expected shape ({P}, {nx}), got {arrays['x_ss'].shape}")
        if arrays["input_price"].shape != (nu,) or len(economics.input_label) != nu:
            raise ValueError(f"input_price, input_label: expected {nu} values (one per input)")
        if not economics.cycle_time > 0 or np.any(arrays["production_rate"] <= 0):
            raise ValueError("cycle_time, production_rate: expected positive numbers")
        return economics


def band_arrays(problem: SchedulingProblem, products=None) -> tuple[np.ndarray, np.ndarray]:
    """Band centres and half-widths on q = (x, y) of `products` (default all of the problem's), each (P, n_x + n_y):
    the steady state and the output targets, each product's margins (inf and a centre of 0 where its grade does not
    bound the variable; n_y = 0 when no product has a band of its own)."""
    products = problem.products if products is None else products
    own = any(q.band is not None for q in problem.products)
    ny = len(problem.output_names) if own else 0
    free = np.full(ny, np.inf)
    margins = np.array([np.concatenate([problem.state_margin(q), q.band.y_margin if q.band is not None else free])
                        for q in products]).reshape(len(products), -1)
    targets = np.array([np.concatenate([q.x_ss, np.where(np.isfinite(q.band.y_margin), q.band.y_target, 0.0)
                                        if q.band is not None else np.zeros(ny)]) for q in products])
    return targets.reshape(len(products), -1), margins


@dataclass
class ProductDelivery:
    """What the plant made of one product in one cycle."""

    on_spec: float
    """W_p: amount made in the band of the slot's product."""
    off_spec: float
    """Amount the plan called production that the plant made outside the band."""
    demand: float
    """D_p = d_p T_c."""
    undelivered: float
    """max(0, D_p - W_p)."""
    delivered: float
    """min(1, W_p / D_p) (1 without a demand)."""
    hours_in_band: float
    """Hours in the product's band."""
    hours_producing: float
    """Hours the plan called production."""
    shortfall_cost: float = 0.0
    """s_p max(0, D_p - W_p): what the undelivered amount costs in the cycle."""


@dataclass
class RealizedCycle:
    """A cycle's realized economics per hour (eq. 39) and its deliveries."""

    hours: float
    """T_c: the cycle's length (the hours it ran, when cut short)."""
    revenue: float
    """sum_p P_p W_p / T_c ($/h)."""
    costs: dict[str, float]
    """The applied inputs' costs per category ($/h)."""
    inventory: float
    """The inventory cost rate ($/h)."""
    profit: float
    """(revenue - costs) - inventory - shortfall ($/h)."""
    products: dict[str, ProductDelivery]
    """Per product."""
    shortfall: float = 0.0
    """sum_p s_p max(0, D_p - W_p) / T_c ($/h): the undelivered demand at its shortfall price."""

    @property
    def per_cycle(self) -> dict:
        """Revenue, costs, inventory, shortfall and profit of the whole cycle (:func:`~.report.cycle_totals`)."""
        return cycle_totals(self.revenue, self.costs, self.inventory, self.profit, self.hours, self.shortfall)

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "per_cycle": self.per_cycle}


@dataclass
class RealizedSegment:
    """A maximal run of steps with one product in one cycle (a slot as the plant lived it)."""

    cycle: int
    product: str
    start_h: float
    end_h: float
    producing_h: float
    """Hours of it the plan called production."""
    in_band_h: float
    first_in_band_h: float | None
    """End of its first step in band (None: never in band)."""
    on_spec: float
    off_spec: float


@dataclass
class Realized:
    """What the plant delivered over a run (:func:`realized_accounting`)."""

    cycles: list[RealizedCycle]
    """Per cycle."""
    slots: list[RealizedSegment]
    """Per run segment of one product."""
    profit: float
    """The mean realized profit per hour over the cycles."""
    worst_delivery: float
    """The smallest share of a product's demand delivered on spec in any cycle."""
    steps: int
    """Steps accounted."""
    steps_on_spec: int
    """Steps whose end state was in the band of the slot's product."""

    def to_dict(self) -> dict:
        """The JSON form (each cycle with its ``per_cycle`` totals)."""
        return {"cycles": [c.to_dict() for c in self.cycles], "slots": [dataclasses.asdict(s) for s in self.slots],
                "profit": self.profit, "worst_delivery": self.worst_delivery, "steps": self.steps,
                "steps_on_spec": self.steps_on_spec}


#: Relative tolerance of a band's edges: a state on the edge, up to rounding, is in band.
BAND_TOLERANCE = 1e-9


def within_band(x, target, margin):
    """Whether x (a state, or rows of states) lies in the band target +/- margin, edges included (to
    `BAND_TOLERANCE`): the one in-band test of the runs, the plant check and the realized figures."""
    return np.all(np.abs(np.asarray(x) - target) <= margin * (1 + BAND_TOLERANCE), axis=-1)


def in_band(economics: PlanEconomics, q: np.ndarray, product: np.ndarray) -> np.ndarray:
    """Whether each row q[j] (the state, then the quality outputs the FMU computed) lies in the band of product[j]
    (a negative index: never)."""
    q = np.asarray(q, float).reshape(len(product), -1)
    product = np.asarray(product, int)
    known = (product >= 0) & (product < len(economics.products))
    index = np.where(known, product, 0)
    return known & within_band(q, economics.targets[index], economics.margins[index])


def realized_accounting(economics: PlanEconomics, sample_time: float, x, u, product, producing, cycle=None,
                        cycle_hours=None) -> Realized:
    """Realized amounts, delivery and profit of a run (see the module docstring).

    Parameters
    ----------
    economics : PlanEconomics
        Prices, rates, demands and bands (the plan's).
    sample_time : float
        Control step (h).
    x : array_like, shape (n, n_x) or (n, n_x + n_y)
        State at the end of every step, followed by the quality outputs the FMU computed then when the bands
        bound outputs (``economics.output_names``).
    u : array_like, shape (n, n_u)
        Input applied over every step.
    product : array_like of int, shape (n,)
        Index of the slot's product over every step (into ``economics.products``).
    producing : array_like of bool, shape (n,)
        Whether the plan called the step production (False: transition).
    cycle : array_like of int, shape (n,), optional
        Cycle of every step (default: all in cycle 0).
    cycle_hours : sequence of float, optional
        Length T_c of every cycle (default ``economics.cycle_time``; a cycle cut short counts
        the hours it ran).

    Returns
    -------
    Realized
        ``cycles``: per cycle the revenue, costs by category, inventory and profit per hour
        (and per cycle) and per product the on-spec and off-spec amounts, the demand, the
        undelivered amount and the hours in band; ``slots``: per run segment of one product
        (start, end, hours in band, first in-band time, amounts); ``profit``: the mean profit
        per hour over the cycles; ``worst_delivery``: the smallest share of a product's demand
        delivered on spec in any cycle.
    """
    x = np.asarray(x, float)
    n = len(x)
    u = np.asarray(u, float).reshape(n, -1)
    product = np.asarray(product, int).reshape(n)
    producing = np.asarray(producing, bool).reshape(n)
    cycle = np.zeros(n, int) if cycle is None else np.asarray(cycle, int).reshape(n)
    good = in_band(economics, x, product)
    cycles = [_cycle(economics, sample_time, u[cycle == c], product[cycle == c], producing[cycle == c],
                     good[cycle == c],
                     _hours(cycle_hours, c, economics, sample_time, int(np.sum(cycle == c))))
              for c in range(int(cycle.max()) + 1 if n else 0)]
    delivered = [v.delivered for c in cycles for v in c.products.values() if v.demand > 0]
    return Realized(cycles=cycles, slots=_segments(economics, sample_time, product, producing, good, cycle),
                    profit=float(np.mean([c.profit for c in cycles])) if cycles else 0.0,
                    worst_delivery=float(min(delivered)) if delivered else 1.0, steps=n, steps_on_spec=int(good.sum()))


def _hours(cycle_hours, c, economics, h, steps) -> float:
    if cycle_hours is not None and c < len(cycle_hours):
        return float(cycle_hours[c])
    return economics.cycle_time if steps * h >= economics.cycle_time - 1e-9 else steps * h


def _cycle(economics: PlanEconomics, h, u, product, producing, good, T) -> RealizedCycle:
    P = len(economics.products)
    on_spec = np.bincount(product[good], minlength=P)[:P] * h * economics.production_rate
    off = producing & ~good
    off_spec = np.bincount(product[off], minlength=P)[:P] * h * economics.production_rate
    revenue = float(economics.price @ on_spec)
    use = u.sum(axis=0) * h
    costs: dict[str, float] = {}
    for i, label in enumerate(economics.input_label):
        if label:
            costs[label] = costs.get(label, 0.0) + float(economics.input_price[i] * use[i])
    theta = on_spec / economics.production_rate
    inventory = float(np.sum(economics.inventory_cost * (economics.production_rate - on_spec / T) * theta / 2))
    demand = economics.demand_rate * T
    undelivered = np.maximum(0.0, demand - on_spec)
    shortfall = float(economics.shortfall_price @ undelivered) / T
    profit = (revenue - sum(costs.values())) / T - inventory - shortfall
    products = {}
    for p, name in enumerate(economics.products):
        products[name] = ProductDelivery(
            on_spec=float(on_spec[p]), off_spec=float(off_spec[p]), demand=float(demand[p]),
            undelivered=float(undelivered[p]), shortfall_cost=float(economics.shortfall_price[p] * undelivered[p]),
            delivered=float(min(1.0, on_spec[p] / demand[p])) if demand[p] > 0 else 1.0,
            hours_in_band=float(np.sum(good & (product == p)) * h),
            hours_producing=float(np.sum(producing & (product == p)) * h))
    return RealizedCycle(hours=float(T), revenue=revenue / T, costs={k: v / T for k, v in costs.items()},
                         inventory=inventory, profit=profit, products=products, shortfall=shortfall)


def _segments(economics: PlanEconomics, h, product, producing, good, cycle) -> list[RealizedSegment]:
    """Maximal runs of steps with one product in one cycle (a slot as the plant lived it)."""
    n = len(product)
    if not n:
        return []
    cuts = np.flatnonzero((product[1:] != product[:-1]) | (cycle[1:] != cycle[:-1])) + 1
    out = []
    for first, last in zip(np.r_[0, cuts], np.r_[cuts, n]):
        p = int(product[first])
        inside = good[first:last]
        rate = economics.production_rate[p] if 0 <= p < len(economics.products) else 0.0
        entered = int(np.argmax(inside)) if inside.any() else None
        out.append(RealizedSegment(
            cycle=int(cycle[first]), product=economics.products[p] if 0 <= p < len(economics.products) else str(p),
            start_h=float(first * h), end_h=float(last * h), producing_h=float(producing[first:last].sum() * h),
            in_band_h=float(inside.sum() * h),
            first_in_band_h=None if entered is None else float((first + entered + 1) * h),
            on_spec=float(inside.sum() * h * rate), off_spec=float((producing[first:last] & ~inside).sum() * h * rate)))
    return out
