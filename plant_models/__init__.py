"""Plants as FMUs: the project's CSTRs built from C, plant specs, and `FmuPlant` for any FMI 2.0 FMU."""

from .errors import ExportError, FmuError, PlantModelError, PlantStepError, SpecError
from .export import build_fmu, default_build_dir, ensure_fmu, export_all, work_dir
from .fmu_plant import LINK_FAILURES, FmuPlant, PlantLink, PlantState
from .spec import PlantSpec, Product, SpecTable, builtin_plants, builtin_spec, load_spec, read_spec_toml

__all__ = [
    "SpecTable",
    "read_spec_toml",
    "ExportError",
    "FmuError",
    "PlantModelError",
    "PlantStepError",
    "SpecError",
    "build_fmu",
    "default_build_dir",
    "ensure_fmu",
    "export_all",
    "work_dir",
    "FmuPlant",
    "PlantState",
    "PlantLink",
    "LINK_FAILURES",
    "PlantSpec",
    "Product",
    "builtin_plants",
    "builtin_spec",
    "load_spec",
    "open_plant",
]


def open_plant(spec: PlantSpec, **kwargs) -> FmuPlant:
    """An `FmuPlant` for `spec`: built-in plants are built when missing or stale."""
    fmu = ensure_fmu(spec.fmu) if spec.is_builtin() else spec.fmu_file()
    return FmuPlant(fmu, spec, **kwargs)
