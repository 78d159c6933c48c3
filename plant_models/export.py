"""Build the project's plants into FMI 2.0 FMUs from their C sources with FMPy's CMake build.

Each plant folder holds ``model.c`` (the physics) and ``modelDescription.xml``; the shared
FMI glue lives in ``fmi_glue/``.  A build stages a source FMU (model description plus
``sources/``), compiles it with :func:`fmpy.build.build_platform_binary`, zips it, runs
FMPy's validator, and only then moves the ``.fmu`` into place (atomically).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

from .errors import ExportError
from .spec import PLANTS_DIR, builtin_plants

__all__ = ["work_dir", "default_build_dir", "plant_sources", "build_fmu", "ensure_fmu", "export_all"]

GLUE_DIR = PLANTS_DIR / "fmi_glue"


def work_dir() -> Path:
    """Where the project keeps what it builds and caches: ``build/`` of the checkout it runs from, or,
    installed from a wheel (no ``pyproject.toml`` beside the packages), ``$XDG_CACHE_HOME/cstr-orchestrator``
    (``~/.cache/cstr-orchestrator``): never inside site-packages."""
    checkout = PLANTS_DIR.parent
    if (checkout / "pyproject.toml").is_file():
        return checkout / "build"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "cstr-orchestrator"


def default_build_dir() -> Path:
    """Where built FMUs go: ``$ORCHESTRATOR_BUILD_DIR`` or ``fmus`` in :func:`work_dir`."""
    env = os.environ.get("ORCHESTRATOR_BUILD_DIR")
    return Path(env) if env else work_dir() / "fmus"


def plant_sources(plant: str) -> list[Path]:
    """Every file an FMU of `plant` is built from (its folder and the shared glue)."""
    folder = PLANTS_DIR / plant
    return [folder / "model.c", folder / "modelDescription.xml", GLUE_DIR / "glue.c", GLUE_DIR / "model.h"]


INTERFACES = {"both": "", "me": "_me", "cs": "_cs"}


def _fmu_name(plant: str, interfaces: str) -> str:
    if interfaces not in INTERFACES:
        raise ExportError(f"interfaces: expected one of {', '.join(INTERFACES)}, got {interfaces!r}")
    return f"{plant}{INTERFACES[interfaces]}.fmu"


def ensure_fmu(plant: str, out_dir: str | Path | None = None, *, interfaces: str = "both") -> Path:
    """Return the FMU of a built-in plant, building it when missing or older than its sources."""
    out_dir = Path(out_dir) if out_dir is not None else default_build_dir()
    fmu = out_dir / _fmu_name(plant, interfaces)
    if plant not in builtin_plants():
        raise ExportError(f"unknown plant '{plant}' (built-in plants: {', '.join(builtin_plants())})")
    newest_source = max(p.stat().st_mtime for p in plant_sources(plant))
    if fmu.is_file() and fmu.stat().st_mtime >= newest_source:
        return fmu
    return build_fmu(plant, out_dir, interfaces=interfaces)


def export_all(out_dir: str | Path | None = None) -> list[Path]:
    """Build (always) every built-in plant; returns the FMU paths."""
    return [build_fmu(plant, out_dir) for plant in builtin_plants()]


def build_fmu(plant: str, out_dir: str | Path | None = None, *, interfaces: str = "both") -> Path:
    """Compile, zip and validate the FMU of a built-in plant.

    Parameters
    ----------
    plant : str
        Plant folder name, e.g. ``"siso_cstr"``.
    out_dir : path, optional
        Destination folder (default :func:`default_build_dir`).
    interfaces : {"both", "me", "cs"}
        Keep both interfaces (``<plant>.fmu``), or only Model Exchange (``<plant>_me.fmu``)
        or only Co-Simulation (``<plant>_cs.fmu``), to exercise FMUs of other tools.

    Returns
    -------
    Path
        The validated ``.fmu``.

    Raises
    ------
    ExportError
        If cmake is missing, the compilation fails, or FMPy's validator reports problems.
    """
    if plant not in builtin_plants():
        raise ExportError(f"unknown plant '{plant}' (built-in plants: {', '.join(builtin_plants())})")
    _check_tools()
    out_dir = Path(out_dir) if out_dir is not None else default_build_dir()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ExportError(f"{out_dir}: cannot create the output folder: {error.strerror}") from None
    target = out_dir / _fmu_name(plant, interfaces)
    with tempfile.TemporaryDirectory(prefix=f"{plant}-build-") as tmp:
        tmp = Path(tmp).resolve()
        unzipdir = _stage(plant, tmp / "fmu", interfaces)
        _compile(plant, unzipdir, tmp / "cmake")
        staged_fmu = tmp / target.name
        _zip(unzipdir, staged_fmu)
        _validate(plant, staged_fmu)
        handle, partial = tempfile.mkstemp(dir=out_dir, prefix=f".{target.name}.", suffix=".partial")
        os.close(handle)
        shutil.copyfile(staged_fmu, partial)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(partial, 0o666 & ~mask)  # an ordinary file's mode, as the JSON and recordings have (not 0600)
        os.replace(partial, target)
    return target


def _check_tools() -> None:
    venv_bin = str(Path(sys.executable).parent)
    if venv_bin not in os.environ.get("PATH", "").split(os.pathsep):
        os.environ["PATH"] = venv_bin + os.pathsep + os.environ.get("PATH", "")
    for tool in ("cmake", "cc"):
        if shutil.which(tool) is None:
            raise ExportError(f"'{tool}' not found on PATH: it is needed to build FMUs (run `make tools`)")


def _stage(plant: str, unzipdir: Path, interfaces: str) -> Path:
    sources = unzipdir / "sources"
    sources.mkdir(parents=True)
    model_c, description, glue_c, model_h = plant_sources(plant)
    for path in (model_c, glue_c, model_h):
        shutil.copyfile(path, sources / path.name)
    if interfaces == "both":
        shutil.copyfile(description, unzipdir / "modelDescription.xml")
        return unzipdir
    tree = ET.parse(description)
    root = tree.getroot()
    root.remove(root.find("CoSimulation" if interfaces == "me" else "ModelExchange"))
    tree.write(unzipdir / "modelDescription.xml", encoding="UTF-8", xml_declaration=True)
    return unzipdir


def _compile(plant: str, unzipdir: Path, build_dir: Path) -> None:
    from fmpy.build import build_platform_binary

    build_dir.mkdir()
    log_path = build_dir.parent / "build.log"
    try:
        with _redirect_output(log_path):
            build_platform_binary(unzipdir, build_dir=build_dir)
    except subprocess.CalledProcessError:
        tail = log_path.read_text(errors="replace").strip().splitlines()[-12:]
        detail = " | ".join(line.strip() for line in tail if line.strip())
        raise ExportError(f"{plant}: compiling the FMU failed: {detail}") from None


def _zip(unzipdir: Path, fmu: Path) -> None:
    from fmpy.util import create_zip_archive

    create_zip_archive(fmu, unzipdir)


def _validate(plant: str, fmu: Path) -> None:
    from fmpy.validation import validate_fmu

    problems = validate_fmu(str(fmu))
    if problems:
        raise ExportError(f"{plant}: FMPy's validator found {len(problems)} problem(s): " + "; ".join(problems))


@contextlib.contextmanager
def _redirect_output(log_path: Path):
    """Send this process's stdout/stderr (file descriptors, so child processes too) to a log file."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(log_path, "wb") as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
