"""Inner loop: fast MPC on the local PWA piece (DAQP or PIQP in a compiled step), and its comparators."""

from .explicit import ExplicitLaw, ExplicitMPC
from .fast import ControlInfo, FastMPC, MPCSettings, StepQP

__all__ = ["ControlInfo", "ExplicitLaw", "ExplicitMPC", "FastMPC", "MPCSettings", "StepQP"]
