"""The import arrows point down the layers (read from the source with Python's own parser).

Top-level packages, lowest first: ``tomlcheck`` and ``common``; ``plant_models`` and ``solvers``; ``viz``;
``orchestrator``; ``studies``.  Inside ``orchestrator`` the rooms, lowest first: the shared
modules (``errors``, ``output``, ``inputs``), ``config``, ``loops``, ``pipeline``, ``app``.  A module may import
its own room or a lower one, never a higher one (imports inside functions included).
"""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"tomlcheck": 0, "common": 0, "plant_models": 1, "solvers": 1, "viz": 2, "orchestrator": 3, "studies": 4}
ROOMS = {"errors": 0, "output": 0, "inputs": 0,
         "config": 1, "loops": 2, "pipeline": 3, "app": 4, "__init__": 5, "__main__": 5}
"""Ranks inside ``orchestrator`` (its ``__init__`` and ``__main__`` may import any room)."""


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path) -> list[str]:
    """Every module `path` imports, as absolute dotted names (relative imports resolved)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                found.append(".".join(base + ([node.module] if node.module else [])))
            else:
                found.append(node.module)
    return found


def rank(module: str) -> tuple[int, int] | None:
    """(package rank, room rank) of a project module, None for a module from elsewhere."""
    parts = module.split(".")
    if parts[0] not in PACKAGES:
        return None
    room = ROOMS.get(parts[1], 0) if parts[0] == "orchestrator" and len(parts) > 1 else 5
    return PACKAGES[parts[0]], room


def upward_imports(path: Path) -> list[str]:
    """The imports of `path` that point up the layers."""
    own = rank(module_name(path))
    if path.name == "__init__.py" and module_name(path) == "orchestrator":
        own = (own[0], 5)
    return sorted(m for m in imported_modules(path) if (r := rank(m)) is not None
                  and (r[0] > own[0] or (r[0] == own[0] == PACKAGES["orchestrator"] and r[1] > own[1])))


def _modules():
    return sorted(path for package in PACKAGES for path in (ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_import_points_up_the_layers(path):
    assert upward_imports(path) == []


def test_the_check_finds_what_it_must(tmp_path, monkeypatch):
    """An arrow up inside orchestrator (loops -> app), one out of it (-> studies) and one from a solver are found;
    relative imports resolve."""
    assert rank("orchestrator.loops.run") == (3, 2) and rank("orchestrator.app.cli") == (3, 4)
    assert rank("numpy") is None and rank("orchestrator.errors") == (3, 0)
    monkeypatch.setattr(f"{__name__}.ROOT", tmp_path)
    for relative, source in {"orchestrator/loops/run.py": "from ..app.render import x\nfrom .track import y\n",
                             "orchestrator/app/cli.py": "def f():\n    from studies.reproduce import reproduce\n",
                             "solvers/mpc/fast.py": "import orchestrator\nfrom ..errors import E\n"}.items():
        (tmp_path / relative).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / relative).write_text(source)
    assert upward_imports(tmp_path / "orchestrator/loops/run.py") == ["orchestrator.app.render"]
    assert upward_imports(tmp_path / "orchestrator/app/cli.py") == ["studies.reproduce"]
    assert upward_imports(tmp_path / "solvers/mpc/fast.py") == ["orchestrator"]


def imported_project_modules(path: Path, known: set[str]) -> set[str]:
    """The project modules `path` imports (function-level imports included): ``from . import name`` counts as the
    submodule ``package.name`` where there is one, and an import of ``a.b.c`` as the nearest of a.b.c, a.b, a that
    is a module of `known`."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1])
                module = f"{base}.{node.module}" if node.module else base
            else:
                module = node.module
            targets = [f"{module}.{alias.name}" if f"{module}.{alias.name}" in known else module
                       for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def import_circles(paths) -> list[list[str]]:
    """Every circle of imports among `paths` (the strongly connected components of more than one module)."""
    modules = {module_name(p): p for p in paths}
    graph = {name: imported_project_modules(path, set(modules)) for name, path in modules.items()}
    index, low, stack, on_stack, circles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return circles


def test_no_import_circles_function_level_imports_included():
    assert import_circles(_modules()) == []


def test_the_circle_check_finds_a_hidden_one(tmp_path, monkeypatch):
    """A circle closed by an import inside a function is found; ``from . import sub`` is the submodule, not the
    package (which would make every package that imports its submodules a circle)."""
    monkeypatch.setattr(f"{__name__}.ROOT", tmp_path)
    files = {"solvers/__init__.py": "", "solvers/mpc/__init__.py": "from .fast import F\n",
             "solvers/mpc/fast.py": "from . import helper\ndef f():\n    from .native import N\n",
             "solvers/mpc/helper.py": "", "solvers/mpc/native.py": "from .fast import F\n"}
    for relative, source in files.items():
        (tmp_path / relative).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / relative).write_text(source)
    paths = sorted(tmp_path.rglob("*.py"))
    assert import_circles(paths) == [["solvers.mpc.fast", "solvers.mpc.native"]]
    (tmp_path / "solvers/mpc/native.py").write_text("from .helper import H\n")
    assert import_circles(paths) == []


