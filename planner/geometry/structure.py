"""Load and validate a structure: a triangle mesh or a point cloud.

Supported files (one reader module per format in :mod:`planner.geometry.exchange`):

- meshes: STL (binary and ASCII), OBJ, PLY (with faces), OFF, GLB / glTF 2.0;
- point clouds: PLY (without faces), PCD, XYZ / PTS / TXT (``x y z [nx ny nz]`` rows),
  LAS 1.0-1.4, LAZ (laspy + lazrs) and E57 (pye57; every scan, poses applied).

Every reader checks what the file declares against what it contains (binary STL triangle
count against the file size, PLY element counts against the body, OFF header counts against
the rows, glTF accessors against their buffers, LAS/LAZ/E57 point counts against the caps)
BEFORE any trimesh/open3d geometry call: those libraries silently return empty geometry on
bad files and open3d crashes later on out-of-range face indices. A problem raises one
:class:`StructureError` whose message says what is wrong in the user's terms::

    face 12 refers to vertex 999999 but the file has 3 vertices

The shared rules (caps, counts, indices, finite values, bounding box) are applied here to what
every reader returns (:mod:`planner.geometry.exchange.common`).

glTF files never resolve external references: buffers must be embedded (GLB binary chunk
or base64 ``data:`` URI); any other URI is refused, as are files that require Draco or
meshopt compression.

Point clouds keep what scanners record: per-point normals (PLY ``nx ny nz``, LAS extra bytes)
and the scanner position of each point (E57 scan poses, PLY / LAS ``sensor_x ...``), which
orient normals towards the sensor (:mod:`planner.geometry.pointcloud.normals`).

Coordinates are converted to the project frame at load time: unit ``scale``, ``up_axis``
("y" rotates a y-up file to z-up; glTF is y-up by specification, but exporters such as
trimesh write z-up data, so the axis is never guessed) and optional recentring
(footprint centre to x = y = 0, lowest point to z = 0). A bounding box implausible for a
structure in metres (under 0.5 m or over 5 km across) gives a unit warning.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.arrays import unique_values

from planner.geometry.exchange import READERS, RAISES_AS_INVALID
from planner.geometry.exchange.common import (
    RawGeometry,
    StructureError,
    StructureLimits,
    check_box,
    check_count,
    check_face_indices,
    check_finite,
)

__all__ = [
    "StructureError",
    "Structure",
    "StructureLimits",
    "load_structure",
    "MESH_TYPES",
    "POINT_TYPES",
    "SUPPORTED_TYPES",
]

MESH_TYPES = ("stl", "obj", "ply", "off", "glb", "gltf")
POINT_TYPES = ("ply", "pcd", "xyz", "pts", "txt", "las", "laz", "e57")
SUPPORTED_TYPES = tuple(dict.fromkeys(MESH_TYPES + POINT_TYPES))


# ======================================================================================
# Structure
# ======================================================================================


@dataclass
class Structure:
    """A loaded, validated structure in the project frame (metres, z up).

    ``kind == "mesh"``: ``vertices (V, 3) float64`` and ``faces (F, 3) int64`` (triangles,
    no degenerate faces); ``kind == "points"``: ``points (P, 3) float64`` and optional unit
    ``normals (P, 3)``.
    """

    kind: str
    """"mesh" or "points"."""
    vertices: np.ndarray | None = None
    """(V, 3) float64 mesh vertices, m."""
    faces: np.ndarray | None = None
    """(F, 3) int64 triangle vertex indices."""
    points: np.ndarray | None = None
    """(P, 3) float64 point-cloud positions, m."""
    normals: np.ndarray | None = None
    """(P, 3) float64 unit point normals from the file, if it had any."""
    sensors: np.ndarray | None = None
    """(P, 3) float64 position of the scanner that measured each point (E57 poses, PLY/LAS
    sensor fields), m; NaN rows where unknown; None when the file has none."""
    surface: tuple[np.ndarray, np.ndarray] | None = None
    """Point clouds: a triangle surface ``(vertices (V, 3), faces (F, 3))`` reconstructed from
    the points (:mod:`planner.geometry.pointcloud`; made on the first ``surface_query()`` when
    None); occlusion and clearance use it, plus the raw points as a conservative clearance check."""
    name: str = ""
    """Short name (the file stem)."""
    source: str = ""
    """Where it came from (the file path)."""
    warnings: list[str] = field(default_factory=list)
    """Things the loader fixed or noticed (degenerate faces dropped, normals missing, ...)."""
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------------ geometry

    def mesh_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(vertices (V, 3), faces (F, 3))`` of a mesh; a point cloud has none (ValueError)."""
        if self.vertices is None or self.faces is None:
            raise ValueError(f"{self.name or 'the structure'} is a point cloud, not a mesh")
        return self.vertices, self.faces

    @property
    def coordinates(self) -> np.ndarray:
        """(V, 3) vertices of a mesh or (P, 3) points of a cloud."""
        c = self.vertices if self.kind == "mesh" else self.points
        if c is None:
            raise ValueError(f"{self.name or 'the structure'} has no {'vertices' if self.kind == 'mesh' else 'points'}")
        return c

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) array ``[lo, hi]`` of the axis-aligned bounding box."""
        c = self.coordinates
        if self.kind == "mesh":
            faces = self.mesh_arrays()[1]
            c = c[unique_values(faces)] if len(faces) else c
        return np.stack([c.min(axis=0), c.max(axis=0)])

    @property
    def extent(self) -> np.ndarray:
        """(3,) side lengths of the bounding box, m."""
        lo, hi = self.bounds
        return hi - lo

    def trimesh(self):
        """The mesh as a ``trimesh.Trimesh`` (not processed; cached). Meshes only."""
        if self.kind != "mesh":
            raise StructureError(f"{self.name or 'structure'} is a point cloud, not a mesh")
        if "trimesh" not in self._cache:
            import trimesh

            self._cache["trimesh"] = trimesh.Trimesh(self.vertices, self.faces, process=False, validate=False)
        return self._cache["trimesh"]

    def face_areas(self) -> np.ndarray:
        """(F,) triangle areas, m^2."""
        return _triangle_areas(*self.mesh_arrays())

    @property
    def area(self) -> float | None:
        """Total surface area of a mesh, m^2 (None for a point cloud)."""
        return float(self.face_areas().sum()) if self.kind == "mesh" else None

    @property
    def is_watertight(self) -> bool:
        """Every edge of the mesh is shared by exactly two triangles (False for clouds)."""
        if self.kind != "mesh":
            return False
        if "watertight" not in self._cache:
            _, counts = _edge_counts(self.mesh_arrays()[1])
            self._cache["watertight"] = bool(len(counts) and np.all(counts == 2))
        return self._cache["watertight"]

    def surface_query(self):
        """The :class:`planner.geometry.surface.SurfaceQuery` of this structure (built once)."""
        if "surface" not in self._cache:
            # deferred: reading a structure (the upload parser) loads neither scipy nor open3d
            from planner.geometry.surface import SurfaceQuery

            if self.kind == "mesh":
                self._cache["surface"] = SurfaceQuery.from_mesh(self.vertices, self.faces)
            else:
                # deferred: the cloud pipeline (open3d) only for a point cloud's first query
                from planner.geometry.pointcloud import ensure_surface
                from planner.geometry.pointcloud.reconstruct import CloudSurfaceQuery

                if self.surface is None:
                    ensure_surface(self)
                self._cache["surface"] = CloudSurfaceQuery(*self.surface, points=self.points)
        return self._cache["surface"]

    def report(self) -> dict:
        """Summary for users: kind, counts, bounds, surface area, watertight, warnings."""
        lo, hi = self.bounds
        out: dict[str, Any] = {"name": self.name, "source": self.source, "kind": self.kind}
        if self.kind == "mesh":
            vertices, faces = self.mesh_arrays()
            out["vertices"] = int(len(vertices))
            out["faces"] = int(len(faces))
            out["surface_area_m2"] = round(float(self.face_areas().sum()), 6)
            out["watertight"] = self.is_watertight
        else:
            out["points"] = int(len(self.coordinates))
            out["has_normals"] = self.normals is not None
            out["surface_area_m2"] = None
            out["watertight"] = False
        out["bounds_min"] = [round(float(v), 6) for v in lo]
        out["bounds_max"] = [round(float(v), 6) for v in hi]
        out["size_m"] = [round(float(v), 6) for v in hi - lo]
        out["warnings"] = list(self.warnings)
        return out


# ======================================================================================
# Loading
# ======================================================================================


def load_structure(
    path: str | os.PathLike,
    *,
    scale: float = 1.0,
    up_axis: str = "z",
    recentre: bool = False,
    file_type: str | None = None,
    limits: StructureLimits | None = None,
) -> Structure:
    """Read, validate and convert a structure file.

    ``scale`` multiplies coordinates (0.001 for a file in millimetres); ``up_axis`` is the
    file's up axis ("z" or "y"; "y" rotates (x, y, z) -> (x, -z, y)); ``recentre`` moves
    the footprint centre to x = y = 0 and the lowest point to z = 0; ``file_type``
    overrides the extension ("stl", "ply", ...). Raises :class:`StructureError`.
    """
    limits = limits or StructureLimits()
    path = Path(path)
    if not (isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0):
        raise StructureError(f"scale must be a positive number, got {scale!r}")
    if up_axis not in ("z", "y"):
        raise StructureError(f"up_axis must be 'z' or 'y', got {up_axis!r}")
    if not path.exists():
        raise StructureError(f"{path}: file not found")
    if not path.is_file():
        raise StructureError(f"{path}: not a regular file")
    ftype = (file_type or path.suffix.lstrip(".")).lower()
    if ftype not in SUPPORTED_TYPES:
        raise StructureError(
            f"{path.name}: unsupported file type {('.' + ftype) if ftype else '(no extension)'} "
            f"(supported: {', '.join('.' + t for t in SUPPORTED_TYPES)})"
        )
    size = path.stat().st_size
    if size == 0:
        raise StructureError(f"{path.name}: file is empty")
    if size > limits.max_bytes:
        raise StructureError(
            f"{path.name}: file is {size / 1e9:.1f} GB, larger than the {limits.max_bytes / 1e9:.1f} GB limit"
        )
    data = path.read_bytes()
    reader = READERS[ftype]
    try:
        raw = reader(data, limits=limits, path=path)
    except StructureError as exc:
        raise StructureError(f"{path.name}: {exc}") from None
    except RAISES_AS_INVALID as exc:
        raise StructureError(f"{path.name}: not a valid {ftype.upper()} file ({exc})") from None
    try:
        structure = _finish(raw, scale=float(scale), up_axis=up_axis, recentre=recentre, limits=limits)
    except StructureError as exc:
        raise StructureError(f"{path.name}: {exc}") from None
    structure.name = path.stem
    structure.source = str(path)
    return structure


def _finish(raw: RawGeometry, *, scale: float, up_axis: str, recentre: bool, limits: StructureLimits) -> Structure:
    """Validate the raw arrays and convert them to a :class:`Structure`."""
    warnings = list(raw.warnings)
    if raw.faces is not None and raw.vertices is not None and len(raw.faces) == 0:
        # A "mesh" file with vertices only is a point cloud in practice.
        if len(raw.vertices) == 0:
            raise StructureError("the file contains no vertices")
        warnings.append("the file has vertices but no faces; loaded as a point cloud")
        raw = RawGeometry(points=raw.vertices, warnings=warnings)
    if raw.faces is not None:
        v = np.asarray(raw.vertices, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(raw.faces).reshape(-1, 3)
        if len(v) == 0:
            raise StructureError("the file contains no vertices")
        check_count(len(v), limits.max_vertices, "vertices")
        check_count(len(f), limits.max_faces, "faces")
        check_finite(v, "vertex")
        check_face_indices(f, len(v), one_based=raw.one_based)
        f = f.astype(np.int64)
        v = _convert(v, scale=scale, up_axis=up_axis)
        check_box(v[unique_values(f)], limits)
        areas = _triangle_areas(v, f)
        extent = float(np.ptp(v, axis=0).max())
        degenerate = ~(areas > (1e-10 * extent) ** 2)
        if degenerate.all():
            raise StructureError(f"all {len(f)} faces are degenerate (zero area); nothing to inspect")
        if degenerate.any():
            warnings.append(f"{int(degenerate.sum())} degenerate (zero-area) faces dropped")
            f = f[~degenerate]
        s = Structure(kind="mesh", vertices=v, faces=f, warnings=warnings)
    else:
        p = np.asarray(raw.points, dtype=np.float64).reshape(-1, 3)
        if len(p) == 0:
            raise StructureError("the file contains no points")
        check_count(len(p), limits.max_points, "points")
        check_finite(p, "point")
        p = _convert(p, scale=scale, up_axis=up_axis)
        check_box(p, limits)
        if len(p) < limits.min_points:
            raise StructureError(
                f"the file has only {len(p)} points; a point cloud needs at least "
                f"{limits.min_points} to describe a structure"
            )
        normals = None
        if raw.normals is not None:
            n = np.asarray(raw.normals, dtype=np.float64).reshape(-1, 3)
            norm = np.linalg.norm(n, axis=1)
            good = np.isfinite(norm) & (norm > 1e-12)
            if good.mean() < 0.99:
                warnings.append(
                    f"{int((~good).sum())} of {len(n)} point normals are zero or invalid; normals will be estimated"
                )
            else:
                n = np.where(good[:, None], n / np.where(good, norm, 1.0)[:, None], 0.0)
                normals = _convert(n, scale=1.0, up_axis=up_axis)
        if normals is None and not any("normals" in w for w in warnings):
            warnings.append("point cloud has no normals; they are estimated when landmarks are sampled")
        sensors = None
        if raw.sensors is not None:
            sensors = _convert(np.asarray(raw.sensors, dtype=np.float64).reshape(-1, 3), scale=scale, up_axis=up_axis)
            if len(sensors) != len(p):
                raise StructureError(f"the file gives {len(sensors)} scanner positions for {len(p)} points")
        s = Structure(kind="points", points=p, normals=normals, sensors=sensors, warnings=warnings)
    if recentre:
        lo, hi = s.bounds
        shift = -np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]])
        if s.kind == "mesh":
            s.vertices = s.vertices + shift
        else:
            s.points = s.points + shift
            if s.sensors is not None:
                s.sensors = s.sensors + shift
    elif np.abs(s.bounds).max() > 1e5:
        s.warnings.append("coordinates are far from the origin (> 100 km); consider recentre")
    s.warnings += unit_warnings(s.extent, scale)
    return s


PLAUSIBLE_SIZE_M = (0.5, 5000.0)
"""Largest bounding-box side of an inspectable structure, m: outside it the unit is likely wrong."""


def unit_warnings(extent: np.ndarray, scale: float) -> list[str]:
    """A warning when the bounding box ``extent (3,)`` (m, after ``scale``) is implausible for a
    structure: millimetres read as metres give kilometre towers, metres read as mm give toys."""
    size = float(np.max(extent))
    lo, hi = PLAUSIBLE_SIZE_M
    if size > hi:
        return [
            f"the structure is {size:.4g} m across, implausible for an inspected structure; is the "
            f"unit right (scale {scale:g}; a file in millimetres needs scale=0.001)?"
        ]
    if size < lo:
        return [
            f"the structure is only {size:.3g} m across; is the unit right (scale {scale:g}; a file "
            "in metres read with scale=0.001, or a model in km)?"
        ]
    return []


def _convert(xyz: np.ndarray, *, scale: float, up_axis: str) -> np.ndarray:
    out = xyz * scale if scale != 1.0 else xyz.copy()
    if up_axis == "y":
        out = np.stack([out[:, 0], -out[:, 2], out[:, 1]], axis=1)
    return out


def _triangle_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    a = v[f[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - a, v[f[:, 2]] - a), axis=1)


def _edge_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges ``(E, 2)`` of ``faces: (F, 3)`` and how many faces use each."""
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = e[:, 0] * (int(faces.max()) + 1 if len(faces) else 1) + e[:, 1]
    uniq, counts = np.unique(key, return_counts=True)
    return uniq, counts
