"""Small numeric helpers on polygon meshes and directions, shared by the writers and converters."""

from __future__ import annotations

import numpy as np


def triangulate(face_counts: np.ndarray, face_indices: np.ndarray) -> np.ndarray:
    """Fan-triangulate polygons given USD-style counts and flat indices → (T, 3) integers.

    Vectorised over faces: one pass per fan position, so a million quads cost two passes.
    """
    counts = np.asarray(face_counts)
    idx = np.asarray(face_indices)
    if len(counts) and counts.min() == 3 and counts.max() == 3:
        return idx.reshape(-1, 3)  # all triangles already: a view, no copy (1M faces cost nothing)
    counts = counts.astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = []
    for k in range(1, int(counts.max(initial=0)) - 1):
        s = starts[counts > k + 1]
        tris.append(np.stack([idx[s], idx[s + k], idx[s + k + 1]], axis=1))
    if not tris:
        return np.zeros((0, 3), dtype=np.int64)
    if len(tris) == 1:
        return tris[0]
    # Keep each face's triangles together (nicer for debugging), order does not matter otherwise.
    return np.concatenate(tris, axis=0)


def rotation_between(a, b) -> np.ndarray:
    """The smallest rotation (3x3) taking direction ``a`` onto direction ``b``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1 + 1e-9:
        # Opposite: turn half way round any axis perpendicular to a.
        axis = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def point_triangle_distance(points, triangles, chunk: int = 1 << 22) -> np.ndarray:
    """Distance from each point (P, 3) to the nearest of the triangles (T, 3, 3) → (P,).

    Exact (Ericson, *Real-Time Collision Detection* 5.1.5: the closest point lies in one of the
    triangle's seven Voronoi regions), vectorised over point-triangle pairs in chunks of about
    ``chunk`` pairs, so a 50k-triangle scan object costs memory in the tens of MB, not GB.
    """
    p_all = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    out = np.full(len(p_all), np.inf)
    if len(tri) == 0:
        return out
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac = b - a, c - a
    step = max(1, chunk // len(tri))
    for s in range(0, len(p_all), step):
        p = p_all[s:s + step, None, :]  # (p, 1, 3) against (T, 3)
        ap, bp, cp = p - a, p - b, p - c
        d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
        d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
        d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
        va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
        denom = va + vb + vc
        with np.errstate(divide="ignore", invalid="ignore"):
            v = vb / denom
            w = vc / denom
            t_ab = d1 / (d1 - d3)
            t_ac = d2 / (d2 - d6)
            t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        # Face interior first, then overwrite by the edge and vertex regions that apply.
        q = a + v[..., None] * ab + w[..., None] * ac
        region = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
        q = np.where(region[..., None], b + t_bc[..., None] * (c - b), q)
        region = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        q = np.where(region[..., None], a + t_ac[..., None] * ac, q)
        region = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        q = np.where(region[..., None], a + t_ab[..., None] * ab, q)
        q = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, q)
        q = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, q)
        q = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, q)
        d = np.linalg.norm(np.nan_to_num(q - p, nan=np.inf), axis=-1)
        out[s:s + step] = d.min(1)
    return out
