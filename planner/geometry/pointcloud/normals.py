"""Normals of scanned points, oriented outward, with a confidence per point.

Sources, in order of trust (:func:`orient`):

1. **per-point normals from the file** (PLY ``nx ny nz``, LAS extra bytes): the sign their
   neighbourhood agrees on is used (the direction is re-estimated by PCA, which is less noisy
   than photogrammetry normals); files whose normals disagree with their neighbours' signs
   (unoriented PCA normals) orient nothing;
2. **scanner positions** (E57 poses, PLY/LAS sensor fields): a scanner sees the outside of
   what it measures, so the normal faces the scanner; confident unless the view is grazing;
3. **visibility from outside** (:func:`visibility_sign`): rays in a cone around ``+n`` and
   ``-n`` are cast against a surface made from the points (:mod:`.reconstruct`); the side
   whose rays escape, or travel farther, is outside (inside a solid, rays meet the far wall
   soon). Rays that leave downward meet the detected ground plane or, without one, get only
   half the credit of a free ray: a ground-less vote must not count rays towards the base as
   free, or the underside of a thin panel looks as open as its top;
4. **tangent-plane propagation** (:func:`propagate`) only as a refinement: a point still
   undecided takes the sign its confidently oriented neighbours agree on. After file normals
   or scanners it runs before the votes, which are then cast only if more than a trace (1 %)
   is still undecided: building the ray caster costs more than the rest of the orientation.

Whatever is still undecided is reported (fraction) and dropped from the landmarks.
"""

from __future__ import annotations

import numpy as np

__all__ = ["estimate_normals", "orient", "visibility_sign", "propagate", "cone_directions"]


