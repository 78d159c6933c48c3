"""Scenarios: a TOML file naming the plant and the run's settings, checked when loaded.

A scenario argument is a path to a TOML file or the name of one in ``scenarios/``
(``siso_paper``, the default, and ``mimo_paper``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from plant_models import PlantSpec, SpecError, builtin_plants, builtin_spec, load_spec
from plant_models.tomlcheck import TomlTable, read_toml

from .errors import UserError

__all__ = ["Scenario", "ControlSettings", "SimulationSettings", "IdentificationConfig", "CampaignStep", "Disturbance", "load_scenario", "resolve_scenario",
           "SCENARIOS_DIR", "DEFAULT_SCENARIO"]

SCENARIOS_DIR = Path(__file__).resolve().parent.parent / "scenarios"
DEFAULT_SCENARIO = "siso_paper"


@dataclass(frozen=True)
class ControlSettings:
    """Settings of the control loop."""

    sample_time: float = 0.02
    """Control (and co-simulation communication) step h, in the plant's time unit."""
    threshold: float = 0.08
    """Deviation above which the outer loop is told (paper: 0.08 mol/L): the largest
    |x_i - x_ref,i| / range_i, times the first state's range (so in the first state's unit)."""
    horizon: int = 20
    """Prediction horizon N of the inner loop."""


@dataclass(frozen=True)
class SimulationSettings:
    """Settings of open-loop simulation."""

    initial_product: str | None = None
    """Product whose steady state is the initial state (None: the FMU's start values)."""


@dataclass(frozen=True)
class IdentificationConfig:
    """How the plant's right-hand side is approximated (see :func:`solvers.pwa.identify`)."""

    cells: dict[str, int] = field(default_factory=dict)
    """Cells per partitioned variable (a state or input name); unnamed variables are not split."""
    partition: str = "rectangular"
    """``"rectangular"`` (the paper) or ``"simplicial"``."""
    continuity: str = "full"
    """``"full"`` or ``"reference"`` (continuity at the centre of the unpartitioned inputs)."""
    optimize_breakpoints: bool = True
    """Optimize the breakpoints (problem 7) or keep them uniform."""


@dataclass(frozen=True)
class CampaignStep:
    """One product of a tracked campaign: its steady state is the reference for `hours`."""

    product: str
    """Product name (from the plant spec)."""
    hours: float
    """How long it is the reference (transition plus production)."""


@dataclass(frozen=True)
class Disturbance:
    """A disturbance entering through an FMU input."""

    input: str
    """FMU input (a state-disturbance input, a feed, or any other input)."""
    time: float
    """When it starts (h)."""
    size: float
    """Pulse: the state change it causes (the input is held at size / h for one step);
    step: the change of the input's value from `time` on."""
    kind: str = "pulse"
    """``"pulse"`` or ``"step"``."""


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
    path = resolve_scenario(str(argument) if argument is not None else None)
    root = TomlTable(read_toml(path), f"{path}:")
    meta = root.table("scenario")
    name = meta.string("name", path.stem)
    description = meta.string("description", "")
    meta.finish()
    plant_table = root.table("plant", required=True)
    plant = _plant_spec(plant_table.string("spec", required=True), path, plant_table)
    plant_table.finish()
    control_table = root.table("control")
    control = ControlSettings(sample_time=control_table.number("sample_time", 0.02, positive=True),
                              threshold=control_table.number("threshold", 0.08, positive=True),
                              horizon=control_table.integer("horizon", 20, minimum=1))
    control_table.finish()
    simulation_table = root.table("simulation")
    initial = simulation_table.string("initial_product")
    if initial is not None:
        plant.product(initial)  # raises with the known products
    simulation = SimulationSettings(initial_product=initial)
    simulation_table.finish()
    identification = _identification(root.table("identification"), plant)
    campaign = tuple(_campaign_step(t, plant) for t in root.tables("campaign"))
    disturbances = tuple(_disturbance(t, plant) for t in root.tables("disturbances"))
    root.finish()
    return Scenario(name=name, plant=plant, control=control, simulation=simulation, identification=identification,
                    campaign=campaign, disturbances=disturbances, description=description, path=path.resolve())


def _campaign_step(table: TomlTable, plant: PlantSpec) -> CampaignStep:
    product = table.string("product", required=True)
    if product not in [p.name for p in plant.products]:
        raise SpecError(f"{table.where}.product: '{product}' is not a product of plant {plant.name} "
                        f"({', '.join(p.name for p in plant.products)})")
    step = CampaignStep(product=product, hours=table.number("hours", required=True, positive=True))
    table.finish()
    return step


def _disturbance(table: TomlTable, plant: PlantSpec) -> Disturbance:
    name = table.string("input", required=True)
    inputs = [d.name for d in plant.disturbances] + [f.name for f in plant.feeds] + plant.input_names
    if name not in inputs:
        raise SpecError(f"{table.where}.input: '{name}' is not an input of plant {plant.name} ({', '.join(inputs)})")
    kind = table.string("kind", "pulse")
    if kind not in ("pulse", "step"):
        raise SpecError(f"{table.where}.kind: expected 'pulse' or 'step', got '{kind}'")
    disturbance = Disturbance(input=name, time=table.number("time", required=True, nonnegative=True),
                              size=table.number("size", required=True), kind=kind)
    table.finish()
    return disturbance


def _identification(table: TomlTable, plant: PlantSpec) -> IdentificationConfig:
    cells_table = table.table("cells")
    names = plant.state_names + plant.input_names
    cells = {}
    for name in list(cells_table.data):
        if name not in names:
            raise SpecError(f"{cells_table.where}.{name}: not a state or input of plant {plant.name} "
                            f"({', '.join(names)})")
        cells[name] = cells_table.integer(name, required=True, minimum=1)
    if not cells:
        cells = {name: 10 for name in names}
    partition = table.string("partition", "rectangular")
    continuity = table.string("continuity", "full")
    for key, value, allowed in (("partition", partition, ("rectangular", "simplicial")),
                                ("continuity", continuity, ("full", "reference"))):
        if value not in allowed:
            raise SpecError(f"{table.where}.{key}: expected one of {', '.join(allowed)}, got '{value}'")
    config = IdentificationConfig(cells=cells, partition=partition, continuity=continuity,
                                  optimize_breakpoints=table.boolean("optimize_breakpoints", True))
    table.finish()
    return config


def _plant_spec(value: str, scenario_path: Path, table: TomlTable) -> PlantSpec:
    if value in builtin_plants():
        return builtin_spec(value)
    spec_path = Path(value)
    if not spec_path.is_absolute():
        spec_path = scenario_path.parent / spec_path
    if not spec_path.is_file():
        raise SpecError(f"{table.where}.spec: '{value}' is neither a built-in plant "
                        f"({', '.join(builtin_plants())}) nor a plant spec file")
    return load_spec(spec_path)
