"""Exporting the plants: FMPy's CMake build, validation, staleness, and the model description."""

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

from plant_models import builtin_plants, ensure_fmu
from plant_models.export import build_fmu, plant_sources
from plant_models.fmu_archive import open_fmu


def test_export_command_builds_and_validates_every_plant(tmp_path):
    result = subprocess.run([sys.executable, "-m", "orchestrator", "export", "--out", tmp_path],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    paths = [Path(line) for line in result.stdout.split()]
    assert sorted(p.name for p in paths) == ["mimo_cstr.fmu", "siso_cstr.fmu"]
    for path in paths:
        check = subprocess.run([sys.executable, "-m", "fmpy", "validate", path], capture_output=True, text=True)
        assert check.returncode == 0 and "No problems found" in check.stdout, check.stdout
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
        assert "sources/model.c" in names and "sources/glue.c" in names  # a source FMU too
    assert not list(tmp_path.glob("*.partial"))


@pytest.mark.parametrize("plant", ["siso_cstr", "mimo_cstr"])
def test_interfaces_and_capabilities(plant):
    description = read_model_description(str(ensure_fmu(plant)))
    assert description.fmiVersion == "2.0"
    for interface in (description.coSimulation, description.modelExchange):
        assert interface.canGetAndSetFMUstate and interface.canSerializeFMUstate
    states = [d.variable.derivative.name for d in description.derivatives]
    outputs = [o.variable.name for o in description.outputs]
    assert states == outputs  # each state is also an output
    parameters = [v for v in description.modelVariables if v.causality == "parameter"]
    assert parameters and all(v.unit for v in parameters)


@pytest.mark.parametrize("plant", ["siso_cstr", "mimo_cstr"])
def test_model_description_matches_the_c_variable_table(plant):
    """Every variable's start value read back from the binary equals the XML's: value references agree."""
    opened = open_fmu(ensure_fmu(plant))
    description = opened.model_description
    slave = FMU2Slave(guid=description.guid, unzipDirectory=str(opened.unzipdir),
                      modelIdentifier=description.coSimulation.modelIdentifier)
    slave.instantiate()
    slave.setupExperiment()
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    for variable in description.modelVariables:
        if variable.start is not None:
            assert slave.getReal([variable.valueReference])[0] == float(variable.start), variable.name
    slave.terminate()
    slave.freeInstance()
    opened.tempdir.cleanup()


def test_stale_fmu_is_rebuilt(tmp_path):
    first = build_fmu("siso_cstr", tmp_path)
    assert ensure_fmu("siso_cstr", tmp_path) == first
    built = first.stat().st_mtime
    newer = max(p.stat().st_mtime for p in plant_sources("siso_cstr"))
    first.write_bytes(b"not an FMU")  # a stale file that only a rebuild replaces
    os.utime(first, (newer - 10, newer - 10))  # older than its sources
    ensure_fmu("siso_cstr", tmp_path)
    assert first.stat().st_mtime >= newer and first.stat().st_mtime >= built - 1e-6
    assert first.read_bytes()[:2] == b"PK"  # rebuilt: a zip archive again, not the stale bytes touched
    from fmpy import read_model_description

    assert read_model_description(str(first)).modelName == "siso_cstr"


def test_model_exchange_only_variant(tmp_path):
    description = read_model_description(str(build_fmu("siso_cstr", tmp_path, interfaces="me")))
    assert description.coSimulation is None and description.modelExchange is not None


def test_every_plant_has_its_own_folder():
    root = Path(__file__).resolve().parent.parent / "plant_models"
    for plant in builtin_plants():
        assert {"model.c", "modelDescription.xml", "plant.toml"} <= {p.name for p in (root / plant).iterdir()}
