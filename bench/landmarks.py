"""Benchmark: oriented landmarks from meshes and from scanned point clouds.

Rows: the demo wind turbine mesh (10 k / 100 k landmarks); simulated terrestrial LiDAR scans
(tests/support/scans.py: ray cast from stations, range noise, outliers, a ground plane) of the
turbine and of the statue at about 266 k and 2 M points, read back from a binary PLY file with
their scanner positions, then cleaned, oriented and sampled to 10 k landmarks (the issue 18
targets: 266 k -> 10 k with orientation <= 1 s CPU, 2 M <= 10 s); and the surface
reconstruction (Poisson + splats) of the 266 k scan. Prints wall and CPU time (best of
``--repeat``) and the load average: on a shared machine the figures are inflated by other load.

    python -m bench.landmarks [--repeat 3] [--counts 10000 100000] [--no-cloud] [--no-2m]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from planner.assets import find_structure
from planner.geometry.pointcloud import cloud_report, ensure_surface
from planner.geometry.structure import load_structure
from planner.landmarks import sample_landmarks


def best_of(repeat: int, fn, setup=None):
    """``((best wall s, its CPU s), last result)`` of ``repeat`` calls of ``fn(setup())``. CPU
    time counts every thread of the process, so it is less sensitive to other load than wall
    time (and can exceed it when open3d runs in parallel)."""
    best, out = (np.inf, np.inf), None
    for _ in range(repeat):
        arg = setup() if setup else None
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn(arg) if setup else fn()
        best = min(best, (time.perf_counter() - t0, time.process_time() - c0))
    return best, out


def write_scan_ply(path: Path, points: np.ndarray, sensors: np.ndarray) -> Path:
    """A binary PLY point cloud with ``sensor_x/y/z`` per point (what a scanner export gives)."""
    rec = np.zeros(len(points), dtype=[(c, "<f4") for c in ("x", "y", "z", "sensor_x", "sensor_y", "sensor_z")])
    for i, c in enumerate("xyz"):
        rec[c] = points[:, i]
        rec["sensor_" + c] = sensors[:, i]
    head = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\n"
        + "".join(f"property float {n}\n" for n in rec.dtype.names)
        + "end_header\n"
    )
    path.write_bytes(head.encode("ascii") + rec.tobytes())
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--counts", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--no-cloud", action="store_true", help="skip the point-cloud rows")
    ap.add_argument("--no-2m", action="store_true", help="skip the 2 M point rows")
    args = ap.parse_args(argv)

    la = os.getloadavg()
    print(f"load average before: {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} ({os.cpu_count()} CPUs)")
    rows = []
    path = find_structure("wind_turbine")
    t_load, mesh = best_of(args.repeat, lambda: load_structure(path))
    rows.append(("mesh", path.name, f"{len(mesh.faces)} faces", "load", "-", t_load, "-"))
    for count in args.counts:
        t, lm = best_of(args.repeat, lambda: sample_landmarks(load_structure(path), count=count, seed=0))
        rows.append(("mesh", path.name, f"{len(mesh.faces)} faces", "load+landmarks", len(lm), t, f"{lm.spacing:.3f}"))
    if not args.no_cloud:
        from tests.support import hard_structures, scans

        sizes = [266_000] + ([] if args.no_2m else [2_000_000])
        with tempfile.TemporaryDirectory() as tmp:
            for name in ("turbine", "statue"):
                truth = hard_structures.BUILDERS[name]()
                for size in sizes:
                    scan = scans.lidar_scan(truth, points=size, seed=1)
                    ply = write_scan_ply(Path(tmp) / f"{name}_{size}.ply", scan.points, scan.sensors)
                    label = f"{name} lidar"
                    t, cloud = best_of(args.repeat, lambda: load_structure(ply))
                    rows.append(("cloud", label, f"{len(cloud.points)} points", "load", "-", t, "-"))
                    t, lm = best_of(
                        min(args.repeat, 2 if size > 1e6 else args.repeat),
                        lambda s: sample_landmarks(s, count=10_000, seed=0),
                        setup=lambda: load_structure(ply),
                    )
                    rows.append(
                        ("cloud", label, f"{len(cloud.points)} points", "orient+10k", len(lm), t, f"{lm.spacing:.3f}")
                    )
                    if size == sizes[0]:
                        s = load_structure(ply)
                        t, _ = best_of(1, lambda: ensure_surface(s), setup=None)
                        rows.append(("cloud", label, f"{len(cloud.points)} points", "surface", "-", t, "-"))
                        rep = cloud_report(s)
                        print(
                            f"{label} {size}: cleaned to {rep['cleaning']['points_out']} points at "
                            f"{rep['cleaning']['voxel']:.3f} m voxels, ground z {rep['cleaning']['ground_z']}, "
                            f"orientation {rep['orientation']}, not oriented {100 * rep['unoriented_fraction']:.2f} %, "
                            f"surface {rep['surface']['triangles']} Poisson triangles, {rep['surface']['holes']} holes"
                        )
                    # Without scanner positions: visibility votes against the splat surface.
                    t, lm = best_of(
                        1,
                        lambda s: sample_landmarks(s, count=10_000, seed=0),
                        setup=lambda: _without_sensors(load_structure(ply)),
                    )
                    rows.append(
                        (
                            "cloud",
                            label + " (no sensors)",
                            f"{len(cloud.points)} points",
                            "orient+10k",
                            len(lm),
                            t,
                            f"{lm.spacing:.3f}",
                        )
                    )

    print(
        f"{'input':6} {'file':26} {'size':>16} {'step':15} {'landmarks':>9} {'wall s':>8} {'cpu s':>8} {'spacing m':>9}"
    )
    for kind, name, size, step, n, (t, cpu), sp in rows:
        print(f"{kind:6} {name:26} {size:>16} {step:15} {n!s:>9} {t:8.3f} {cpu:8.3f} {sp:>9}")
    la = os.getloadavg()
    print(f"load average after: {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} (best of {args.repeat}; shared machine)")
    return 0


def _without_sensors(structure):
    structure.sensors = None
    return structure


if __name__ == "__main__":
    sys.exit(main())
