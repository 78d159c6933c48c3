"""Shared fixtures: the built-in plants' specs and FMUs (built once, when missing or stale)."""

import numpy as np
import pytest

from plant_models import builtin_spec, ensure_fmu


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
