"""Writing result files: atomically, with one-line errors for unusable paths."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import UserError

__all__ = ["check_writable", "write_atomically", "default_file_mode", "jsonable", "confined"]


def default_file_mode() -> int:
    """The mode an ordinary new file gets under the current umask (mkstemp's files are 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def check_writable(path: str | Path) -> Path:
    """Check, without creating anything, that `path` can be written as a file.

    Raises
    ------
    UserError
        If `path` is a directory, or its folder is missing or not writable.
    """
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{path}: is a directory, expected a file path")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise UserError(f"{path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise UserError(f"{path}: folder {folder} is not writable")
    try:  # proven by writing: os.access says yes to root on a read-only or special filesystem
        handle, probe = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".probe")
        os.close(handle)
        os.unlink(probe)
    except OSError as error:
        raise UserError(f"{path}: folder {folder} is not writable ({error.strerror})") from None
    return path


def confined(folder: str | Path, name: str, suffix: str = "") -> Path:
    """`folder`/NAME`suffix` for a name read from a file's contents, kept inside `folder`.

    Every character other than letters, digits, ``_``, ``-`` and ``.`` becomes ``_`` and
    leading dots are dropped, so that no name can climb out (``..``, ``/``) or hide the file.
    """
    import re

    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", name).lstrip(".") or "unnamed"
    return Path(folder) / f"{safe}{suffix}"


def write_atomically(path: str | Path, write, *, binary: bool = False) -> None:
    """Call ``write(handle)`` on a temporary file beside `path` (text, or bytes with `binary`), then
    rename it into place.

    Raises
    ------
    UserError
        If the folder is missing or not writable, or `path` is a directory.
    """
    path = check_writable(path)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".partial")
    try:
        with (os.fdopen(handle, "wb") if binary else os.fdopen(handle, "w", newline="")) as stream:
            write(stream)
        os.chmod(temporary, default_file_mode())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def jsonable(value):
    """NumPy scalars and arrays to plain JSON types, typed results by their ``to_dict()``; non-finite floats to null."""
    import math

    import numpy as np

    if hasattr(value, "to_dict"):
        return jsonable(value.to_dict())
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
