"""Claims on the explicit laws a law cache is missing, shared by every process using the cache: each law is solved
once, by the process that claims it, while the others wait for its file."""

from __future__ import annotations

from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: every law is solved where it is needed
    fcntl = None

__all__ = ["LawClaims"]


class LawClaims:
    """Claims on laws to solve, shared by every process using one law cache: each law is solved once.

    A claim is an exclusive ``fcntl`` lock on the law's ``.lock`` file beside its cache file, held
    until the law is saved (or the process ends: the system releases its locks).  Laws
    without a cache file, or without ``fcntl`` (not POSIX), are always this process's.

    Parameters
    ----------
    files : dict
        Piece -> its law's cache file.
    """

    def __init__(self, files: dict[int, Path]):
        self.files = files
        self._held: list = []

    def __enter__(self) -> "LawClaims":
        return self

    def __exit__(self, *exc) -> None:
        for handle in self._held:
            handle.close()  # closing releases the lock
        self._held.clear()

    def _lock(self, piece: int, blocking: bool) -> bool:
        path = self.files[piece]
        path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(path.with_name(f".{path.name}.lock"), "a")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            handle.close()
            return False
        self._held.append(handle)
        return True

    def split(self, pieces) -> tuple[list[int], list[int]]:
        """(claimed here, being solved by another process) of `pieces`."""
        mine, theirs = [], []
        for piece in pieces:
            claimed = fcntl is None or piece not in self.files or self._lock(piece, blocking=False)
            (mine if claimed else theirs).append(piece)
        return mine, theirs

    def wait(self, piece: int) -> None:
        """Until the process solving `piece`'s law has released it; the claim is then this process's."""
        self._lock(piece, blocking=True)
