"""Errors of the plant layer. Every message is one line naming the file, field or variable."""

__all__ = ["PlantModelError", "SpecError", "FmuError", "PlantStepError", "ExportError"]


class PlantModelError(Exception):
    """Base class of the errors a user can cause (bad files, names or values)."""


class SpecError(PlantModelError):
    """A plant spec or scenario file is malformed."""


class FmuError(PlantModelError):
    """An FMU cannot be used: not an FMU, unsafe archive, no binary, or a variable that does not fit its role."""


class PlantStepError(PlantModelError):
    """An FMU call failed while the plant was being stepped or evaluated."""


class ExportError(PlantModelError):
    """Building or validating an FMU from its C sources failed."""
