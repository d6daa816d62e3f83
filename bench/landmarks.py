"""Benchmark: load the demo wind turbine and sample 10 k and 100 k oriented landmarks, from
the mesh and from a scan-like point cloud of it. Prints a table (best of ``--repeat``).

    .venv/bin/python -m bench.landmarks [--repeat 3] [--counts 10000 100000] [--no-cloud]

Timings on a shared machine are inflated by other load; the load average is printed.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


from planner.assets import find_structure  # noqa: E402
from planner.landmarks import sample_landmarks, save_landmarks  # noqa: E402
from planner.geometry.structure import load_structure  # noqa: E402


def best_of(repeat: int, fn):
    """``((best wall s, its CPU s), last result)`` of ``repeat`` calls of ``fn()``. CPU time
    counts every thread of the process, so it is less sensitive to other load than wall
    time (and can exceed it when open3d runs in parallel)."""
    best, out = (np.inf, np.inf), None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best = min(best, (time.perf_counter() - t0, time.process_time() - c0))
    return best, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--counts", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--no-cloud", action="store_true", help="skip the point-cloud rows")
    args = ap.parse_args(argv)

    path = find_structure("wind_turbine")
    print(f"load average before: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} "
          f"({os.cpu_count()} CPUs)")
    rows = []
    t_load, mesh = best_of(args.repeat, lambda: load_structure(path))
    rows.append(("mesh", path.name, f"{len(mesh.faces)} faces", "load", "-", t_load, "-"))
    for count in args.counts:
        t, lm = best_of(args.repeat, lambda: sample_landmarks(mesh, count=count, seed=0))
        rows.append(("mesh", path.name, f"{len(mesh.faces)} faces", "landmarks", len(lm), t, f"{lm.spacing:.3f}"))
    if not args.no_cloud:
        # A scan-like cloud: the visible surface at 5 cm, written as binary PLY and read back.
        scan = sample_landmarks(mesh, spacing=0.05, seed=1)
        with tempfile.TemporaryDirectory() as tmp:
            cloud_path = save_landmarks(scan.subset(np.arange(len(scan))), Path(tmp) / "turbine_scan.ply")
            t_load, cloud = best_of(args.repeat, lambda: load_structure(cloud_path))
        cloud.normals = None  # a raw scan: normals are estimated and oriented by the sampler
        rows.append(("cloud", "turbine_scan.ply", f"{len(cloud.points)} points", "load", "-", t_load, "-"))
        for count in args.counts:
            t, lm = best_of(args.repeat, lambda: sample_landmarks(cloud, count=count, seed=0))
            rows.append(("cloud", "turbine_scan.ply", f"{len(cloud.points)} points", "landmarks", len(lm), t,
                         f"{lm.spacing:.3f}"))

    print(f"{'input':6} {'file':18} {'size':>16} {'step':10} {'landmarks':>9} {'wall s':>8} {'cpu s':>8} "
          f"{'spacing m':>9}")
    for kind, name, size, step, n, (t, cpu), sp in rows:
        print(f"{kind:6} {name:18} {size:>16} {step:10} {n!s:>9} {t:8.3f} {cpu:8.3f} {sp:>9}")
    print(f"load average after: {os.getloadavg()[0]:.2f} (best of {args.repeat}; shared machine)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
