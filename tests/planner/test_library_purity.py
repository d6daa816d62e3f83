"""planner/ is a pure library: no module of it imports the web stack, not even lazily
inside a function (the web app's ``serve`` command lives in app.cli)."""

import ast
from pathlib import Path

PLANNER = Path(__file__).resolve().parents[2] / "planner"
WEB_STACK = {"app", "fastapi", "uvicorn", "viser", "starlette"}


def test_planner_never_imports_the_web_stack():
    offenders = []
    for path in sorted(PLANNER.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            offenders += [
                f"{path.relative_to(PLANNER.parent)}:{node.lineno} {n}" for n in names if n.split(".")[0] in WEB_STACK
            ]
    assert offenders == []
