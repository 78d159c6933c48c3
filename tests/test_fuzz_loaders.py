"""Property-based fuzzing (Hypothesis) of what comes from outside: scenario, plant-spec and events-file TOML, FMU
archives and the commands typed during a live run. A mutated file either loads or fails with a user error (which
the command line prints as one line with exit status 2); never another exception, never a hang.

The suite runs a bounded, derandomized profile; ``make fuzz`` runs the long random one
(``FUZZ_PROFILE=long``, ``FUZZ_EXAMPLES`` examples per loader).
"""

import json
import os
import re
import signal
import zipfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from orchestrator.errors import UserError
from orchestrator.config.scenario import load_scenario
from plant_models import FmuPlant, PlantModelError, load_spec

pytestmark = pytest.mark.hostile

ROOT = Path(__file__).resolve().parent.parent
SECONDS_PER_CASE = 20
PROFILE = settings(
    max_examples=int(os.environ.get("FUZZ_EXAMPLES", 1000)) if os.environ.get("FUZZ_PROFILE") == "long" else 100,
    derandomize=os.environ.get("FUZZ_PROFILE") != "long", deadline=None, database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture, HealthCheck.data_too_large])


class Hang(Exception):
    """A loader took longer than SECONDS_PER_CASE."""


def _loads_or_fails_in_one_line(load, path):
    """Call ``load(path)``: success, or a user error whose message is one line naming a file."""
    def on_alarm(signum, frame):
        raise Hang(f"{path.name}: still loading after {SECONDS_PER_CASE} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(SECONDS_PER_CASE)
    try:
        load(path)
    except (UserError, PlantModelError) as error:
        message = str(error)
        assert message and "\n" not in message.strip(), message
        assert re.search(r"\.(toml|fmu|xml)\b|FMU|scenario", message), message
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


# ---------------------------------------------------------------- TOML

def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(value), repr(value))
    if isinstance(value, (int, list)):
        return json.dumps(value)
    return value


VALUES = st.one_of(
    st.integers(-10**15, 10**15).map(_toml_value), st.floats().map(_toml_value), st.booleans().map(_toml_value),
    st.lists(st.floats(-1e3, 1e3) | st.integers(-3, 3), max_size=3).map(_toml_value),
    st.text(max_size=12).map(json.dumps), st.sampled_from(["{}", "[]", '""', "{ x = 1 }", "1979-05-27", "0x1F"]),
    st.text(max_size=8))
EDITS = st.lists(st.tuples(st.sampled_from(["value", "delete", "duplicate", "insert", "truncate", "garbage"]),
                           st.integers(0, 10**6), VALUES, st.text(min_size=1, max_size=10)), min_size=1, max_size=4)


def _mutate_toml(text: str, edits) -> str:
    lines = text.splitlines()
    for kind, where, value, key in edits:
        i = where % max(len(lines), 1)
        if kind in ("value", "delete", "duplicate") and not lines:
            continue
        if kind == "value" and "=" in lines[i]:
            lines[i] = lines[i].split("=", 1)[0] + "= " + value
        elif kind == "delete":
            del lines[i]
        elif kind == "duplicate":
            lines.insert(i, lines[i])
        elif kind == "insert":
            lines.insert(i, f"{json.dumps(key)} = {value}")
        elif kind == "truncate":
            lines = lines[:i]
        elif kind == "garbage":
            lines.insert(i, key + value)
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("source", ["scenarios/siso_paper.toml", "scenarios/mimo_market.toml",
                                    "plant_models/siso_cstr/plant.toml", "plant_models/mimo_cstr/plant.toml"])
@PROFILE
@given(edits=EDITS)
def test_mutated_scenarios_and_plant_specs_load_or_fail_in_one_line(tmp_path, source, edits):
    path = tmp_path / Path(source).name
    path.write_text(_mutate_toml((ROOT / source).read_text(), edits))
    _loads_or_fails_in_one_line(load_spec if source.startswith("plant_models") else load_scenario, path)


# ---------------------------------------------------------------- FMU archives

ATTRIBUTE = re.compile(r'(\w+)="([^"]*)"')
ARCHIVE_EDITS = st.lists(st.one_of(
    st.tuples(st.just("attribute"), st.integers(0, 10**6), VALUES.map(lambda v: v.replace('"', "'"))),
    st.tuples(st.just("drop_element"), st.integers(0, 10**6), st.none()),
    st.tuples(st.just("drop_entry"), st.integers(0, 10**6), st.none()),
    st.tuples(st.just("rename_entry"), st.integers(0, 10**6), st.text(min_size=1, max_size=20)),
    st.tuples(st.just("add_entry"), st.integers(0, 10**6), st.text(min_size=1, max_size=30)),
    st.tuples(st.just("flip_byte"), st.integers(0, 10**6), st.integers(1, 255)),
    st.tuples(st.just("truncate"), st.integers(0, 10**6), st.none())), min_size=1, max_size=3)


