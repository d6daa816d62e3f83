"""Generate the demo structures in this folder (deterministic; run from anywhere).

    .venv/bin/python assets/make_assets.py [--out DIR]

Every structure is in metres, z up (ENU), and is described in ``assets/README.md``.
Composite structures are unions of closed (watertight) parts that may touch or overlap;
the landmark sampler drops samples hidden inside another part.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent


# ------------------------------------------------------------------------------ helpers


def outward(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Flip a closed part whose faces wind inwards (negative signed volume)."""
    if mesh.volume < 0:
        mesh.faces = mesh.faces[:, ::-1]
    return mesh


def member(a, b, width: float, depth: float | None = None) -> trimesh.Trimesh:
    """A closed box beam from point ``a`` to point ``b`` with a ``width x depth`` section."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    length = float(np.linalg.norm(d))
    box = trimesh.creation.box(extents=(width, depth or width, length))
    rot = trimesh.geometry.align_vectors([0, 0, 1], d / length)
    rot[:3, 3] = 0.5 * (a + b)
    box.apply_transform(rot)
    return box


def box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation(0.5 * (lo + hi))
    return m


def frustum(r0: float, r1: float, z0: float, z1: float, sections: int = 64) -> trimesh.Trimesh:
    """Closed truncated cone around the z axis."""
    ang = 2 * np.pi * np.arange(sections) / sections
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    v = np.concatenate(
        [np.c_[r0 * ring, np.full(sections, z0)], np.c_[r1 * ring, np.full(sections, z1)], [[0, 0, z0], [0, 0, z1]]]
    )
    i = np.arange(sections)
    j = (i + 1) % sections
    side = np.concatenate([np.c_[i, j, j + sections], np.c_[i, j + sections, i + sections]])
    bottom = np.c_[np.full(sections, 2 * sections), j, i]
    top = np.c_[np.full(sections, 2 * sections + 1), i + sections, j + sections]
    return outward(trimesh.Trimesh(v, np.concatenate([side, bottom, top]), process=False))


def loft(sections: list[np.ndarray]) -> trimesh.Trimesh:
    """Closed solid through closed loops ``(K, 3)`` (same K), capped at both ends."""
    s = np.stack(sections)
    n_sec, k = s.shape[:2]
    v = np.concatenate([s.reshape(-1, 3), [s[0].mean(axis=0), s[-1].mean(axis=0)]])
    faces = []
    i = np.arange(k)
    j = (i + 1) % k
    for a in range(n_sec - 1):
        o0, o1 = a * k, (a + 1) * k
        faces.append(np.c_[o0 + i, o0 + j, o1 + j])
        faces.append(np.c_[o0 + i, o1 + j, o1 + i])
    c0, c1 = len(v) - 2, len(v) - 1
    faces.append(np.c_[np.full(k, c0), j, i])
    faces.append(np.c_[np.full(k, c1), (n_sec - 1) * k + i, (n_sec - 1) * k + j])
    return outward(trimesh.Trimesh(v, np.concatenate(faces), process=False))


def write(mesh: trimesh.Trimesh, name: str, out: Path = HERE) -> None:
    path = out / name
    if name.endswith(".ply"):
        data = trimesh.exchange.ply.export_ply(mesh, encoding="binary", include_attributes=False)
    elif name.endswith(".stl"):
        data = trimesh.exchange.stl.export_stl(mesh)
    elif name.endswith(".obj"):
        data = trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_texture=False, header=None).encode()
    else:
        raise ValueError(name)
    path.write_bytes(data)
    print(f"{name:32s} {len(mesh.vertices):7d} vertices {len(mesh.faces):7d} faces {path.stat().st_size / 1e3:8.1f} kB")


def union(parts) -> trimesh.Trimesh:
    return trimesh.util.concatenate(parts)


# ------------------------------------------------------------------------------ thesis


def thesis_sinusoid() -> trimesh.Trimesh:
    """Extruded sinusoid (ch. 7): z = 1 + sin(2 pi x / 5) over x in [-5, 5], y in [-2, 2]."""
    x = np.linspace(-5.0, 5.0, 161)
    y = np.linspace(-2.0, 2.0, 17)
    gx, gy = np.meshgrid(x, y, indexing="ij")
    gz = 1.0 + np.sin(2 * np.pi * gx / 5.0)
    v = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
    nx, ny = len(x), len(y)
    a = (np.arange(nx - 1)[:, None] * ny + np.arange(ny - 1)[None, :]).ravel()
    faces = np.concatenate([np.c_[a, a + ny, a + ny + 1], np.c_[a, a + ny + 1, a + 1]])
    return trimesh.Trimesh(v, faces, process=False)  # counter-clockwise from above: normals +z


def thesis_room() -> trimesh.Trimesh:
    v = np.array([[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]], dtype=float)
    return trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False)


def cylinder(radius: float, height: float, z0: float) -> trimesh.Trimesh:
    return frustum(radius, radius, z0, z0 + height, sections=96)


# ------------------------------------------------------------------------------ wind turbine


def airfoil(n_half: int = 24, thickness: float = 0.18, camber: float = 0.02) -> np.ndarray:
    """Closed NACA 4-digit-like loop ``(2 n_half, 2)`` in chord units (leading edge at 0)."""
    beta = np.linspace(0, np.pi, n_half + 1)
    x = 0.5 * (1 - np.cos(beta))
    yt = 5 * thickness * (0.2969 * np.sqrt(x) - 0.1260 * x - 0.3516 * x**2 + 0.2843 * x**3 - 0.1036 * x**4)
    p = 0.4
    yc = np.where(x < p, camber / p**2 * (2 * p * x - x**2), camber / (1 - p) ** 2 * (1 - 2 * p + 2 * p * x - x**2))
    upper = np.c_[x, yc + yt]
    lower = np.c_[x, yc - yt][::-1][1:-1]
    return np.concatenate([upper, lower])


def circle_like(n_half: int = 24) -> np.ndarray:
    """A circle of unit diameter parametrised like :func:`airfoil` (same point count)."""
    beta = np.linspace(0, np.pi, n_half + 1)
    x = 0.5 * (1 - np.cos(beta))
    upper = np.c_[x, 0.5 * np.sin(beta)]
    lower = np.c_[x, -0.5 * np.sin(beta)][::-1][1:-1]
    return np.concatenate([upper, lower])


def blade(hub: np.ndarray, azimuth: float, r_root: float = 1.0, length: float = 34.0) -> trimesh.Trimesh:
    """A twisted, tapered blade in the rotor plane (y-z), rotor axis along x."""
    e_r = np.array([0.0, np.cos(azimuth), np.sin(azimuth)])
    e_c = np.array([0.0, -np.sin(azimuth), np.cos(azimuth)])
    e_t = np.array([1.0, 0.0, 0.0])
    circ = circle_like()
    s_values = np.r_[np.linspace(0, 0.25, 11), np.linspace(0.25, 1.0, 26)[1:]]
    sections = []
    for s in s_values:
        r = r_root + s * length
        blend = np.clip((s - 0.04) / 0.18, 0, 1)
        blend = blend * blend * (3 - 2 * blend)  # smoothstep: root cylinder -> airfoil
        chord = np.interp(s, [0, 0.22, 1.0], [1.7, 3.2, 0.7])
        t_ratio = np.interp(s, [0.22, 1.0], [0.30, 0.15])
        root_d = 1.7
        af = airfoil(thickness=t_ratio)
        shape = (1 - blend) * (circ - [0.5, 0]) * root_d + blend * (af - [0.3, 0]) * chord
        twist = np.radians(np.interp(s, [0.2, 1.0], [13.0, 0.0]) + 2.0)
        c, t = np.cos(twist), np.sin(twist)
        u = shape[:, :1] * (c * e_c + t * e_t) + shape[:, 1:] * (-t * e_c + c * e_t)
        sections.append(hub + r * e_r + u)
    return loft(sections)


def wind_turbine() -> trimesh.Trimesh:
    tower_h = 62.0
    hub = np.array([-5.2, 0.0, tower_h + 1.9])
    parts = [frustum(2.1, 1.25, 0.0, tower_h + 0.5, sections=64)]
    nacelle = box([-4.0, -1.8, tower_h - 0.2], [7.5, 1.8, tower_h + 3.6])
    parts.append(nacelle)
    spinner = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    spinner.apply_scale([2.2, 1.6, 1.6])
    spinner.apply_translation(hub)
    parts.append(outward(spinner))
    for k in range(3):
        parts.append(blade(hub + [-0.6, 0, 0], np.pi / 2 + 2 * np.pi * k / 3))
    return union(parts)


# ------------------------------------------------------------------------------ bridge pier


def stadium_column(half_length: float, radius: float, z0: float, z1: float, n_arc: int = 24) -> trimesh.Trimesh:
    """Oblong column: two semicircular ends joined by flat faces (long axis along y)."""
    a = np.linspace(0.0, np.pi, n_arc + 1)
    end1 = np.c_[radius * np.cos(a), half_length + radius * np.sin(a)]  # +y end, from +x to -x
    end2 = -end1  # -y end, from -x back to +x
    ring = np.concatenate([end1, end2])  # a convex loop, counter-clockwise seen from +z
    bottom = np.c_[ring, np.full(len(ring), z0)]
    top = np.c_[ring, np.full(len(ring), z1)]
    return loft([bottom, top])


def bridge_pier() -> trimesh.Trimesh:
    parts = [
        box([-4.0, -5.0, 0.0], [4.0, 5.0, 1.2]),  # pile cap
        stadium_column(2.0, 1.0, 1.2, 11.0),  # column 2 m x 6 m
    ]
    # Hammerhead cap: 6.5 m long at the bottom, 11 m at the top, 2.4 m wide, 2 m deep.
    cap = np.array([[x, y, z] for z, half in ((11.0, 3.25), (13.0, 5.5)) for x in (-1.2, 1.2) for y in (-half, half)])
    parts.append(trimesh.convex.convex_hull(cap))
    for y in (-2.75, 2.75):
        for x in (-0.6, 0.6):
            parts.append(box([x - 0.3, y - 0.3, 13.0], [x + 0.3, y + 0.3, 13.3]))  # bearings
        parts.append(box([-12.0, y - 0.5, 13.3], [12.0, y + 0.5, 14.8]))  # girders
    parts.append(box([-12.0, -6.0, 14.8], [12.0, 6.0, 15.15]))  # deck slab
    for y in (-5.85, 5.85):
        parts.append(box([-12.0, y - 0.15, 15.15], [12.0, y + 0.15, 16.15]))  # parapets
    return union([outward(p) for p in parts])


# ------------------------------------------------------------------------------ lattice tower


def lattice_tower() -> trimesh.Trimesh:
    height, base, top, levels = 30.0, 6.0, 1.6, 8
    z = np.linspace(0.0, height, levels + 1)
    half = 0.5 * (base + (top - base) * z / height)
    corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)
    leg_pts = [np.c_[corners * h, np.full(4, zz)] for h, zz in zip(half, z)]
    parts = []
    for c in range(4):
        parts.append(member(leg_pts[0][c], leg_pts[-1][c], 0.3))
    for lv in range(levels):
        lo, hi = leg_pts[lv], leg_pts[lv + 1]
        for c in range(4):
            d = (c + 1) % 4
            parts.append(member(hi[c], hi[d], 0.15))  # horizontal
            parts.append(member(lo[c], hi[d], 0.12))  # X-bracing
            parts.append(member(lo[d], hi[c], 0.12))
    parts.append(frustum(0.12, 0.12, height - 0.5, height + 4.0, sections=24))  # mast
    platform = box([-top / 2 - 0.3, -top / 2 - 0.3, height], [top / 2 + 0.3, top / 2 + 0.3, height + 0.12])
    parts.append(platform)
    for k in range(3):
        a = 2 * np.pi * k / 3
        c = np.array([np.cos(a), np.sin(a)]) * (top / 2 + 0.25)
        panel = trimesh.creation.box(extents=(0.12, 0.5, 1.8))
        rot = trimesh.transformations.rotation_matrix(a, [0, 0, 1])
        rot[:3, 3] = [c[0], c[1], height - 1.2]
        panel.apply_transform(rot)
        parts.append(panel)
    return union([outward(p) for p in parts])


ASSETS = {
    "thesis_sinusoid.ply": thesis_sinusoid,
    "thesis_room.obj": thesis_room,
    "thesis_cylinder.stl": lambda: cylinder(0.5, 1.0, 0.0),
    "thesis_cylinder_experiment.stl": lambda: cylinder(0.165, 1.0, 0.1),
    "wind_turbine.ply": wind_turbine,
    "bridge_pier.ply": bridge_pier,
    "lattice_tower.ply": lattice_tower,
}
"""File name -> function building the structure (metres, z up)."""


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description="Write the demo structures.")
    parser.add_argument("--out", type=Path, default=HERE, help="output folder (default: this folder)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, build in ASSETS.items():
        write(build(), name, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
