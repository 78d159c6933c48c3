"""PWA identification (paper problems 1, 7, A5; the adaptive, structure-probing fit) and the
piecewise-affine model the loops run on."""

from .adaptive import AdaptiveSettings, fit_cells, identify_adaptive
from .resting import model_steady_state
from .identification import IdentificationSettings, identify, sample_function, validation_metrics
from .model import DiscretePWA, PWAModel, check_model_dict
from .output_map import OutputMap
from .stability import PieceStability, stability_report
from .structure import Structure, probe_structure, sobol_points

__all__ = [
    "AdaptiveSettings",
    "identify_adaptive",
    "fit_cells",
    "model_steady_state",
    "IdentificationSettings",
    "identify",
    "sample_function",
    "validation_metrics",
    "DiscretePWA",
    "PWAModel",
    "check_model_dict",
    "OutputMap",
    "PieceStability",
    "stability_report",
    "Structure",
    "probe_structure",
    "sobol_points",
]
