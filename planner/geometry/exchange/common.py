"""What every structure reader shares: the error type, the size caps and the validation of
counts, indices, finite values and the bounding box (one set of rules for every format)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.errors import InputError

__all__ = [
    "StructureError",
    "StructureLimits",
    "RawGeometry",
    "check_count",
    "check_finite",
    "check_face_indices",
    "check_box",
    "merge_soup",
    "normals_and_sensors",
    "one_line",
]

# Per-point attribute names that carry normals or the scanner position, as exporters spell
# them (PLY properties, LAS/LAZ extra bytes; compared case-insensitively).
_NORMAL_NAMES = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"), ("normalx", "normaly", "normalz"))
_SENSOR_NAMES = tuple((f"{p}_x", f"{p}_y", f"{p}_z") for p in ("sensor", "scanner", "viewpoint", "origin"))


class StructureError(InputError):
    """A structure file cannot be used; the message says why in the user's terms."""


@dataclass
class StructureLimits:
    """Caps that protect the machine from absurd or hostile files."""

    max_bytes: int = 2_000_000_000
    """Largest file accepted, bytes."""
    max_vertices: int = 20_000_000
    """Most mesh vertices accepted."""
    max_faces: int = 20_000_000
    """Most mesh triangles accepted (after triangulating polygons)."""
    max_points: int = 30_000_000
    """Most point-cloud points accepted."""
    min_points: int = 10
    """Fewest point-cloud points accepted: normal estimation needs a neighbourhood, and a
    handful of points describes no structure."""
    max_extent: float = 100_000.0
    """Largest bounding-box side accepted after scaling, metres (a structure, not a country)."""
    min_extent: float = 1e-3
    """Smallest largest-side of the bounding box accepted after scaling, metres."""
    max_abs_coordinate: float = 1e8
    """Largest absolute coordinate accepted after scaling, metres."""


@dataclass
class RawGeometry:
    """What a reader returns, before validation of the geometry."""

    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    points: np.ndarray | None = None
    normals: np.ndarray | None = None
    sensors: np.ndarray | None = None
    """(P, 3) position of the scanner that measured each point, when the file says."""
    one_based: bool = False
    warnings: list[str] = field(default_factory=list)


def check_count(n: int, cap: int, what: str) -> None:
    if n > cap:
        raise StructureError(f"the file has {n} {what}, more than the limit of {cap}")


def check_finite(xyz: np.ndarray, what: str) -> None:
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise StructureError(
            f"{what} {i} has a non-finite coordinate ({', '.join(str(c) for c in xyz[i])}); "
            f"{int(bad.sum())} of {len(xyz)} {'vertices' if what == 'vertex' else what + 's'} "
            "are NaN or infinite"
        )


def check_face_indices(f: np.ndarray, n_vertices: int, *, one_based: bool) -> None:
    if len(f) == 0:
        return
    bad = (f < 0) | (f >= n_vertices)
    if bad.any():
        i = int(np.argmax(bad.any(axis=1)))
        j = int(f[i][bad[i]][0]) + (1 if one_based else 0)
        raise StructureError(f"face {i} refers to vertex {j} but the file has {n_vertices} vertices")


def check_box(xyz: np.ndarray, limits: StructureLimits) -> None:
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    size = float((hi - lo).max())
    if np.abs(xyz).max() > limits.max_abs_coordinate:
        raise StructureError(
            f"coordinates reach {np.abs(xyz).max():.3g} m, beyond the "
            f"{limits.max_abs_coordinate:.3g} m limit (wrong unit scale?)"
        )
    if size > limits.max_extent:
        raise StructureError(
            f"the bounding box is {size:.3g} m across, larger than the "
            f"{limits.max_extent:.3g} m limit (wrong unit scale? use scale=0.001 for mm)"
        )
    if size < limits.min_extent:
        raise StructureError(
            f"the bounding box is only {size:.3g} m across (all coordinates (almost) equal, or wrong unit scale)"
        )


def merge_soup(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangle soup ``(F, 3, 3)`` -> shared ``vertices (V, 3)``, ``faces (F, 3)`` (exact
    coordinate matches are merged)."""
    flat = np.ascontiguousarray(tri.reshape(-1, 3), dtype=np.float64)
    flat = flat + 0.0  # -0.0 and 0.0 must merge
    view = flat.view(np.dtype((np.void, flat.dtype.itemsize * 3))).ravel()
    _, first, inverse = np.unique(view, return_index=True, return_inverse=True)
    return flat[first], inverse.reshape(-1, 3).astype(np.int64)


def normals_and_sensors(columns: dict) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``(normals (P, 3) or None, sensor positions (P, 3) or None)`` from named per-point
    columns (``{name: (P,) array}``), whichever of the known spellings the file uses."""
    lower = {str(k).lower(): k for k in columns}

    def pick(names):
        for triple in names:
            if all(n in lower for n in triple):
                return np.stack([np.asarray(columns[lower[n]], dtype=np.float64) for n in triple], axis=1)
        return None

    return pick(_NORMAL_NAMES), pick(_SENSOR_NAMES)


def one_line(exc: BaseException, limit: int = 160) -> str:
    """A library's exception text on one line (libE57Format's spans several), at most ``limit``
    characters: errors reach users as one line."""
    text = " ".join(str(exc).replace("*", " ").split())
    return text if len(text) <= limit else text[: limit - 3] + "..."
