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

__all__ = ["Scenario", "ControlSettings", "SimulationSettings", "IdentificationConfig", "load_scenario", "resolve_scenario",
           "SCENARIOS_DIR", "DEFAULT_SCENARIO"]

SCENARIOS_DIR = Path(__file__).resolve().parent.parent / "scenarios"
DEFAULT_SCENARIO = "siso_paper"


@dataclass(frozen=True)
class ControlSettings:
    """Settings of the control loop."""

    sample_time: float = 0.02
    """Control (and co-simulation communication) step h, in the plant's time unit."""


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
    control = ControlSettings(sample_time=control_table.number("sample_time", 0.02, positive=True))
    control_table.finish()
    simulation_table = root.table("simulation")
    initial = simulation_table.string("initial_product")
    if initial is not None:
        plant.product(initial)  # raises with the known products
    simulation = SimulationSettings(initial_product=initial)
    simulation_table.finish()
    identification = _identification(root.table("identification"), plant)
    root.finish()
    return Scenario(name=name, plant=plant, control=control, simulation=simulation, identification=identification,
                    description=description, path=path.resolve())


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
