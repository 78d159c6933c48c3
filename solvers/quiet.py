"""Silencing native solver output that no option reaches (banners, per-node logs)."""

from __future__ import annotations

import contextlib
import os
import sys

__all__ = ["native_stdout_silenced"]


@contextlib.contextmanager
def native_stdout_silenced(enabled: bool = True):
    """Send the process's C-level stdout (file descriptor 1) to /dev/null inside the block."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as sink:
            os.dup2(sink.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
