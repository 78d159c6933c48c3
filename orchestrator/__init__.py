"""The orchestrator: scenarios, the co-simulation master and the command-line interface.

Importing it first limits OpenBLAS, OpenMP and MKL to one thread per process (where the variable
is not set already; numpy reads it when it loads), as ``solvers.parallel`` does for its pools:
the matrices here are small (a PWA piece, a condensed QP), and on shared cores the libraries'
busy-waiting threads slow them down (docs/architecture.md, "Native threads").
"""

import os as _os

from solvers.parallel import THREAD_VARIABLES as _THREAD_VARIABLES

for _name in _THREAD_VARIABLES:
    _os.environ.setdefault(_name, "1")

from .errors import UserError  # noqa: E402
from .config.scenario import Scenario, load_scenario, resolve_scenario  # noqa: E402

__all__ = ["UserError", "Scenario", "load_scenario", "resolve_scenario"]
