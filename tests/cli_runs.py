"""The orchestrator's command line run as a user runs it: a subprocess, its output captured."""

import subprocess
import sys


def orchestrator_cli(*args, cwd=None, timeout: float = 600) -> subprocess.CompletedProcess:
    """``python -m orchestrator ARGS`` in `cwd`."""
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)
