"""``pip install .`` with no extras gives a working library and CLI: it plans a thesis scenario
without fastapi, uvicorn, viser or redis installed (the layers are real, not a convention).

Builds a fresh virtual environment from the machine's package index (the same one
``scripts/setup.sh`` uses); takes a minute or two."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WEB_STACK = ("fastapi", "uvicorn", "viser", "redis", "rq")  # plotly comes with open3d


def test_core_install_plans_without_the_web_stack(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    # A copy of the sources, so the build never writes into the checkout (build/, egg-info).
    src = tmp_path / "src"
    shutil.copytree(
        ROOT,
        src,
        ignore=shutil.ignore_patterns(
            ".git", ".venv", "data", "__pycache__", "*.egg-info", "build", "node_modules", ".pytest_cache"
        ),
    )
    done = subprocess.run(
        [str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check", str(src)],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    probe = subprocess.run(
        [
            str(python),
            "-c",
            "import importlib.util, json; print(json.dumps("
            f"[m for m in {WEB_STACK!r} if importlib.util.find_spec(m)]))",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert json.loads(probe.stdout) == [], probe.stdout
    out = tmp_path / "ch7"
    run = subprocess.run(
        [
            str(venv / "bin" / "inspection-planner"),
            "plan",
            str(ROOT / "assets" / "scenarios" / "thesis_ch7_sinusoid.json"),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
        env={"PATH": f"{venv / 'bin'}:/usr/bin:/bin", "HOME": str(tmp_path)},
    )
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads((out / "result.json").read_text())
    assert result["planner"] == "inspection" and result["completed"] is True
    # The web command is there but says what to install instead of a traceback.
    serve = subprocess.run(
        [str(venv / "bin" / "inspection-planner"), "serve"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
        env={"PATH": f"{venv / 'bin'}:/usr/bin:/bin"},
    )
    assert serve.returncode != 0 and "pip install" in serve.stderr and "Traceback" not in serve.stderr
