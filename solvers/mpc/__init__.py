"""Inner loop: fast MPC on the local PWA piece (PIQP), and its comparators."""

from .explicit import ExplicitLaw, ExplicitMPC
from .fast import ControlInfo, FastMPC, MPCSettings

__all__ = ["ControlInfo", "ExplicitLaw", "ExplicitMPC", "FastMPC", "MPCSettings"]
