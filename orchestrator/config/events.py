"""A run's events: disturbances, market events, re-plans on request and a tracked campaign, read and checked.

A scenario holds them ([[disturbances]], [[market_events]], [[replans]], [[campaign]]); an events file or
an operator's commands add more to a run (:class:`RunEvents`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from plant_models import PlantSpec, SpecError, SpecTable, read_spec_toml

__all__ = ["CampaignStep", "Disturbance", "MarketEvent", "RunEvents", "load_run_events", "check_disturbance_size",
           "check_market_event", "read_campaign_step", "read_disturbance", "read_market_event", "read_replan",
           "FEED_SIZE_FACTOR", "MAX_PRICE"]


@dataclass(frozen=True)
class CampaignStep:
    """One product of a tracked campaign: its steady state is the reference for `hours`."""

    product: str
    """Product name (from the plant spec)."""
    hours: float
    """How long it is the reference (transition plus production)."""


@dataclass(frozen=True)
class Disturbance:
    """A disturbance entering through an FMU input, or a step of a tunable FMU parameter."""

    input: str
    """FMU input (a state-disturbance input, a feed, or any other input), or with `parameter`
    the parameter's name."""
    time: float
    """When it starts (h)."""
    size: float
    """Pulse: the state change it causes (the input is held at size / h for one step);
    step: the change of the input's value from `time` on; random: the standard deviation of
    the state change of every step (white noise)."""
    kind: str = "pulse"
    """``"pulse"``, ``"step"`` or ``"random"``."""
    duration: float = float("inf")
    """Random: how long the noise lasts (h)."""
    seed: int = 0
    """Random: the seed (the noise of step k is drawn from the generator seeded with (seed, k))."""
    parameter: bool = False
    """True for a step of a tunable parameter (``parameter = "k"`` instead of ``input``): a
    catalyst decay or a fouled heat-transfer coefficient that an input cannot express."""

    @property
    def end(self) -> float:
        return self.time + self.duration


@dataclass(frozen=True)
class MarketEvent:
    """A change of a product's price or demand rate at a time (the outer loop re-plans)."""

    time: float
    """When it happens (h from the start of the run)."""
    product: str
    """The product it concerns."""
    price: float | None = None
    """New price P_p (None: unchanged)."""
    demand_rate: float | None = None
    """New demand rate d_p (None: unchanged)."""

    def describe(self) -> str:
        changes = [f"{key} = {value:g}" for key, value in (("price", self.price), ("demand_rate", self.demand_rate))
                   if value is not None]
        return f"{self.product}: " + ", ".join(changes)


@dataclass(frozen=True)
class RunEvents:
    """Events added to a scenario's run (an events file, or an operator's commands during a live run)."""

    disturbances: tuple[Disturbance, ...] = ()
    """As the scenario's [[disturbances]]."""
    market_events: tuple[MarketEvent, ...] = ()
    """As the scenario's [[market_events]]."""
    replans: tuple[float, ...] = ()
    """As the scenario's [[replans]]: times of re-plans on request."""

    def __bool__(self) -> bool:
        return bool(self.disturbances or self.market_events or self.replans)

    def __add__(self, other: "RunEvents") -> "RunEvents":
        return RunEvents(self.disturbances + other.disturbances, self.market_events + other.market_events,
                         self.replans + other.replans)

    def to_toml(self, header: str = "") -> str:
        """The events as an events file (:func:`load_run_events` reads it back, every number exactly)."""
        lines = [f"# {line}" for line in header.splitlines()]
        for d in self.disturbances:
            lines += ["", "[[disturbances]]", f"{'parameter' if d.parameter else 'input'} = {_quoted(d.input)}",
                      f"kind = {_quoted(d.kind)}", f"time = {d.time!r}", f"size = {d.size!r}"]
            if d.kind == "random":
                lines += ([f"duration = {d.duration!r}"] if math.isfinite(d.duration) else []) + [f"seed = {d.seed}"]
        for m in self.market_events:
            lines += ["", "[[market_events]]", f"product = {_quoted(m.product)}", f"time = {m.time!r}"]
            lines += [f"{key} = {value!r}" for key, value in (("price", m.price), ("demand_rate", m.demand_rate))
                      if value is not None]
        for t in self.replans:
            lines += ["", "[[replans]]", f"time = {t!r}"]
        return "\n".join(lines) + "\n"


def load_run_events(path: str | Path, plant: PlantSpec, economics: dict | None = None) -> RunEvents:
    """Read and check an events file ([[disturbances]], [[market_events]], [[replans]], as in a scenario; with the
    scenario's `economics`, the market events against them: :func:`check_market_event`); every error names the file
    and the field."""
    path = Path(path)
    root = read_spec_toml(path)
    events = RunEvents(disturbances=tuple(read_disturbance(t, plant) for t in root.tables("disturbances")),
                       market_events=tuple(read_market_event(t, plant) for t in root.tables("market_events")),
                       replans=tuple(read_replan(t) for t in root.tables("replans")))
    root.finish()
    for i, event in enumerate(events.market_events):
        check_market_event(event, economics or {}, f"{path}: market_events[{i}]")
    return events


def _quoted(text: str) -> str:
    import json

    return json.dumps(text)  # a TOML basic string for any name


def read_replan(table: SpecTable) -> float:
    """A [[replans]] table: the time (h) of a re-plan on request."""
    time = table.number("time", required=True, nonnegative=True)
    table.finish()
    return time


