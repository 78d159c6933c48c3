"""Blocks that Ctrl-C, SIGTERM or SIGHUP cannot cut in two (a recording's batch, a step log's send)."""

from __future__ import annotations

import contextlib
import signal
import threading

__all__ = ["DEFERRED_SIGNALS", "signals_deferred"]

#: The signals a block defers: every one the command line turns into a clean stop (Ctrl-C, SIGTERM, the terminal
#: closed), those this platform has.
DEFERRED_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


@contextlib.contextmanager
def signals_deferred():
    """A block that Ctrl-C, SIGTERM or SIGHUP cannot cut in two: the signals are recorded while it runs and
    delivered to their handlers after it (in the main thread; elsewhere Python runs no handler, so
    there is nothing to defer). Blocks nest."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending = []
    previous = {}
    for number in DEFERRED_SIGNALS:
        handler = signal.getsignal(number)
        if callable(handler) or handler in (signal.SIG_DFL, signal.SIG_IGN):
            previous[number] = signal.signal(number, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
        for number in pending:
            signal.raise_signal(number)
