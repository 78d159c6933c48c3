"""No module reads another object's underscore attributes or imports another module's underscore names.

Read from the source (Python's own parser): in the project's packages and benchmarks, an attribute
``a._name`` is allowed only on ``self``, ``cls`` or ``super()`` (and the standard library's
``os._exit``); ``from m import _name`` is not allowed at all.  What a class offers another is its
public API (FastMPC's ``layout`` and ``piece_qp`` for the compiled step and the explicit law, for
instance).
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("orchestrator", "solvers", "plant_models", "viz", "studies", "benchmarks", "tomlcheck", "common")
ALLOWED = {"os._exit"}


def private_reads(source: str) -> list[tuple[int, str]]:
    """(line, text) of every underscore attribute read on another object, and of every underscore import."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            owner = node.value
            if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
                continue
            if isinstance(owner, ast.Call) and isinstance(owner.func, ast.Name) and owner.func.id == "super":
                continue
            if ast.unparse(node) not in ALLOWED:
                found.append((node.lineno, ast.unparse(node)))
        elif isinstance(node, ast.ImportFrom):
            module = "." * node.level + (node.module or "")
            found += [(node.lineno, f"from {module} import {alias.name}") for alias in node.names
                      if alias.name.startswith("_") and not alias.name.startswith("__")]
    return sorted(found)


def _modules():
    return sorted(path for package in PACKAGES for path in (ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_reads_another_object_s_private_attributes(path):
    assert private_reads(path.read_text()) == []


def test_the_check_finds_what_it_must():
    source = ("from .milp import _run\n"
              "class A:\n"
              "    def f(self, other):\n"
              "        return self._x + other._y + super()._z + type(self)._w\n")
    assert private_reads(source) == [(1, "from .milp import _run"), (4, "other._y"), (4, "type(self)._w")]
    assert private_reads("import os\nos._exit(0)\n") == []
