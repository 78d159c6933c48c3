"""Whether a change kept behaviour: the JSON of four reference commands, compared apart from timings.

``python -m benchmarks.same_behaviour record DIR`` runs ``run siso_paper``, ``run mimo_paper``,
``run siso_fig11`` and ``track mimo_paper`` and writes their JSON into DIR;
``python -m benchmarks.same_behaviour compare BEFORE AFTER`` compares two such folders and exits
1 on any difference.  Record BEFORE in a clone of the earlier commit, AFTER in the changed one.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

COMMANDS = {"run_siso_paper": ["run", "siso_paper"], "run_mimo_paper": ["run", "mimo_paper"],
            "run_siso_fig11": ["run", "siso_fig11"], "track_mimo_paper": ["track", "mimo_paper"]}
"""File stem -> the orchestrator command whose JSON it holds."""

TIMING_KEYS = ("solve_s", "replan_s", "identification_s", "first_schedule_s", "loop_s", "build_time", "solve_time",
               "wall_time", "recording", "transition_cache")
"""Keys whose values are wall times (or a file's path: the recording, the pair table's cache file), not behaviour
(and every key ending in ``_s``)."""

SOLVER_TIMING_KEYS = ("transition_time",)
"""Keys that are wall times inside a solver report only (elsewhere ``transition_time`` is a slot's)."""

SOLVED_IN = re.compile(r"solved in [0-9.]+ s")
"""The wall time an event's text reports."""


def record(folder: Path) -> None:
    """Run every command of `COMMANDS`, its JSON and recording written into `folder`."""
    folder.mkdir(parents=True, exist_ok=True)
    for stem, command in COMMANDS.items():
        arguments = [*command, "--json", str(folder / f"{stem}.json"), "--save", str(folder / f"{stem}.rrd")]
        subprocess.run([sys.executable, "-m", "orchestrator", *arguments], check=True, stdout=subprocess.DEVNULL)


def without_timings(value, parent: str = ""):
    """`value` (parsed JSON) with every timing dropped, at every depth (`parent`: the key holding it)."""
    if isinstance(value, dict):
        return {key: without_timings(item, key) for key, item in value.items()
                if not (key in TIMING_KEYS or key.endswith("_s") or (parent == "solver" and key in SOLVER_TIMING_KEYS))}
    if isinstance(value, list):
        return [without_timings(item, parent) for item in value]
    return SOLVED_IN.sub("solved in - s", value) if isinstance(value, str) else value


def differences(before, after, path: str = "") -> list[str]:
    """Where two parsed JSON documents differ: one line per leaf (or shape) that is not equal."""
    if isinstance(before, dict) and isinstance(after, dict):
        found = [f"{path}/{key}: only in {'before' if key in before else 'after'}"
                 for key in sorted(set(before) ^ set(after))]
        return found + [line for key in sorted(set(before) & set(after))
                        for line in differences(before[key], after[key], f"{path}/{key}")]
    if isinstance(before, list) and isinstance(after, list):
        if len(before) != len(after):
            return [f"{path}: {len(before)} items before, {len(after)} after"]
        return [line for i, (a, b) in enumerate(zip(before, after)) for line in differences(a, b, f"{path}/{i}")]
    return [] if before == after else [f"{path}: {before!r} before, {after!r} after"]


def compare(before: Path, after: Path) -> list[str]:
    """The differences of every command's JSON in two recorded folders, apart from timings."""
    lines = []
    for stem in COMMANDS:
        documents = [without_timings(json.loads((folder / f"{stem}.json").read_text())) for folder in (before, after)]
        lines += [f"{stem}{line}" for line in differences(*documents)]
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.same_behaviour", description=__doc__)
    commands = parser.add_subparsers(dest="action", required=True)
    commands.add_parser("record").add_argument("folder", type=Path)
    compared = commands.add_parser("compare")
    compared.add_argument("before", type=Path)
    compared.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    if args.action == "record":
        record(args.folder)
        return 0
    lines = compare(args.before, args.after)
    print("\n".join(lines) if lines else f"same JSON apart from timings: {', '.join(COMMANDS)}")
    return 1 if lines else 0


if __name__ == "__main__":
    raise SystemExit(main())
