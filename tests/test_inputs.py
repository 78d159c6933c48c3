"""The files a user hands in (orchestrator.inputs): a byte-order mark read past, malformed rows and files that are
not regular refused in one line naming the file (and the line), never a csv traceback or a reader that blocks."""

import os

import pytest

from orchestrator.errors import UserError
from orchestrator.inputs import read_csv_rows, regular_file
from orchestrator.loops.simulate import read_input_csv
from plant_models import SpecError
from tomlcheck import read_toml


def test_a_byte_order_mark_is_read_past(tmp_path):
    path = tmp_path / "u.csv"
    path.write_bytes(b"\xef\xbb\xbftime_h,Q\n0,400\n1,500\n")
    assert read_csv_rows(path, "input schedule")[0] == ["time_h", "Q"]
    assert read_input_csv(path).names == ("Q",)


@pytest.mark.hostile
@pytest.mark.parametrize("text, message", [
    ("time_h,Q\n0," + "4" * 200_000 + "\n", r"u.csv: line 2: not a valid CSV row \(field larger than field limit"),
    # an unclosed quote takes the rest of the file into one field
    ('time_h,Q\n0,"400\n' + "1,500\n" * 30_000, r"u.csv: line \d+: not a valid CSV row \(field larger than"),
    ("time_h,Q\n0,1\n", None),
])
def test_a_malformed_row_is_one_line_with_its_line(tmp_path, text, message):
    path = tmp_path / "u.csv"
    path.write_text(text)
    if message is None:
        assert len(read_csv_rows(path, "input schedule")) == 2
        return
    with pytest.raises(UserError, match=message):
        read_csv_rows(path, "input schedule")


@pytest.mark.hostile
def test_a_fifo_or_a_folder_is_refused_not_read(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(UserError, match="pipe: the trajectory data is a FIFO; expected a regular file"):
        regular_file(fifo, "trajectory data")
    with pytest.raises(UserError, match="the input schedule is a folder"):
        read_csv_rows(tmp_path, "input schedule")
    with pytest.raises(SpecError, match=r"pipe: not a regular file \(a FIFO or a device\)"):
        read_toml(fifo, SpecError)


@pytest.mark.hostile
def test_a_toml_file_above_its_size_limit_is_refused_unread(tmp_path, monkeypatch):
    import tomlcheck

    monkeypatch.setattr(tomlcheck, "MAX_TOML_BYTES", 1024)
    path = tmp_path / "events.toml"
    path.write_text("[[replans]]\ntime = 1.0\n" * 100)
    with pytest.raises(SpecError, match=r"events.toml: 0 MiB, above the limit of 0 MiB for a TOML file"):
        read_toml(path, SpecError)
