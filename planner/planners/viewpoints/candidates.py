"""Candidate viewpoints and what each of them sees.

A candidate is a camera pose ``(p, n)`` at the camera's standoff from a landmark (or from
the mean pose of a cell of landmarks), looking back at it along a direction of its view
cone, inside the safe set: at least the clearance (plus a margin) from the structure,
outside it, above the floor, with a camera pitch inside the gimbal band. Two sources:

- **multi-landmark seeds**: landmarks are binned into cells (position at ``cluster_m``,
  and the dominant axis of the normal, so the two faces of a thin plate never share a
  seed); each cell's mean position and normal seeds a ring of poses. These see many
  landmarks at once and make most of the cover;
- **finer and per-landmark seeds**: the landmarks that no pose of the first round sees well
  enough seed finer cells (a third of the size), and those still unseen get a ring each,
  with wider tilts; what is still unseen is unreachable and reported.

Directions on a ring are ``cos(t) m + sin(t) (cos(a) u + sin(a) w)`` for the tilts ``t``
and azimuths ``a``; a direction whose camera pitch falls outside the gimbal band is
replaced by the nearest one on the band's edge (same heading). A pose too close to the
structure is moved out along its ray (up to the camera's usable distance) before it is
given up.

Visibility is the scenario's perception model itself (occlusion by ray casting
included), evaluated in spatial batches: the poses of one batch share the landmarks
within the sensing radius of the batch, so one vectorised call scores them all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from planner._jit import compiled
from planner.geometry.surface import SurfaceQuery
from planner.perception.pairs import pair_model_params, pair_value

__all__ = ["SafeSet", "CandidateSet", "generate_candidates", "perception_matrix", "ring_directions"]

# Pairs per batched perception call (memory of the dense (poses x landmarks) block).
_BATCH_PAIRS = 1_500_000
_PERCEIVED = 1e-6
"""Perception below this is not an entry of the perception matrix."""
# Outward pushes (fractions of the standoff) tried for a pose that is too close.
_PUSHES = (1.0, 1.2, 1.45)
_WIDE_TILTS_DEG = (65.0, 80.0)


@dataclass
class SafeSet:
    """Where a camera may be: clearance from ``surface``, above ``floor``, pitch in the band."""

    surface: SurfaceQuery
    """planner.geometry.surface.SurfaceQuery of the structure."""
    clearance: float
    """Minimum distance from the surface, m (vehicle clearance + margin)."""
    floor: float
    """Lowest allowed z, m."""
    pitch_min: float
    """Lowest camera pitch asin(n_z), rad."""
    pitch_max: float
    """Highest camera pitch, rad."""

    def contains(self, p: np.ndarray) -> np.ndarray:
        """``(K,) bool`` for positions ``p: (K, 3)``."""
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        ok = p[:, 2] >= self.floor
        if ok.any():
            idx = np.flatnonzero(ok)
            ok[idx] = self.surface.distance(p[idx]) >= self.clearance
            idx = idx[ok[idx]]
            if len(idx):
                ok[idx] = ~self.surface.inside(p[idx])
        return ok

    def clamp_pitch(self, n: np.ndarray) -> np.ndarray:
        """Unit axes ``n: (K, 3)`` with their pitch clamped into the band, heading kept
        (a vertical axis keeps heading east)."""
        pitch = np.arcsin(np.clip(n[:, 2], -1.0, 1.0))
        heading = np.arctan2(n[:, 1], n[:, 0])
        clamped = np.clip(pitch, self.pitch_min, self.pitch_max)
        out = n.copy()
        moved = clamped != pitch
        out[moved] = np.column_stack(
            [np.cos(clamped) * np.cos(heading), np.cos(clamped) * np.sin(heading), np.sin(clamped)]
        )[moved]
        return out


@dataclass
class CandidateSet:
    """Candidate poses and their perception of every landmark."""

    p: np.ndarray
    """(V, 3) positions."""
    n: np.ndarray
    """(V, 3) unit camera axes."""
    per: sparse.csr_matrix
    """(V, M) perception of landmark j from candidate v (only non-zero entries stored)."""
    seed_landmark: np.ndarray
    """(V,) landmark a candidate was made for, -1 for a cell seed."""

    def sees(self, threshold: float) -> sparse.csr_matrix:
        """(V, M) bool: perception at least ``threshold``."""
        out = self.per.copy()
        out.data = out.data >= threshold
        out.eliminate_zeros()
        return out.astype(bool)


def ring_directions(m: np.ndarray, tilts: np.ndarray, azimuths: int) -> np.ndarray:
    """``(K, D, 3)`` unit directions from each landmark (normal ``m: (K, 3)``) outward:
    the normal itself for tilt 0, else ``azimuths`` headings per tilt."""
    u = np.cross(m, np.where(np.abs(m[:, 0:1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(m, u)
    dirs = []
    for t in tilts:
        if t < 1e-9:
            dirs.append(m[:, None, :])
            continue
        a = 2 * np.pi * np.arange(azimuths) / azimuths
        dirs.append(
            math.cos(t) * m[:, None, :]
            + math.sin(t) * (np.cos(a)[None, :, None] * u[:, None, :] + np.sin(a)[None, :, None] * w[:, None, :])
        )
    return np.concatenate(dirs, axis=1)


def _poses_for(
    seed_q: np.ndarray,
    seed_m: np.ndarray,
    tilts_deg,
    azimuths: int,
    standoff: float,
    max_distance: float,
    safe: SafeSet,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Safe poses around seeds ``seed_q, seed_m: (K, 3)``: ``(p, n, seed index)``."""
    if len(seed_q) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=int)
    dirs = ring_directions(seed_m, np.radians(np.asarray(tilts_deg, dtype=np.float64)), azimuths)
    K, D, _ = dirs.shape
    owner = np.repeat(np.arange(K), D)
    ray = dirs.reshape(-1, 3)
    # Camera axis looks back along the ray, then into the gimbal band; the pose sits on the
    # (possibly clamped) axis through the seed, so the seed stays centred in the image.
    n = safe.clamp_pitch(-ray)
    ray = -n
    q = seed_q[owner]
    p = np.full((len(ray), 3), np.nan)
    todo = np.arange(len(ray))
    for push in _PUSHES:
        dist = min(push * standoff, 0.97 * max_distance)
        cand = q[todo] + dist * ray[todo]
        ok = safe.contains(cand)
        p[todo[ok]] = cand[ok]
        todo = todo[~ok]
        if not len(todo):
            break
    keep = np.isfinite(p[:, 0])
    return p[keep], n[keep], owner[keep]


