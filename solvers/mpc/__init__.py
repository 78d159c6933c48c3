"""Inner loop: fast MPC on the local PWA piece (PIQP), and its comparators."""

from .fast import ControlInfo, FastMPC, MPCSettings

__all__ = ["ControlInfo", "FastMPC", "MPCSettings"]