def read_market_event(table: SpecTable, plant: PlantSpec) -> MarketEvent:
    """A [[market_events]] table, its product one of the plant's."""
    names = [p.name for p in plant.products]
    product = table.string("product", required=True)
    if product not in names:
        raise SpecError(f"{table.where}.product: '{product}' is not a product of plant {plant.name} "
                        f"({', '.join(names)})")
    event = MarketEvent(time=table.number("time", required=True, nonnegative=True), product=product,
                        price=table.number("price", nonnegative=True),
                        demand_rate=table.number("demand_rate", nonnegative=True))
    if event.price is None and event.demand_rate is None:
        raise SpecError(f"{table.where}: a market event changes price or demand_rate (neither given)")
    table.finish()
    return event


def read_campaign_step(table: SpecTable, plant: PlantSpec) -> CampaignStep:
    """A [[campaign]] table, its product one of the plant's."""
    product = table.string("product", required=True)
    if product not in [p.name for p in plant.products]:
        raise SpecError(f"{table.where}.product: '{product}' is not a product of plant {plant.name} "
                        f"({', '.join(p.name for p in plant.products)})")
    step = CampaignStep(product=product, hours=table.number("hours", required=True, positive=True))
    table.finish()
    return step


def read_disturbance(table: SpecTable, plant: PlantSpec) -> Disturbance:
    """A [[disturbances]] table: a pulse, step or noise on a disturbance or feed input, or a parameter's step."""
    parameter = table.string("parameter")
    if parameter is not None:
        return _parameter_step(table, parameter)
    name = table.string("input", required=True)
    inputs = [d.name for d in plant.disturbances] + [f.name for f in plant.feeds]
    if name in plant.input_names:
        raise SpecError(f"{table.where}.input: '{name}' is a manipulated input, which the controller sets every step "
                        f"(a disturbance there would have no effect); disturb a feed or disturbance input "
                        f"({', '.join(inputs) or 'none'})")
    if name not in inputs:
        raise SpecError(f"{table.where}.input: '{name}' is not an input of plant {plant.name} ({', '.join(inputs)})")
    kind = table.string("kind", "pulse")
    if kind not in ("pulse", "step", "random"):
        raise SpecError(f"{table.where}.kind: expected 'pulse', 'step' or 'random', got '{kind}'")
    size = table.number("size", required=True, positive=kind == "random")
    extra = {}
    if kind == "random":
        extra = {"duration": table.number("duration", float("inf"), positive=True),
                 "seed": table.integer("seed", 0, minimum=0)}
    disturbance = Disturbance(input=name, time=table.number("time", required=True, nonnegative=True),
                              size=size, kind=kind, **extra)
    table.finish()
    check_disturbance_size(plant, name, size, f"{table.where}.size")
    return disturbance


#: A feed's disturbance may move it by this many times its nominal value (or 1, for a feed at 0) at most.
FEED_SIZE_FACTOR = 1e3
#: The highest price per unit a scenario, events file or command may set.
MAX_PRICE = 1e12


def _size_limit(plant: PlantSpec, name: str) -> float:
    """The largest |size| of a disturbance on input `name`: the range of the state a disturbance input enters (a
    pulse moves it by about its size), :data:`FEED_SIZE_FACTOR` times a feed's nominal value (at least 1)."""
    for d in plant.disturbances:
        if d.name == name:
            state = next(s for s in plant.states if s.name == d.state)
            return state.max - state.min
    feed = next(f for f in plant.feeds if f.name == name)
    return FEED_SIZE_FACTOR * max(1.0, abs(feed.value))


def check_disturbance_size(plant: PlantSpec, name: str, size: float, field: str) -> None:
    """Refuse, naming `field` and the range, a disturbance larger than :func:`_size_limit` allows."""
    limit = _size_limit(plant, name)
    if not abs(size) <= limit:
        raise SpecError(f"{field}: {size:g} on {name} is outside [-{limit:g}, {limit:g}] (the range of what it "
                        f"disturbs)")


def check_market_event(event: MarketEvent, economics: dict, field: str) -> None:
    """Refuse a demand above what the plant can make of the product (its production rate: producing all cycle) or a
    price above :data:`MAX_PRICE`, naming `field` and the range."""
    rate = economics[event.product].production_rate if event.product in economics else None
    prefix = f"{field}." if field else ""
    if event.demand_rate is not None and rate is not None and event.demand_rate > rate:
        raise SpecError(f"{prefix}demand_rate: {event.demand_rate:g} for {event.product} is above what the plant can "
                        f"make of it ([0, {rate:g}] per hour: its production rate)")
    if event.price is not None and event.price > MAX_PRICE:
        raise SpecError(f"{prefix}price: {event.price:g} for {event.product} is outside [0, {MAX_PRICE:g}]")


def _parameter_step(table: SpecTable, name: str) -> Disturbance:
    """``parameter = NAME``: a step of a tunable FMU parameter (checked against the FMU when the run starts)."""
    if "input" in table.data:
        raise SpecError(f"{table.where}: give input or parameter, not both")
    kind = table.string("kind", "step")
    if kind != "step":
        raise SpecError(f"{table.where}.kind: a parameter changes in steps only: kind = 'step', got '{kind}'")
    disturbance = Disturbance(input=name, time=table.number("time", required=True, nonnegative=True),
                              size=table.number("size", required=True), kind="step", parameter=True)
    table.finish()
    return disturbance
