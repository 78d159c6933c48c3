"""The install-time source fetch of the compiled MPC step (solvers/mpc/cpp/fetch_sources.py): the pins, the archives."""

import importlib.util
import tarfile
from pathlib import Path

import pytest

from solvers.mpc import native


def _fetch_sources():
    path = Path(native.__file__).with_name("cpp") / "fetch_sources.py"
    spec = importlib.util.spec_from_file_location("fetch_sources", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.hostile
def test_the_build_s_source_fetch_names_what_is_wrong(tmp_path):
    """fetch_sources.py (run by CMake at install time): the pins read from pyproject.toml, archives checked."""
    fetch = _fetch_sources()
    root = Path(native.__file__).resolve().parents[2]
    versions = fetch.pinned_versions(root / "pyproject.toml")
    from importlib import metadata

    assert versions == {name: metadata.version(name) for name in ("piqp", "daqp")}  # what is installed is what is built
    loose = tmp_path / "pyproject.toml"
    loose.write_text('[project]\ndependencies = ["piqp>=0.7", "daqp==0.11.0"]\n')
    with pytest.raises(fetch.FetchError, match="expected an exact pin .* of piqp"):
        fetch.pinned_versions(loose)
    archive = tmp_path / "daqp-0.11.0.tar.gz"
    (tmp_path / "daqp-0.11.0" / "csrc" / "src").mkdir(parents=True)
    (tmp_path / "daqp-0.11.0" / "csrc" / "src" / "daqp.c").write_text("")
    with tarfile.open(archive, "w:gz") as tar:
        tar.add(tmp_path / "daqp-0.11.0", arcname="daqp-0.11.0")
    (tmp_path / "out").mkdir()
    with pytest.raises(fetch.FetchError, match="has no csrc/include/api.h"):
        fetch.unpack_folder(archive, "csrc", "include/api.h", tmp_path / "out" / "csrc")
    assert fetch.main([]) == 2 and fetch.main([str(loose), str(tmp_path / "out")]) == 1
    assert not (tmp_path / "out" / "sources.cmake").exists()


