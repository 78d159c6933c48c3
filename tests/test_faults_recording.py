"""Hostile recordings built here: another application's, cut short, damaged, empty, with entity names
that try to leave the CSV folder; and CSV exports that fail half-way. ``inspect`` answers each in one
line with exit 2 (or reads a recording cut short only when asked), and leaves no half-written file."""

import json
import subprocess
import sys

import numpy as np
import pytest

from viz.inspect import RecordingError, export_csv, read_recording
from viz.recording import APPLICATION_ID, CLOSING_DOCUMENT, RunRecorder

pytestmark = pytest.mark.hostile

STEPS = 300


def _inspect(*args):
    return subprocess.run([sys.executable, "-m", "orchestrator", "inspect", *map(str, args)], capture_output=True,
                          text=True, timeout=120)


def _one_line_error(result, text):
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and text in lines[0], result.stderr


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A complete recording of STEPS steps of a one-state loop, sent in batches of 40."""
    path = tmp_path_factory.mktemp("rec") / "run.rrd"
    with RunRecorder(path, state_names=["c"], input_names=["q"], batch=40) as recorder:
        for k in range(STEPS):
            recorder.log_step(k, (k + 1) * 0.01, np.array([0.1 + 1e-3 * k]), np.array([0.4]), np.array([1.0]),
                              np.array([1.0]), piece=k // 100, slot=0, product=0, solve_time_s=1e-5)
    return path


def _raw(path, application_id, steps, closing=None, entity="states/c/plant"):
    """A recording written with Rerun directly: `steps` scalars on `entity`, and a closing record."""
    import rerun as rr

    stream = rr.RecordingStream(application_id)
    stream.save(str(path))
    stream.send_columns(entity, indexes=[rr.TimeColumn("step", sequence=np.arange(steps)),
                                         rr.TimeColumn("sim_time", duration=np.arange(steps) * 36.0)],
                        columns=rr.Scalars.columns(scalars=np.linspace(0, 1, steps)))
    if closing is not None:
        stream.log(CLOSING_DOCUMENT, rr.TextDocument(closing), static=True)
    stream.flush()
    stream.disconnect()
    return path


def test_a_complete_recording_reads_whole(recording):
    read = read_recording(recording)
    assert read.complete and len(read.series["states/c/plant"].step) == STEPS
    assert json.loads(read.documents[CLOSING_DOCUMENT]) == {"steps": STEPS}


def test_another_applications_recording_is_refused(tmp_path):
    other = _raw(tmp_path / "other.rrd", "some-viewer-demo", 10, closing='{"steps": 10}')
    _one_line_error(_inspect(other), "a recording of application 'some-viewer-demo', not a run of this project")


def test_a_recording_cut_short_is_refused_unless_asked(recording, tmp_path):
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(recording.read_bytes()[: recording.stat().st_size * 3 // 10])  # the series come first
    _one_line_error(_inspect(cut), "cut short (no closing record;")
    with pytest.raises(RecordingError, match="read what it holds with --partial"):
        read_recording(cut)
    partial = read_recording(cut, partial=True)
    assert not partial.complete and 0 < len(partial.series["states/c/plant"].step) < STEPS
    result = _inspect(cut, "--partial", "--json")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["complete"] is False
    assert result.stderr.strip().splitlines() == [f"warning: {cut} was cut short; what follows is what it holds"]


def test_a_recording_whose_steps_disagree_with_its_closing_record(tmp_path):
    damaged = _raw(tmp_path / "damaged.rrd", APPLICATION_ID, 5, closing='{"steps": 10}')
    _one_line_error(_inspect(damaged), "holds 5 steps, its closing record says 10 (damaged?)")
    malformed = _raw(tmp_path / "malformed.rrd", APPLICATION_ID, 5, closing="steps: five")
    _one_line_error(_inspect(malformed), 'document run/closed: expected {"steps": N}')


@pytest.mark.parametrize("content", [b"", b"\x00" * 64, b"RRF2" + bytes(range(256)) * 4])
def test_a_file_that_is_no_recording(tmp_path, content):
    path = tmp_path / "junk.rrd"
    path.write_bytes(content)
    _one_line_error(_inspect(path), f"{path}: ")


def test_entity_names_cannot_leave_the_csv_folder(tmp_path):
    crafted = _raw(tmp_path / "crafted.rrd", APPLICATION_ID, 4, closing='{"steps": 4}', entity="states/../../.escape")
    out = tmp_path / "csv"
    written = export_csv(read_recording(crafted), out)
    assert all(p.parent == out and not p.name.startswith(".") for p in written)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["crafted.rrd", "csv"]


def test_a_csv_export_that_fails_half_way_leaves_nothing(recording, tmp_path, monkeypatch):
    import csv

    real_writer, opened = csv.writer, []

    def failing_writer(handle, *args, **kwargs):
        opened.append(handle)
        if len(opened) == 3:
            raise OSError(28, "No space left on device")
        return real_writer(handle, *args, **kwargs)

    monkeypatch.setattr(csv, "writer", failing_writer)
    out = tmp_path / "csv"
    with pytest.raises(OSError, match="No space left"):
        export_csv(read_recording(recording), out)
    assert list(out.iterdir()) == []


def test_a_csv_folder_that_is_a_file_is_refused_before_reading(recording, tmp_path):
    (tmp_path / "taken").write_text("x")
    _one_line_error(_inspect(recording, "--csv", tmp_path / "taken"), "is a file, expected a folder")
