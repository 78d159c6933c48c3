"""Hostile FMU archives built here from the real SISO FMU: bombs, too many entries, corrupt entries and
model identifiers that would load a library from outside the archive. Each is refused in one line
before anything is loaded, and the extraction folder is removed."""

import re
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest

from plant_models import FmuError, FmuPlant
from plant_models.fmu_archive import MAX_ENTRIES, MAX_RATIO

pytestmark = pytest.mark.hostile


def _copy(source: Path, target: Path, *, edit_description=None, extra=(), compression=zipfile.ZIP_DEFLATED):
    """The FMU `source` rewritten to `target`, its description edited and (name, bytes) entries added."""
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w", compression) as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml" and edit_description:
                data = edit_description(data.decode()).encode()
            dst.writestr(item.filename, data)
        for name, data in extra:
            dst.writestr(name, data)
    return target


def _fmu_folders() -> set:
    return set(Path(tempfile.gettempdir()).glob("fmu-*"))


@pytest.fixture
def refused(siso_spec):
    """Asserts that FmuPlant refuses `path` with `message` and leaves no extraction folder behind."""
    def check(path, message):
        before = _fmu_folders()
        with pytest.raises(FmuError, match=message) as error:
            FmuPlant(path, siso_spec)
        assert "\n" not in str(error.value)
        assert _fmu_folders() <= before
    return check


def test_a_zip_bomb_entry_is_refused(tmp_path, siso_fmu, refused):
    bomb = _copy(siso_fmu, tmp_path / "bomb.fmu", extra=[("resources/zeros.bin", bytes(64 * 2**20))])
    refused(bomb, rf"archive entry 'resources/zeros.bin' expands \d+ times, above the limit {MAX_RATIO}")


def test_too_many_entries_are_refused(tmp_path, siso_fmu, refused):
    many = _copy(siso_fmu, tmp_path / "many.fmu", extra=[(f"resources/{i}.txt", b"") for i in range(MAX_ENTRIES)])
    refused(many, rf"\d+ archive entries, above the limit {MAX_ENTRIES}")


def test_an_archive_that_expands_past_the_limit_is_refused(tmp_path, siso_fmu, refused, monkeypatch):
    import plant_models.fmu_archive as archive

    monkeypatch.setattr(archive, "MAX_EXTRACTED_BYTES", 2**20)  # the real limit (512 MiB) would need 512 MiB here
    big = _copy(siso_fmu, tmp_path / "big.fmu", extra=[("resources/noise.bin", bytes(range(256)) * 8192)])
    refused(big, r"expands to 2 MiB, above the limit 1 MiB")


def test_a_corrupt_entry_is_named(tmp_path, siso_fmu, refused):
    stored = _copy(siso_fmu, tmp_path / "stored.fmu", compression=zipfile.ZIP_STORED)
    data = bytearray(stored.read_bytes())
    at = data.index(b"<fmiModelDescription")
    data[at + 1] ^= 0xFF  # one byte of the description's contents: the CRC no longer matches
    stored.write_bytes(bytes(data))
    refused(stored, r"archive entry 'modelDescription.xml' cannot be extracted \(Bad CRC-32")


def test_a_truncated_archive_is_refused(tmp_path, siso_fmu, refused):
    cut = tmp_path / "cut.fmu"
    cut.write_bytes(siso_fmu.read_bytes()[:-200])  # the central directory is at the end
    refused(cut, "not an FMU|not a readable FMU archive")


@pytest.mark.parametrize("identifier", ["../../../outside/evil", "/absolute/libevil", "a b", ""])
def test_a_model_identifier_that_leaves_the_archive_is_refused(tmp_path, siso_fmu, refused, identifier):
    def edit(text):
        edited = re.sub(r'modelIdentifier="[^"]*"', f'modelIdentifier="{identifier}"', text)
        assert edited != text
        return edited

    crafted = _copy(siso_fmu, tmp_path / "crafted.fmu", edit_description=edit)
    refused(crafted, r"modelIdentifier .* is not a C identifier")


def test_the_command_line_reports_a_bomb_in_one_line(tmp_path, siso_fmu):
    bomb = _copy(siso_fmu, tmp_path / "bomb.fmu", extra=[("resources/zeros.bin", bytes(64 * 2**20))])
    spec = (Path(__file__).resolve().parent.parent / "plant_models" / "siso_cstr" / "plant.toml").read_text()
    (tmp_path / "plant.toml").write_text(spec.replace('fmu = "siso_cstr"', f'fmu = "{bomb}"'))
    (tmp_path / "bomb.toml").write_text(f'[scenario]\nname = "bomb"\nbase = "siso_paper"\n'
                                        f'[plant]\nspec = "{tmp_path / "plant.toml"}"\n')
    result = subprocess.run([sys.executable, "-m", "orchestrator", "simulate", str(tmp_path / "bomb.toml"),
                             "--t-end", "0.1"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "(a ZIP bomb?); refused" in lines[0], result.stderr


def test_an_entry_that_appears_twice_is_refused(tmp_path, siso_fmu, refused):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns when writing the duplicate
        twice = _copy(siso_fmu, tmp_path / "twice.fmu", extra=[("modelDescription.xml", b"<fmiModelDescription/>")])
    refused(twice, "archive entry 'modelDescription.xml' appears more than once")
