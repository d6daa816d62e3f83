"""Wavefront OBJ reader (``v`` and ``f`` lines; ``mtllib`` and textures are never resolved)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.geometry.exchange.common import RawGeometry, StructureError, StructureLimits, check_count


def read(data: bytes, *, limits: StructureLimits, path: Path) -> RawGeometry:
    if b"\x00" in data[:4096]:
        raise StructureError("binary data in an OBJ file (OBJ is text)")
    text = data.decode("utf-8", errors="replace")
    vlines: list[str] = []
    faces: list[list[int]] = []
    n_poly = 0
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.lstrip()
        if line.startswith(("v ", "v\t")):
            vlines.append(line)
        elif line.startswith(("f ", "f\t")):
            tokens = line.split()[1:]
            if len(tokens) < 3:
                raise StructureError(f"line {lineno}: a face needs at least 3 vertices: {line.strip()!r}")
            try:
                idx = [int(t.split("/", 1)[0]) for t in tokens]
            except ValueError:
                raise StructureError(f"line {lineno}: face index is not an integer: {line.strip()!r}") from None
            nv = len(vlines)
            # OBJ indices are 1-based; negative ones count back from the latest vertex.
            idx = [i - 1 if i > 0 else (nv + i if i < 0 else -(10**12)) for i in idx]
            if len(idx) > 3:
                n_poly += 1
            faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
            if len(faces) > limits.max_faces:
                check_count(len(faces), limits.max_faces, "faces")
        if len(vlines) > limits.max_vertices:
            check_count(len(vlines), limits.max_vertices, "vertices")
    if not vlines:
        raise StructureError("no vertex ('v x y z') lines; not an OBJ mesh")
    rows = [ln.split()[1:4] for ln in vlines]  # (an optional 4th w coordinate is ignored)
    if any(len(r) < 3 for r in rows):
        k = next(i for i, r in enumerate(rows) if len(r) < 3)
        raise StructureError(f"vertex {k + 1} has fewer than 3 coordinates: {vlines[k].strip()!r}")
    try:
        v = np.array(rows, dtype=np.float64)
    except ValueError as exc:
        raise StructureError(f"a vertex coordinate is not a number ({exc})") from None
    f = np.array(faces, dtype=np.int64).reshape(-1, 3)
    if (f == -(10**12)).any():
        raise StructureError("face index 0 is invalid (OBJ indices start at 1)")
    warnings = [f"{n_poly} polygons triangulated"] if n_poly else []
    if len(f) and ((f < 0) | (f >= len(v))).any():
        bad = (f < 0) | (f >= len(v))
        i = int(np.argmax(bad.any(axis=1)))
        j = int(f[i][bad[i]][0]) + 1
        raise StructureError(f"face {i} refers to vertex {j} but the file has {len(v)} vertices")
    return RawGeometry(vertices=v, faces=f, warnings=warnings)
