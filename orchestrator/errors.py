"""Errors of the orchestrator layer (user errors: one-line message, non-zero exit, no traceback)."""

__all__ = ["UserError"]


class UserError(Exception):
    """Bad command-line arguments or scenario contents."""
