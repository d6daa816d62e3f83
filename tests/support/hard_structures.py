"""Hard test structures the demo was not designed for (fixed shapes, no randomness).

Each builder returns a ``trimesh.Trimesh`` in metres, z up; ``write(mesh, folder, name)`` saves it
as binary PLY for scenario files. The shapes cover what real sites throw at the planners:

- ``open_tower``: a tapered lattice-like tower shell about 96 m tall, **open at the base**, whose
  base sits **below z = 0** (a foundation pit), with a closed top platform;
- ``statue``: an irregular closed body about 20 m tall with recesses and overhangs (a radially
  displaced ellipsoid, star-shaped so it stays a valid closed surface) and a head overhanging it;
- ``panel_field``: a field of thin **disjoint single-sided** solar panels, all facing up (tilted),
  raised on nothing (open surfaces; no inside);
- ``bridge``: a deck on two piers, whose deck underside needs an upward-looking camera;
- ``turbine``: the shipped ~99 m wind turbine (``assets/wind_turbine.ply``);
- ``lattice_tower``: the shipped 34 m lattice tower (``assets/lattice_tower.ply``), a 6 m wide
  truss of thin members the UAVs cannot enter;
- ``plant``: a small process plant -- a tank **open below z = 0** (sunk 1 m), three **thin
  disjoint pipes** of a rack at 6 m, a U-shaped building whose courtyard is a **recess**, and a
  slab on four posts (an **overhang** with a shadowed underside).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

ASSETS = Path(__file__).resolve().parents[2] / "assets"


def open_tower(
    height: float = 96.0, base_half: float = 6.0, top_half: float = 1.5, base_z: float = -1.5, rings: int = 24
) -> trimesh.Trimesh:
    """A square tapered shell from ``base_z`` (< 0) to ``height``: no bottom face, a closed
    top, and a platform (box) that overhangs the shaft below the top."""
    zs = np.linspace(base_z, height, rings + 1)
    half = base_half + (top_half - base_half) * (zs - base_z) / (height - base_z)
    corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], float)
    vertices = np.concatenate([np.column_stack([corners * h, np.full(4, z)]) for z, h in zip(zs, half)])
    faces = []
    for r in range(rings):
        for k in range(4):
            a, b = 4 * r + k, 4 * r + (k + 1) % 4
            c, d = a + 4, b + 4
            faces += [[a, b, d], [a, d, c]]
    top = 4 * rings
    faces += [[top, top + 1, top + 2], [top, top + 2, top + 3]]
    shaft = trimesh.Trimesh(vertices, np.asarray(faces), process=True)
    platform = trimesh.creation.box(extents=(3 * top_half * 2, 3 * top_half * 2, 1.2))
    platform.apply_translation((0.0, 0.0, 0.8 * height))
    return trimesh.util.concatenate([shaft, platform])


def statue(height: float = 20.0) -> trimesh.Trimesh:
    """An irregular closed body (bumps, recesses, overhangs) standing on z = 0, plus a head."""
    body = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    v = body.vertices
    theta = np.arctan2(v[:, 1], v[:, 0])
    phi = np.arccos(np.clip(v[:, 2], -1, 1))
    radius = 1.0 + 0.22 * np.sin(3 * theta) * np.sin(2 * phi) + 0.15 * np.cos(5 * phi) - 0.12 * np.sin(4 * theta + phi)
    body.vertices = v * radius[:, None] * np.array([3.0, 2.2, 0.42 * height])
    body.vertices[:, 2] -= body.vertices[:, 2].min()
    head = trimesh.creation.icosphere(subdivisions=3, radius=2.2)
    head.vertices *= np.array([1.2, 1.0, 1.1])
    head.apply_translation((1.2, 0.0, body.vertices[:, 2].max() + 1.4))
    return trimesh.util.concatenate([body, head])


def panel_field(
    rows: int = 3,
    cols: int = 4,
    width: float = 4.0,
    depth: float = 2.0,
    tilt_deg: float = 25.0,
    gap: float = 6.0,
    height: float = 1.2,
) -> trimesh.Trimesh:
    """``rows × cols`` single-sided rectangles (two triangles each), tilted ``tilt_deg`` about
    x and facing up (+z side), ``height`` m above z = 0, ``gap`` m between neighbours."""
    t = np.radians(tilt_deg)
    local = np.array(
        [[-width / 2, -depth / 2, 0], [width / 2, -depth / 2, 0], [width / 2, depth / 2, 0], [-width / 2, depth / 2, 0]]
    )
    rot = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    panels = []
    for r in range(rows):
        for c in range(cols):
            offset = np.array([c * (width + gap), r * (depth + gap), height + depth / 2 * np.sin(t)])
            panels.append(trimesh.Trimesh(local @ rot.T + offset, [[0, 1, 2], [0, 2, 3]], process=False))
    field = trimesh.util.concatenate(panels)
    assert np.all(field.face_normals[:, 2] > 0.5)
    return field


def bridge(
    length: float = 40.0, width: float = 8.0, deck_z: float = 8.0, deck_thickness: float = 1.0, pier_size: float = 2.0
) -> trimesh.Trimesh:
    """A deck box from ``deck_z`` to ``deck_z + deck_thickness`` on two piers standing on z = 0."""
    deck = trimesh.creation.box(extents=(length, width, deck_thickness))
    deck.apply_translation((0.0, 0.0, deck_z + deck_thickness / 2))
    parts = [deck]
    for x in (-length / 4, length / 4):
        pier = trimesh.creation.box(extents=(pier_size, pier_size * 2, deck_z))
        pier.apply_translation((x, 0.0, deck_z / 2))
        parts.append(pier)
    return trimesh.util.concatenate(parts)


def turbine() -> trimesh.Trimesh:
    """The shipped wind turbine (~99 m)."""
    return trimesh.load(ASSETS / "wind_turbine.ply", process=False)


def lattice_tower() -> trimesh.Trimesh:
    """The shipped lattice tower (34 m, 6.3 m wide)."""
    return trimesh.load(ASSETS / "lattice_tower.ply", process=False)


def plant() -> trimesh.Trimesh:
    """A tank, a pipe rack, a U-shaped building and a slab on posts (about 30 x 29 x 10 m)."""
    parts = []
    tank = trimesh.creation.cylinder(radius=4.0, height=10.0, sections=48)
    tank.apply_translation([0.0, 0.0, 4.0])  # from z = -1 to 9
    parts.append(tank)
    for k in range(3):
        pipe = trimesh.creation.cylinder(radius=0.3, height=20.0, sections=16)
        pipe.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
        pipe.apply_translation([14.0, -2.0 + 2.0 * k, 6.0])
        parts.append(pipe)
    for extents, centre in (
        ((12.0, 1.0, 6.0), (0.0, -14.0, 3.0)),
        ((12.0, 1.0, 6.0), (0.0, -24.0, 3.0)),
        ((1.0, 10.0, 6.0), (-5.5, -19.0, 3.0)),
    ):
        wall = trimesh.creation.box(extents=extents)
        wall.apply_translation(centre)
        parts.append(wall)
    slab = trimesh.creation.box(extents=(6.0, 6.0, 0.5))
    slab.apply_translation([14.0, -18.0, 5.0])
    parts.append(slab)
    for dx in (-2.5, 2.5):
        for dy in (-2.5, 2.5):
            post = trimesh.creation.box(extents=(0.4, 0.4, 4.75))
            post.apply_translation([14.0 + dx, -18.0 + dy, 2.375])
            parts.append(post)
    return trimesh.util.concatenate(parts)


BUILDERS = {
    "open_tower": open_tower,
    "statue": statue,
    "panel_field": panel_field,
    "bridge": bridge,
    "turbine": turbine,
    "lattice_tower": lattice_tower,
    "plant": plant,
}


def write(mesh: trimesh.Trimesh, folder: Path, name: str) -> Path:
    """Save ``mesh`` as binary PLY ``folder/name.ply`` and return the path."""
    path = Path(folder) / f"{name}.ply"
    mesh.export(path)
    return path
