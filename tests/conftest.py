"""Shared fixtures: the built-in plants' specs and FMUs (built once, when missing or stale).

Under pytest-xdist each worker gets its own temporary folder (this process's and its
subprocesses'): the fault tests check that a refused FMU leaves no extraction folder in the
temporary folder, which the other worker's FMUs would otherwise share.

The tests of Ctrl-C send SIGINT to the processes they start: a suite started in the background of a
non-interactive shell inherits SIGINT ignored, and so would those processes (Python keeps an ignored
SIGINT ignored, and so does exec), so Python's own handler is put back here first.
"""

import atexit
import os
import shutil
import signal
import tempfile
from pathlib import Path

import pytest

from orchestrator.config.scenario import load_scenario
from orchestrator.pipeline.identification import identify_plant
from orchestrator.pipeline.planning import milp_settings, scheduling_problem
from plant_models import builtin_spec, ensure_fmu, open_plant
from solvers.scheduling import plan_transitions, solve_schedule

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
if os.environ.get("PYTEST_XDIST_WORKER"):
    _WORKER_TEMP = Path(tempfile.mkdtemp(prefix=f"xdist-{os.environ['PYTEST_XDIST_WORKER']}-"))
    tempfile.tempdir = str(_WORKER_TEMP)
    os.environ["TMPDIR"] = str(_WORKER_TEMP)
    atexit.register(shutil.rmtree, _WORKER_TEMP, ignore_errors=True)


@pytest.fixture(scope="session")
def siso_spec():
    return builtin_spec("siso_cstr")


@pytest.fixture(scope="session")
def mimo_spec():
    return builtin_spec("mimo_cstr")


@pytest.fixture(scope="session")
def siso_fmu():
    return ensure_fmu("siso_cstr")


@pytest.fixture(scope="session")
def mimo_fmu():
    return ensure_fmu("mimo_cstr")


@pytest.fixture(scope="session")
def mimo_paper_case():
    """The MIMO paper case: its scenario, PWA model and scheduling problem (one per worker)."""
    scenario = load_scenario("mimo_paper")
    with open_plant(scenario.plant) as plant:
        model = identify_plant(scenario, plant).model
    problem = scheduling_problem(scenario, model)
    return scenario, model, problem


@pytest.fixture(scope="session")
def mimo_paper_transitions(mimo_paper_case):
    """Its pair table (the decomposition's planned transitions)."""
    scenario, model, problem = mimo_paper_case
    return plan_transitions(problem, model, milp_settings(scenario))


@pytest.fixture(scope="session")
def mimo_paper_schedule(mimo_paper_case):
    """Its schedule by the decomposition."""
    scenario, model, problem = mimo_paper_case
    return solve_schedule(problem, model, milp_settings(scenario))


#: Files whose tests take half a minute or more, longest first (worker-seconds on a fresh clone: 150, 95, 63,
#: 63, 28, 28, 27): collected first, so that the two workers (``--dist loadfile``) run them beside the short
#: files instead of one worker finishing one alone at the end.
SLOW_FILES = ("test_run.py", "test_new_plant.py", "test_scheduling_decomposition.py", "test_sweep.py", "test_live.py",
              "test_experiment.py", "test_transition_study.py")


def pytest_collection_modifyitems(items):
    items.sort(key=lambda item: SLOW_FILES.index(item.path.name) if item.path.name in SLOW_FILES else len(SLOW_FILES))
