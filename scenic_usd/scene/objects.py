"""The geometry of an object a character sits or lies on: its seat and its signed distance field.

Numeric only (numpy, scipy, torch): triangles (T, 3, 3) in internal coordinates (metres, Z up)
in, a ``Seat`` and an ``ObjectSDF`` out; ``scenic_usd.stage.objects`` reads the triangles from
a stage.

The **object frame** is the one the interaction model was trained in
(``data.objects.interaction_frame``): origin on the floor under the centre of the seat (sit) or
of the lying surface (lie), +x the object's front (the way a seated person faces; for lying the
open side one approaches from, the body along y), z up.

``find_seat``
    The seat is the largest upward-facing height band in the action's height range whose
    footprint (minimum-area rectangle) is big enough. Seat surface hidden under other geometry
    (the part of a seat box a backrest box stands on, a sofa frame under its cushions) does not
    count: a point just above it is inside a solid (generalised winding number > 0.75). The
    front is the footprint side with the least geometry above the seat near its edge (a backrest
    marks the back, arms the sides); among equally open sides, the one opposite the most blocked
    (an armless chair), then the one facing the character, else the one nearest world +X.

``ObjectSDF``
    A signed distance grid, negative inside. Meshes are rarely closed (scans, DCC pieces, boxes
    that touch or overlap), so "inside" is the generalised winding number (Jacobson et al.
    2013) above 0.5, not a ray parity. Exact everywhere would cost (grid nodes x triangles)
    evaluations of both; instead:

    * sign: exact winding numbers on every third node inside the object's bounds. A node takes
      its nearest such node's value when the segment between them lies in the empty ball
      around either end (no surface crossed: exact for closed meshes); the others (near the
      surface) add the change along that segment of the solid angles of the triangles near
      them: the far triangles' part is smooth there and barely changes;
    * distance to the *outer* surface: parts of triangles with solid on both sides (faces of
      overlapping or touching pieces) are left out, so the inside of a union is as deep as it
      is; exact (``geometry.point_triangle_distance``, against the triangles near each block)
      at the corners of the cells the surface passes through; elsewhere the distance to the
      nearest surface point found through the neighbouring nodes (jump-flooding style).

    Accuracy at 3 cm cells: nodes within a few mm of the exact distance; trilinear queries
    within ~1 cm near the surface (the SDF's kinks at edges and inside, on its medial axis,
    are where it is off most). Where an inner face crosses the outer surface, the distance
    inside is off by up to half a split part (SPLIT_CELLS cells).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from scenic_usd.errors import InputError
from scenic_usd.geometry import point_triangle_distance
from scenic_usd.motion._rot import wrap_angle, yaw_matrix

__all__ = ["Seat", "find_seat", "ObjectSDF", "winding_number", "min_area_rectangle", "APPROACH_GAP_M"]

ACTIONS = ("sit", "lie")
HEIGHT_RANGE = {"sit": (0.3, 0.9), "lie": (0.2, 0.9)}  # metres above the floor
MIN_SIZE = {"sit": (0.25, 0.25), "lie": (1.4, 0.5)}  # (long, short) sides of the footprint, metres
NOUN = {"sit": "seat surface", "lie": "surface to lie on"}
UP_NORMAL_Z = 0.9  # an upward-facing triangle: unit normal z above this (25 degrees of slope)
BIN_M = 0.02  # height histogram bins
BAND_GROW = 0.1  # a neighbour bin joins a band when it holds this fraction of the band's peak
BAND_MAX_BINS = 3  # on each side of the peak: a band spans at most 14 cm
SEAT_SAMPLE_M = 0.04  # lattice spacing of the upward-surface samples
COVER_LIFT_M = 0.02  # a seat point is hidden when the point this far above it is inside a solid,
COVERED_W = 0.75  # i.e. has a winding number above this (a point on a touching solid's face: 0.5)
COVER_INSET_M = 0.005  # ... that point moved this far into the sample's triangle
APPROACH_GAP_M = 0.35  # the approach point lies this far in front of the seat's front edge
FRONT_ABOVE_M = 0.1  # geometry this far above the seat top blocks a side (backrest, arms)
FRONT_INSIDE_M = 0.25  # ... within this band inside the side's edge
FRONT_BEYOND_M = 0.5  # ... and this far beyond it
FRONT_SIDE_M = 0.02
FRONT_SAMPLE_M = 0.03
TIE_M2 = 0.01  # sides whose blocking area differs by less than this (plus 10 %) are a tie


@dataclass(frozen=True)
class Seat:
    """Where and how to sit or lie on an object, in internal world coordinates.

    ``origin`` (x, y, z_floor) and ``yaw`` (radians, CCW from +X: the front) make the object
    frame; ``top`` is the surface height above the floor, ``half`` (hx, hy) the half extents of
    its footprint in that frame (x along the front). The approach point and heading follow from
    those (properties), so a seat moved or built from a known frame keeps them consistent.
    """

    action: str
    origin: tuple[float, float, float]
    yaw: float
    top: float
    half: tuple[float, float]

    @property
    def approach(self) -> tuple[float, float]:
        """The floor point ``APPROACH_GAP_M`` in front of the front edge, where a walker stops."""
        ahead = self.half[0] + APPROACH_GAP_M
        return (self.origin[0] + ahead * math.cos(self.yaw), self.origin[1] + ahead * math.sin(self.yaw))

    @property
    def approach_heading(self) -> float:
        """Facing the seat from the approach point (yaw + pi)."""
        return wrap_angle(self.yaw + math.pi)

    def frame(self) -> tuple[np.ndarray, float]:
        return np.asarray(self.origin, dtype=np.float64), float(self.yaw)

    def to_local(self, points) -> np.ndarray:
        """World points (..., 3) into the object frame: Rz(-yaw) (p - origin)."""
        p = np.asarray(points, dtype=np.float64)
        return (p - np.asarray(self.origin)) @ yaw_matrix(self.yaw)

    def to_world(self, points) -> np.ndarray:
        """Object-frame points (..., 3) back to world: Rz(yaw) p + origin."""
        p = np.asarray(points, dtype=np.float64)
        return p @ yaw_matrix(self.yaw).T + np.asarray(self.origin)


# ----------------------------------------------------------------------------- surface sampling


def _triangle_areas(tri: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def _lattice(tri: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points on every triangle no more than ``spacing`` apart along its edges, with their
    vertices and edges included: (points (N, 3), area weight (N,), source triangle (N,)).

    Deterministic and tessellation-robust: each triangle gets a barycentric lattice with
    ceil(longest edge / spacing) steps, so every surface point is within spacing / sqrt 3 of a
    sample and a triangle's samples share its area, however the surface is cut.
    """
    if len(tri) == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=np.int64)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    longest = np.max([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                      np.linalg.norm(a - c, axis=1)], axis=0)
    steps = np.maximum(1, np.ceil(np.nan_to_num(longest / spacing, nan=1.0))).astype(np.int64)
    area = _triangle_areas(tri)
    pts, wts, src = [], [], []
    for m in np.unique(steps):
        sel = np.flatnonzero(steps == m)
        i, j = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
        keep = (i + j) <= m
        u, v = i[keep] / m, j[keep] / m  # (K,)
        p = a[sel, None] + u[None, :, None] * (b - a)[sel, None] + v[None, :, None] * (c - a)[sel, None]
        pts.append(p.reshape(-1, 3))
        wts.append(np.repeat(area[sel] / len(u), len(u)))
        src.append(np.repeat(sel, len(u)))
    return np.concatenate(pts), np.concatenate(wts), np.concatenate(src)


