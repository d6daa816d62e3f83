"""OFF reader (OFF / COFF / NOFF / CNOFF / STOFF): header counts are checked against the rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.geometry.exchange.common import RawGeometry, StructureError, StructureLimits, check_count


def read(data: bytes, *, limits: StructureLimits, path: Path) -> RawGeometry:
    text = data.decode("ascii", errors="replace")
    lines = [ln.split("#", 1)[0].strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines:
        raise StructureError("no content")
    first = lines[0].split()
    if not first[0].upper().endswith("OFF"):
        raise StructureError(f"missing the 'OFF' header (starts with {first[0][:20]!r})")
    kind = first[0].upper()
    if kind not in ("OFF", "COFF", "NOFF", "CNOFF", "STOFF"):
        raise StructureError(f"unsupported OFF variant {first[0]!r}")
    rest = first[1:]
    pos = 1
    if not rest:
        if len(lines) < 2:
            raise StructureError("missing the 'vertices faces edges' count line")
        rest = lines[1].split()
        pos = 2
    try:
        nv, nf = int(rest[0]), int(rest[1])
    except (ValueError, IndexError):
        raise StructureError(f"bad count line {' '.join(rest)!r} (expected 'vertices faces edges')") from None
    if nv < 0 or nf < 0:
        raise StructureError(f"negative counts in the header ({nv} vertices, {nf} faces)")
    check_count(nv, limits.max_vertices, "vertices (declared in the header)")
    check_count(nf, limits.max_faces, "faces (declared in the header)")
    if len(lines) - pos < nv + nf:
        raise StructureError(
            f"the header declares {nv} vertices and {nf} faces but the file has only "
            f"{len(lines) - pos} data lines; truncated"
        )
    vrows = [ln.split()[:3] for ln in lines[pos : pos + nv]]
    if any(len(r) < 3 for r in vrows):
        k = next(i for i, r in enumerate(vrows) if len(r) < 3)
        raise StructureError(f"vertex {k} has fewer than 3 coordinates")
    v = np.array(vrows, dtype=np.float64).reshape(-1, 3)
    faces: list[list[int]] = []
    n_poly = 0
    for k, ln in enumerate(lines[pos + nv : pos + nv + nf]):
        tok = ln.split()
        n = int(tok[0])
        if n < 3 or len(tok) < n + 1:
            raise StructureError(f"face {k} declares {n} vertices but lists {len(tok) - 1}")
        idx = [int(t) for t in tok[1 : n + 1]]
        if n > 3:
            n_poly += 1
        faces.extend([idx[0], idx[j], idx[j + 1]] for j in range(1, n - 1))
    f = np.array(faces, dtype=np.int64).reshape(-1, 3)
    if len(lines) - pos > nv + nf:
        raise StructureError(
            f"the header declares {nv} vertices and {nf} faces but the file has "
            f"{len(lines) - pos} data lines; the counts are wrong"
        )
    return RawGeometry(vertices=v, faces=f, warnings=[f"{n_poly} polygons triangulated"] if n_poly else [])
