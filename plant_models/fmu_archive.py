"""Opening an FMU archive safely: check every entry before extracting, then read its description.

An FMU is native code, so nothing is extracted until the whole archive has been checked:
entries that are absolute, carry a drive letter or backslashes, or climb out of the
extraction folder with ``..`` are refused by name.
"""

from __future__ import annotations

import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from .errors import FmuError

__all__ = ["OpenedFmu", "open_fmu", "check_archive"]


@dataclass
class OpenedFmu:
    """An extracted FMU: its folder, model description and the interface to use."""

    path: Path
    """The ``.fmu`` file."""
    unzipdir: Path
    """Folder it was extracted to (owned by the caller's `tempdir`)."""
    model_description: object
    """FMPy's ``ModelDescription``."""
    fmi_version: str
    """``"2.0"`` or ``"3.0"``."""
    tempdir: tempfile.TemporaryDirectory
    """Keeps the extraction folder alive; call ``cleanup()`` when done."""

    @property
    def has_co_simulation(self) -> bool:
        return self.model_description.coSimulation is not None

    @property
    def has_model_exchange(self) -> bool:
        return self.model_description.modelExchange is not None


def check_archive(path: Path) -> list[str]:
    """Check that `path` is a ZIP archive whose entries all stay inside the extraction folder.

    Returns
    -------
    list of str
        The entry names.

    Raises
    ------
    FmuError
        Not a file, not a ZIP archive, or an unsafe entry (named in the message).
    """
    if not path.exists():
        raise FmuError(f"{path}: FMU file not found")
    if not path.is_file():
        raise FmuError(f"{path}: is not a file (expected an .fmu archive)")
    if not zipfile.is_zipfile(path):
        raise FmuError(f"{path}: not an FMU (not a ZIP archive)")
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
    for name in names:
        if not _safe_entry(name):
            raise FmuError(f"{path}: archive entry '{name}' would be extracted outside the FMU folder; refused")
    if "modelDescription.xml" not in names:
        raise FmuError(f"{path}: not an FMU (no modelDescription.xml at the top of the archive)")
    return names


def _safe_entry(name: str) -> bool:
    if "\\" in name or ":" in name or name.startswith("/"):
        return False
    return ".." not in PurePosixPath(name).parts


def open_fmu(path: str | Path) -> OpenedFmu:
    """Check, extract and describe an FMU, and make sure it has a binary for this platform.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.

    Returns
    -------
    OpenedFmu

    Raises
    ------
    FmuError
        If the archive is unsafe or not an FMU, its description cannot be read, its FMI
        version is not 2.0 or 3.0, or it has no binary for this platform.
    """
    import fmpy
    from fmpy import read_model_description

    path = Path(path)
    check_archive(path)
    tempdir = tempfile.TemporaryDirectory(prefix="fmu-")
    unzipdir = Path(tempdir.name)
    with zipfile.ZipFile(path) as archive:
        archive.extractall(unzipdir)
    try:
        description = read_model_description(str(unzipdir), validate=False)
    except Exception as error:  # FMPy raises bare Exceptions for malformed descriptions
        tempdir.cleanup()
        raise FmuError(f"{path}: cannot read modelDescription.xml: {error}") from None
    version = description.fmiVersion
    if version not in ("2.0", "3.0"):
        tempdir.cleanup()
        raise FmuError(f"{path}: FMI version {version} is not supported (expected 2.0 or 3.0)")
    interface = description.coSimulation or description.modelExchange
    if interface is None:
        tempdir.cleanup()
        raise FmuError(f"{path}: declares neither Co-Simulation nor Model Exchange")
    platform = fmpy.platform if version == "2.0" else fmpy.platform_tuple
    binary = unzipdir / "binaries" / platform / (interface.modelIdentifier + fmpy.sharedLibraryExtension)
    if not binary.is_file():
        present = sorted(p.name for p in (unzipdir / "binaries").glob("*")) if (unzipdir / "binaries").is_dir() else []
        tempdir.cleanup()
        raise FmuError(
            f"{path}: no binary for this platform ({platform}); binaries present: {', '.join(present) or 'none'}"
        )
    return OpenedFmu(path=path, unzipdir=unzipdir, model_description=description, fmi_version=version, tempdir=tempdir)
