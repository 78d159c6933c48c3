"""Fetch the solver sources the compiled step is built from (run by CMake at configure time).

PIQP's C++ headers and DAQP's C sources come from the source distributions of exactly the piqp
and daqp versions that ``pyproject.toml`` pins (so that the compiled step and the Python
packages run the same solver versions), downloaded with pip by package name (``--no-binary``
for that package only, so its build requirements come as wheels: seconds, not minutes) and
unpacked once into the build folder.  Writes ``sources.cmake`` there with ``PIQP_INCLUDE_DIR``
and ``DAQP_SOURCE_DIR``.  Standard library only: it runs in the isolated build environment.

Usage: ``python fetch_sources.py PYPROJECT OUT_DIR``; a failure is one line on stderr, exit 1.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tarfile
import tempfile
import tomllib
from pathlib import Path

#: package -> (folder of the sdist to keep, a file that folder must hold, the CMake variable)
SOURCES = {"piqp": ("include", "piqp/piqp.hpp", "PIQP_INCLUDE_DIR"),
           "daqp": ("csrc", "include/api.h", "DAQP_SOURCE_DIR")}


class FetchError(Exception):
    """A source that cannot be had; the message says which and why."""


def pinned_versions(pyproject: Path) -> dict[str, str]:
    """The exact versions ``pyproject.toml`` pins for every package in :data:`SOURCES`."""
    dependencies = tomllib.loads(pyproject.read_text())["project"]["dependencies"]
    versions = {}
    for requirement in dependencies:
        match = re.fullmatch(r"\s*([A-Za-z0-9_.-]+)\s*==\s*([0-9][A-Za-z0-9.]*)\s*", requirement)
        if match and match[1].lower() in SOURCES:
            versions[match[1].lower()] = match[2]
    missing = sorted(set(SOURCES) - set(versions))
    if missing:
        raise FetchError(f"{pyproject}: project.dependencies: expected an exact pin (name==version) of {missing[0]}")
    return versions


def unpack_folder(archive: Path, folder: str, marker: str, target: Path) -> Path:
    """`folder` of the sdist `archive` moved to `target` (which must then hold `marker`)."""
    with tempfile.TemporaryDirectory(dir=target.parent) as scratch, tarfile.open(archive) as tar:
        members = [m for m in tar.getmembers() if f"/{folder}/" in m.name and m.isfile()]
        tar.extractall(scratch, members=members, filter="data")
        tops = list(Path(scratch).iterdir())
        if len(tops) != 1 or not (tops[0] / folder / marker).is_file():
            raise FetchError(f"{archive.name}: the source archive has no {folder}/{marker}")
        os.replace(tops[0] / folder, target)
    return target


def fetch(name: str, version: str, out_dir: Path) -> Path:
    """The folder of package `name` `version`'s sdist that the build needs (downloaded once)."""
    folder, marker, _ = SOURCES[name]
    target = out_dir / f"{name}-{version}" / folder
    if (target / marker).is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir) as scratch:
        done = subprocess.run([sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--no-binary", name,
                               f"{name}=={version}", "-d", scratch], capture_output=True, text=True)
        archives = sorted(Path(scratch).glob(f"{name}-*.tar.gz"))
        if done.returncode != 0 or not archives:
            lines = [line for line in (done.stderr + done.stdout).splitlines() if line.strip()]
            raise FetchError(f"pip download of the {name} {version} sources failed: "
                             f"{(lines or ['no source archive'])[-1].strip()}")
        return unpack_folder(archives[0], folder, marker, target)


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: fetch_sources.py PYPROJECT OUT_DIR", file=sys.stderr)
        return 2
    pyproject, out_dir = Path(argv[0]), Path(argv[1])
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        lines = [f'set({SOURCES[name][2]} "{fetch(name, version, out_dir).as_posix()}")'
                 for name, version in pinned_versions(pyproject).items()]
    except (FetchError, OSError, KeyError, tomllib.TOMLDecodeError) as error:
        print(f"fetch_sources: {error}", file=sys.stderr)
        return 1
    (out_dir / "sources.cmake").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
