"""The command line: every command's options are its application function's keyword arguments."""

import argparse
import inspect

import pytest

from orchestrator.app.cli import build_parser


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices


def test_every_command_passes_its_options_to_its_function_by_name():
    """The CLI only parses and calls: a command's options (the cache folder goes to the environment) are exactly
    the keyword arguments of its function in orchestrator.app.commands (or the study that owns it)."""
    commands = _commands()
    assert {"run", "track", "schedule", "identify", "inspect", "sweep", "reproduce"} <= set(commands)
    for name, parser in commands.items():
        options = {action.dest for action in parser._actions if action.dest != "help"} - {"cache_dir"}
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
