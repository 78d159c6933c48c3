"""Scenarios: a TOML file naming the plant and the run's settings, checked when loaded.

A scenario argument is a path to a TOML file or the name of one in ``scenarios/``
(``siso_paper``, the default, and ``mimo_paper``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from plant_models import PlantSpec, SpecError, SpecTable, builtin_plants, builtin_spec, load_spec
from tomlcheck import read_toml
from viz.recording import DEFAULT_CLOCK_START
from solvers.mpc import MPCSettings
from solvers.pwa import AdaptiveSettings, IdentificationSettings
from solvers.scheduling import InputPrice, MILPSettings, MINLPSettings, ProductEconomics

from ..errors import UserError
from .events import (CampaignStep, Disturbance, MarketEvent, RunEvents, check_disturbance_size, check_market_event,
                     load_run_events, read_campaign_step, read_disturbance, read_market_event, read_replan)
from .measurements import MeasurementSettings, read_measurements

__all__ = ["Scenario", "MarketEvent", "SchedulingConfig", "ControlSettings", "SimulationSettings",
           "IdentificationConfig",
           "CampaignStep", "Disturbance", "RunEvents", "load_scenario", "resolve_scenario", "scenario_source",
           "scenario_from_data", "load_run_events", "with_events", "check_disturbance_size", "check_market_event",
           "SCENARIOS_DIR", "DEFAULT_SCENARIO"]

#: The project's scenarios: ``scenarios/`` of the checkout, or the copy an installed wheel carries.
_PACKAGE_DIR = Path(__file__).resolve().parent.parent  # the orchestrator package
SCENARIOS_DIR = next((folder for folder in (_PACKAGE_DIR.parent / "scenarios", _PACKAGE_DIR / "scenarios")
                      if folder.is_dir()), _PACKAGE_DIR / "scenarios")

#: Limits on the sizes that scale work or memory (each refused with the limit and a suggestion).
MAX_HORIZON = 200
MAX_TRANSITION_STEPS = 400
MAX_SLOTS = 50
#: ``[control] bias_gain`` when the model is identified from data and the scenario sets none.  Data determine
#: a model's dynamics only in the directions they excite; fed back at full gain, the last prediction error
#: then drives the loop away from a product (docs/pwa.md, "From trajectory data").
DATA_BIAS_GAIN = 0.2
#: ``[scheduling] replan``: what re-plans inside `run` (:class:`SchedulingConfig`).
REPLAN_POLICIES = ("threshold", "delivery", "both", "none")
DEVIATION_REFERENCES = ("checked", "plan")
DEFAULT_MAX_PIECES = 1000
#: Cells per state of the default partition (states only: inputs usually enter nearly affinely).
DEFAULT_CELLS_PER_STATE = 4
DEFAULT_SCENARIO = "siso_paper"


@dataclass(frozen=True)
class ControlSettings:
    """Settings of the control loop."""

    sample_time: float = 0.02
    """Control (and co-simulation communication) step h, in hours (whatever the FMU's time unit)."""
    threshold: float = 0.08
    """Deviation above which the outer loop is told (paper: 0.08 mol/L): the largest
    |x_i - x_ref,i| / range_i, times the first state's range (so in the first state's unit)."""
    deviation_reference: str = "checked"
    """What the deviation is measured from: ``"checked"``, the states the plant check's closed-loop replay of
    the plan in force went through (the model's reference where the plan was not replayed), so that an
    undisturbed run re-plans only when the plant leaves what was checked; ``"plan"``, the model's reference
    trajectory (the paper's rule)."""
    mpc: MPCSettings = field(default_factory=MPCSettings)
    """The inner loop's FastMPC: every field of :class:`~solvers.mpc.MPCSettings` (``horizon``,
    ``qp_solver``, ``backend``, ``bias_gain``, ...) is a key of ``[control]``, read and checked there."""


@dataclass(frozen=True)
class SimulationSettings:
    """Settings of open-loop simulation."""

    initial_product: str | None = None
    """Product whose steady state is the initial state (None: the FMU's start values)."""
    clock_start: float = DEFAULT_CLOCK_START
    """The run's start on the recording's ``clock`` timeline, seconds since the epoch (``clock_start`` in the file:
    a TOML date-time such as 2026-03-02T06:00:00Z; without an offset it is UTC).  Default 2000-01-01 00:00 UTC."""


@dataclass(frozen=True)
class IdentificationConfig:
    """How the plant's right-hand side is approximated (see :func:`solvers.pwa.identify`)."""

    method: str = "adaptive"
    """``"adaptive"`` (the default without `cells`: structure probed from the plant, per-cell fits,
    refined where the products and their paths need it; :func:`solvers.pwa.identify_adaptive`)
    or ``"grid"`` (the paper's grid on `cells`, the default when `cells` is given)."""
    cells: dict[str, int] = field(default_factory=dict)
    """``"grid"``: cells per partitioned variable (a state or input name); unnamed variables are not split."""
    data: Path | None = None
    """``"adaptive"`` from trajectory data instead of probes: a CSV file (``run,time_h,<states>,<inputs>``,
    relative to the scenario file) of recorded runs; its last run is held out for validation."""
    operating_box: float = 0.25
    """``"adaptive"`` without `bounds`: the box is the products' bounding box widened by this
    fraction of its span on each side (at least 5 % of the spec's range), within the spec's bounds."""
    workers: int = 2
    """``"adaptive"``: processes that probe a slow FMU (each its own instance), once a block of probes
    would take more than 2 s on one core (orchestrator.pipeline.probes)."""
    adaptive: AdaptiveSettings = field(default_factory=AdaptiveSettings)
    """``[identification.adaptive]``: every field of :class:`~solvers.pwa.AdaptiveSettings`
    (``piece_budget``, ``target``, ``jacobian_target``, ``validation_points``, ...)."""
    reference: dict[str, float] = field(default_factory=dict)
    """``"reference"`` continuity: where the unpartitioned variables are held (default: box centre)."""
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    """Sampling box per variable, within the plant spec's bounds (default: the spec's bounds)."""
    max_pieces: int = DEFAULT_MAX_PIECES
    """Most pieces the partition may have (identification and the MPC's set-up grow with it)."""
    settings: IdentificationSettings = field(default_factory=IdentificationSettings)
    """The fit: every field of :class:`~solvers.pwa.IdentificationSettings` (``partition``,
    ``continuity``, ``optimize_breakpoints``, ``validation_points`` (each an FMU evaluation: fewer
    for a slow Co-Simulation FMU), ``samples_per_axis``, ``max_iter``, ``hessian``, ``seed``, ...)
    is a key of ``[identification]``, read and checked there."""


@dataclass(frozen=True)
class SchedulingConfig:
    """The outer loop's settings (see :class:`solvers.scheduling.SchedulingProblem`)."""

    slots: int | None = None
    """Number of slots N_s (default: one per product)."""
    cycle_time: float | None = None
    """T_c in h; None (``"free"`` in the file) leaves it free in `cycle_time_bounds`."""
    cycle_time_bounds: tuple[float, float] | None = None
    """[T_min, T_max] for a free cycle time."""
    first_product: str | None = None
    """Product fixed in slot 1 (removes rotations of a cyclic schedule)."""
    quality_margin: dict[str, np.ndarray] = field(default_factory=dict)
    """Per product, the half-width of its band on every state and then every quality output (eqs. 27-29; inf
    where the grade does not bound it): ``[scheduling.quality_margin]`` (:func:`quality_bands`)."""
    transition_steps: int = 40
    """K: steps of every transition's grid."""
    max_transition_time: float = 1.0
    """Span of the K steps (h): the longest transition the plan can hold."""
    milp: MILPSettings = field(default_factory=MILPSettings)
    """HiGHS and the decomposition: every field of :class:`~solvers.scheduling.MILPSettings`
    (``encoding``, ``time_limit``, ``mip_gap`` (Bonmin's gap too), ``transition_time_limit``,
    ``workers``, ``threads``, ``refine_transition_ends``, ``transition_cuts``, ...) is a key of
    ``[scheduling]``, read and checked there."""
    minlp: MINLPSettings = field(default_factory=MINLPSettings)
    """The original MINLP (``orchestrator schedule --original``, CasADi + Bonmin): every field of
    :class:`~solvers.scheduling.MINLPSettings` (``elements``, ``degree``, ``time_limit``,
    ``mip_gap`` (default: the MILP's), ``node_limit``, ``algorithm``, ``verbose``) is a key of
    ``[scheduling.minlp]``."""
    plant_check: bool = True
    """Check every plan on the plant before it is accepted: each transition run closed loop with
    the inner controller on the FMU, its time corrected to when the plant is in band to stay,
    then the cycle replayed until its transitions keep their times (docs/scheduling.md)."""
    check_dwell: float = 0.5
    """Hours the plant must stay in the band for a checked transition to count as ended."""
    replan: str = "both"
    """What re-plans inside `run`: ``"threshold"`` (the paper's: the deviation from the reference
    exceeds ``[control] threshold``), ``"delivery"`` (a product's projected on-spec amount falls short
    of its demand by more than `delivery_tolerance`), ``"both"`` or ``"none"``."""
    delivery_tolerance: float = 0.002
    """The shortfall, as a share of the product's demand, that makes the delivery trigger re-plan."""
    replan_shortfall: bool = False
    """A re-plan that cannot make every demand in the time left plans what the time allows, each missing unit at
    its shortfall price (False: it fails and the plan in force stays; docs/scheduling.md has the numbers)."""
    check_rounds: int = 5
    """Most sequencing rounds of the plant check (each re-solves the sequencing MILP once)."""

    def common_margin(self, nx: int) -> np.ndarray | None:
        """The one finite margin per state of every product when no grade bounds an output (the paper's form),
        else None (each product has its own band)."""
        bands = list(self.quality_margin.values())
        first = bands[0] if bands else None
        if first is None or not np.all(np.isfinite(first[:nx])) or np.any(np.isfinite(first[nx:])) \
                or any(not np.array_equal(b, first) for b in bands):
            return None
        return first[:nx].copy()


@dataclass(frozen=True)
class Scenario:
    """A checked scenario."""

    name: str
    """Scenario name."""
    plant: PlantSpec
    """The plant spec it runs."""
    control: ControlSettings
    """Control-loop settings."""
    simulation: SimulationSettings
    """Open-loop simulation settings."""
    identification: IdentificationConfig = field(default_factory=IdentificationConfig)
    """PWA identification settings."""
    campaign: tuple[CampaignStep, ...] = ()
    """Products tracked by ``orchestrator track``, in order."""
    disturbances: tuple[Disturbance, ...] = ()
    """Disturbances injected during closed-loop runs."""
    scheduling: SchedulingConfig | None = None
    """Outer-loop settings (None: the scenario has no [scheduling] table)."""
    products: dict[str, ProductEconomics] = field(default_factory=dict)
    """Economics per product ([economics.products.NAME])."""
    input_costs: dict[str, InputPrice] = field(default_factory=dict)
    """Priced inputs ([economics.inputs.NAME])."""
    market_events: tuple[MarketEvent, ...] = ()
    """Price or demand changes during a run ([[market_events]])."""
    replans: tuple[float, ...] = ()
    """Times (h) at which the outer loop re-plans on request ([[replans]] time = ...: an operator's ``replan``)."""
    measurements: MeasurementSettings = field(default_factory=MeasurementSettings)
    """What the loop measures ([measurements]; none: the whole state, exactly, every step)."""
    description: str = ""
    """Free text."""
    path: Path | None = None
    """File it was read from."""


def resolve_scenario(argument: str | None) -> Path:
    """The scenario file for a command-line argument (a path or a name in ``scenarios/``)."""
    argument = argument or DEFAULT_SCENARIO
    path = Path(argument)
    if path.suffix == ".toml" or path.exists():
        return path
    candidate = SCENARIOS_DIR / f"{argument}.toml"
    if candidate.is_file():
        return candidate
    known = ", ".join(sorted(p.stem for p in SCENARIOS_DIR.glob("*.toml")))
    raise UserError(f"scenario '{argument}': no such file, and not a known scenario ({known})")


def load_scenario(argument: str | Path | None = None) -> Scenario:
    """Read and check a scenario; every error names the file and the field."""
    data, path = scenario_source(argument)
    return scenario_from_data(data, path)


def scenario_source(argument: str | Path | None = None) -> tuple[dict, Path]:
    """A scenario's TOML data with its base merged in, and its file (see :func:`scenario_from_data`)."""
    path = resolve_scenario(str(argument) if argument is not None else None)
    return _with_base(read_toml(path, SpecError), path), path


def scenario_from_data(data: dict, path: Path) -> Scenario:
    """Check scenario data (as :func:`scenario_source` gives it, maybe edited); errors name `path` and the field."""
    path = Path(path)
    root = SpecTable(data, f"{path}:")
    meta = root.table("scenario")
    name = meta.string("name", path.stem)
    description = meta.string("description", "")
    meta.string("base")
    meta.finish()
    plant_table = root.table("plant", required=True)
    plant = _plant_spec(plant_table.string("spec", required=True), path, plant_table)
    plant_table.finish()
    control_table = root.table("control")
    control_table.integer("horizon", maximum=MAX_HORIZON, why="the condensed QP grows as N^2 (the paper uses 20)")
    control = ControlSettings(sample_time=control_table.number("sample_time", 0.02, positive=True),
                              threshold=control_table.number("threshold", 0.08, positive=True),
                              deviation_reference=_choice(control_table, "deviation_reference", "checked",
                                                          DEVIATION_REFERENCES),
                              mpc=control_table.settings(MPCSettings, check=lambda mpc: mpc.check(len(plant.states),
                                                                                                len(plant.inputs))))
    control_table.finish()
    measurements = read_measurements(root.table("measurements"), plant, control.sample_time)
    if not measurements.state_feedback and "bias_gain" in control_table.data:
        raise SpecError(f"{path}: control.bias_gain: not used with [measurements] (the Kalman filter's disturbance "
                        "estimate is the MPC's d_hat); remove it, or tune [measurements] disturbance_time")
    simulation_table = root.table("simulation")
    initial = simulation_table.string("initial_product")
    if initial is not None:
        plant.product(initial)  # raises with the known products
    simulation = SimulationSettings(initial_product=initial, clock_start=_clock_start(simulation_table))
    simulation_table.finish()
    identification = _identification(root.table("identification"), plant, path)
    if identification.data is not None and "bias_gain" not in control_table.data:
        control = replace(control, mpc=replace(control.mpc, bias_gain=DATA_BIAS_GAIN))
    campaign = tuple(read_campaign_step(t, plant) for t in root.tables("campaign"))
    disturbances = tuple(read_disturbance(t, plant) for t in root.tables("disturbances"))
    scheduling = _scheduling(root.table("scheduling"), plant) if "scheduling" in root.data else None
    products, input_costs = _economics(root.table("economics"), plant, required=scheduling is not None)
    market_events = tuple(read_market_event(t, plant) for t in root.tables("market_events"))
    for i, event in enumerate(market_events):
        check_market_event(event, products, f"{path}: market_events[{i}]")
    replans = tuple(read_replan(t) for t in root.tables("replans"))
    root.finish()
    return Scenario(name=name, plant=plant, control=control, simulation=simulation, identification=identification,
                    campaign=campaign, disturbances=disturbances, description=description, path=path.resolve(),
                    scheduling=scheduling, products=products, input_costs=input_costs, market_events=market_events,
                    replans=replans, measurements=measurements)


def with_events(scenario: Scenario, events: RunEvents) -> Scenario:
    """`scenario` with `events` after its own disturbances, market events and re-plans."""
    return replace(scenario, disturbances=scenario.disturbances + events.disturbances,
                   market_events=scenario.market_events + events.market_events,
                   replans=scenario.replans + events.replans)


def _clock_start(table: SpecTable) -> float:
    """``[simulation] clock_start``: a TOML date-time (or its ISO text), as seconds since the epoch."""
    import datetime

    table.mark_used("clock_start")
    value = table.data.get("clock_start")
    if value is None:
        return DEFAULT_CLOCK_START
    if isinstance(value, str):
        try:
            value = datetime.datetime.fromisoformat(value)
        except ValueError:
            value = None
    if not isinstance(value, datetime.datetime):
        raise SpecError(f"{table.where}.clock_start: expected a date and time such as 2026-03-02T06:00:00Z, got "
                        f"{table.data['clock_start']!r}")
    if value.tzinfo is None:
        value = value.replace(tzinfo=datetime.timezone.utc)
    return value.timestamp()


def _is_number(value) -> bool:
    """An int or float that is not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _scheduling(table: SpecTable, plant: PlantSpec) -> SchedulingConfig:
    table.check_known([f.name for f in fields(SchedulingConfig) if f.name != "milp"]
                      + [f.name for f in fields(MILPSettings)])
    names = [p.name for p in plant.products]
    slots = table.integer("slots", len(names), minimum=1, maximum=MAX_SLOTS,
                          why="every slot adds a transition block to the sequencing MILP")
    if slots < len(names):
        raise SpecError(f"{table.where}.slots: {slots} slots cannot hold the {len(names)} products of plant "
                        f"{plant.name}")
    raw = table.data.get("cycle_time")
    if raw == "free":
        table.mark_used("cycle_time")
        cycle_time = None
    else:
        cycle_time = table.number("cycle_time", required=True, positive=True)
    bounds = None
    if "cycle_time_bounds" in table.data:
        value = table.data["cycle_time_bounds"]
        table.mark_used("cycle_time_bounds")
        numbers = isinstance(value, list) and all(_is_number(v) and math.isfinite(v) for v in value)
        if not (numbers and len(value) == 2 and 0 < value[0] < value[1]):
            raise SpecError(f"{table.where}.cycle_time_bounds: expected [min, max] with 0 < min < max, both finite, "
                            f"got {value!r}")
        bounds = (float(value[0]), float(value[1]))
        if cycle_time is not None:
            raise SpecError(f"{table.where}.cycle_time_bounds: only with cycle_time = \"free\" (cycle_time is "
                            f"{cycle_time:g}: the bounds would be ignored)")
    if cycle_time is None and bounds is None:
        raise SpecError(f"{table.where}.cycle_time_bounds: required when cycle_time = \"free\"")
    first = table.string("first_product")
    if first is not None and first not in names:
        raise SpecError(f"{table.where}.first_product: '{first}' is not a product of plant {plant.name} "
                        f"({', '.join(names)})")
    margins = quality_bands(table, plant)
    milp = table.settings(MILPSettings)
    config = SchedulingConfig(
        slots=slots, cycle_time=cycle_time, cycle_time_bounds=bounds, first_product=first, quality_margin=margins,
        transition_steps=table.integer("transition_steps", 40, minimum=1, maximum=MAX_TRANSITION_STEPS,
                                       why="the grid is geometric: 40 steps span hours (docs/scheduling.md)"),
        max_transition_time=table.number("max_transition_time", 1.0, positive=True),
        milp=milp, minlp=_minlp(table.table("minlp"), milp),
        plant_check=table.boolean("plant_check", True), check_dwell=table.number("check_dwell", 0.5, positive=True),
        check_rounds=table.integer("check_rounds", 5, minimum=1),
        replan=_choice(table, "replan", "both", REPLAN_POLICIES),
        delivery_tolerance=table.number("delivery_tolerance", 0.002, positive=True),
        replan_shortfall=table.boolean("replan_shortfall", False))
    if config.delivery_tolerance >= 1:
        raise SpecError(f"{table.where}.delivery_tolerance: expected a share of the demand below 1, got "
                        f"{config.delivery_tolerance:g}")
    table.finish()
    return config


def quality_bands(table: SpecTable, plant: PlantSpec) -> dict[str, np.ndarray]:
    """Every product's band from ``[scheduling] quality_margin``: per product, the margins on the states and then
    the outputs (inf: not bounded by the grade).

    Keys of the table are states or outputs (a margin for every product) or product names (a table of margins for
    that product, over the common ones).  A margin is a number (absolute, in the variable's unit) or a string
    ``"3 %"`` (relative to the product's own target of that variable).  Without any output margin every state needs
    one (the paper's form); with one, the states not named are free.
    """
    names = plant.state_names + plant.output_names
    products = {p.name: p for p in plant.products}
    where = f"{table.where}.quality_margin"
    root = table.table("quality_margin", required=True)
    common, own = {}, {}
    for key in list(root.data):
        if key in products:
            sub = root.table(key)
            own[key] = {name: _margin_value(sub, name, names) for name in list(sub.data)}
            sub.finish()
        else:
            common[key] = _margin_value(root, key, names)
    root.finish()
    banded = set(common) | {n for margins in own.values() for n in margins}
    on_outputs = any(n in plant.output_names for n in banded)
    for product in plant.products:
        named = {**common, **own.get(product.name, {})}
        missing = [] if on_outputs else [n for n in plant.state_names if n not in named]
        if missing:
            raise SpecError(f"{where}.{missing[0]}: missing (one margin per state: {', '.join(plant.state_names)}; "
                            f"or a margin on a quality output)")
        if not any(n in named for n in names):
            raise SpecError(f"{where}: product '{product.name}' has no margin (name a state or output)")
    return {p.name: _product_margins(p, {**common, **own.get(p.name, {})}, plant, where) for p in plant.products}


def _margin_value(table: SpecTable, key: str, names: list[str]):
    """A margin as written: ("abs", value) or ("rel", fraction)."""
    field_name = f"{table.where}.{key}"
    if key not in names:
        raise SpecError(f"{field_name}: not a state, output or product of the plant (states and outputs: "
                        f"{', '.join(names)})")
    value = table.data[key]
    table.mark_used(key)
    if isinstance(value, str):
        text = value.strip()
        try:
            number = float(text[:-1]) if text.endswith("%") else math.nan
        except ValueError:
            number = math.nan
        if not (math.isfinite(number) and number > 0):
            raise SpecError(f"{field_name}: expected a number > 0 or a share like \"3 %\", got {value!r}")
        return ("rel", number / 100.0)
    if not _is_number(value) or not math.isfinite(value) or not value > 0:
        raise SpecError(f"{field_name}: expected a number > 0 or a share like \"3 %\", got {value!r}")
    return ("abs", float(value))


def _product_margins(product, named: dict, plant: PlantSpec, where: str) -> np.ndarray:
    targets = np.concatenate([product.x, product.y])
    out = np.full(len(targets), np.inf)
    for i, name in enumerate(plant.state_names + plant.output_names):
        if name not in named:
            continue
        kind, value = named[name]
        if not math.isfinite(targets[i]):
            raise SpecError(f"{where}.{name}: product '{product.name}' has no target for output {name} (y = "
                            f"{{ {name} = ... }} in {plant.path}; steady-states writes it)")
        if kind == "rel" and targets[i] == 0:
            raise SpecError(f"{where}.{name}: a relative margin needs a nonzero target, product '{product.name}' has "
                            f"{name} = 0")
        out[i] = value * abs(targets[i]) if kind == "rel" else value
    return out


def _choice(table: SpecTable, key: str, default: str, choices: tuple[str, ...]) -> str:
    value = table.string(key, default)
    if value not in choices:
        raise SpecError(f"{table.where}.{key}: expected one of {', '.join(repr(c) for c in choices)}, got {value!r}")
    return value


def _minlp(table: SpecTable, milp: MILPSettings) -> MINLPSettings:
    """``[scheduling.minlp]``: Bonmin's gap defaults to the MILP's, so that both stop at the same gap."""
    minlp = table.settings(MINLPSettings, base=MINLPSettings(mip_gap=milp.mip_gap))
    table.finish()
    return minlp


def _economics(table: SpecTable, plant: PlantSpec, *, required: bool):
    names = [p.name for p in plant.products]
    products_table = table.table("products", required=required)
    products = {}
    for name in list(products_table.data):
        if name not in names:
            raise SpecError(f"{products_table.where}.{name}: unknown product (plant {plant.name} has "
                            f"{', '.join(names)})")
        item = products_table.table(name)
        products[name] = ProductEconomics(
            production_rate=item.number("production_rate", required=True, positive=True),
            demand_rate=item.number("demand_rate", required=True, nonnegative=True),
            price=item.number("price", required=True, nonnegative=True),
            inventory_cost=item.number("inventory_cost", 0.0, nonnegative=True),
            shortfall_price=item.number("shortfall_price", nonnegative=True))
        item.finish()
    missing = [n for n in names if n not in products]
    if required and missing:
        raise SpecError(f"{products_table.where}: missing economics for product(s) {', '.join(missing)}")
    inputs_table = table.table("inputs")
    input_costs = {}
    for name in list(inputs_table.data):
        if name not in plant.input_names:
            raise SpecError(f"{inputs_table.where}.{name}: not an input of plant {plant.name} "
                            f"({', '.join(plant.input_names)})")
        item = inputs_table.table(name)
        input_costs[name] = InputPrice(price=item.number("price", required=True, nonnegative=True),
                                       label=item.string("label", "raw material"))
        item.finish()
    table.finish()
    return products, input_costs


def _with_base(data: dict, path: Path, seen: tuple = ()) -> dict:
    """A scenario with ``[scenario] base = "other"`` is the other one with this file's tables on top:
    tables merge key by key, arrays of tables (disturbances, campaign, market events) replace.
    A relative ``[plant] spec`` stays relative to the file that declares it."""
    base = data.get("scenario", {}).get("base") if isinstance(data.get("scenario"), dict) else None
    if base is None:
        return data
    if not isinstance(base, str):
        raise SpecError(f"{path}: scenario.base: expected a scenario name or path, got {base!r}")
    base_path = resolve_scenario(base if Path(base).suffix != ".toml" or Path(base).is_absolute()
                                 else str(path.parent / base))
    if base_path.resolve() in seen:
        raise SpecError(f"{path}: scenario.base: '{base}' includes itself")
    merged = _with_base(read_toml(base_path, SpecError), base_path, seen + (path.resolve(),))
    plant = merged.get("plant")
    if isinstance(plant, dict) and isinstance(plant.get("spec"), str):  # relative to the file that names it
        spec = plant["spec"]
        if spec not in builtin_plants() and not Path(spec).is_absolute():
            merged["plant"] = {**plant, "spec": str(base_path.parent / spec)}
    merged = _merge(merged, data)
    merged["scenario"].pop("base", None)
    merged["scenario"]["base"] = base
    return merged


def _merge(base: dict, top: dict) -> dict:
    out = dict(base)
    for key, value in top.items():
        out[key] = _merge(base[key], value) if isinstance(value, dict) and isinstance(base.get(key), dict) else value
    return out


def _identification(table: SpecTable, plant: PlantSpec, scenario_path: Path) -> IdentificationConfig:
    cells_table = table.table("cells")
    names = plant.state_names + plant.input_names
    cells = {}
    for name in list(cells_table.data):
        if name not in names:
            raise SpecError(f"{cells_table.where}.{name}: not a state or input of plant {plant.name} "
                            f"({', '.join(names)})")
        cells[name] = cells_table.integer(name, required=True, minimum=1)
    method = table.string("method", "grid" if cells else "adaptive")
    if method not in ("grid", "adaptive"):
        raise SpecError(f"{table.where}.method: expected 'grid' or 'adaptive', got '{method}'")
    if method == "adaptive" and cells:
        raise SpecError(f"{cells_table.where}: method 'adaptive' chooses its own cells; remove cells or set "
                        "method = 'grid'")
    data = table.string("data")
    if data is not None:
        data = Path(data) if Path(data).is_absolute() else scenario_path.parent / data
        if method != "adaptive":
            raise SpecError(f"{table.where}.data: identification from data is adaptive; remove cells or data")
    if method == "adaptive" and not plant.products:
        raise SpecError(f"{table.where}.method: 'adaptive' refines around the products, and plant {plant.name} "
                        "has none: add [[products]] (orchestrator steady-states --write) or give cells")
    if method == "grid" and not cells:
        cells = {name: DEFAULT_CELLS_PER_STATE for name in plant.state_names}
    max_pieces = table.integer("max_pieces", DEFAULT_MAX_PIECES, minimum=1)
    pieces = math.prod(cells.values())
    if pieces > max_pieces:
        raise SpecError(f"{cells_table.where}: {' x '.join(map(str, cells.values()))} = {pieces} cells, above the "
                        f"limit "
                        f"{max_pieces} (identification and MPC set-up grow with it); partition fewer variables, for "
                        f"instance cells = {{ {names[0]} = 20 }}, or raise {table.where}.max_pieces")
    reference = table.numbers_by_name("reference")
    for name in reference:
        if name not in names:
            raise SpecError(f"{table.where}.reference.{name}: not a state or input of plant {plant.name} "
                            f"({', '.join(names)})")
    config = IdentificationConfig(method=method, cells=cells, data=data, max_pieces=max_pieces, reference=reference,
                                  bounds=_identification_box(table.table("bounds"), plant),
                                  operating_box=table.number("operating_box", 0.25, nonnegative=True),
                                  workers=table.integer("workers", 2, minimum=1),
                                  adaptive=_adaptive(table.table("adaptive")),
                                  settings=table.settings(IdentificationSettings))
    table.finish()
    return config


def _adaptive(table: SpecTable) -> AdaptiveSettings:
    """``[identification.adaptive]``: every field of AdaptiveSettings."""
    settings = table.settings(AdaptiveSettings)
    table.finish()
    return settings


def _identification_box(table: SpecTable, plant: PlantSpec) -> dict[str, tuple[float, float]]:
    limits = {v.name: (v.min, v.max) for v in list(plant.states) + list(plant.inputs)}
    box = {}
    for name in list(table.data):
        where = f"{table.where}.{name}"
        if name not in limits:
            raise SpecError(f"{where}: not a state or input of plant {plant.name} ({', '.join(limits)})")
        value = table.data[name]
        numbers = isinstance(value, list) and all(_is_number(v) for v in value)
        if not (numbers and len(value) == 2):
            raise SpecError(f"{where}: expected [min, max], got {value!r}")
        lo, hi = float(value[0]), float(value[1])
        if not limits[name][0] <= lo < hi <= limits[name][1]:
            raise SpecError(f"{where}: expected min < max within the plant's bounds {list(limits[name])}, got {value}")
        box[name] = (lo, hi)
    table.mark_used(*table.data)
    return box


def _plant_spec(value: str, scenario_path: Path, table: SpecTable) -> PlantSpec:
    if value in builtin_plants():
        return builtin_spec(value)
    spec_path = Path(value)
    if not spec_path.is_absolute():
        spec_path = scenario_path.parent / spec_path
    if not spec_path.is_file():
        raise SpecError(f"{table.where}.spec: '{value}' is neither a built-in plant "
                        f"({', '.join(builtin_plants())}) nor a plant spec file")
    spec = load_spec(spec_path)
    unsolved = next((p for p in spec.products if not p.solved), None)
    if unsolved is not None:
        targets = ",".join(f"{n}={v!r}" for n, v in zip(spec.output_names, unsolved.y) if np.isfinite(v))
        raise SpecError(f"{spec_path}: products.{unsolved.name}: given by its output targets only; find its steady "
                        f"state first: orchestrator steady-states {spec_path} --at {unsolved.name}:{targets} --write "
                        f"(after removing the entry)")
    return spec