def winding_number(points, triangles, pairs: int = 1 << 15) -> np.ndarray:
    """Generalised winding number (P,) of the triangles (T, 3, 3) at the points (P, 3).

    Sum of the signed solid angles (Van Oosterom & Strackee) over 4 pi: 1 inside a closed,
    outward-facing surface, 0 outside, smooth in between across holes. float32, per coordinate,
    in chunks of about ``pairs`` point-triangle pairs, so the temporaries stay in cache (the
    cost is ~40 ns a pair on one core).
    """
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    t = np.asarray(triangles, dtype=np.float32).reshape(-1, 3, 3)
    out = np.zeros(len(p), dtype=np.float64)
    if len(t) == 0 or len(p) == 0:
        return out
    comp = [t[None, :, k, d] for k in range(3) for d in range(3)]  # a.x a.y a.z b.x ... c.z
    step = max(1, pairs // len(t))
    for s in range(0, len(p), step):
        q = p[s:s + step]
        px, py, pz = q[:, 0:1], q[:, 1:2], q[:, 2:3]
        ax, ay, az = comp[0] - px, comp[1] - py, comp[2] - pz
        bx, by, bz = comp[3] - px, comp[4] - py, comp[5] - pz
        cx, cy, cz = comp[6] - px, comp[7] - py, comp[8] - pz
        la = np.sqrt(ax * ax + ay * ay + az * az)
        lb = np.sqrt(bx * bx + by * by + bz * bz)
        lc = np.sqrt(cx * cx + cy * cy + cz * cz)
        det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
        den = la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (ax * cx + ay * cy + az * cz) * lb \
            + (bx * cx + by * cy + bz * cz) * la
        # A point on a triangle (det 0, den < 0) would get +-pi by the sign of a zero: take the
        # mean, 0, so a point on a closed surface has 1/2 whichever way rounding went.
        term = np.where(np.abs(det) <= 1e-5 * la * lb * lc, 0.0, np.arctan2(det, den))
        out[s:s + step] = term.sum(1, dtype=np.float64)
    return out / (2 * np.pi)  # each term is half the solid angle


# ------------------------------------------------------------------------------------ footprint


def _hull(xy: np.ndarray) -> np.ndarray:
    """Convex hull vertices (H, 2) in order; collinear or repeated points give their extremes."""
    from scipy.spatial import ConvexHull, QhullError

    xy = np.unique(np.round(xy, 6), axis=0)
    if len(xy) >= 3:
        try:
            return xy[ConvexHull(xy).vertices]
        except QhullError:
            pass
    if len(xy) <= 1:
        return xy
    d = xy - xy.mean(0)
    axis = np.linalg.svd(d, full_matrices=False)[2][0]
    s = d @ axis
    return xy[[int(np.argmin(s)), int(np.argmax(s))]]


def min_area_rectangle(xy) -> tuple[np.ndarray, float, np.ndarray]:
    """(centre (2,), angle, half (2,)): the minimum-area rectangle around points (N, 2).

    Exact: one side of it lies along a hull edge (rotating calipers), so try each edge's
    direction. ``angle`` (of the rectangle's first axis) is in [-pi/4, pi/4): that axis is the
    one nearest world +X, ``half`` the half extents along it and the second axis.
    """
    hull = _hull(np.asarray(xy, dtype=np.float64).reshape(-1, 2))
    if len(hull) == 0:
        raise ValueError("no points for a rectangle")
    edges = np.roll(hull, -1, axis=0) - hull
    angles = np.arctan2(edges[:, 1], edges[:, 0]) if len(hull) > 1 else np.zeros(1)
    angles = np.unique(np.round(np.mod(angles + np.pi / 4, np.pi / 2) - np.pi / 4, 12))
    c, s = np.cos(angles), np.sin(angles)
    pu = hull[:, 0:1] * c + hull[:, 1:2] * s  # (H, E): coordinate along each candidate's first axis
    pv = -hull[:, 0:1] * s + hull[:, 1:2] * c
    size_u, size_v = pu.max(0) - pu.min(0), pv.max(0) - pv.min(0)
    k = int(np.argmin(size_u * size_v + 1e-9 * (size_u + size_v)))  # a segment: the tightest one
    mu, mv = (pu[:, k].max() + pu[:, k].min()) / 2, (pv[:, k].max() + pv[:, k].min()) / 2
    centre = np.array([mu * c[k] - mv * s[k], mu * s[k] + mv * c[k]])
    return centre, float(angles[k]), np.array([size_u[k] / 2, size_v[k] / 2])


# ------------------------------------------------------------------------------------ the seat


def _bands(height: np.ndarray, weight: np.ndarray) -> list[np.ndarray]:
    """Height bands of an area histogram: each the sample mask of a peak bin grown over its
    neighbours that hold at least ``BAND_GROW`` of the peak (so a seat straddling a bin edge,
    or a slightly sloped cushion, is one band), largest peak first."""
    if len(height) == 0:
        return []
    b = np.floor(height / BIN_M).astype(np.int64)
    b0 = b.min()
    hist = np.bincount(b - b0, weights=weight)
    free = hist > 0
    bands = []
    for peak in np.argsort(-hist, kind="stable"):
        if not free[peak]:
            continue
        lo = hi = peak
        while lo - 1 >= 0 and free[lo - 1] and peak - lo < BAND_MAX_BINS and hist[lo - 1] >= BAND_GROW * hist[peak]:
            lo -= 1
        while hi + 1 < len(hist) and free[hi + 1] and hi - peak < BAND_MAX_BINS \
                and hist[hi + 1] >= BAND_GROW * hist[peak]:
            hi += 1
        free[lo:hi + 1] = False
        bands.append((b - b0 >= lo) & (b - b0 <= hi))
    return bands


def _blocked_area(samples, weights, centre, direction, depth, width, above) -> float:
    """Surface area above height ``above`` within FRONT_INSIDE_M inside the footprint's edge in
    ``direction`` (which lies ``depth`` from the centre) and FRONT_BEYOND_M beyond it, as wide
    as the footprint (half ``width``) less FRONT_SIDE_M each side, so that arms or a headboard
    flush with the footprint's sides count for those sides only."""
    rel = samples[:, :2] - centre
    s = rel @ direction
    t = rel @ np.array([-direction[1], direction[0]])
    m = (s >= depth - FRONT_INSIDE_M) & (s <= depth + FRONT_BEYOND_M) & (np.abs(t) < width - FRONT_SIDE_M) \
        & (samples[:, 2] > above)
    return float(weights[m].sum())


def _ties(scores: np.ndarray, among: np.ndarray, best) -> np.ndarray:
    """The entries of ``among`` whose score is within the tie tolerance of the best (min or max)."""
    v = scores[among]
    if best is min:
        return among[v <= v.min() * 1.1 + TIE_M2]
    return among[v >= v.max() / 1.1 - TIE_M2]


def _pick_front(scores, directions, candidates, centre, from_xy) -> int:
    """The open side among ``candidates`` (indices into the 4 ``directions``, where k + 2 is the
    opposite of k): the least blocked; among ties, the one whose opposite side is the most
    blocked (an armless chair: the side facing away from the backrest, not a side), then the one
    facing ``from_xy``, else the one nearest world +X."""
    scores = np.asarray(scores)
    tied = _ties(scores, np.asarray(candidates), min)
    tied = tied[np.isin((tied + 2) % 4, _ties(scores, (tied + 2) % 4, max))]
    if from_xy is not None:
        toward = np.asarray(from_xy, dtype=np.float64)[:2] - centre
        if np.linalg.norm(toward) > 1e-6:
            return int(tied[np.argmax(directions[tied] @ toward)])
    key = [(round(float(directions[k, 0]), 6), round(float(directions[k, 1]), 6)) for k in tied]
    return int(tied[max(range(len(tied)), key=lambda i: key[i])])


def _under_geometry(points: np.ndarray, tri: np.ndarray, pairs: int = 1 << 20) -> np.ndarray:
    """(P,) bool: some triangle's bounding box spans the point's x, y and reaches above it (a
    point with nothing over it cannot be inside a solid: skip its winding number)."""
    lo, hi = tri.min(1), tri.max(1)
    out = np.zeros(len(points), bool)
    step = max(1, pairs // max(len(tri), 1))
    for s in range(0, len(points), step):
        p = points[s:s + step, None, :]
        over = (lo[:, 0] <= p[..., 0] + 1e-6) & (p[..., 0] <= hi[:, 0] + 1e-6) & (lo[:, 1] <= p[..., 1] + 1e-6) \
            & (p[..., 1] <= hi[:, 1] + 1e-6) & (hi[:, 2] > p[..., 2])
        out[s:s + step] = over.any(1)
    return out


def _fmt(v: float) -> str:
    return f"{v:.2f}".rstrip("0").rstrip(".")


def _open_up_samples(tri: np.ndarray, floor: float, lo_h: float, hi_h: float):
    """(points (N, 3), area weights (N,), heights above the floor (N,)) on the upward-facing
    triangles near the height range, less those with solid right over them."""
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    up = np.flatnonzero(cross[:, 2] > UP_NORMAL_Z * np.maximum(np.linalg.norm(cross, axis=1), 1e-300))
    pts, wts, src = _lattice(tri[up], SEAT_SAMPLE_M)
    h = pts[:, 2] - floor
    keep = np.flatnonzero((h >= lo_h - 0.1) & (h <= hi_h + 0.1))
    # Triangles share edges: one sample per point, holding the area of all its copies.
    _, first, copy = np.unique(np.round(pts[keep], 6), axis=0, return_index=True, return_inverse=True)
    wts = np.bincount(copy.reshape(-1), weights=wts[keep], minlength=len(first))
    keep = keep[first]
    pts, h, src = pts[keep], h[keep], src[keep]
    # The test point: lifted, and moved a little into its triangle, so that a sample on the
    # seat's edge under the outer face of a backrest (or beside an arm's face) is judged by
    # what stands over the seat, not by the face it touches.
    inward = tri[up][src].mean(1)[:, :2] - pts[:, :2]
    reach = np.linalg.norm(inward, axis=1, keepdims=True)
    inward *= np.minimum(COVER_INSET_M, reach) / np.maximum(reach, 1e-12)
    lifted = pts + np.concatenate([inward, np.full((len(pts), 1), COVER_LIFT_M)], axis=1)
    maybe = np.flatnonzero(_under_geometry(lifted, tri))  # only these can be inside a solid
    hidden = np.zeros(len(pts), bool)
    hidden[maybe] = winding_number(lifted[maybe], tri) > COVERED_W
    return pts[~hidden], wts[~hidden], h[~hidden]


def _footprint(pts, wts, h, action: str, name: str, what: str):
    """(centre (2,), angle, half (2,), top): the largest band in the action's height range whose
    footprint is big enough, or the InputError that says why there is none."""
    lo_h, hi_h = HEIGHT_RANGE[action]
    candidates = []
    for band in _bands(h, wts):
        top = float(np.average(h[band], weights=wts[band])) if wts[band].sum() > 0 else float(h[band].mean())
        if lo_h <= top <= hi_h:
            candidates.append((float(wts[band].sum()), top, band))
    if not candidates:
        raise InputError(name, f"{what} has no {NOUN[action]} between {_fmt(lo_h)} and {_fmt(hi_h)} m "
                               f"above the floor")
    candidates.sort(key=lambda c: -c[0])
    need_long, need_short = MIN_SIZE[action]
    for k, (_, top, band) in enumerate(candidates):
        centre, angle, half = min_area_rectangle(pts[band, :2])
        if k == 0:
            largest = (2 * half.max(), 2 * half.min(), top)
        if 2 * half.max() >= need_long - 1e-6 and 2 * half.min() >= need_short - 1e-6:
            return centre, angle, half, top
    long_, short, top = largest
    raise InputError(name, f"{what}'s largest {NOUN[action]} ({_fmt(long_)} x {_fmt(short)} m at "
                           f"{_fmt(top)} m) is too small to {action} on (needs {_fmt(need_long)} x "
                           f"{_fmt(need_short)} m)")


def _front(tri, action, centre, angle, half, above, from_xy) -> float:
    """The yaw of the footprint's open side (for lying: one of its long sides)."""
    u = np.array([math.cos(angle), math.sin(angle)])
    directions = np.array([u, [-u[1], u[0]], -u, [u[1], -u[0]]])
    depth, width = np.array([half[0], half[1]] * 2), np.array([half[1], half[0]] * 2)
    sides = [0, 1, 2, 3]
    if action == "lie":  # the body lies along the long axis: approach from a long side
        sides = [1, 3] if half[0] >= half[1] else [0, 2]
    samples, weights, _ = _lattice(tri, FRONT_SAMPLE_M)
    scores = [_blocked_area(samples, weights, centre, directions[k], depth[k], width[k], above) for k in range(4)]
    k = _pick_front(scores, directions, sides, centre, from_xy)
    return math.atan2(directions[k, 1], directions[k, 0])


def find_seat(triangles, action: str, name: str, heading_deg: float | None = None, from_xy=None,
              floor_z: float | None = None, target: str = "") -> Seat:
    """The seat (``action`` "sit") or lying surface ("lie") of an object's triangles (T, 3, 3).

    ``name`` (the goal) is where errors point; ``target`` (the object's prim path) names the
    object in them. ``heading_deg`` sets the front (the seated person's facing) instead of the
    geometry; ``from_xy`` is where the character comes from (breaks ties between equally open
    sides); ``floor_z`` is the floor height (default: the object's lowest point).
    """
    if action not in ACTIONS:
        raise InputError(name, f"action must be 'sit' or 'lie' to find a seat, got {action!r}")
    if heading_deg is not None and not math.isfinite(float(heading_deg)):
        raise InputError(name, f"heading must be a finite number, got {heading_deg!r}")
    what = f"target {target}" if target else "the target"
    tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    tri = tri[np.isfinite(tri).all(axis=(1, 2))]
    if len(tri) == 0:
        raise InputError(name, f"{what} has no triangles")
    floor = float(tri[..., 2].min()) if floor_z is None else float(floor_z)
    pts, wts, h = _open_up_samples(tri, floor, *HEIGHT_RANGE[action])
    centre, angle, half, top = _footprint(pts, wts, h, action, name, what)
    if heading_deg is None:
        yaw = _front(tri, action, centre, angle, half, floor + top + FRONT_ABOVE_M, from_xy)
    else:
        yaw = math.radians(float(heading_deg))
    yaw = wrap_angle(yaw)
    front = np.array([math.cos(yaw), math.sin(yaw)])
    # Half extents of the footprint in the object frame (exact when the yaw follows a side).
    c, s = math.cos(yaw - angle), math.sin(yaw - angle)
    hx, hy = abs(half[0] * c) + abs(half[1] * s), abs(half[0] * s) + abs(half[1] * c)
    return Seat(action=action, origin=(float(centre[0]), float(centre[1]), floor), yaw=yaw, top=top,
                half=(float(hx), float(hy)))


# ---------------------------------------------------------------------------------- the SDF

WINDING_STRIDE = 3  # exact winding numbers on every third grid node along each axis
NEAR_BLOCK = 6  # grid nodes per block side when gathering the triangles near a block
WINDING_NEAR_CELLS = 5  # triangles this many cells around a block are "near" for the sign
SPLIT_CELLS = 3  # triangles are split to edges of at most this many cells to find inner parts
FOOT_PASSES = 2  # neighbour passes that settle the far nodes' nearest surface points


def _blocks(idx: np.ndarray) -> list[np.ndarray]:
    """Row indices of ``idx`` (N, 3) grid indices grouped by NEAR_BLOCK^3 block."""
    if len(idx) == 0:
        return []
    key = idx // NEAR_BLOCK
    key = (key[:, 0] * 100003 + key[:, 1]) * 100003 + key[:, 2]
    order = np.argsort(key, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(key[order])) + 1)


def _near_triangles(tri_lo, tri_hi, box_lo, box_hi, reach: float) -> np.ndarray:
    """Triangles whose bounding box comes within ``reach`` of the box [box_lo, box_hi]."""
    gap = np.maximum(0.0, np.maximum(tri_lo - box_hi, box_lo - tri_hi))
    return np.flatnonzero((gap * gap).sum(1) <= reach * reach)


@dataclass(frozen=True)
class _Grid:
    lo: np.ndarray  # (3,) first node
    n: np.ndarray  # (3,) nodes along x, y, z
    cell: float

    @property
    def index(self) -> np.ndarray:
        """(N, 3) integer index of every node, x slowest."""
        return np.stack(np.meshgrid(*[np.arange(k) for k in self.n], indexing="ij"), -1).reshape(-1, 3)

    def flat(self, idx: np.ndarray) -> np.ndarray:
        return (idx[..., 0] * self.n[1] + idx[..., 1]) * self.n[2] + idx[..., 2]


def _marked(tri: np.ndarray, grid: _Grid) -> tuple[np.ndarray, np.ndarray, float]:
    """(marked nodes (nx, ny, nz) bool, surface samples, slack): the corners of every cell a
    surface sample falls in. Every surface point is within ``slack`` of a sample, so a node not
    marked is at least ``cell - slack`` from the surface."""
    spacing = grid.cell / 2
    samples, _, _ = _lattice(tri, spacing)
    base = np.floor((samples - grid.lo) / grid.cell).astype(np.int64)
    marked = np.zeros(tuple(grid.n), bool)
    for off in np.ndindex(2, 2, 2):
        c = np.clip(base + off, 0, grid.n - 1)
        marked[c[:, 0], c[:, 1], c[:, 2]] = True
    return marked, samples, spacing / math.sqrt(3)


def _lower_bound(marked: np.ndarray, grid: _Grid, slack: float) -> np.ndarray:
    """(N,) a distance to the surface each node surely exceeds (0 at marked nodes)."""
    from scipy.ndimage import distance_transform_edt

    gap = distance_transform_edt(~marked, sampling=grid.cell).reshape(-1)
    bound = np.maximum(grid.cell - slack, gap - slack - math.sqrt(3) * grid.cell)
    return np.where(marked.reshape(-1), 0.0, bound)


def _winding_grid(tri: np.ndarray, grid: _Grid, lower: np.ndarray) -> np.ndarray:
    """(N,) winding number at every node.

    Exact on every WINDING_STRIDE-th node inside the object's bounds (0 outside them). Another
    node takes its nearest such node's value when the segment between them lies in the empty
    ball (radius ``lower``) around either end; else it adds the change along the segment of the
    solid angles of the triangles near it (the rest changes little over a few cm)."""
    ii, k = grid.index, WINDING_STRIDE
    top = (grid.n - 1) // k * k
    q_idx = np.minimum(np.round(ii / k).astype(np.int64) * k, top)
    q = grid.flat(q_idx)
    nodes = grid.lo + ii * grid.cell
    t_lo, t_hi = tri.min(1), tri.max(1)
    coarse = np.unique(q)
    inside = np.all((nodes[coarse] >= t_lo.min(0) - grid.cell) & (nodes[coarse] <= t_hi.max(0) + grid.cell), axis=1)
    coarse = coarse[inside]
    w_coarse = np.zeros(len(nodes))
    w_coarse[coarse] = winding_number(nodes[coarse], tri)
    w = w_coarse[q]
    seg = np.linalg.norm((ii - q_idx) * grid.cell, axis=1)
    fix = np.flatnonzero(seg >= np.maximum(lower, lower[q]))
    for block in _blocks(ii[fix]):
        rows = fix[block]
        both = np.concatenate([rows, q[rows]])
        cand = _near_triangles(t_lo, t_hi, nodes[both].min(0), nodes[both].max(0), WINDING_NEAR_CELLS * grid.cell)
        if len(cand):
            w[rows] += winding_number(nodes[rows], tri[cand]) - winding_number(nodes[q[rows]], tri[cand])
    return w


def _split_long(tri: np.ndarray, max_edge: float) -> tuple[np.ndarray, np.ndarray]:
    """(pieces, source triangle): the triangles cut in four at their edge midpoints
    (orientation kept) until no edge is longer than ``max_edge``."""
    src = np.arange(len(tri))
    done, done_src = [], []
    while len(tri):
        edge = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
        long_ = ~(edge <= max_edge)
        done.append(tri[~long_])
        done_src.append(src[~long_])
        a, b, c = tri[long_, 0], tri[long_, 1], tri[long_, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        tri = np.concatenate([np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
        src = np.tile(src[long_], 4)
    return np.concatenate(done), np.concatenate(done_src)


def _outer_triangles(tri: np.ndarray, w: np.ndarray, grid: _Grid) -> np.ndarray:
    """The object's outer surface: its triangles less the parts with solid on both sides (a
    backrest box's faces inside the seat box it overlaps, the touching faces of boxes side by
    side). Distances to those would make the inside of the union look shallow.

    A part (split to SPLIT_CELLS cells) is a candidate when every corner of the grid cell around
    its centre is well inside (``w``, the nodes' winding numbers, above 0.75; a node on the outer
    surface has 1/2, one on an inner face 1 or more); it is dropped when the points just in front
    of and behind its centre are both inside (two boxes' coplanar bottoms have solid on one side
    only: they stay; so does a face across a slot thinner than a cell). Those two winding numbers
    are the exact part of the triangles near the cell plus the rest's part at the cell's corners,
    which is smooth there. Triangles with no dropped part stay whole."""
    pieces, source = _split_long(tri, SPLIT_CELLS * grid.cell)
    centre = pieces.mean(1)
    base = np.clip(np.floor((centre - grid.lo) / grid.cell).astype(np.int64), 0, np.maximum(grid.n - 2, 0))
    corners = np.stack([grid.flat(np.minimum(base + off, grid.n - 1)) for off in np.ndindex(2, 2, 2)], 1)
    cross = np.cross(pieces[:, 1] - pieces[:, 0], pieces[:, 2] - pieces[:, 0])
    size = np.linalg.norm(cross, axis=1)
    test = np.flatnonzero(np.all(w[corners] > 0.75, axis=1) & (size > 0))
    if len(test) == 0:
        return tri
    step = 1e-4 * cross / np.maximum(size, 1e-300)[:, None]
    t_lo, t_hi = tri.min(1), tri.max(1)
    inner = np.zeros(len(pieces), bool)
    for block in _blocks(base[test]):
        rows = test[block]
        ids, where = np.unique(corners[rows], return_inverse=True)
        nodes = grid.lo + _unflat(ids, grid) * grid.cell
        cand = _near_triangles(t_lo, t_hi, np.minimum(nodes.min(0), centre[rows].min(0)),
                               np.maximum(nodes.max(0), centre[rows].max(0)), WINDING_NEAR_CELLS * grid.cell)
        near = tri[cand]
        far = (w[ids] - winding_number(nodes, near))[where.reshape(-1, 8)].mean(1)
        ahead = winding_number(centre[rows] + step[rows], near) + far
        behind = winding_number(centre[rows] - step[rows], near) + far
        inner[rows] = np.minimum(ahead, behind) > 0.5
    touched = np.zeros(len(tri), bool)
    touched[source[inner]] = True
    if not touched.any():
        return tri
    return np.concatenate([tri[~touched], pieces[touched[source] & ~inner]])


def _unflat(flat: np.ndarray, grid: _Grid) -> np.ndarray:
    """(N, 3) grid indices of flat node numbers."""
    return np.stack(np.unravel_index(flat, tuple(grid.n)), -1)


def _propagate_feet(nodes: np.ndarray, foot: np.ndarray, fixed: np.ndarray, passes: int = FOOT_PASSES) -> np.ndarray:
    """Improve each free node's surface point (its "foot") from its 26 neighbours' feet, in
    place, ``passes`` times; returns the distances (nx, ny, nz) to the feet.

    Seeded from the nearest marked node, a foot can sit on the wrong face where two faces are
    about equally near (the seed breaks a tie); the neighbours' feet settle it, as in jump
    flooding."""
    best = np.linalg.norm(nodes - foot, axis=-1)
    free = ~fixed
    for _ in range(passes):
        for off in np.ndindex(3, 3, 3):
            if off == (1, 1, 1):
                continue
            dst = tuple(slice(max(0, 1 - o), foot.shape[a] - max(0, o - 1)) for a, o in enumerate(off))
            src = tuple(slice(max(0, o - 1), foot.shape[a] - max(0, 1 - o)) for a, o in enumerate(off))
            cand = foot[src]
            dd = np.linalg.norm(nodes[dst] - cand, axis=-1)
            better = (dd < best[dst]) & free[dst]
            np.copyto(best[dst], dd, where=better)
            np.copyto(foot[dst], cand, where=better[..., None])
    return best


def _distance_grid(tri: np.ndarray, grid: _Grid, marking=None) -> np.ndarray:
    """(N,) unsigned distance from every node to the triangles.

    Exact (``point_triangle_distance``, block by block against the triangles near the block) at
    the marked nodes, the corners of the cells the surface passes through; elsewhere the
    distance to the surface sample nearest to the node's nearest marked node, settled by
    ``_propagate_feet`` (exact for flat faces, a close upper bound elsewhere). ``marking``:
    ``_marked`` of these triangles, when already made."""
    from scipy.ndimage import distance_transform_edt
    from scipy.spatial import cKDTree

    marked, samples, slack = marking or _marked(tri, grid)
    ii = grid.index
    nodes = grid.lo + ii * grid.cell
    t_lo, t_hi = tri.min(1), tri.max(1)
    flat_marked = marked.reshape(-1)
    near = np.flatnonzero(flat_marked)
    dist = np.zeros(len(nodes))
    for block in _blocks(ii[near]):
        rows = near[block]  # each within sqrt 3 cells of a sample
        cand = _near_triangles(t_lo, t_hi, nodes[rows].min(0), nodes[rows].max(0), math.sqrt(3) * grid.cell + slack)
        dist[rows] = point_triangle_distance(nodes[rows], tri[cand])
    gap, nearest = distance_transform_edt(~marked, sampling=grid.cell, return_indices=True)
    nearest = grid.flat(np.moveaxis(nearest, 0, -1)).reshape(-1)
    foot = np.zeros((len(nodes), 3))
    foot[near] = samples[cKDTree(samples).query(nodes[near])[1]]
    far = np.flatnonzero(~flat_marked)
    foot[far] = foot[nearest[far]]
    reach = _propagate_feet(nodes.reshape(*grid.n, 3), foot.reshape(*grid.n, 3), marked).reshape(-1)
    dist[far] = np.minimum(reach[far], dist[nearest[far]] + gap.reshape(-1)[far])
    return dist


class ObjectSDF:
    """Signed distance to an object on a regular grid (negative inside), for guidance and
    evaluation. ``values`` (nz, ny, nx) float32 tensor; node (i, j, k) of (x, y, z) lies at
    ``origin + (i, j, k) * cell``."""

    def __init__(self, values: torch.Tensor, origin, cell: float):
        self.values = values
        self.origin = np.asarray(origin, dtype=np.float64)
        self.cell = float(cell)

    @property
    def shape(self) -> tuple[int, int, int]:
        """Nodes along (x, y, z)."""
        nz, ny, nx = self.values.shape
        return nx, ny, nz

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) the grid's first and last node."""
        return np.stack([self.origin, self.origin + (np.array(self.shape) - 1) * self.cell])

    def to(self, device) -> "ObjectSDF":
        return ObjectSDF(self.values.to(device), self.origin, self.cell)

    @classmethod
    def from_triangles(cls, triangles, cell: float = 0.03, margin: float = 0.15) -> "ObjectSDF":
        """The grid over the triangles' (T, 3, 3) bounds grown by ``margin``, ``cell`` apart:
        distance to the outer surface, negative where the winding number is above 1/2."""
        tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
        tri = tri[np.isfinite(tri).all(axis=(1, 2))]
        if len(tri) == 0:
            raise ValueError("the object has no triangles")
        if not (cell > 0 and margin >= 0):
            raise ValueError(f"cell must be positive and margin not negative, got {cell}, {margin}")
        lo = tri.min((0, 1)) - margin
        n = np.ceil((tri.max((0, 1)) + margin - lo) / cell - 1e-9).astype(np.int64) + 1
        grid = _Grid(lo, np.maximum(n, 2), float(cell))
        # Sign first (the empty balls need only a lower bound of the distance), then the
        # distance to the outer surface alone.
        marking = _marked(tri, grid)
        w = _winding_grid(tri, grid, _lower_bound(marking[0], grid, marking[2]))
        outer = _outer_triangles(tri, w, grid)
        dist = _distance_grid(outer, grid, marking if outer is tri else None)
        sdf = np.where(w > 0.5, -dist, dist).reshape(tuple(grid.n))
        values = torch.from_numpy(np.ascontiguousarray(sdf.transpose(2, 1, 0), dtype=np.float32))
        return cls(values, lo, cell)

    def query(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distance (...) at points (..., 3), trilinear, differentiable in the points.
        Outside the grid: the border value plus the distance to the grid's box."""
        shape = points.shape[:-1]
        p = points.reshape(-1, 3)
        lo = torch.as_tensor(self.origin, dtype=p.dtype, device=p.device)
        hi = torch.as_tensor(self.bounds[1], dtype=p.dtype, device=p.device)
        g = (p - lo) / (hi - lo) * 2 - 1  # x, y, z -> the volume's W, H, D
        vol = self.values.to(device=p.device, dtype=p.dtype)[None, None]
        inside = torch.nn.functional.grid_sample(vol, g.view(1, -1, 1, 1, 3), mode="bilinear",
                                                 padding_mode="border", align_corners=True).view(-1)
        out = torch.clamp(torch.maximum(lo - p, p - hi), min=0)
        sq = (out * out).sum(-1)
        outside = torch.where(sq > 0, torch.sqrt(torch.clamp(sq, min=1e-20)), torch.zeros_like(sq))
        return (inside + outside).view(shape)

    def distance(self, points) -> np.ndarray:
        """Numpy convenience: signed distance (N,) at points (N, 3)."""
        p = torch.as_tensor(np.asarray(points, dtype=np.float32).reshape(-1, 3), device=self.values.device)
        with torch.no_grad():
            return self.query(p).cpu().numpy()
