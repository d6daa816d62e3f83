"""Build the ahead-of-time compiled kernels (``planner/_aot_kernels*.so`` and its manifest).

Run: ``.venv/bin/python -m scripts.build_kernels [--force]`` (``make setup`` runs it).

Why: a process that uses numba's on-disk cache still imports numba and its compiler and
builds the CPU target before the first kernel runs, ~1 s of CPU -- longer than a whole plan
of the thesis scenarios. An extension module compiled ahead of time by numba's ``pycc``
loads in under a millisecond and needs neither (:mod:`planner._jit`).

How: the signatures are the ones real work calls the kernels with. The script runs
representative workloads with the numba dispatchers (the thesis chapter 6 and 7 plans, a
short camera inspection of the wind turbine, a viewpoint plan, the mission export of a plan
in every format), records every signature each kernel was compiled for, exports each into
one module and writes the manifest (export names, the argument types as checked at call
time, a digest of the kernel modules' sources) last, so a failed build leaves none. Up to
date (same digest, module present) it does nothing. A build that fails prints why and exits
0: the planners then use numba's dispatchers, as without the module.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import importlib.util
import io
import json
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

os.environ["PLANNER_AOT"] = "0"  # record through the numba dispatchers, never the old module
os.environ.setdefault("PLANNER_JIT", "1")

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "assets" / "scenarios"


def _spec(numba_type) -> list | None:
    """The argument check ``planner._jit._matches`` applies, for one numba type (None when
    the type is not one a kernel is exported with)."""
    from numba.core import types

    if isinstance(numba_type, types.Array):
        if numba_type.layout not in ("C", "F", "A"):
            return None
        return ["array", str(numba_type.dtype), numba_type.ndim, numba_type.layout, not numba_type.mutable]
    if isinstance(numba_type, types.Boolean):
        return ["bool"]
    if isinstance(numba_type, types.Float) and numba_type.bitwidth == 64:
        return ["float"]
    if isinstance(numba_type, types.Integer) and numba_type.bitwidth == 64 and numba_type.signed:
        return ["int"]
    if isinstance(numba_type, types.BaseTuple):
        inner = [_spec(t) for t in numba_type.types]
        return None if any(s is None for s in inner) else ["tuple", inner]
    return None


def _workloads(folder: Path) -> None:
    """Plans and exports that call every kernel with the types real work uses."""
    from planner.cli import main

    def plan(doc: dict, name: str) -> Path:
        path = folder / f"{name}.json"
        path.write_text(json.dumps(doc))
        out = folder / name
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            code = main(["plan", str(path), "--out", str(out)])
        if code != 0:
            raise RuntimeError(f"workload {name}: plan exited {code}")
        return out

    def scenario(name: str) -> dict:
        doc = json.loads((SCENARIOS / name).read_text())
        structure = doc.get("structure")
        if isinstance(structure, dict) and "path" in structure:
            structure["path"] = str((SCENARIOS / structure["path"]).resolve())
        return doc

    ch7 = plan(scenario("thesis_ch7_sinusoid.json"), "ch7")
    plan(scenario("thesis_ch6_planar.json"), "ch6")
    turbine = scenario("wind_turbine_inspection.json")
    turbine["landmarks"]["count"] = 600
    turbine.setdefault("inspection", {})["t_max"] = 20.0
    # The thesis rule's gradient flow (a warm start flies pose mode from the start, and its
    # viewpoint plan is the workload below).
    turbine["inspection"]["warm_start"] = "off"
    plan(turbine, "turbine")
    viewpoints = copy.deepcopy(scenario("thesis_ch7_sinusoid.json"))
    viewpoints["planner"] = "viewpoints"
    viewpoints["perception"] = {"model": "camera", "hfov_deg": 70.0, "vfov_deg": 52.0, "standoff_m": 2.0}
    viewpoints["inspection"] = {"C_star": 1.0, "t_max": 900.0}
    viewpoints["vehicle"] = {**viewpoints.get("vehicle", {}), "min_clearance": 0.5, "min_separation": 1.0}
    viewpoints.setdefault("viewpoints", {}).update(routing_time_s=0.5, routing_iterations=200)
    plan(viewpoints, "viewpoints")
    for fmt, firmware in (("plan", "px4"), ("waypoints", "ardupilot"), ("kmz", "px4"), ("litchi", "px4")):
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            code = main(
                ["export", str(ch7), "--format", fmt, "--firmware", firmware, "--home", "59.35,18.07,0",
                 "--out", str(folder / f"export-{fmt}-{firmware}")]
            )  # fmt: skip
        if code != 0:
            raise RuntimeError(f"workload export {fmt}: exited {code}")


def build(force: bool = False) -> int:
    from planner import _jit

    files = sorted(
        str(Path(mod.__file__).resolve().relative_to(ROOT))
        for mod in _kernel_modules()  # every module defining a kernel
    )
    digest = _jit.sources_digest(files)
    built = importlib.util.find_spec(_jit.AOT_MODULE) is not None
    if not force and built and _jit.AOT_MANIFEST.exists():
        with contextlib.suppress(ValueError, KeyError, OSError):
            if json.loads(_jit.AOT_MANIFEST.read_text())["sources"] == digest:
                print("build_kernels: up to date")
                return 0
    _jit.AOT_MANIFEST.unlink(missing_ok=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp, tempfile.TemporaryDirectory() as cache:
        # An empty numba cache: every kernel compiled here, the ones only other kernels call
        # too (loaded from a warm cache, those never get a signature: the build exported 26
        # signatures with the cache warm against 52 from a fresh clone).
        os.environ["NUMBA_CACHE_DIR"] = cache
        _workloads(Path(tmp))
    t1 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pycc's pending deprecation
        from numba.pycc import CC

    cc = CC(_jit.AOT_MODULE.rsplit(".", 1)[1])
    cc.output_dir = str(Path(_jit.__file__).parent)
    cc.target_cpu = "host"  # built where it runs (make setup); numba's JIT targets the host too
    cc.verbose = False
    manifest: dict[str, list] = {}
    skipped = []
    for kernel in _jit.compiled.registry:
        dispatcher = kernel._dispatcher
        if dispatcher is None:
            continue
        for overload in dispatcher.overloads.values():
            signature = overload.signature
            specs = [_spec(t) for t in signature.args]
            if any(s is None for s in specs):
                skipped.append(f"{kernel.key}{signature}")
                continue
            name = f"k{sum(len(v) for v in manifest.values())}_{kernel.__name__.strip('_')}"
            cc.export(name, signature)(kernel._with_compiled_callees())
            manifest.setdefault(kernel.key, []).append([name, specs])
    if not manifest:
        print("build_kernels: no kernel was called by the workloads; nothing built")
        return 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cc.compile()
    t2 = time.perf_counter()
    tmp_manifest = _jit.AOT_MANIFEST.with_suffix(".json.tmp")
    tmp_manifest.write_text(json.dumps({"sources": digest, "files": files, "kernels": manifest}, indent=1))
    tmp_manifest.replace(_jit.AOT_MANIFEST)
    exports = sum(len(v) for v in manifest.values())
    print(
        f"build_kernels: {exports} signatures of {len(manifest)} kernels compiled ahead of time "
        f"(workloads {t1 - t0:.0f} s, compile {t2 - t1:.0f} s)"
        + (f"; left to numba's dispatcher: {', '.join(skipped)}" if skipped else "")
    )
    return 0


def _kernel_modules():
    """The modules defining kernels (``@compiled`` or ``= compiled(...)`` in their source),
    imported, so that the registry holds their kernels."""
    import importlib
    import re

    defines = re.compile(r"^@compiled\b|^\w+ = compiled\(", re.M)
    names = sorted(
        ".".join(path.relative_to(ROOT).with_suffix("").parts)
        for path in (ROOT / "planner").rglob("*.py")
        if path.name != "_jit.py" and defines.search(path.read_text(encoding="utf-8"))
    )
    return [importlib.import_module(name) for name in names]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--force", action="store_true", help="rebuild even when up to date")
    args = ap.parse_args(argv)
    try:
        return build(force=args.force)
    except Exception as exc:  # noqa: BLE001 -- optional speed-up: never fails the set-up
        print(f"build_kernels: not built ({type(exc).__name__}: {exc}); the planners use numba's dispatchers")
        return 0


if __name__ == "__main__":
    sys.exit(main())
