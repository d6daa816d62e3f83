"""Load and validate a structure: a triangle mesh or a point cloud.

Supported files:

- meshes: STL (binary and ASCII), OBJ, PLY (with faces), OFF, GLB / glTF 2.0;
- point clouds: PLY (without faces), PCD, XYZ / PTS / TXT (``x y z [nx ny nz]`` rows),
  uncompressed LAS 1.0-1.4 (LAZ is refused with a hint: decompress it first).

Every file is parsed by a small reader in this module that checks what the file declares
against what it contains (binary STL triangle count against the file size, PLY element
counts against the body, OFF header counts against the rows, glTF accessors against their
buffers) BEFORE any trimesh/open3d geometry call: those libraries silently return empty
geometry on bad files and open3d crashes later on out-of-range face indices. A problem
raises one :class:`StructureError` whose message says what is wrong in the user's terms::

    face 12 refers to vertex 999999 but the file has 3 vertices

The parsers are this module's own rather than trimesh's loaders (trimesh builds the
``Trimesh`` afterwards): those loaders accept header counts that disagree with the body,
may resolve OBJ ``mtllib`` and glTF URIs through a file resolver, and leave nothing to check
between reading and use.

glTF files never resolve external references: buffers must be embedded (GLB binary chunk
or base64 ``data:`` URI); any other URI (``http://``, ``file://``, a relative file name) is
refused, as are files that require Draco or meshopt compression.

Coordinates are converted to the project frame at load time: unit ``scale``, ``up_axis``
("y" rotates a y-up file to z-up; glTF is y-up by specification, but exporters such as
trimesh write z-up data, so the axis is never guessed) and optional recentring
(footprint centre to x = y = 0, lowest point to z = 0).
"""

from __future__ import annotations

