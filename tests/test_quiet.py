"""Silencing native stdout around solver calls."""

import os

from solvers.quiet import native_stdout_silenced


def test_native_stdout_is_silenced_only_inside(capfd):
    with native_stdout_silenced():
        os.write(1, b"native banner\n")
    with native_stdout_silenced(False):
        os.write(1, b"kept\n")
    os.write(1, b"after\n")
    out = capfd.readouterr().out
    assert "native banner" not in out and "kept" in out and "after" in out
