"""Opening an FMU archive safely: check every entry before extracting, then read its description.

An FMU is native code, so nothing is extracted until the whole archive has been checked:
entries that are absolute, carry a drive letter or backslashes, or climb out of the
extraction folder with ``..``, or appear twice are refused by name; so are archives with more than
`MAX_ENTRIES` entries, more than `MAX_EXTRACTED_BYTES` in all, or an entry that expands more
than `MAX_RATIO` times (a ZIP bomb). Extraction goes entry by entry, so that a corrupt entry
(bad CRC, broken compressed data) is named. The model identifier, which names the shared
library to load, must be a plain file name, so that the library loaded is the archive's own.
"""

from __future__ import annotations

import re
import tempfile
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from .errors import FmuError

__all__ = ["OpenedFmu", "open_fmu", "acquire_fmu", "release_fmu", "embedded_python_loaded", "check_archive",
           "MAX_ENTRIES",
           "MAX_EXTRACTED_BYTES", "MAX_RATIO"]

#: Most entries an FMU archive may have (the paper's FMUs have 20).
MAX_ENTRIES = 10_000
#: Most bytes an FMU may expand to (the paper's FMUs: about 0.1 MB).
MAX_EXTRACTED_BYTES = 512 * 2**20
#: Largest expansion of one entry over 1 MiB (text and binaries compress 3-20 times).
MAX_RATIO = 200

#: What reading a damaged archive raises: broken structure or compressed data, an unknown method or
#: version, a name that is not UTF-8 (ValueError), entries that clash (a file and a folder: OSError).
_ARCHIVE_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError, OSError, ValueError)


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
    try:
        with zipfile.ZipFile(path) as archive:
            entries = archive.infolist()
    except _ARCHIVE_ERRORS as error:
        raise FmuError(f"{path}: not a readable FMU archive ({error})") from None
    names = [entry.filename for entry in entries]
    seen = set()
    for name in names:
        if not _safe_entry(name):
            raise FmuError(f"{path}: archive entry {name!r} would be extracted outside the FMU folder; refused")
        if name in seen:  # tools disagree on which copy counts
            raise FmuError(f"{path}: archive entry {name!r} appears more than once; refused")
        seen.add(name)
    _check_sizes(path, entries)
    if "modelDescription.xml" not in names:
        raise FmuError(f"{path}: not an FMU (no modelDescription.xml at the top of the archive)")
    return names


def _check_sizes(path: Path, entries: list) -> None:
    """Refuse archives that would take too many files, bytes or a bomb's expansion to extract."""
    if len(entries) > MAX_ENTRIES:
        raise FmuError(f"{path}: {len(entries)} archive entries, above the limit {MAX_ENTRIES}; refused")
    total = sum(entry.file_size for entry in entries)
    if total > MAX_EXTRACTED_BYTES:
        raise FmuError(f"{path}: expands to {total / 2**20:.0f} MiB, above the limit "
                       f"{MAX_EXTRACTED_BYTES / 2**20:.0f} MiB; refused")
    for entry in entries:
        ratio = entry.file_size / max(entry.compress_size, 1)
        if entry.file_size > 2**20 and ratio > MAX_RATIO:
            raise FmuError(f"{path}: archive entry {entry.filename!r} expands {ratio:.0f} times, above the limit "
                           f"{MAX_RATIO} (a ZIP bomb?); refused")


def _extract(path: Path, unzipdir: Path) -> None:
    """Extract entry by entry, naming the entry that is corrupt."""
    with zipfile.ZipFile(path) as archive:
        for entry in archive.infolist():
            try:
                archive.extract(entry, unzipdir)
            except _ARCHIVE_ERRORS as error:
                reason = error.strerror if isinstance(error, OSError) and error.strerror else error
                raise FmuError(f"{path}: archive entry {entry.filename!r} cannot be extracted ({reason})") from None