import base64
import json
import os
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from planner.errors import InputError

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
POINT_TYPES = ("ply", "pcd", "xyz", "pts", "txt", "las", "laz")
SUPPORTED_TYPES = tuple(dict.fromkeys(MESH_TYPES + POINT_TYPES))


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
    name: str = ""
    """Short name (the file stem)."""
    source: str = ""
    """Where it came from (the file path)."""
    warnings: list[str] = field(default_factory=list)
    """Things the loader fixed or noticed (degenerate faces dropped, normals missing, ...)."""
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------------ geometry

    @property
    def coordinates(self) -> np.ndarray:
        """(V, 3) vertices of a mesh or (P, 3) points of a cloud."""
        return self.vertices if self.kind == "mesh" else self.points

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) array ``[lo, hi]`` of the axis-aligned bounding box."""
        c = self.coordinates
        if self.kind == "mesh":
            c = c[np.unique(self.faces)] if len(self.faces) else c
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

            self._cache["trimesh"] = trimesh.Trimesh(self.vertices, self.faces, process=False,
                                                     validate=False)
        return self._cache["trimesh"]

    def face_areas(self) -> np.ndarray:
        """(F,) triangle areas, m^2."""
        return _triangle_areas(self.vertices, self.faces)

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
            _, counts = _edge_counts(self.faces)
            self._cache["watertight"] = bool(len(counts) and np.all(counts == 2))
        return self._cache["watertight"]

    def surface_query(self):
        """The :class:`planner.geometry.surface.SurfaceQuery` of this structure (built once)."""
        if "surface" not in self._cache:
            from planner.geometry.surface import SurfaceQuery

            if self.kind == "mesh":
                self._cache["surface"] = SurfaceQuery.from_mesh(self.vertices, self.faces)
            else:
                self._cache["surface"] = SurfaceQuery.from_points(self.points)
        return self._cache["surface"]

    def report(self) -> dict:
        """Summary for users: kind, counts, bounds, surface area, watertight, warnings."""
        lo, hi = self.bounds
        out: dict[str, Any] = {"name": self.name, "source": self.source, "kind": self.kind}
        if self.kind == "mesh":
            out["vertices"] = int(len(self.vertices))
            out["faces"] = int(len(self.faces))
            out["surface_area_m2"] = round(self.area, 6)
            out["watertight"] = self.is_watertight
        else:
            out["points"] = int(len(self.points))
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


def load_structure(path: str | os.PathLike, *, scale: float = 1.0, up_axis: str = "z",
                   recentre: bool = False, file_type: str | None = None,
                   limits: StructureLimits | None = None) -> Structure:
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
            f"(supported: {', '.join('.' + t for t in SUPPORTED_TYPES)})")
    size = path.stat().st_size
    if size == 0:
        raise StructureError(f"{path.name}: file is empty")
    if size > limits.max_bytes:
        raise StructureError(f"{path.name}: file is {size / 1e9:.1f} GB, larger than the "
                             f"{limits.max_bytes / 1e9:.1f} GB limit")
    data = path.read_bytes()
    reader = _READERS[ftype]
    try:
        raw = reader(data, limits=limits, path=path)
    except StructureError as exc:
        raise StructureError(f"{path.name}: {exc}") from None
    except (ValueError, IndexError, KeyError, TypeError, struct.error, UnicodeDecodeError,
            OverflowError) as exc:
        raise StructureError(f"{path.name}: not a valid {ftype.upper()} file ({exc})") from None
    try:
        structure = _finish(raw, scale=float(scale), up_axis=up_axis, recentre=recentre,
                            limits=limits)
    except StructureError as exc:
        raise StructureError(f"{path.name}: {exc}") from None
    structure.name = path.stem
    structure.source = str(path)
    return structure


@dataclass
class _Raw:
    """What a reader returns, before validation of the geometry."""

    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    points: np.ndarray | None = None
    normals: np.ndarray | None = None
    one_based: bool = False
    warnings: list[str] = field(default_factory=list)


def _finish(raw: _Raw, *, scale: float, up_axis: str, recentre: bool,
            limits: StructureLimits) -> Structure:
    """Validate the raw arrays and convert them to a :class:`Structure`."""
    warnings = list(raw.warnings)
    if raw.faces is not None and raw.vertices is not None and len(raw.faces) == 0:
        # A "mesh" file with vertices only is a point cloud in practice.
        if len(raw.vertices) == 0:
            raise StructureError("the file contains no vertices")
        warnings.append("the file has vertices but no faces; loaded as a point cloud")
        raw = _Raw(points=raw.vertices, warnings=warnings)
    if raw.faces is not None:
        v = np.asarray(raw.vertices, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(raw.faces).reshape(-1, 3)
        if len(v) == 0:
            raise StructureError("the file contains no vertices")
        _check_count(len(v), limits.max_vertices, "vertices")
        _check_count(len(f), limits.max_faces, "faces")
        _check_finite(v, "vertex")
        _check_face_indices(f, len(v), one_based=raw.one_based)
        f = f.astype(np.int64)
        v = _convert(v, scale=scale, up_axis=up_axis)
        _check_box(v[np.unique(f)], limits)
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
        _check_count(len(p), limits.max_points, "points")
        _check_finite(p, "point")
        p = _convert(p, scale=scale, up_axis=up_axis)
        _check_box(p, limits)
        if len(p) < limits.min_points:
            raise StructureError(f"the file has only {len(p)} points; a point cloud needs at least "
                                 f"{limits.min_points} to describe a structure")
        normals = None
        if raw.normals is not None:
            n = np.asarray(raw.normals, dtype=np.float64).reshape(-1, 3)
            norm = np.linalg.norm(n, axis=1)
            good = np.isfinite(norm) & (norm > 1e-12)
            if good.mean() < 0.99:
                warnings.append(f"{int((~good).sum())} of {len(n)} point normals are zero or "
                                "invalid; normals will be estimated")
            else:
                n = np.where(good[:, None], n / np.where(good, norm, 1.0)[:, None], 0.0)
                normals = _convert(n, scale=1.0, up_axis=up_axis)
        if normals is None and not any("normals" in w for w in warnings):
            warnings.append("point cloud has no normals; they are estimated when landmarks are sampled")
        s = Structure(kind="points", points=p, normals=normals, warnings=warnings)
    if recentre:
        lo, hi = s.bounds
        shift = -np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]])
        if s.kind == "mesh":
            s.vertices = s.vertices + shift
        else:
            s.points = s.points + shift
    elif np.abs(s.bounds).max() > 1e5:
        s.warnings.append("coordinates are far from the origin (> 100 km); consider recentre")
    return s


def _convert(xyz: np.ndarray, *, scale: float, up_axis: str) -> np.ndarray:
    out = xyz * scale if scale != 1.0 else xyz.copy()
    if up_axis == "y":
        out = np.stack([out[:, 0], -out[:, 2], out[:, 1]], axis=1)
    return out


def _check_count(n: int, cap: int, what: str) -> None:
    if n > cap:
        raise StructureError(f"the file has {n} {what}, more than the limit of {cap}")


def _check_finite(xyz: np.ndarray, what: str) -> None:
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise StructureError(f"{what} {i} has a non-finite coordinate ({', '.join(str(c) for c in xyz[i])}); "
                             f"{int(bad.sum())} of {len(xyz)} {'vertices' if what == 'vertex' else what + 's'} "
                             "are NaN or infinite")


def _check_face_indices(f: np.ndarray, n_vertices: int, *, one_based: bool) -> None:
    if len(f) == 0:
        return
    bad = (f < 0) | (f >= n_vertices)
    if bad.any():
        i = int(np.argmax(bad.any(axis=1)))
        j = int(f[i][bad[i]][0]) + (1 if one_based else 0)
        raise StructureError(f"face {i} refers to vertex {j} but the file has {n_vertices} vertices")


def _check_box(xyz: np.ndarray, limits: StructureLimits) -> None:
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    size = float((hi - lo).max())
    if np.abs(xyz).max() > limits.max_abs_coordinate:
        raise StructureError(f"coordinates reach {np.abs(xyz).max():.3g} m, beyond the "
                             f"{limits.max_abs_coordinate:.3g} m limit (wrong unit scale?)")
    if size > limits.max_extent:
        raise StructureError(f"the bounding box is {size:.3g} m across, larger than the "
                             f"{limits.max_extent:.3g} m limit (wrong unit scale? use scale=0.001 for mm)")
    if size < limits.min_extent:
        raise StructureError(f"the bounding box is only {size:.3g} m across (all coordinates "
                             f"(almost) equal, or wrong unit scale)")


def _triangle_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    a = v[f[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - a, v[f[:, 2]] - a), axis=1)


def _edge_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges ``(E, 2)`` of ``faces: (F, 3)`` and how many faces use each."""
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = e[:, 0] * (int(faces.max()) + 1 if len(faces) else 1) + e[:, 1]
    uniq, counts = np.unique(key, return_counts=True)
    return uniq, counts


# ======================================================================================
# Readers (bytes -> _Raw); each checks declared sizes before allocating anything big.
# ======================================================================================


