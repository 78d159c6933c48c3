"""Errors of the solver layer: bad arguments (one line naming the argument) and solver failures (with status)."""

__all__ = ["SolverInputError", "SolverFailure"]


class SolverInputError(ValueError):
    """An argument passed to a solver is malformed; the message names it."""


class SolverFailure(RuntimeError):
    """A numerical solver did not succeed; the message carries its status."""

    def __init__(self, message: str, status: str = ""):
        super().__init__(message)
        self.status = status
