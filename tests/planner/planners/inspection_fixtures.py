"""Synthetic structures and landmarks for the inspection / roadmap tests (no asset files)."""

from __future__ import annotations

import numpy as np
import trimesh

from planner.geometry.surface import SurfaceQuery


def sinusoid_sheet(length=10.0, width=4.0, amplitude=1.0, wavelength=5.0, *, nx=20, ny=5, res=80):
    """A horizontal extruded sinusoid z = A sin(2 pi x / lambda) over [0, L] x [0, W].

    Returns ``(surface, q (nx*ny, 3), m (nx*ny, 3))`` with upward unit normals."""
    k = 2 * np.pi / wavelength
    xs = np.linspace(0, length, res)
    ys = np.linspace(0, width, 2)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    V = np.stack([X, Y, amplitude * np.sin(k * X)], -1).reshape(-1, 3)
    F = []
    for i in range(res - 1):
        a, b, c, d = 2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3
        F += [[a, c, b], [b, c, d]]
    surface = SurfaceQuery.from_mesh(V, np.asarray(F))
    gx = (np.arange(nx) + 0.5) / nx * length
    gy = (np.arange(ny) + 0.5) / ny * width
    GX, GY = np.meshgrid(gx, gy, indexing="ij")
    q = np.stack([GX, GY, amplitude * np.sin(k * GX)], -1).reshape(-1, 3)
    slope = amplitude * k * np.cos(k * q[:, 0])
    m = np.stack([-slope, np.zeros_like(slope), np.ones_like(slope)], -1)
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    return surface, q, m


def mesh_landmarks(mesh: trimesh.Trimesh, count: int, seed: int = 0):
    """``(surface, q, m)``: ``count`` random surface points of a closed mesh, outward normals."""
    q, face = trimesh.sample.sample_surface_even(mesh, count, seed=seed)
    m = mesh.face_normals[face]
    return SurfaceQuery.from_mesh(mesh.vertices, mesh.faces), np.asarray(q), np.asarray(m)


def box_structure(extents=(4.0, 4.0, 6.0), count=150, seed=0):
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation((0, 0, extents[2] / 2))
    return (mesh,) + mesh_landmarks(mesh, count, seed)


def sphere_structure(radius=2.0, count=150, seed=0):
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    mesh.apply_translation((0, 0, radius + 1.0))
    return (mesh,) + mesh_landmarks(mesh, count, seed)
