"""Errors of the orchestrator layer (user errors: one-line message, non-zero exit, no traceback)."""

__all__ = ["UserError", "one_line"]


class UserError(Exception):
    """Bad command-line arguments or scenario contents."""


def one_line(error: BaseException, kind: str | None = None) -> str:
    """An error's message on one line (an FMU's or solver's message may hold newlines), `kind` before it."""
    text = " ".join(str(error).split()) or type(error).__name__
    return f"{kind}: {text}" if kind else text