KEYED_READS = re.compile(r"\b(report|timings|log)\[[\"']")
"""A dict read by string key under the names the hand-offs once had (``report["..."]``, ``timings[...]``, ``log[...]``):
a fit report, a pipeline's timings and a step log are typed objects now (FitReport, PipelineTimings, StepLog)."""


def keyed_reads(path: Path) -> list[str]:
    """The lines of `path` that read a hand-off by string key (:data:`KEYED_READS`)."""
    return [f"{path.name}:{number}: {line.strip()}" for number, line in enumerate(path.read_text().splitlines(), 1)
            if KEYED_READS.search(line)]


def test_no_hand_off_is_read_by_string_key():
    assert [line for path in _modules() for line in keyed_reads(path)] == []


def test_the_keyed_read_check_finds_what_it_must(tmp_path):
    (tmp_path / "m.py").write_text('a = report["method"]\nb = timings.identification\nc = log[\'x\'][k]\n'
                                   'd = catalog["x"]\n')
    assert keyed_reads(tmp_path / "m.py") == ['m.py:1: a = report["method"]', "m.py:3: c = log['x'][k]"]


MAX_MODULE_LINES, MAX_CLASS_LINES = 700, 400
"""The most lines of a module in solvers/ or orchestrator/, and of a class there (one topic each)."""


def _sized(path: Path) -> list[str]:
    """`path`, or its classes, where longer than the limits."""
    text = path.read_text()
    found = [f"{path.name}: {text.count(chr(10))} lines"] if text.count("\n") > MAX_MODULE_LINES else []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > MAX_CLASS_LINES:
            found.append(f"{path.name}: class {node.name} {node.end_lineno - node.lineno + 1} lines")
    return found


def test_modules_and_classes_stay_within_their_size():
    assert [item for package in ("solvers", "orchestrator") for path in sorted((ROOT / package).rglob("*.py"))
            for item in _sized(path)] == []


def module_test_files(path: Path) -> list[str]:
    """The names a module's test file may have: ``test_<module>.py`` or ``test_<package>_<module>.py``."""
    return [f"test_{path.stem}.py", f"test_{path.parent.name}_{path.stem}.py"]


def test_every_module_of_the_solvers_and_the_orchestrator_has_its_test_file():
    tests = {path.name for path in (ROOT / "tests").glob("test_*.py")}
    missing = [str(path.relative_to(ROOT)) for package in ("solvers", "orchestrator")
               for path in sorted((ROOT / package).rglob("*.py")) if path.name not in ("__init__.py", "__main__.py")
               and not tests.intersection(module_test_files(path))]
    assert missing == []
