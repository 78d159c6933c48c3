"""PWA identification (paper problems 1, 7, A5) and the piecewise-affine model the loops run on."""

from .identification import IdentificationSettings, identify, sample_function, validation_metrics
from .model import DiscretePWA, PWAModel
from .stability import PieceStability, stability_report

__all__ = [
    "IdentificationSettings",
    "identify",
    "sample_function",
    "validation_metrics",
    "DiscretePWA",
    "PWAModel",
    "PieceStability",
    "stability_report",
]
