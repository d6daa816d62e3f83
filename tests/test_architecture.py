"""The import graph shows the data flow: no cycles, no lower layer importing a higher one, the
library never importing the web app, and no module over ~600 lines unless its docstring says why.

Every ``import`` counts, module-level or inside a function (a deferred import is still a
dependency)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Lower layers first; a module may import its own layer or lower ones.
LAYERS = [
    ("planner", "planner.errors", "planner._jit", "planner.schema"),
    ("planner.sections", "planner.scenario"),
    (
        "planner.geometry",
        "planner.landmarks",
        "planner.perception",
        "planner.cloud",
        "planner.metrics",
        "planner.assets",
    ),
    ("planner.planners", "planner.mission"),
    ("planner.export",),
    ("planner.plan", "planner.compare", "planner.plots", "planner.distributed", "planner.thesis"),
    ("planner.cli",),
    ("app",),
]
LONG_MODULE_LINES = 600


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted([*ROOT.glob("planner/**/*.py"), *ROOT.glob("app/**/*.py")]):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """Project modules imported anywhere in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for target in targets:
            parts = target.split(".")
            while parts and ".".join(parts) not in MODULES:
                parts.pop()
            if parts and ".".join(parts) != name:
                found.add(".".join(parts))
    return found


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _rank(name: str) -> int:
    best = None
    for rank, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if name == prefix or name.startswith(prefix + "."):
                if best is None or len(prefix) > best[1]:
                    best = (rank, len(prefix))
    assert best is not None, f"{name} belongs to no layer; add it to LAYERS"
    return best[0]


def test_no_import_cycles():
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH[v]:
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
                cycles.append(sorted(component))

    for v in GRAPH:
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_no_lower_layer_imports_a_higher_one():
    upward = [(a, b) for a, targets in GRAPH.items() for b in targets if _rank(b) > _rank(a)]
    assert not upward, upward


def test_the_library_never_imports_the_web_app():
    assert not [
        (a, b) for a, targets in GRAPH.items() if a.startswith("planner") for b in targets if b.startswith("app")
    ]


def test_planner_has_the_data_flow_subpackages():
    for package in ("geometry", "perception", "planners", "mission", "export", "cloud", "distributed"):
        assert (ROOT / "planner" / package / "__init__.py").is_file(), package


def test_long_modules_say_why():
    long = []
    for name, path in MODULES.items():
        lines = path.read_text(encoding="utf-8").count("\n")
        if lines > LONG_MODULE_LINES:
            doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
            if "one module because" not in doc.lower():
                long.append((name, lines))
    assert not long, f"split these or say in the docstring why they are one module: {long}"


def _deferred_imports_without_a_reason(path: Path) -> list[int]:
    """Lines of function-level imports of the project's own modules that no comment explains:
    neither a comment on the import (or on another import of its block) nor a comment line
    right above the block."""
    source = path.read_text(encoding="utf-8")
    lines = source.split("\n")
    bad = []
    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.ImportFrom):
                own = node.level > 0 or (node.module or "").split(".")[0] in ("planner", "app")
            elif isinstance(node, ast.Import):
                own = any(a.name.split(".")[0] in ("planner", "app") for a in node.names)
            else:
                continue
            if not own:
                continue
            first, last = node.lineno - 1, (node.end_lineno or node.lineno) - 1
            while first > 0 and lines[first - 1].strip().startswith(("from ", "import ")):
                first -= 1
            while last + 1 < len(lines) and lines[last + 1].strip().startswith(("from ", "import ")):
                last += 1
            block = lines[first : last + 1]
            above = lines[first - 1].strip() if first > 0 else ""
            if not (above.startswith("#") or any("#" in line for line in block)):
                bad.append(node.lineno)
    return bad


def test_function_level_imports_of_the_project_say_why():
    """A project module imported inside a function is deferred on purpose (start-up time, a heavy
    optional dependency, a cycle it breaks); the comment says which."""
    unexplained = {}
    for name, path in MODULES.items():
        lines = _deferred_imports_without_a_reason(path)
        if lines:
            unexplained[name] = lines
    assert not unexplained, unexplained