#: A model identifier names a shared library: a C identifier, as FMI requires.
_MODEL_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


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
    path = Path(path)
    check_archive(path)
    tempdir = tempfile.TemporaryDirectory(prefix="fmu-")
    unzipdir = Path(tempdir.name)
    try:
        _extract(path, unzipdir)
        description = _read_description(path, unzipdir)
        _check_description(path, unzipdir, description)
    except FmuError:
        tempdir.cleanup()
        raise
    if (description.generationTool or "").lower().startswith("pythonfmu"):
        _EMBEDDED_PYTHON.append(path)
    return OpenedFmu(path=path, unzipdir=unzipdir, model_description=description, fmi_version=description.fmiVersion,
                     tempdir=tempdir)


def _check_description(path: Path, unzipdir: Path, description) -> None:
    """A supported FMI version, an interface, C-identifier model identifiers and a binary for this platform."""
    import fmpy

    version = description.fmiVersion
    if version not in ("2.0", "3.0"):
        raise FmuError(f"{path}: FMI version {version} is not supported (expected 2.0 or 3.0)")
    interface = description.coSimulation or description.modelExchange
    if interface is None:
        raise FmuError(f"{path}: declares neither Co-Simulation nor Model Exchange")
    for declared in (description.coSimulation, description.modelExchange):
        if declared is not None and not _MODEL_IDENTIFIER.fullmatch(declared.modelIdentifier or ""):
            raise FmuError(f"{path}: modelIdentifier {declared.modelIdentifier!r} is not a C identifier "
                           "(it names the library to load, which must be the archive's own); refused")
    platform = fmpy.platform if version == "2.0" else fmpy.platform_tuple
    binary = unzipdir / "binaries" / platform / (interface.modelIdentifier + fmpy.sharedLibraryExtension)
    if not binary.is_file():
        present = sorted(p.name for p in (unzipdir / "binaries").glob("*")) if (unzipdir / "binaries").is_dir() else []
        raise FmuError(
            f"{path}: no binary for this platform ({platform}); binaries present: {', '.join(present) or 'none'}"
        )


def _read_description(path: Path, unzipdir: Path):
    from fmpy import read_model_description

    try:
        return read_model_description(str(unzipdir), validate=False)
    except Exception as error:  # FMPy raises bare Exceptions (and lxml's) for malformed descriptions
        raise FmuError(f"{path}: cannot read modelDescription.xml: {' '.join(str(error).split())}") from None


#: FMUs opened in this process that embed a Python interpreter (written with pythonfmu or pythonfmu3).
_EMBEDDED_PYTHON: list[Path] = []


def embedded_python_loaded() -> bool:
    """Whether this process opened an FMU that runs Python inside it (pythonfmu, pythonfmu3).

    Such FMUs' native runtimes free Python objects after the interpreter has shut down, which
    corrupts the heap at exit now and then; a command line that loaded one ends with
    ``os._exit`` once everything is written (see :func:`orchestrator.app.cli.main`).
    """
    return bool(_EMBEDDED_PYTHON)


#: Extractions shared in this process: (resolved path, mtime, size) -> [OpenedFmu, users].
_SHARED: dict[tuple, list] = {}


def acquire_fmu(path: str | Path) -> OpenedFmu:
    """:func:`open_fmu`, shared by every user of one unchanged file in this process.

    Instances of one FMU then load its library once: FMUs that embed an interpreter (those
    written with pythonfmu, for instance) corrupt memory when two copies of their library from
    two extraction folders live in one process. Give it back with :func:`release_fmu`.
    """
    path = Path(path)
    try:
        status = path.stat()
    except OSError:
        return open_fmu(path)  # raises the error that names the problem
    key = (str(path.resolve()), status.st_mtime_ns, status.st_size)
    entry = _SHARED.get(key)
    if entry is None or not entry[0].unzipdir.is_dir():
        entry = _SHARED[key] = [open_fmu(path), 0]
    entry[1] += 1
    return entry[0]


def release_fmu(opened: OpenedFmu) -> None:
    """Give back an FMU from :func:`acquire_fmu`; its folder is deleted with its last user."""
    for key, entry in list(_SHARED.items()):
        if entry[0] is opened:
            entry[1] -= 1
            if entry[1] > 0:
                return
            del _SHARED[key]
            break
    opened.tempdir.cleanup()
