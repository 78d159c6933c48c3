"""Writing results: atomically (nothing half-written), into a folder checked before the work, names confined to
it, and JSON of numpy values."""

import json
import os

import numpy as np
import pytest

from orchestrator.errors import UserError
from orchestrator.output import check_writable, confined, jsonable, write_atomically


def test_a_write_that_fails_leaves_the_old_file_and_no_temporary_file(tmp_path):
    path = tmp_path / "result.json"
    write_atomically(path, lambda handle: handle.write("old"))

    def broken(handle):
        handle.write("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        write_atomically(path, broken)
    assert path.read_text() == "old" and sorted(os.listdir(tmp_path)) == ["result.json"]


def test_an_unwritable_place_is_refused_before_the_work_with_the_path(tmp_path):
    with pytest.raises(UserError, match="no-such-folder"):
        check_writable(tmp_path / "no-such-folder" / "out.json")
    (tmp_path / "a-folder").mkdir()
    with pytest.raises(UserError, match="a-folder"):
        check_writable(tmp_path / "a-folder")
    assert check_writable(tmp_path / "out.json") == tmp_path / "out.json"


def test_a_name_cannot_leave_its_folder(tmp_path):
    assert confined(tmp_path, "C_b", ".csv").parent == tmp_path
    assert confined(tmp_path, "../../etc/passwd", ".csv").parent == tmp_path


def test_numpy_values_become_json():
    data = {"a": np.float64(1.5), "b": np.arange(3), "c": [np.int64(2), np.bool_(True)], "d": np.nan}
    assert json.loads(json.dumps(jsonable(data))) == {"a": 1.5, "b": [0, 1, 2], "c": [2, True], "d": None}