def _merge_soup(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangle soup ``(F, 3, 3)`` -> shared ``vertices (V, 3)``, ``faces (F, 3)`` (exact
    coordinate matches are merged)."""
    flat = np.ascontiguousarray(tri.reshape(-1, 3), dtype=np.float64)
    flat = flat + 0.0  # -0.0 and 0.0 must merge
    view = flat.view(np.dtype((np.void, flat.dtype.itemsize * 3))).ravel()
    _, first, inverse = np.unique(view, return_index=True, return_inverse=True)
    return flat[first], inverse.reshape(-1, 3).astype(np.int64)


def _read_stl(data: bytes, *, limits: StructureLimits, path: Path) -> _Raw:
    n_bin = struct.unpack("<I", data[80:84])[0] if len(data) >= 84 else None
    head = data[:1024].lstrip().lower()
    looks_ascii = head.startswith(b"solid") and (b"facet" in data[:4096].lower() or len(data) < 84)
    if n_bin is not None and len(data) == 84 + 50 * n_bin and not (looks_ascii and n_bin == 0):
        _check_count(n_bin, limits.max_faces, "faces (binary STL header)")
        if n_bin == 0:
            raise StructureError("binary STL header declares 0 triangles")
        rec = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
        tri = np.frombuffer(data, dtype=rec, count=n_bin, offset=84)["v"].astype(np.float64)
        _check_finite(tri.reshape(-1, 3), "vertex")
        v, f = _merge_soup(tri)
        return _Raw(vertices=v, faces=f)
    if looks_ascii:
        text = data.decode("ascii", errors="replace")
        n_facets = len(re.findall(r"^\s*facet\b", text, flags=re.MULTILINE | re.IGNORECASE))
        verts = re.findall(r"^\s*vertex\s+(\S+)\s+(\S+)\s+(\S+)", text, flags=re.MULTILINE | re.IGNORECASE)
        if n_facets == 0:
            raise StructureError("ASCII STL without any 'facet' (empty solid)")
        if len(verts) != 3 * n_facets:
            raise StructureError(f"ASCII STL has {n_facets} facets but {len(verts)} vertex lines "
                                 f"(expected {3 * n_facets}); the file is truncated or malformed")
        _check_count(n_facets, limits.max_faces, "faces")
        try:
            tri = np.array(verts, dtype=np.float64).reshape(-1, 3, 3)
        except ValueError as exc:
            raise StructureError(f"ASCII STL has a vertex that is not a number ({exc})") from None
        _check_finite(tri.reshape(-1, 3), "vertex")
        v, f = _merge_soup(tri)
        return _Raw(vertices=v, faces=f)
    if n_bin is None:
        raise StructureError(f"too short for an STL file ({len(data)} bytes)")
    raise StructureError(f"binary STL header declares {n_bin} triangles ({84 + 50 * n_bin} bytes) "
                         f"but the file has {len(data)} bytes; truncated or not an STL file")


def _read_obj(data: bytes, *, limits: StructureLimits, path: Path) -> _Raw:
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
                _check_count(len(faces), limits.max_faces, "faces")
        if len(vlines) > limits.max_vertices:
            _check_count(len(vlines), limits.max_vertices, "vertices")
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
    return _Raw(vertices=v, faces=f, warnings=warnings)


def _read_off(data: bytes, *, limits: StructureLimits, path: Path) -> _Raw:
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
    _check_count(nv, limits.max_vertices, "vertices (declared in the header)")
    _check_count(nf, limits.max_faces, "faces (declared in the header)")
    if len(lines) - pos < nv + nf:
        raise StructureError(f"the header declares {nv} vertices and {nf} faces but the file has only "
                             f"{len(lines) - pos} data lines; truncated")
    vrows = [ln.split()[:3] for ln in lines[pos:pos + nv]]
    if any(len(r) < 3 for r in vrows):
        k = next(i for i, r in enumerate(vrows) if len(r) < 3)
        raise StructureError(f"vertex {k} has fewer than 3 coordinates")
    v = np.array(vrows, dtype=np.float64).reshape(-1, 3)
    faces: list[list[int]] = []
    n_poly = 0
    for k, ln in enumerate(lines[pos + nv:pos + nv + nf]):
        tok = ln.split()
        n = int(tok[0])
        if n < 3 or len(tok) < n + 1:
            raise StructureError(f"face {k} declares {n} vertices but lists {len(tok) - 1}")
        idx = [int(t) for t in tok[1:n + 1]]
        if n > 3:
            n_poly += 1
        faces.extend([idx[0], idx[j], idx[j + 1]] for j in range(1, n - 1))
    f = np.array(faces, dtype=np.int64).reshape(-1, 3)
    if len(lines) - pos > nv + nf:
        raise StructureError(f"the header declares {nv} vertices and {nf} faces but the file has "
                             f"{len(lines) - pos} data lines; the counts are wrong")
    return _Raw(vertices=v, faces=f, warnings=[f"{n_poly} polygons triangulated"] if n_poly else [])


# ------------------------------------------------------------------------------ PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _read_ply(data: bytes, *, limits: StructureLimits, path: Path) -> _Raw:
    if not data.startswith(b"ply"):
        raise StructureError("not a PLY file (missing the 'ply' magic line)")
    end = data.find(b"end_header")
    if end < 0:
        raise StructureError("PLY header has no 'end_header' line")
    nl = data.find(b"\n", end)
    body_start = len(data) if nl < 0 else nl + 1
    header = data[:end].decode("ascii", errors="replace").splitlines()
    fmt = None
    elements: list[dict] = []
    for line in header[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            fmt = tok[1] if len(tok) > 1 else None
        elif tok[0] == "element":
            if len(tok) != 3:
                raise StructureError(f"bad PLY element line {line!r}")
            count = int(tok[2])
            if count < 0:
                raise StructureError(f"PLY element {tok[1]} has a negative count {count}")
            elements.append({"name": tok[1], "count": count, "props": []})
        elif tok[0] == "property":
            if not elements:
                raise StructureError("PLY property before any element")
            if tok[1] == "list":
                if len(tok) != 5 or tok[2] not in _PLY_TYPES or tok[3] not in _PLY_TYPES:
                    raise StructureError(f"bad PLY list property {line!r}")
                elements[-1]["props"].append((tok[4], _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]]))
            else:
                if len(tok) != 3 or tok[1] not in _PLY_TYPES:
                    raise StructureError(f"bad PLY property {line!r}")
                elements[-1]["props"].append((tok[2], _PLY_TYPES[tok[1]], None))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise StructureError(f"unknown PLY format {fmt!r}")
    by_name = {e["name"]: e for e in elements}
    if "vertex" not in by_name:
        raise StructureError("PLY file has no 'vertex' element")
    vert = by_name["vertex"]
    face = by_name.get("face")
    _check_count(vert["count"], max(limits.max_vertices, limits.max_points), "vertices (declared in the header)")
    if face is not None:
        _check_count(face["count"], limits.max_faces, "faces (declared in the header)")
    body = data[body_start:]
    warnings = []
    if fmt == "ascii":
        values = _ply_ascii(body, elements)
    else:
        values, used = _ply_binary(body, elements, "<" if fmt == "binary_little_endian" else ">")
        if len(body) - used > 2:  # more than a trailing line break
            warnings.append(f"{len(body) - used} bytes after the elements the header declares were ignored")
    vv = values["vertex"]
    for c in ("x", "y", "z"):
        if c not in vv:
            raise StructureError(f"PLY vertex element has no '{c}' property")
    xyz = np.stack([vv["x"], vv["y"], vv["z"]], axis=1).astype(np.float64)
    normals = None
    if all(c in vv for c in ("nx", "ny", "nz")):
        normals = np.stack([vv["nx"], vv["ny"], vv["nz"]], axis=1).astype(np.float64)
    if face is not None and face["count"] > 0:
        fv = values["face"]
        key = "vertex_indices" if "vertex_indices" in fv else ("vertex_index" if "vertex_index" in fv else None)
        if key is None:
            raise StructureError("PLY face element has no 'vertex_indices' list")
        f, n_poly = _triangulate_lists(fv[key])
        warnings += [f"{n_poly} polygons triangulated"] if n_poly else []
        return _Raw(vertices=xyz, faces=f, warnings=warnings)
    return _Raw(points=xyz, normals=normals, warnings=warnings)


def _triangulate_lists(lists) -> tuple[np.ndarray, int]:
    """Face lists (a (F, k) array or a list of 1-D arrays) -> ``(F', 3)`` triangle fans."""
    if isinstance(lists, np.ndarray) and lists.ndim == 2:
        k = lists.shape[1]
        if k < 3:
            raise StructureError(f"faces have only {k} vertices")
        fan = np.concatenate([lists[:, [0, j, j + 1]] for j in range(1, k - 1)], axis=0) if k > 3 else lists
        return fan.astype(np.int64), (len(lists) if k > 3 else 0)
    out: list[list[int]] = []
    n_poly = 0
    for i, row in enumerate(lists):
        if len(row) < 3:
            raise StructureError(f"face {i} has only {len(row)} vertices")
        if len(row) > 3:
            n_poly += 1
        out.extend([row[0], row[j], row[j + 1]] for j in range(1, len(row) - 1))
    return np.array(out, dtype=np.int64).reshape(-1, 3), n_poly


def _truncated(element: dict, got: int | None = None) -> StructureError:
    what = f" (only {got} could be read)" if got is not None else ""
    return StructureError(f"the header declares {element['count']} {element['name']} elements but the "
                          f"body ends early{what}; the file is truncated")


def _ply_ascii(body: bytes, elements: list[dict]) -> dict:
    tokens = body.split()
    pos = 0
    out = {}
    for e in elements:
        props = e["props"]
        n = e["count"]
        scalar_only = all(p[2] is None for p in props)
        if scalar_only:
            need = n * len(props)
            if pos + need > len(tokens):
                raise _truncated(e, (len(tokens) - pos) // max(len(props), 1))
            arr = np.array(tokens[pos:pos + need], dtype=np.float64).reshape(n, len(props))
            pos += need
            out[e["name"]] = {p[0]: arr[:, i] for i, p in enumerate(props)}
            continue
        cols: dict[str, list] = {p[0]: [] for p in props}
        for row in range(n):
            for name, _, item in props:
                if pos >= len(tokens):
                    raise _truncated(e, row)
                if item is None:
                    cols[name].append(float(tokens[pos]))
                    pos += 1
                else:
                    k = int(tokens[pos])
                    if k < 0 or pos + 1 + k > len(tokens):
                        raise _truncated(e, row)
                    cols[name].append([int(t) for t in tokens[pos + 1:pos + 1 + k]])
                    pos += 1 + k
        out[e["name"]] = {name: (np.array(v) if props[i][2] is None else _maybe_rect(v))
                          for i, (name, v) in enumerate(cols.items())}
    if pos < len(tokens):
        counts = ", ".join(f"{e['count']} {e['name']}" for e in elements)
        raise StructureError(f"the header declares {counts} elements but the body holds "
                             f"{len(tokens) - pos} more values; the counts are wrong")
    return out


def _maybe_rect(lists: list) -> Any:
    if lists and all(len(x) == len(lists[0]) for x in lists):
        return np.array(lists, dtype=np.int64).reshape(len(lists), len(lists[0]))
    return lists


def _ply_binary(body: bytes, elements: list[dict], endian: str) -> tuple[dict, int]:
    """Element columns of a binary PLY body and how many bytes they took."""
    pos = 0
    out = {}
    for e in elements:
        props = e["props"]
        n = e["count"]
        if all(p[2] is None for p in props):
            dt = np.dtype([(p[0], endian + p[1]) for p in props])
            if pos + n * dt.itemsize > len(body):
                raise _truncated(e, (len(body) - pos) // max(dt.itemsize, 1))
            arr = np.frombuffer(body, dtype=dt, count=n, offset=pos)
            pos += n * dt.itemsize
            out[e["name"]] = {p[0]: arr[p[0]] for p in props}
            continue
        if n == 0:
            out[e["name"]] = {p[0]: np.zeros((0, 3), dtype=np.int64) for p in props}
            continue
        # Fast path: every list has the same length as the first row's.
        lens = []
        probe = pos
        for name, t, item in props:
            if item is None:
                probe += np.dtype(t).itemsize
                lens.append(None)
            else:
                if probe + np.dtype(t).itemsize > len(body):
                    raise _truncated(e, 0)
                k = int(np.frombuffer(body, dtype=endian + t, count=1, offset=probe)[0])
                lens.append(k)
                probe += np.dtype(t).itemsize + k * np.dtype(item).itemsize
        fields = []
        for (name, t, item), k in zip(props, lens):
            if item is None:
                fields.append((name, endian + t))
            else:
                fields.append((name + "__n", endian + t))
                fields.append((name, endian + item, (k,)))
        dt = np.dtype(fields)
        if pos + n * dt.itemsize <= len(body):
            arr = np.frombuffer(body, dtype=dt, count=n, offset=pos)
            uniform = all(np.all(arr[name + "__n"] == k) for (name, _, item), k in zip(props, lens) if item)
        else:
            uniform = False
        if uniform:
            pos += n * dt.itemsize
            out[e["name"]] = {p[0]: arr[p[0]] for p in props}
            continue
        cols: dict[str, list] = {p[0]: [] for p in props}
        for row in range(n):
            for name, t, item in props:
                size = np.dtype(t).itemsize
                if pos + size > len(body):
                    raise _truncated(e, row)
                val = np.frombuffer(body, dtype=endian + t, count=1, offset=pos)[0]
                pos += size
                if item is None:
                    cols[name].append(val)
                else:
                    k = int(val)
                    isz = np.dtype(item).itemsize
                    if k < 0 or pos + k * isz > len(body):
                        raise _truncated(e, row)
                    cols[name].append(np.frombuffer(body, dtype=endian + item, count=k, offset=pos).astype(np.int64))
                    pos += k * isz
        out[e["name"]] = {name: (np.array(v) if props[i][2] is None else v) for i, (name, v) in enumerate(cols.items())}
    return out, pos


# ------------------------------------------------------------------------------ point clouds


def _read_xyz(data: bytes, *, limits: StructureLimits, path: Path) -> _Raw:
    if b"\x00" in data[:4096]:
        raise StructureError("binary data in a text point-cloud file")
    text = data.decode("utf-8", errors="replace")
    lines = [ln.replace(",", " ").split() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln and not ln[0].startswith(("#", "//"))]
    declared = None
    if lines and len(lines[0]) == 1:
        try:
            declared = int(lines[0][0])
        except ValueError:
            raise StructureError(f"first line {lines[0][0]!r} is neither a point count nor a point") from None
        lines = lines[1:]
        if declared != len(lines):
            raise StructureError(f"the header declares {declared} points but the file has {len(lines)} rows")
    if not lines:
        raise StructureError("the file contains no points")
    _check_count(len(lines), limits.max_points, "points")
    width = min(len(ln) for ln in lines)
    if width < 3:
        k = next(i for i, ln in enumerate(lines) if len(ln) < 3)
        raise StructureError(f"row {k} has fewer than 3 numbers")
    use = 6 if (width >= 6 and path.suffix.lower() == ".xyz" or width == 6) else 3
    try:
        arr = np.array([ln[:use] for ln in lines], dtype=np.float64)
    except ValueError as exc:
        raise StructureError(f"a coordinate is not a number ({exc})") from None
    normals = arr[:, 3:6] if use == 6 else None
    return _Raw(points=arr[:, :3], normals=normals)


_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4",
              ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def _read_pcd(data: bytes, *, limits: StructureLimits, path: Path) -> _Raw:
    head: dict[str, list[str]] = {}
    pos = 0
    while True:
        nl = data.find(b"\n", pos)
        if nl < 0:
            raise StructureError("PCD header has no DATA line")
        line = data[pos:nl].decode("ascii", errors="replace").strip()
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        head[tok[0].upper()] = tok[1:]
        if tok[0].upper() == "DATA":
            break
        if pos > 65536:
            raise StructureError("not a PCD file (no DATA line in the first 64 kB)")
    for key in ("FIELDS", "SIZE", "TYPE", "POINTS"):
        if key not in head:
            raise StructureError(f"PCD header misses {key}")
    fields_ = head["FIELDS"]
    sizes = [int(s) for s in head["SIZE"]]
    types = head["TYPE"]
    counts = [int(c) for c in head.get("COUNT", ["1"] * len(fields_))]
    if not (len(fields_) == len(sizes) == len(types) == len(counts)):
        raise StructureError("PCD header FIELDS, SIZE, TYPE and COUNT have different lengths")
    n = int(head["POINTS"][0])
    if "WIDTH" in head and "HEIGHT" in head and int(head["WIDTH"][0]) * int(head["HEIGHT"][0]) != n:
        raise StructureError(f"PCD header WIDTH x HEIGHT = {int(head['WIDTH'][0]) * int(head['HEIGHT'][0])} "
                             f"but POINTS = {n}")
    if n < 0:
        raise StructureError(f"negative point count {n}")
    _check_count(n, limits.max_points, "points (declared in the header)")
    for c in ("x", "y", "z"):
        if c not in fields_:
            raise StructureError(f"PCD has no '{c}' field")
    mode = head["DATA"][0].lower() if head["DATA"] else ""
    body = data[pos:]
    cols: dict[str, np.ndarray] = {}
    if mode == "ascii":
        width = sum(counts)
        tokens = body.split()
        if len(tokens) < n * width:
            raise StructureError(f"the header declares {n} points but the body holds only "
                                 f"{len(tokens) // max(width, 1)}; truncated")
        arr = np.array(tokens[:n * width], dtype=np.float64).reshape(n, width)
        offs = np.cumsum([0] + counts)
        cols = {name: arr[:, offs[i]] for i, name in enumerate(fields_)}
    elif mode == "binary":
        try:
            dt = np.dtype([(name, "<" + _PCD_TYPES[(t.upper(), s)], (c,)) for name, s, t, c in
                           zip(fields_, sizes, types, counts)])
        except KeyError:
            raise StructureError("PCD header has an unsupported TYPE/SIZE combination") from None
        if n * dt.itemsize > len(body):
            raise StructureError(f"the header declares {n} points ({n * dt.itemsize} bytes) but the body has "
                                 f"{len(body)} bytes; truncated")
        arr = np.frombuffer(body, dtype=dt, count=n)
        cols = {name: arr[name][:, 0].astype(np.float64) for name in fields_}
    elif mode == "binary_compressed":
        if len(body) < 8:
            raise StructureError("compressed PCD body is missing its size header")
        comp, uncomp = struct.unpack("<II", body[:8])
        point_size = sum(s * c for s, c in zip(sizes, counts))
        if uncomp != n * point_size:
            raise StructureError(f"compressed PCD declares {uncomp} uncompressed bytes but {n} points "
                                 f"need {n * point_size}")
        if comp > len(body) - 8:
            raise StructureError(f"compressed PCD declares {comp} bytes but the body has {len(body) - 8}; truncated")
        import open3d as o3d  # sizes checked: safe to let open3d decompress

        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            pcd = o3d.io.read_point_cloud(str(path), format="pcd")  # its warnings would break "one line"
        pts = np.asarray(pcd.points, dtype=np.float64)
        if len(pts) == 0 and n > 0:
            raise StructureError("the compressed PCD body is corrupt (decompression failed)")
        if len(pts) != n:
            raise StructureError(f"compressed PCD declares {n} points but {len(pts)} could be read")
        normals = np.asarray(pcd.normals, dtype=np.float64) if pcd.has_normals() else None
        return _Raw(points=pts, normals=normals)
    else:
        raise StructureError(f"unknown PCD DATA mode {mode!r}")
    xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1)
    normals = None
    if all(c in cols for c in ("normal_x", "normal_y", "normal_z")):
        normals = np.stack([cols["normal_x"], cols["normal_y"], cols["normal_z"]], axis=1)
    # PCD marks missing returns with NaN; drop them instead of refusing the scan.
    bad = ~np.isfinite(xyz).all(axis=1)
    warnings = []
    if bad.any() and not bad.all():
        warnings.append(f"{int(bad.sum())} NaN points (missing returns) dropped")
        xyz = xyz[~bad]
        normals = normals[~bad] if normals is not None else None
    return _Raw(points=xyz, normals=normals, warnings=warnings)


# ------------------------------------------------------------------------------ glTF

_GLTF_COMPONENT = {5120: "i1", 5121: "u1", 5122: "i2", 5123: "u2", 5125: "u4", 5126: "f4"}
_GLTF_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_GLTF_ALLOWED_REQUIRED = ("KHR_mesh_quantization", "KHR_materials_", "KHR_texture_transform")


def _read_glb(data: bytes, *, limits: StructureLimits, path: Path) -> _Raw:
    if data[:4] != b"glTF":
        if data.lstrip()[:1] == b"{":
            return _read_gltf(data, limits=limits, path=path)
        raise StructureError("not a GLB file (missing the 'glTF' magic)")
    if len(data) < 20:
        raise StructureError("GLB file is too short for its header")
    _, version, length = struct.unpack("<4sII", data[:12])
    if version != 2:
        raise StructureError(f"GLB version {version} is not supported (only glTF 2.0)")
    if length != len(data):
        raise StructureError(f"GLB header declares {length} bytes but the file has {len(data)}; truncated")
    pos = 12
    doc = None
    binary = None
    while pos + 8 <= len(data):
        clen, ctype = struct.unpack("<II", data[pos:pos + 8])
        if pos + 8 + clen > len(data):
            raise StructureError(f"GLB chunk at byte {pos} declares {clen} bytes, past the end of the file")
        chunk = data[pos + 8:pos + 8 + clen]
        if ctype == 0x4E4F534A and doc is None:
            doc = json.loads(chunk.decode("utf-8"))
        elif ctype == 0x004E4942 and binary is None:
            binary = chunk
        pos += 8 + clen
    if doc is None:
        raise StructureError("GLB file has no JSON chunk")
    return _gltf_geometry(doc, binary, path=path, limits=limits)


def _read_gltf(data: bytes, *, limits: StructureLimits, path: Path) -> _Raw:
    if data[:4] == b"glTF":
        return _read_glb(data, limits=limits, path=path)
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StructureError(f"not a glTF file (invalid JSON: {exc})") from None
    return _gltf_geometry(doc, None, path=path, limits=limits)


def _gltf_buffer(buf: dict, index: int, binary: bytes | None, path: Path) -> bytes:
    uri = buf.get("uri")
    if uri is None:
        if index != 0 or binary is None:
            raise StructureError(f"buffer {index} has no data (no uri and no GLB binary chunk)")
        data = binary
    elif uri.startswith("data:"):
        head, _, payload = uri.partition(",")
        if ";base64" not in head:
            raise StructureError(f"buffer {index}: only base64 data URIs are supported")
        data = base64.b64decode(payload, validate=False)
    else:
        # External references are never followed (no network, no file system look-ups).
        raise StructureError(f"buffer {index} refers to an external resource {uri[:80]!r}; external "
                             "references are never followed: export a .glb or a glTF with embedded buffers")
    need = int(buf.get("byteLength", len(data)))
    if need > len(data):
        raise StructureError(f"buffer {index} declares {need} bytes but holds {len(data)}; truncated")
    return data


def _gltf_accessor(doc: dict, index: int, buffers: list, cache: dict) -> np.ndarray:
    if index in cache:
        return cache[index]
    acc = doc["accessors"][index]
    if "sparse" in acc:
        raise StructureError(f"accessor {index} is sparse, which is not supported")
    width = _GLTF_WIDTH[acc["type"]]
    ctype = _GLTF_COMPONENT.get(acc["componentType"])
    if ctype is None:
        raise StructureError(f"accessor {index} has unknown componentType {acc['componentType']}")
    count = int(acc["count"])
    if count < 0:
        raise StructureError(f"accessor {index} has a negative count")
    if "bufferView" not in acc:
        out = np.zeros((count, width))
        cache[index] = out
        return out
    view = doc["bufferViews"][acc["bufferView"]]
    buf = buffers[view["buffer"]]
    v_off = int(view.get("byteOffset", 0))
    v_len = int(view["byteLength"])
    if v_off < 0 or v_off + v_len > len(buf):
        raise StructureError(f"bufferView {acc['bufferView']} spans bytes {v_off}-{v_off + v_len} but buffer "
                             f"{view['buffer']} has {len(buf)} bytes")
    item = np.dtype("<" + ctype).itemsize
    elem = item * width
    stride = int(view.get("byteStride", elem) or elem)
    a_off = int(acc.get("byteOffset", 0))
    need = a_off + (stride * (count - 1) + elem if count else 0)
    if a_off < 0 or need > v_len:
        raise StructureError(f"accessor {index} needs {need} bytes but its bufferView has {v_len}")
    raw = np.frombuffer(buf, dtype=np.uint8, count=v_len, offset=v_off)[a_off:a_off + need]
    if stride == elem:
        arr = np.frombuffer(raw.tobytes(), dtype="<" + ctype).reshape(count, width)
    else:
        arr = np.lib.stride_tricks.as_strided(
            np.frombuffer(raw.tobytes() + b"\0" * elem, dtype=np.uint8), shape=(count, elem), strides=(stride, 1))
        arr = np.frombuffer(arr.copy().tobytes(), dtype="<" + ctype).reshape(count, width)
    arr = arr.astype(np.float64) if ctype == "f4" or acc.get("normalized") else arr.astype(np.int64)
    if acc.get("normalized") and ctype != "f4":
        info = np.iinfo(np.dtype(ctype))
        arr = np.maximum(arr / info.max, -1.0)
    cache[index] = arr
    return arr


def _node_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T  # column-major
    t = np.asarray(node.get("translation", [0, 0, 0]), dtype=np.float64)
    x, y, z, w = np.asarray(node.get("rotation", [0, 0, 0, 1]), dtype=np.float64)
    s = np.asarray(node.get("scale", [1, 1, 1]), dtype=np.float64)
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3] = r * s
    m[:3, 3] = t
    return m


def _gltf_geometry(doc: dict, binary: bytes | None, *, path: Path, limits: StructureLimits) -> _Raw:
    if not isinstance(doc, dict):
        raise StructureError("glTF JSON is not an object")
    version = str(doc.get("asset", {}).get("version", ""))
    if not version.startswith("2"):
        raise StructureError(f"glTF version {version or '(missing)'} is not supported (only 2.0)")
    required = doc.get("extensionsRequired", []) or []
    for ext in required:
        if "draco" in ext.lower() or "meshopt" in ext.lower():
            kind = "Draco" if "draco" in ext.lower() else "meshopt"
            raise StructureError(f"the file requires {kind} mesh compression ({ext}), which is not "
                                 "supported; export it without mesh compression")
        if not ext.startswith(_GLTF_ALLOWED_REQUIRED):
            raise StructureError(f"the file requires the unsupported glTF extension {ext}")
    buffers = [_gltf_buffer(b, i, binary, path) for i, b in enumerate(doc.get("buffers", []))]
    meshes = doc.get("meshes", [])
    nodes = doc.get("nodes", [])
    instances: list[tuple[int, np.ndarray]] = []
    scenes = doc.get("scenes")
    if scenes:
        roots = scenes[int(doc.get("scene", 0))].get("nodes", [])
        stack = [(int(r), np.eye(4), 0) for r in roots]
        visits = 0
        while stack:
            ni, parent, depth = stack.pop()
            visits += 1
            if depth > 64 or visits > 100_000:
                raise StructureError("glTF node hierarchy is cyclic or too deep")
            node = nodes[ni]
            world = parent @ _node_matrix(node)
            if "mesh" in node:
                instances.append((int(node["mesh"]), world))
            stack.extend((int(c), world, depth + 1) for c in node.get("children", []))
    else:
        instances = [(i, np.eye(4)) for i in range(len(meshes))]
    cache: dict = {}
    all_v, all_f = [], []
    offset = 0
    skipped = 0
    for mi, world in instances:
        for prim in meshes[mi].get("primitives", []):
            mode = int(prim.get("mode", 4))
            if "extensions" in prim and any("draco" in k.lower() for k in prim["extensions"]):
                raise StructureError("a primitive uses Draco compression, which is not supported")
            if mode not in (4, 5, 6):
                skipped += 1
                continue
            pos = _gltf_accessor(doc, int(prim["attributes"]["POSITION"]), buffers, cache)[:, :3]
            if "indices" in prim:
                idx = _gltf_accessor(doc, int(prim["indices"]), buffers, cache).ravel().astype(np.int64)
            else:
                idx = np.arange(len(pos), dtype=np.int64)
            if mode == 4:
                tri = idx[: len(idx) // 3 * 3].reshape(-1, 3)
            elif mode == 5:  # strip: alternate winding
                k = np.arange(max(len(idx) - 2, 0))
                tri = np.stack([idx[k], idx[k + 1 + (k % 2)], idx[k + 2 - (k % 2)]], axis=1)
            else:  # fan
                k = np.arange(1, max(len(idx) - 1, 1))
                tri = np.stack([np.full(len(k), idx[0]), idx[k], idx[k + 1]], axis=1) if len(idx) >= 3 else np.zeros((0, 3), np.int64)
            bad = (tri < 0) | (tri >= len(pos))
            if bad.any():
                i = int(np.argmax(bad.any(axis=1)))
                raise StructureError(f"mesh {mi}: face {i} refers to vertex {int(tri[i][bad[i]][0])} but the "
                                     f"primitive has {len(pos)} vertices")
            _check_finite(pos, "vertex")
            pw = pos @ world[:3, :3].T + world[:3, 3]
            if np.linalg.det(world[:3, :3]) < 0:
                tri = tri[:, ::-1]
            all_v.append(pw)
            all_f.append(tri + offset)
            offset += len(pw)
            _check_count(offset, limits.max_vertices, "vertices")
    if not all_v:
        raise StructureError("the glTF file contains no triangle meshes")
    warnings = [f"{skipped} non-triangle primitives (points/lines) ignored"] if skipped else []
    return _Raw(vertices=np.concatenate(all_v), faces=np.concatenate(all_f), warnings=warnings)


# ------------------------------------------------------------------------------ LAS

# Smallest record length of each LAS point data format (X, Y, Z are the first 12 bytes of all).
_LAS_RECORD = {0: 20, 1: 28, 2: 26, 3: 34, 4: 57, 5: 63, 6: 30, 7: 36, 8: 38, 9: 59, 10: 67}


def _read_las(data: bytes, *, limits: StructureLimits, path: Path) -> _Raw:
    if data[:4] != b"LASF":
        raise StructureError("not a LAS file (missing the 'LASF' signature)")
    if len(data) < 227:
        raise StructureError(f"LAS header needs 227 bytes but the file has {len(data)}")
    major, minor = data[24], data[25]
    header_size, offset = struct.unpack_from("<HI", data, 94)
    fmt_id, rec_len, n = struct.unpack_from("<BHI", data, 104)
    if major != 1 or minor > 4:
        raise StructureError(f"LAS version {major}.{minor} is not supported (1.0-1.4)")
    if fmt_id & 0xC0 or path.suffix.lower() == ".laz":
        raise StructureError("compressed LAS (LAZ) is not supported; decompress it to .las first "
                             "(e.g. laszip -i in.laz -o out.las)")
    if fmt_id not in _LAS_RECORD:
        raise StructureError(f"unknown LAS point data format {fmt_id}")
    if rec_len < _LAS_RECORD[fmt_id]:
        raise StructureError(f"LAS point format {fmt_id} needs records of {_LAS_RECORD[fmt_id]} bytes, "
                             f"the header says {rec_len}")
    if minor >= 4 and header_size >= 255 and len(data) >= 255:
        n = struct.unpack_from("<Q", data, 247)[0] or n
    if header_size < 227 or offset < header_size:
        raise StructureError(f"LAS header size {header_size} / point data offset {offset} are inconsistent")
    _check_count(n, limits.max_points, "points (declared in the header)")
    if n == 0:
        raise StructureError("the LAS header declares 0 points")
    if offset + n * rec_len > len(data):
        raise StructureError(f"the header declares {n} points ({n * rec_len} bytes from byte {offset}) but "
                             f"the file has {len(data)} bytes; truncated")
    scale = np.array(struct.unpack_from("<3d", data, 131))
    shift = np.array(struct.unpack_from("<3d", data, 155))
    if not (np.isfinite(scale).all() and np.isfinite(shift).all() and (scale != 0).all()):
        raise StructureError(f"LAS scale {scale.tolist()} / offset {shift.tolist()} are not usable")
    rec = np.dtype({"names": ["xyz"], "formats": [("<i4", 3)], "offsets": [0], "itemsize": rec_len})
    ijk = np.frombuffer(data, dtype=rec, count=n, offset=offset)["xyz"]
    return _Raw(points=ijk * scale + shift)


_READERS = {
    "stl": _read_stl,
    "obj": _read_obj,
    "ply": _read_ply,
    "off": _read_off,
    "glb": _read_glb,
    "gltf": _read_gltf,
    "pcd": _read_pcd,
    "xyz": _read_xyz,
    "pts": _read_xyz,
    "txt": _read_xyz,
    "las": _read_las,
    "laz": _read_las,
}
