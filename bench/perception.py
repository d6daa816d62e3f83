"""Throughput of the perception models: (agent, landmark) pairs per second of ``evaluate``.

Run: ``.venv/bin/python -m bench.perception [--landmarks 20000] [--agents 4 16]``

The scene is a tower (cylinder, radius 5 m, height 40 m) with landmarks sampled evenly on
its surface and agents on a ring at each model's standoff, looking at the tower. Two
workloads per model:

- ``all``:    every agent against every landmark (the raw kernel, mostly zeros);
- ``culled``: only the landmarks within ``sensing_radius`` of some agent, found with a
  cKDTree, as a simulation evaluates them (``active`` = fraction of non-zero pairs).

The camera is measured without occlusion, with occlusion (rays cast on the candidate
pairs inside evaluate) and with a cached visibility passed as ``visible=``; the cost of
``visibility`` itself is reported per cast pair. Timings are the best of a few repeats on
one thread (set OMP_NUM_THREADS=1 for BLAS).
"""

from __future__ import annotations

import argparse
import math
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import trimesh  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from planner.geometry.surface import SurfaceQuery  # noqa: E402
from planner.perception import make_perception  # noqa: E402


def best_time(fn, *, min_total: float = 0.3, max_repeats: int = 50) -> float:
    """Best wall time of ``fn()`` over repeats lasting about ``min_total`` seconds."""
    fn()
    best = math.inf
    spent = 0.0
    for _ in range(max_repeats):
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        best = min(best, dt)
        spent += dt
        if spent > min_total:
            break
    return best


def tower(n_landmarks: int, seed: int = 0):
    mesh = trimesh.creation.cylinder(radius=5.0, height=40.0, sections=64)
    mesh.apply_translation([0, 0, 20.0])
    q, face = trimesh.sample.sample_surface_even(mesh, n_landmarks, seed=seed)
    return mesh, np.asarray(q), mesh.face_normals[face]


def ring(n_agents: int, distance: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    angle = np.linspace(0, 2 * math.pi, n_agents, endpoint=False)
    z = rng.uniform(5, 35, n_agents)
    radius = 5.0 + distance
    p = np.stack([radius * np.cos(angle), radius * np.sin(angle), z], axis=1)
    n = np.stack([-np.cos(angle), -np.sin(angle), np.zeros(n_agents)], axis=1)
    n += rng.normal(scale=0.1, size=n.shape)
    return p, n / np.linalg.norm(n, axis=1, keepdims=True)


def culled(p, q, radius):
    if not math.isfinite(radius):
        return np.arange(len(q))
    lists = cKDTree(q).query_ball_point(p, r=radius)
    return np.unique(np.concatenate([np.asarray(ix, dtype=int) for ix in lists]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--landmarks", type=int, default=20000)
    ap.add_argument("--agents", type=int, nargs="+", default=[4, 16])
    args = ap.parse_args()

    mesh, q, m = tower(args.landmarks)
    surface = SurfaceQuery.from_mesh(mesh.vertices, mesh.faces)
    models = [
        ("ellipsoid r=4 R=6", {"model": "ellipsoid", "r": 4.0, "R": 6.0}, None),
        ("footprint6 D=6", {"model": "footprint6", "D": 6.0}, None),
        ("camera, no occlusion", {"model": "camera", "standoff_m": 6.0, "occlusion": False}, None),
        ("camera, occlusion", {"model": "camera", "standoff_m": 6.0}, surface),
        ("camera, cached visibility", {"model": "camera", "standoff_m": 6.0}, surface),
    ]
    print(f"tower: {len(q)} landmarks; numpy {np.__version__}")
    print(f"{'model':28s} {'N':>3s} {'workload':>8s} {'pairs':>9s} {'active':>7s} {'ms':>8s} {'Mpairs/s':>9s}")
    for label, spec, surf in models:
        try:
            model = make_perception(spec, surface=surf)
        except Exception as exc:  # a model that has not landed yet
            print(f"{label:28s} unavailable: {exc}")
            continue
        standoff = getattr(model, "standoff", getattr(model, "r", getattr(model, "D", 6.0)))
        for n_agents in args.agents:
            p, n = ring(n_agents, standoff)
            for workload in ("all", "culled"):
                idx = np.arange(len(q)) if workload == "all" else culled(p, q, model.sensing_radius)
                qk, mk = q[idx], m[idx]
                kwargs = {}
                if label.endswith("cached visibility"):
                    kwargs["visible"] = model.visibility(p, qk, max_range=model.sensing_radius)
                dt = best_time(lambda: model.evaluate(p, n, qk, mk, **kwargs))
                per = model.evaluate(p, n, qk, mk, **kwargs)[0]
                pairs = n_agents * len(idx)
                active = np.count_nonzero(per) / max(pairs, 1)
                print(
                    f"{label:28s} {n_agents:3d} {workload:>8s} {pairs:9d} {active:7.3f} "
                    f"{dt * 1e3:8.2f} {pairs / dt / 1e6:9.1f}"
                )
    # Cost of the visibility refresh itself (one ray per pair within range).
    model = make_perception({"model": "camera", "standoff_m": 6.0}, surface=surface)
    for n_agents in args.agents:
        p, _ = ring(n_agents, model.standoff)
        idx = culled(p, q, model.sensing_radius)
        qk = q[idx]
        dist = np.linalg.norm(p[:, None] - qk[None], axis=-1)
        cast = int(np.count_nonzero(dist < model.sensing_radius))
        dt = best_time(lambda: model.visibility(p, qk, max_range=model.sensing_radius))
        print(f"visibility refresh N={n_agents}: {cast} rays in {dt * 1e3:.1f} ms ({cast / dt / 1e6:.2f} M rays/s)")


if __name__ == "__main__":
    main()