def perception_matrix(
    p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray, model, *, tree: cKDTree | None = None
) -> sparse.csr_matrix:
    """``(V, M)`` sparse perception of landmarks ``q, m: (M, 3)`` from poses ``p, n: (V, 3)``
    with ``model`` (occlusion included), computed in spatial batches."""
    V, M = len(p), len(q)
    if V == 0 or M == 0:
        return sparse.csr_matrix((V, M))
    tree = tree or cKDTree(q)
    radius = float(model.sensing_radius)
    if not np.isfinite(radius):
        radius = float(np.linalg.norm(np.ptp(q, axis=0))) + 1.0
    # Batches: poses in cells of the sensing radius, sorted so a cell's poses are adjacent.
    # Cells of half the radius: fewer landmarks per batch that no pose of it can see.
    cell = np.floor((p - p.min(axis=0)) / max(0.5 * radius, 1e-6)).astype(np.int64)
    order = np.lexsort(cell.T[::-1])
    keys = cell[order]
    breaks = np.flatnonzero(np.any(np.diff(keys, axis=0) != 0, axis=1)) + 1
    pair_model = pair_model_params(model) if _perceived_pairs_kernel.enabled else None
    rows, cols, vals = [], [], []
    for group in np.split(order, breaks):
        centre = p[group].mean(axis=0)
        spread = float(np.linalg.norm(p[group] - centre, axis=1).max())
        near = np.asarray(tree.query_ball_point(centre, r=radius + spread), dtype=np.int64)
        if not len(near):
            continue
        step = max(1, _BATCH_PAIRS // len(near))
        for s in range(0, len(group), step):
            g = group[s : s + step]
            if pair_model is None:
                per = model.value(p[g], n[g], q[near], m[near])
                r, c = np.nonzero(per > _PERCEIVED)
                rows.append(g[r])
                cols.append(near[c])
                vals.append(per[r, c])
                continue
            # Compiled: one pass over the pairs, the model's formulas without occlusion, then
            # rays only for the pairs it perceives (the numpy value casts one for every pair
            # inside the supports, perceived or not).
            r, c, v = _perceived_pairs(pair_model, p[g], n[g], q[near], m[near])
            if getattr(model, "occludes", False) and len(r):
                v = v * model.surface.visible(p[g][r], q[near][c], target_margin=model.config.occlusion_margin_m)
                r, c, v = r[v > _PERCEIVED], c[v > _PERCEIVED], v[v > _PERCEIVED]
            rows.append(g[r])
            cols.append(near[c])
            vals.append(v)
    if not rows:
        return sparse.csr_matrix((V, M))
    return sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(V, M))