def estimate_normals(
    points: np.ndarray,
    *,
    k: int = 24,
    wide_k: int = 48,
    flat: float = 0.01,
    planar: float = 0.3,
    narrow_k: int = 10,
    neighbours: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unoriented unit PCA normals ``(P, 3)`` of ``points (P, 3)`` and whether each is reliable.

    The covariance of the ``k`` nearest neighbours gives the normal (smallest eigenvector).
    Where that neighbourhood is nearly a line (a LiDAR grazing a deck sees it as scan lines
    far apart: middle eigenvalue under ``flat`` times the largest), ``wide_k`` neighbours are
    used instead. Where the neighbourhood is no surface patch (smallest eigenvalue over
    ``planar`` times the middle one: a sparsely scanned face whose nearest points lie on
    another face), the ``narrow_k`` nearest are tried (an edge, a thin blade); where those are no
    patch either, the normal is unreliable (its direction, not just its sign, is unknown)
    and the point is never a landmark.
    Returns ``(normals, reliable (P,) bool, reach (P,), neighbours (P, k) int)`` where ``reach``
    is the distance to the ``k``-th neighbour, m (the local sampling scale: scan lines far apart
    give large ones), and ``neighbours`` the ``k`` nearest points (the point itself first), which
    the orientation steps reuse instead of querying again. ``neighbours (P, >= k)``: those
    indices when already known (from cleaning); queried otherwise.
    """
    k = min(k, len(points))
    wide_k = min(wide_k, len(points))
    from scipy.spatial import cKDTree  # deferred: scipy only for point clouds

    tree = cKDTree(points)
    if neighbours is not None and neighbours.shape[1] >= k:
        nb = neighbours[:, :k]
    else:
        nb = tree.query(points, k=k)[1].reshape(len(points), -1)
    reach = np.linalg.norm(points[nb[:, -1]] - points, axis=1)

    def pca(idx):
        x = points[idx]
        centre = x.mean(axis=1)
        # The six covariance terms one by one: several times faster than an einsum over
        # (P, k, 3) x (P, k, 3), which numpy does not hand to BLAS.
        cov = np.empty((len(idx), 3, 3))
        for a in range(3):
            for b in range(a, 3):
                cov[:, a, b] = cov[:, b, a] = (x[:, :, a] * x[:, :, b]).mean(axis=1) - centre[:, a] * centre[:, b]
        w, v = np.linalg.eigh(cov)  # ascending eigenvalues
        normal = v[:, :, 0]
        # A point off the plane of its neighbours (a mixed pixel, an outlier beside a face)
        # has no normal of its own.
        off = np.abs(np.einsum("ij,ij->i", x[:, 0] - centre, normal))
        return normal, w, off <= 0.5 * np.sqrt(np.maximum(w[:, 2], 0.0))

    n, w, on_plane = pca(nb)
    line = w[:, 1] < flat * w[:, 2]
    reliable = ~line & (w[:, 0] <= planar * w[:, 1]) & on_plane
    if line.any() and wide_k > k:
        # Only the line-like neighbourhoods need the wider query (a few % of the points).
        idx = np.flatnonzero(line)
        wide = tree.query(points[idx], k=wide_k)[1].reshape(len(idx), -1)
        n_wide, w_wide, on_wide = pca(wide)
        ok = (w_wide[:, 1] >= flat * w_wide[:, 2]) & (w_wide[:, 0] <= planar * w_wide[:, 1]) & on_wide
        n[idx[ok]] = n_wide[ok]
        reliable[idx[ok]] = True
    curved = ~line & ~reliable
    if curved.any() and k > narrow_k >= 6:
        # No surface patch at k: near an edge, or a blade thinner than the neighbourhood is
        # wide (front and back in one patch). The nearest few points often still are one.
        idx = np.flatnonzero(curved)
        n_near, w_near, on_near = pca(nb[idx, :narrow_k])
        ok = (w_near[:, 1] >= flat * w_near[:, 2]) & (w_near[:, 0] <= planar * w_near[:, 1]) & on_near
        n[idx[ok]] = n_near[ok]
        reliable[idx[ok]] = True
    return n, reliable, reach, nb


def cone_directions(n: np.ndarray, k: int, *, half_angle_deg: float = 60.0, seed: int = 0) -> np.ndarray:
    """``(M, k, 3)`` unit directions within ``half_angle_deg`` of each ``n (M, 3)`` (the first is
    ``n`` itself), spread evenly in solid angle (a fixed spiral, rotated randomly per normal)."""
    rng = np.random.default_rng(seed)
    helper = np.where(np.abs(n[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    a = np.cross(n, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(n, a)
    j = np.arange(k)
    cos_t = 1.0 - (1.0 - np.cos(np.radians(half_angle_deg))) * j / max(k - 1, 1)
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t**2))
    phi = j * np.pi * (3 - np.sqrt(5)) + rng.uniform(0, 2 * np.pi, (len(n), 1))
    return (
        cos_t[None, :, None] * n[:, None]
        + (sin_t * np.cos(phi))[..., None] * a[:, None]
        + (sin_t * np.sin(phi))[..., None] * b[:, None]
    )


def visibility_sign(
    first_hit,
    q: np.ndarray,
    n: np.ndarray,
    *,
    ground_z: float | None,
    reach: float,
    offset: float,
    rays: int = 8,
    margin: float = 1.5,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Which side of each surface point ``q (M, 3)`` with unit normal ``n (M, 3)`` faces outside.

    ``first_hit(origins (R, 3), dirs (R, 3), reach) -> (R,)`` returns the distance to the first
    surface hit (``inf`` if none within ``reach``, m). ``rays`` rays in a 60 deg cone around each
    of ``+n`` and ``-n`` start ``offset`` m off the surface. A ray scores 1 when it escapes
    upward or sideways, 0.5 when it escapes downward with no ground known (it may meet the
    ground, or nothing: half credit, never full), and ``0.5 * min(t / reach, 1)`` when it meets
    a surface (or the ground plane at ``z = ground_z``) after ``t`` m: inside a solid, rays meet
    the far wall soon; under a deck or a panel, they meet the ground farther away than a wall.
    Returns ``(sign (M,) +1/-1, confident (M,) bool)``: +1 when ``+n`` is outside; confident
    when one side's mean score is at least ``margin`` times the other's.
    """
    m = len(q)
    if m == 0:
        return np.ones(0), np.zeros(0, dtype=bool)
    score = []
    for s in (1.0, -1.0):
        d = cone_directions(s * n, rays, seed=seed).reshape(-1, 3)
        o = np.repeat(q + (s * offset) * n, rays, axis=0)
        t = first_hit(o, d, reach)
        down = d[:, 2] < -1e-9
        if ground_z is not None:
            to_ground = np.where(down, (ground_z - o[:, 2]) / np.where(down, d[:, 2], -1.0), np.inf)
            t = np.minimum(t, np.maximum(to_ground, 0.0))
        hit = np.isfinite(t)
        ray_score = np.where(hit, 0.5 * np.minimum(t / reach, 1.0), np.where(down, 0.5, 1.0))
        score.append(ray_score.reshape(m, rays).mean(axis=1))
    plus, minus = score
    sign = np.where(plus >= minus, 1.0, -1.0)
    confident = np.maximum(plus, minus) >= margin * np.minimum(plus, minus) + 1e-3
    return sign, confident


def _same_plane(
    points: np.ndarray, normals: np.ndarray, idx: np.ndarray, nb: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(dots (I, K), same (I, K) bool)``: normal dot products of points ``idx`` with their
    neighbours ``nb (I, K)``, and whether each neighbour lies on the point's tangent plane with
    a parallel normal (a parallel face a little below, such as the other side of a deck, does
    not: its sign is the opposite one)."""
    dots = np.einsum("ij,ikj->ik", normals[idx], normals[nb])
    rel = points[nb] - points[idx][:, None]
    height = np.abs(np.einsum("ikj,ij->ik", rel, normals[idx]))
    same = (np.abs(dots) >= 0.8) & (height <= 0.3 * np.linalg.norm(rel, axis=2) + 1e-12)
    return dots, same


def propagate(
    points: np.ndarray,
    normals: np.ndarray,
    confident: np.ndarray,
    *,
    k: int = 12,
    rounds: int = 4,
    agreement: float = 0.6,
    neighbours: np.ndarray | None = None,
) -> np.ndarray:
    """Consistent-tangent-plane refinement: flip undecided normals (in place) to agree with their
    confidently oriented neighbours. A point is decided when the ``|n_i . n_j|``-weighted vote of
    its decided neighbours on its tangent plane (:func:`_same_plane`) is at least ``agreement``
    one way; repeated ``rounds`` times so the
    decision spreads. ``neighbours (M, >k)``: the nearest points of each, itself first (queried
    when not given). Returns the new confident mask."""
    confident = confident.copy()
    if confident.all() or not confident.any():
        return confident
    nb = _neighbours(points, k, neighbours)
    for _ in range(rounds):
        rest = np.flatnonzero(~confident)
        if not len(rest):
            break
        # Only neighbours on (nearly) the same tangent plane carry a sign across: across an
        # edge the sign of a small dot product is noise.
        dots, same = _same_plane(points, normals, rest, nb[rest])
        w = confident[nb[rest]] * np.abs(dots) * same
        total = w.sum(axis=1)
        agree = (w * np.sign(dots)).sum(axis=1) / np.maximum(total, 1e-12)
        decide = (total > 0.5) & (np.abs(agree) >= agreement)
        flip = decide & (agree < 0)
        normals[rest[flip]] *= -1
        if not decide.any():
            break
        confident[rest[decide]] = True
    return confident


def _neighbours(points: np.ndarray, k: int, neighbours: np.ndarray | None) -> np.ndarray:
    """``(M, k)`` nearest other points of each of ``points (M, 3)``: the given ``neighbours``
    (itself first) cut to ``k``, or a KD-tree query."""
    if neighbours is not None and neighbours.shape[1] > k:
        return neighbours[:, 1 : k + 1]
    kk = min(k + 1, len(points))
    from scipy.spatial import cKDTree  # deferred: scipy only for point clouds

    return cKDTree(points).query(points, k=kk)[1].reshape(len(points), -1)[:, 1:]


def _contradicted(
    points: np.ndarray, normals: np.ndarray, decided: np.ndarray, *, k: int = 12, neighbours: np.ndarray | None = None
) -> np.ndarray:
    """``(M,) bool``: decided points whose decided neighbours on the same tangent plane mostly
    point the other way (an edge point's blended normal, a mixed pixel): no longer trusted.
    ``neighbours``: as for :func:`propagate` (only the decided ones among them vote)."""
    idx = np.flatnonzero(decided)
    if len(idx) <= k:
        return np.zeros(len(points), dtype=bool)
    nb = _neighbours(points, k, neighbours)[idx]
    dots, same_plane = _same_plane(points, normals, idx, nb)
    same_plane &= decided[nb]
    against = (same_plane & (dots < 0)).sum(axis=1)
    out = np.zeros(len(points), dtype=bool)
    out[idx] = against > 0.6 * same_plane.sum(axis=1)
    out[idx] &= same_plane.sum(axis=1) >= 3
    return out


def orient(
    points: np.ndarray,
    normals: np.ndarray,
    *,
    reliable: np.ndarray | None = None,
    file_normals: np.ndarray | None = None,
    sensors: np.ndarray | None = None,
    first_hit=None,
    ground_z: float | None,
    reach: float,
    offset: float,
    rays: int = 8,
    seed: int = 0,
    neighbours: np.ndarray | None = None,
    min_vote: float = 0.01,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Orient ``normals (M, 3)`` of ``points (M, 3)`` outward (see the module doc).

    ``reliable (M,)``: the normal's direction is trusted (:func:`estimate_normals`); the others
    are never confident, and no ray is cast for them. ``first_hit`` is called only when no
    file normal or sensor decided anything, or when after propagation at least ``min_vote``
    of the points are still undecided (so a caster that builds its scene on the first call
    costs nothing otherwise). ``neighbours (M, >12)``: the nearest points of each, itself first
    (from :func:`estimate_normals`; queried when not given). Returns
    ``(normals (M, 3), confident (M,) bool, counts)`` where
    ``counts`` says how many points each source decided (``file``, ``sensor``, ``visibility``,
    ``propagation``), how many normals were ``unreliable`` and how many stayed ``undecided``.
    """
    n = normals.copy()
    reliable = np.ones(len(points), dtype=bool) if reliable is None else reliable
    decided = np.zeros(len(points), dtype=bool)
    counts: dict[str, float] = {
        "file": 0,
        "sensor": 0,
        "visibility": 0,
        "propagation": 0,
        "unreliable": int((~reliable).sum()),
        "undecided": 0,
    }
    if file_normals is not None:
        # The sign the file normals of the point and its neighbours agree on: a few flipped
        # file normals (photogrammetry) are outvoted.
        nb = np.concatenate([np.arange(len(points))[:, None], _neighbours(points, 7, neighbours)], axis=1)
        # Files also carry unoriented normals (PCA estimates with arbitrary signs): only
        # normals that agree with their neighbours' signs orient anything.
        pair = np.einsum("ij,ikj->ik", file_normals, file_normals[nb[:, 1:]])
        consistent = float((pair > 0).mean()) if pair.size else 1.0
        counts["file_consistency"] = round(consistent, 4)
        if consistent >= 0.85:
            # Only neighbours on the point's tangent plane vote: the back of a thin blade is
            # as near as the front, and its (correct) normals point the other way.
            agree = np.einsum("ij,ikj->ik", n, file_normals[nb])
            _, same = _same_plane(points, n, np.arange(len(points)), nb[:, 1:])
            weight = np.concatenate([np.ones((len(points), 1)), same], axis=1)
            vote = (agree * weight).sum(axis=1) / weight.sum(axis=1)
            n[vote < 0] *= -1
            ok = (np.abs(vote) >= 0.6) & reliable
            decided |= ok
            counts["file"] = int(ok.sum())
    if sensors is not None:
        known = np.isfinite(sensors).all(axis=1) & ~decided
        view = sensors[known] - points[known]
        view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
        dot = np.einsum("ij,ij->i", n[known], view)
        idx = np.flatnonzero(known)
        n[idx[dot < 0]] *= -1
        ok = np.abs(dot) >= 0.1  # closer to grazing than ~84 deg, the sign is noise
        ok &= reliable[known]
        decided[idx[ok]] = True
        counts["sensor"] = int(ok.sum())
    by_data = bool(decided.any())
    if by_data:
        # Propagation first: what the data left undecided is mostly grazing views next to
        # points it did decide, cheaper to settle from them than by building a ray caster.
        decided &= ~_contradicted(points, n, decided, neighbours=neighbours)
        before = int(decided.sum())
        decided = propagate(points, n, decided, neighbours=neighbours) & reliable
        counts["propagation"] += int(decided.sum()) - before
    rest = np.flatnonzero(reliable & ~decided)
    # Votes where no data source spoke, or where it left more than a trace undecided
    # (under min_vote of the points, those are dropped and reported instead).
    if first_hit is not None and len(rest) and (not by_data or len(rest) >= min_vote * len(points)):
        sign, ok = visibility_sign(
            first_hit, points[rest], n[rest], ground_z=ground_z, reach=reach, offset=offset, rays=rays, seed=seed
        )
        n[rest] *= sign[:, None]
        decided[rest[ok]] = True
        counts["visibility"] = int(ok.sum())
        decided &= ~_contradicted(points, n, decided, neighbours=neighbours)
        before = int(decided.sum())
        decided = propagate(points, n, decided, neighbours=neighbours) & reliable
        counts["propagation"] += int(decided.sum()) - before
    elif not by_data:
        decided &= ~_contradicted(points, n, decided, neighbours=neighbours)
    counts["undecided"] = int((~decided).sum())
    return n, decided, counts