def _mutate_description(xml: str, kind: str, where: int, value) -> str:
    if kind == "attribute":
        found = list(ATTRIBUTE.finditer(xml))
        match = found[where % len(found)]
        return xml[:match.start(2)] + value + xml[match.end(2):]
    lines = xml.splitlines()
    del lines[where % len(lines)]
    return "\n".join(lines)


def _mutate_archive(source: Path, target: Path, edits) -> None:
    with zipfile.ZipFile(source) as archive:
        entries = [(item.filename, archive.read(item)) for item in archive.infolist()]
    for kind, where, value in edits:
        i = where % len(entries)
        if kind in ("attribute", "drop_element"):
            at = next((j for j, (name, _) in enumerate(entries) if name == "modelDescription.xml"), None)
            if at is not None:
                entries[at] = (entries[at][0],
                               _mutate_description(entries[at][1].decode(), kind, where, value).encode())
        elif kind == "drop_entry":
            del entries[i]
        elif kind == "rename_entry":
            entries[i] = (value, entries[i][1])
        elif kind == "add_entry":
            entries.append((value, b"fuzz"))
        if not entries:
            break
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in entries:
            if zipfile.ZipInfo(name).filename:  # a name of slashes only cannot be written
                archive.writestr(name, data)
    raw = bytearray(target.read_bytes())
    for kind, where, value in edits:
        if not raw:
            break
        if kind == "flip_byte":
            raw[where % len(raw)] ^= value
        elif kind == "truncate":
            raw = raw[: where % len(raw)]
    target.write_bytes(bytes(raw))


@pytest.mark.parametrize("plant", ["siso", "mimo"])
@pytest.mark.filterwarnings("ignore:Duplicate name:UserWarning")
@PROFILE
@given(edits=ARCHIVE_EDITS)
def test_mutated_fmu_archives_load_or_fail_in_one_line(tmp_path, request, plant, edits):
    fmu, spec = request.getfixturevalue(f"{plant}_fmu"), request.getfixturevalue(f"{plant}_spec")
    path = tmp_path / "fuzzed.fmu"
    _mutate_archive(fmu, path, edits)

    product = spec.products[0]

    def load(path):
        with FmuPlant(path, spec, x0=product.x, u0=product.u) as plant_instance:
            plant_instance.step(product.u, 0.01)

    _loads_or_fails_in_one_line(load, path)


# ---------------------------------------------------------------- events files and typed commands

EVENTS_FILE = """[[disturbances]]
input = "d_C_b"
kind = "pulse"
time = 1.0
size = 0.05

[[disturbances]]
input = "T_l0"
kind = "step"
time = 2.0
size = -2.0

[[market_events]]
product = "B"
time = 3.0
demand_rate = 130.0

[[replans]]
time = 4.0
"""


@PROFILE
@given(edits=EDITS)
def test_mutated_events_files_load_or_fail_in_one_line(tmp_path, edits):
    """An events file (what a live run writes and ``run --events`` replays), mutated, against the MIMO plant and its
    economics: loads, or a user error in one line naming the file."""
    from orchestrator.config.scenario import load_run_events

    scenario = load_scenario("mimo_paper")
    path = tmp_path / "run.events.toml"
    path.write_text(_mutate_toml(EVENTS_FILE, edits))
    _loads_or_fails_in_one_line(lambda p: load_run_events(p, scenario.plant, scenario.products), path)


COMMAND_WORDS = st.sampled_from(["pulse", "step", "demand", "price", "replan", "pause", "resume", "speed", "help",
                                 "d_C_b", "T_l0", "A", "B", "F_l", "Z", "PULSE"])
NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers().map(str),
                    st.sampled_from(["1e308", "-1e308", "1e-320", "0", "-0", "nan", "inf", "0x10", "1_000"]))
LINES = st.lists(st.one_of(COMMAND_WORDS, NUMBERS, st.text(max_size=6)), max_size=4).map(" ".join)


@PROFILE
@given(line=LINES)
def test_typed_commands_parse_or_fail_in_one_line(line):
    """Any line typed during a live run: a checked command whose number is finite and in its range, or a user error
    in one line; never another exception."""
    import math

    from orchestrator.app.steering import parse_command

    scenario = load_scenario("mimo_paper")
    try:
        command = parse_command(line, scenario.plant, scenario.products)
    except UserError as error:
        assert str(error) and "\n" not in str(error).strip(), str(error)
        return
    assert command.value is None or math.isfinite(command.value), command
