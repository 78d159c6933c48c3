"""The command line: every command's options are its application function's keyword arguments."""

import argparse
import inspect
from pathlib import Path

import pytest

from orchestrator.app.cli import CACHE_DIR_VARIABLE, build_parser, cache_dir
from orchestrator.errors import UserError


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices


def test_every_command_passes_its_options_to_its_function_by_name():
    """The CLI only parses and calls: a command's options (the cache folder too) are exactly the keyword arguments
    of its function in orchestrator.app.commands (or the study that owns it)."""
    commands = _commands()
    assert {"run", "track", "schedule", "identify", "inspect", "sweep", "reproduce"} <= set(commands)
    for name, parser in commands.items():
        options = {action.dest for action in parser._actions if action.dest != "help"}
        handler = parser.get_default("handler")
        parameters = inspect.signature(handler).parameters
        assert options == set(parameters), name
        assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in parameters.values()), name


@pytest.mark.hostile
@pytest.mark.parametrize("argv, message", [
    (["run", "siso_nominal", "--live", "--linger", "abc"],
     "error: orchestrator run: argument --linger: invalid float value: 'abc' (see orchestrator run --help)"),
    (["bogus"], "error: orchestrator: argument COMMAND: invalid choice: 'bogus'"),
    (["run", "--cycles"], "error: orchestrator run: argument --cycles: expected one argument"),
])
def test_a_malformed_command_line_is_one_line(capsys, argv, message):
    with pytest.raises(SystemExit) as stopped:
        build_parser().parse_args(argv)
    error = capsys.readouterr().err
    assert stopped.value.code == 2 and error.startswith(message) and error.count("\n") == 1, error


def test_the_cache_folder_is_read_at_the_command_line_and_passed_on(tmp_path, monkeypatch):
    """--cache-dir wins over $ORCHESTRATOR_PWA_CACHE, which wins over the library's default (None); the folder is
    made absolute, so that workers started elsewhere find it; nothing is written to the environment."""
    monkeypatch.delenv(CACHE_DIR_VARIABLE, raising=False)
    assert cache_dir(None) is None
    monkeypatch.setenv(CACHE_DIR_VARIABLE, str(tmp_path / "from-env"))
    assert cache_dir(None) == tmp_path / "from-env"
    monkeypatch.chdir(tmp_path)
    assert cache_dir(Path("given")) == tmp_path / "given"
    (tmp_path / "a-file").write_text("")
    with pytest.raises(UserError, match=r"--cache-dir a-file: exists and is not a folder"):
        cache_dir(Path("a-file"))
    monkeypatch.setenv(CACHE_DIR_VARIABLE, str(tmp_path / "a-file"))
    with pytest.raises(UserError, match=r"\$ORCHESTRATOR_PWA_CACHE .*a-file: exists and is not a folder"):
        cache_dir(None)


def test_identify_caches_its_model_in_the_folder_given(tmp_path, capsys, monkeypatch):
    """``identify --cache-dir DIR`` writes its model to DIR and reads it back from there the second time."""
    from orchestrator.app.cli import main

    monkeypatch.delenv(CACHE_DIR_VARIABLE, raising=False)
    assert main(["identify", "siso_paper", "--cache-dir", str(tmp_path)]) == 0
    assert list(tmp_path.glob("*.json")) and "read from the cache" not in capsys.readouterr().out
    assert main(["identify", "siso_paper", "--cache-dir", str(tmp_path)]) == 0
    assert "read from the cache" in capsys.readouterr().out