def _perceived_pairs(pair_model, p, n, q, m):
    """``(r, c, per)``: the pairs (pose ``r``, landmark ``c``) of ``p, n: (P, 3)`` x ``q, m:
    (L, 3)`` perceived above :data:`_PERCEIVED` (occlusion left to the caller), row-major."""
    kind, prm = pair_model
    rows = np.empty(len(p) * len(q), dtype=np.int64)
    cols = np.empty_like(rows)
    vals = np.empty(len(rows))
    found = _perceived_pairs_kernel.get()(kind, prm, p, n, q, m, _PERCEIVED, rows, cols, vals)
    return rows[:found], cols[:found], vals[:found]


@compiled
def _perceived_pairs_kernel(kind, prm, p, n, q, m, threshold, rows, cols, vals):
    """Fills ``rows, cols, vals`` with the pairs perceived above ``threshold``; their count."""
    found = 0
    for i in range(p.shape[0]):
        for j in range(q.shape[0]):
            per = pair_value(
                kind,
                prm,
                p[i, 0],
                p[i, 1],
                p[i, 2],
                n[i, 0],
                n[i, 1],
                n[i, 2],
                q[j, 0],
                q[j, 1],
                q[j, 2],
                m[j, 0],
                m[j, 1],
                m[j, 2],
            )
            if per > threshold:
                rows[found] = i
                cols[found] = j
                vals[found] = per
                found += 1
    return found


def _cell_seeds(q: np.ndarray, m: np.ndarray, cell_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean position and unit mean normal of each (position cell, dominant normal axis) bin."""
    cell = np.floor((q - q.min(axis=0)) / cell_size).astype(np.int64)
    axis = np.argmax(np.abs(m), axis=1)
    sign = np.sign(m[np.arange(len(m)), axis]).astype(np.int64)
    key = np.column_stack([cell, 2 * axis + (sign > 0)])
    _, label = np.unique(key, axis=0, return_inverse=True)
    label = label.ravel()
    K = label.max() + 1
    count = np.bincount(label, minlength=K)[:, None]
    mean_q = np.column_stack([np.bincount(label, weights=q[:, k], minlength=K) for k in range(3)]) / count
    mean_m = np.column_stack([np.bincount(label, weights=m[:, k], minlength=K) for k in range(3)])
    norm = np.linalg.norm(mean_m, axis=1, keepdims=True)
    # Normals that cancel out (a sharp ridge): fall back to the first member's normal.
    first = np.zeros(K, dtype=np.int64)
    first[label[::-1]] = np.arange(len(label))[::-1]
    mean_m = np.where(norm > 0.3, mean_m / np.maximum(norm, 1e-12), m[first])
    # Snap the seed position onto the nearest member so it lies on the surface.
    near = cKDTree(q).query(mean_q)[1]
    return q[near], mean_m


def generate_candidates(
    q: np.ndarray,
    m: np.ndarray,
    model,
    safe: SafeSet,
    *,
    standoff: float,
    max_distance: float,
    threshold: float,
    tilts_deg,
    azimuths: int,
    cluster_m: float,
) -> CandidateSet:
    """Candidates for landmarks ``q, m: (M, 3)``: cell seeds first, then one ring per
    landmark not yet seen at ``threshold``, then a wider ring for those still unseen."""
    tree = cKDTree(q)
    seeds_q, seeds_m = _cell_seeds(q, m, cluster_m)
    P, N, S = [], [], []
    p, n, _ = _poses_for(seeds_q, seeds_m, tilts_deg, azimuths, standoff, max_distance, safe)
    P.append(p)
    N.append(n)
    S.append(np.full(len(p), -1))
    per = perception_matrix(p, n, q, m, model, tree=tree)
    blocks = [per]
    # Then, for the landmarks still seen poorly: seeds on finer cells of them, then each
    # landmark on its own with the wide tilts too.
    wide = tuple(tilts_deg) + _WIDE_TILTS_DEG
    rounds = ((cluster_m / 3.0, tuple(tilts_deg), azimuths), (None, wide, 2 * azimuths))
    for cell, tilts, n_az in rounds:
        best = np.zeros(len(q))
        for blk in blocks:
            if blk.nnz:
                best = np.maximum(best, blk.max(axis=0).toarray().ravel())
        poor = np.flatnonzero(best < threshold)
        if not len(poor):
            break
        if cell is None:
            sq, sm, owner_of = q[poor], m[poor], poor
        else:
            sq, sm = _cell_seeds(q[poor], m[poor], cell)
            owner_of = np.full(len(sq), -1)
        p, n, owner = _poses_for(sq, sm, tilts, n_az, standoff, max_distance, safe)
        P.append(p)
        N.append(n)
        S.append(owner_of[owner])
        blocks.append(perception_matrix(p, n, q, m, model, tree=tree))
    per = sparse.vstack(blocks).tocsr()
    return CandidateSet(p=np.concatenate(P), n=np.concatenate(N), per=per, seed_landmark=np.concatenate(S))
