"""Obstacles a motion climbs onto and over (LAFAN1 ``obstacles*``), and LAFAN1 per-frame labels.

The counterpart of terrain fitting (``data.fitting``) for clips whose terrain is a set of real
props: the actor walks up stairs made of boxes, onto platforms and over obstacles. Everything is
numeric (no USD); boxes are ``objects.Box`` of kind ``"obstacle"`` in the clip's world frame
with the floor at z = 0 (``on_floor`` shifts a clip there; ``fit_obstacles`` measures the floor
itself and works in ``z - floor``, so it gives the same boxes before and after the shift).

Obstacles (``fit_obstacles``)
-----------------------------
1. **Stance samples**: sole points (``fitting.sole_points``: heel and toe, SMPL sole heights)
   with the fitting contacts (speed < 0.25 m/s, ``fitting.fit_contacts``) cleaned by
   ``fitting.clean_contacts`` (a lifted heel over its own lower contact is dropped).
2. **Floor** (``floor_height``): the median of the stance sole heights within 4 cm of their 1st
   percentile (the lowest level that is stood on often; LAFAN1's retargeted obstacle clips:
   +0.0 .. +0.5 cm).
3. **Clusters**: the stance samples more than ``min_height`` above the floor, clustered
   DBSCAN-style (scipy KD-tree; no new dependency) in (x / radius, y / radius, z / dz) with a
   Chebyshev radius of 1: samples within ``radius`` (0.35 m) horizontally and ``dz`` (5 cm) in
   height are neighbours, a sample with at least ``min_samples`` neighbours is a core sample, and
   clusters are the connected components of core samples plus their neighbours. A staircase
   (LAFAN1's stairs of boxes rise 15-20 cm per step) gives one cluster per step; a cluster's
   samples farther than ``dz`` from its median height are dropped (a foot slowly lifting). A
   cluster must **bear weight**: on at least ``min_support`` (2) frames the pelvis is
   ``min_extension`` (0.6 m) above the sample and no other stance sample is lower. This drops
   the slow apex of a high-knee jog and a foot held up while hopping (LAFAN1 ``obstacles3``),
   whose legs never straighten over them.
4. **Box per cluster**: top = median stance sole height; yaw from the PCA of the samples' xy
   when they are elongated (std ratio > 1.5), else the axial mean of the body's facing on the
   cluster's frames (stairs are climbed facing across the step); yaws within ``snap_deg`` (15
   deg) of the clip's dominant one (modulo 90 deg) are snapped to it, so a staircase shares one
   orientation; xy extent = the samples' extent along the box axes plus ``margin`` (0.15 m);
   bottom = the floor (z = 0).
5. **Shrink against the whole clip**, in two passes:

   * *hard*: stance samples on the floor and on lower boxes must be outside (a foot cannot
     stand inside the box). On a steep stair (LAFAN1: 20 cm rises, 13-20 cm treads) a foot
     stands on a step with its heel over the step below, so the upper step's samples reach over
     the lower step's; the lower stance wins and cuts even into the upper step's samples (the
     cut keeping the most of them, never fewer than 30 %);
   * *soft*: every other sole point (all frames, swing and stance) and every body-proxy point
     (``body.proxy``'s geoms sampled every ``CHECK_SPACING`` = 4 cm; the foot geoms are left to
     the sole points, since a rolled proxy foot dips 3-4 cm below the soles) inside the footprint
     more than ``tol`` (3 cm) below the top: the box is cut one face at a time, taking the cut
     that keeps the most area, but never into the *core* (the remaining samples' extent plus
     ``core_margin``, 5 cm).

   What is left is the box's **penetration**: frames with a point inside the final box by more
   than ``tol`` (depth = min(top - z, distance to the nearest side face)) are reported.
6. **Tracks**: one ``ObjectTrack`` per visit (the cluster's stance frames, split at gaps over
   ``visit_gap_s``, padded by ``pad_s`` = 1 s); the same ``Box`` repeats across the visits of one
   obstacle, so ``unique_boxes(tracks)`` gives the obstacles and a window takes the tracks that
   overlap it.

``obstacle_frames`` marks the frames that climb onto, stand on or climb / vault over a box (the
``climb`` label); ``obstacle_report`` summarises clips (boxes, heights, climb minutes, the mean
|sole - box top| over stance samples standing on boxes, penetration).

Measured on the five LAFAN1 obstacle clips (retargeted, 30 fps): 24 / 22 / 25 boxes in
``obstacles1_subject{1,2,5}`` (two stairs of boxes, one steep to 1.2-2.0 m, platforms at
0.87-0.95 m, a bench at 0.44-0.47 m, stepping stones at 0.15-0.20 m), 4 and 20 in
``obstacles3_subject{3,4}``; mean |sole - highest box top under it| over the stance samples above
12 cm 0.3-1.7 cm (per box <= 1.44 cm); penetration left on 0-4.4 % of the frames (knees and
hands while climbing onto the platforms, <= 13 cm); climb 0.05-2.45 min per clip (6.7 of 13.4
min in all); 2-10 s per 3-minute clip on one core. Hands are used only by ``obstacle_frames``
(a wrist on a box top): a still wrist at hip height is as often a hand hanging at the side as a
hand on a box, so hands alone do not make boxes (an obstacle only vaulted is not found).

LAFAN1 labels (``lafan_frame_labels``)
--------------------------------------
Per-frame classes among stand, walk, run, crouch, crawl, lie, push, climb, jump, other from
simple body measures, each smoothed (a class holds for >= 0.3 s): pelvis height above the floor,
torso tilt (angle of pelvis -> neck from vertical), horizontal pelvis speed, wrist heights, and
the support (stance feet, hands / knees near the floor). See the function's doc for the rules.
Texts: one phrasing per run of equal labels from ``LAFAN_PHRASES`` (falling back to
``labels.PHRASES``), drawn by an rng seeded with ``zlib.crc32`` of ``seed`` (the clip name by
default), so a rebuild gives the same texts.
"""

from __future__ import annotations

import functools
import math
import zlib

import numpy as np

from scenic_usd.body.skeleton import FOOT_JOINTS
from scenic_usd.data.fitting import clean_contacts, fit_contacts, sole_points
from scenic_usd.data.objects import Box, ObjectTrack, points_in_box
from scenic_usd.motion._rot import yaw_matrix
from scenic_usd.motion.clip import MotionClip
from scenic_usd.motion.labels import mask_runs

__all__ = ["floor_height", "on_floor", "stance_samples", "fit_obstacles", "unique_boxes", "obstacle_frames",
           "obstacle_report", "terrain_under", "lafan_family", "lafan_features", "lafan_frame_labels",
           "LAFAN_CLASSES", "LAFAN_PHRASES", "PUSH_FAMILIES", "FALL_FAMILIES", "CHECK_SPACING"]

_PELVIS, _L_HIP, _R_HIP, _NECK, _HEAD = 0, 1, 2, 12, 15
_L_SHO, _R_SHO, _L_WRIST, _R_WRIST = 16, 17, 20, 21
_L_KNEE, _R_KNEE = 4, 5
_FOOT_JOINTS = FOOT_JOINTS
CHECK_SPACING = 0.04  # m, body points of the penetration check


# --------------------------------------------------------------------------- floor and stance


def stance_samples(clip_or_positions, fps: float | None = None, speed: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """(soles (T, 4, 3), contacts (T, 4) bool): fitting contacts, cleaned (module doc, step 1)."""
    if isinstance(clip_or_positions, MotionClip):
        pos, fps = clip_or_positions.global_positions(), clip_or_positions.fps
    else:
        pos = np.asarray(clip_or_positions, dtype=np.float64)
        fps = 30.0 if fps is None else fps
    soles = sole_points(pos)
    c = clean_contacts(soles, fit_contacts(soles, fps, speed))
    return soles, c > 0.5


def floor_height(clip: MotionClip, soles: np.ndarray | None = None, contacts: np.ndarray | None = None,
                 band: float = 0.04) -> float:
    """The floor level: median stance sole height within ``band`` of the 1st percentile of them.

    Without any stance sample, the 1st percentile of the lowest sole per frame.
    """
    if soles is None or contacts is None:
        soles, contacts = stance_samples(clip)
    z = soles[..., 2][contacts]
    if z.size == 0:
        return float(np.percentile(soles[..., 2].min(axis=1), 1.0)) if soles.size else 0.0
    low = float(np.percentile(z, 1.0))
    return float(np.median(z[z <= low + band]))


def on_floor(clip: MotionClip) -> tuple[MotionClip, float]:
    """(a copy shifted so ``floor_height`` is z = 0, the floor height that was subtracted).

    The shift is recorded in ``meta["floor_shift_m"]`` (the amount subtracted from z).
    """
    floor = floor_height(clip)
    out = clip.copy()
    out.root_pos[:, 2] -= floor
    out.meta["floor_shift_m"] = float(out.meta.get("floor_shift_m", 0.0)) + floor
    return out, floor


# --------------------------------------------------------------------------- clustering


def _clusters(q: np.ndarray, min_samples: int) -> np.ndarray:
    """DBSCAN with a Chebyshev radius of 1 on scaled points q (N, D): labels (N,), -1 = noise."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(q)
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    pairs = cKDTree(q).query_pairs(1.0, p=np.inf, output_type="ndarray")
    count = np.ones(n, dtype=np.int64)  # itself
    if len(pairs):
        count += np.bincount(pairs[:, 0], minlength=n) + np.bincount(pairs[:, 1], minlength=n)
    core = count >= min_samples
    if not core.any():
        return labels
    cc = pairs[core[pairs[:, 0]] & core[pairs[:, 1]]] if len(pairs) else np.zeros((0, 2), dtype=np.int64)
    idx = np.flatnonzero(core)
    remap = np.full(n, -1, dtype=np.int64)
    remap[idx] = np.arange(len(idx))
    g = coo_matrix((np.ones(len(cc)), (remap[cc[:, 0]], remap[cc[:, 1]])), shape=(len(idx), len(idx)))
    _, comp = connected_components(g, directed=False)
    labels[idx] = comp
    if len(pairs):  # border samples join the cluster of a core neighbour
        for a, b in ((0, 1), (1, 0)):
            m = core[pairs[:, a]] & ~core[pairs[:, b]]
            labels[pairs[m, b]] = labels[pairs[m, a]]
    return labels


def _facing(pos: np.ndarray) -> np.ndarray:
    """(T,) body facing angle (PFNN's across vector of hips and shoulders, crossed with up)."""
    across = (pos[:, _L_SHO] - pos[:, _R_SHO]) + (pos[:, _L_HIP] - pos[:, _R_HIP])
    return np.arctan2(-across[:, 0], across[:, 1])  # fwd = across x up = (ay, -ax)


def _box_yaw(xy: np.ndarray, facing: np.ndarray) -> float:
    """PCA major axis of xy when elongated (std ratio > 1.5), else the axial (90 deg) mean facing."""
    if len(xy) >= 3:
        w, v = np.linalg.eigh(np.cov((xy - xy.mean(0)).T))
        if w[1] > 2.25 * max(w[0], 1e-12):
            return _wrap90(math.atan2(v[1, 1], v[0, 1]))
    if len(facing) == 0:
        return 0.0
    return _wrap90(math.atan2(np.sin(4 * facing).mean(), np.cos(4 * facing).mean()) / 4.0)


def _wrap90(a: float) -> float:
    """An angle modulo 90 degrees in [-45, 45) (a box is symmetric under quarter turns)."""
    q = math.pi / 2
    return float((a + q / 2) % q - q / 2)


# --------------------------------------------------------------------------- shrinking


def _shrink(lo: np.ndarray, hi: np.ndarray, core_lo: np.ndarray, core_hi: np.ndarray, uv: np.ndarray, eps: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """Cut the rectangle [lo, hi] (box axes) until no point uv (N, 2) is inside it, never into the core.

    Greedy: every point inside the rectangle and outside the core has up to four cuts that
    exclude it (move one face to just past the point, never into the core); each step applies,
    over all such points, the cut that keeps the largest area (the sliver at a corner before a
    deep cut). Points are merged on a 1 cm grid first, so a leg sweeping the margin costs a few
    hundred steps at most.
    """
    lo, hi = lo.astype(float).copy(), hi.astype(float).copy()
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    if len(uv):
        uv = np.unique(np.round(uv / 0.01), axis=0) * 0.01
    for _ in range(5000):
        inside = np.all((uv > lo) & (uv < hi), axis=1)
        outside_core = ~np.all((uv >= core_lo) & (uv <= core_hi), axis=1)
        p = uv[inside & outside_core]
        if len(p) == 0:
            break
        w, h = hi - lo
        # kept area for each cut; -1 where that cut would enter the core
        kept = np.full((len(p), 4), -1.0)
        vals = np.zeros((len(p), 4))
        vals[:, 0] = p[:, 0] - eps  # + u face down to the point
        vals[:, 1] = p[:, 0] + eps  # - u face up to the point
        vals[:, 2] = p[:, 1] - eps
        vals[:, 3] = p[:, 1] + eps
        ok = np.stack([vals[:, 0] >= core_hi[0], vals[:, 1] <= core_lo[0],
                       vals[:, 2] >= core_hi[1], vals[:, 3] <= core_lo[1]], axis=1)
        area = np.stack([(vals[:, 0] - lo[0]) * h, (hi[0] - vals[:, 1]) * h,
                         (vals[:, 2] - lo[1]) * w, (hi[1] - vals[:, 3]) * w], axis=1)
        kept = np.where(ok, area, -1.0)
        if kept.max() < 0:  # only points in the core's shadow of an eps: cut exactly at the core
            break
        i, c = np.unravel_index(int(np.argmax(kept)), kept.shape)
        v = vals[i, c]
        if c == 0:
            hi[0] = v
        elif c == 1:
            lo[0] = v
        elif c == 2:
            hi[1] = v
        else:
            lo[1] = v
    return lo, hi


def _shrink_hard(lo: np.ndarray, hi: np.ndarray, own_uv: np.ndarray, hard_uv: np.ndarray, eps: float,
                 keep_frac: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Cut [lo, hi] so no stance sample of a *lower* obstacle (hard_uv) is inside, even into the core.

    On a steep stair a foot stands on a step with its heel hanging over the step below, so the
    upper step's samples reach over the lower step's: the lower stance wins (a foot cannot stand
    inside the upper box) and the overhanging samples end up outside. Each step takes the cut
    (one face to just past a hard point) that keeps the most own samples, then the most area; a
    cut that would keep fewer than ``keep_frac`` of the own samples is not made (the hard point is
    left as penetration).
    """
    lo, hi = lo.astype(float).copy(), hi.astype(float).copy()
    hard = np.asarray(hard_uv, dtype=float).reshape(-1, 2)
    own = np.asarray(own_uv, dtype=float).reshape(-1, 2)
    if len(hard) == 0 or len(own) == 0:
        return lo, hi
    hard = np.unique(np.round(hard / 0.01), axis=0) * 0.01
    need = max(1, int(math.ceil(keep_frac * len(own))))
    blocked = np.zeros(len(hard), dtype=bool)
    for _ in range(1000):
        inside = np.all((hard > lo) & (hard < hi), axis=1) & ~blocked
        idx = np.flatnonzero(inside)
        if len(idx) == 0:
            break
        p = hard[idx]
        best = None
        for c, (ax, side) in enumerate(((0, 1), (0, 0), (1, 1), (1, 0))):
            v = p[:, ax] - eps if side == 1 else p[:, ax] + eps
            nlo = np.broadcast_to(lo, (len(p), 2)).copy()
            nhi = np.broadcast_to(hi, (len(p), 2)).copy()
            if side == 1:
                nhi[:, ax] = v
            else:
                nlo[:, ax] = v
            ok = np.all(nhi > nlo, axis=1)
            kept = np.all((own[None] >= nlo[:, None]) & (own[None] <= nhi[:, None]), axis=2).sum(1)
            area = np.prod(np.maximum(nhi - nlo, 0), axis=1)
            score = np.where(ok & (kept >= need), kept + area / (1.0 + area), -1.0)
            j = int(np.argmax(score))
            if score[j] >= 0 and (best is None or score[j] > best[0]):
                best = (score[j], nlo[j], nhi[j])
        if best is None:
            blocked[idx] = True  # these stay inside: penetration
            continue
        lo, hi = best[1], best[2]
    return lo, hi


# --------------------------------------------------------------------------- the fit


@functools.lru_cache(maxsize=1)
def _check_points() -> tuple[np.ndarray, np.ndarray]:
    """Body-proxy surface points about every 4 cm (the default proxy's geoms), foot geoms left out."""
    from scenic_usd.body.proxy import BodyProxy

    proxy = BodyProxy.build(spacing=CHECK_SPACING)
    keep = ~np.isin(proxy.point_joint, _FOOT_JOINTS)
    return proxy.points_local[keep], proxy.point_joint[keep]


def _body_points(clip: MotionClip, frames: np.ndarray, chunk: int = 256):
    """Yield (frame indices, (n, P, 3) proxy points without the foot geoms) for ``frames``."""
    from scenic_usd.body.kinematics import forward_kinematics
    from scenic_usd.body.proxy import pose_points

    local, joint = _check_points()

    for a in range(0, len(frames), chunk):
        f = frames[a:a + chunk]
        pos, rot = forward_kinematics(clip.root_pos[f], clip.local_rot[f])
        yield f, np.asarray(pose_points(local, joint, rot, pos))


def _conflicts(box: Box, pts: np.ndarray, tol: float) -> np.ndarray:
    """(N,) bool: points inside the box's footprint and more than ``tol`` below its top (above the floor)."""
    grown = Box(box.centre, (box.half[0], box.half[1], box.half[2] + 1.0), box.yaw, box.kind)
    inside = points_in_box(pts, grown)
    return inside & (pts[:, 2] < box.top - tol) & (pts[:, 2] > -0.5)


def _visits(frames: np.ndarray, t: int, fps: float, gap_s: float, pad_s: float) -> list[tuple[int, int]]:
    f = np.unique(frames)
    if len(f) == 0:
        return []
    cut = np.flatnonzero(np.diff(f) > gap_s * fps) + 1
    pad = int(round(pad_s * fps))
    out: list[tuple[int, int]] = []
    for seg in np.split(f, cut):
        a, b = max(int(seg[0]) - pad, 0), min(int(seg[-1]) + 1 + pad, t)
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def fit_obstacles(clip: MotionClip, min_height: float = 0.12, margin: float = 0.15, core_margin: float = 0.05,
                  radius: float = 0.35, dz: float = 0.05, min_samples: int = 6, min_frames: int = 3,
                  min_extension: float = 0.6, min_support: int = 2,
                  tol: float = 0.03, pad_s: float = 1.0, visit_gap_s: float = 3.0, snap_deg: float = 15.0,
                  check_body: bool = True,
                  report: dict | None = None) -> list[ObjectTrack]:
    """Upright boxes under the stance feet that stand above the floor (module doc), one track per visit.

    Boxes are in the clip's frame shifted so the floor (``floor_height``) is z = 0. ``report``, if
    given, is filled with the floor, per-box statistics (top, size, samples, sole-top error,
    penetration) and the stance samples above ``min_height`` that no box explains.
    """
    pos = clip.global_positions()
    t = clip.num_frames
    soles, contacts = stance_samples(pos, clip.fps)
    floor = floor_height(clip, soles, contacts)
    soles = soles.copy()
    soles[..., 2] -= floor
    fi, ki = np.nonzero(contacts & (soles[..., 2] > min_height))
    pts = soles[fi, ki]
    labels = _clusters(pts / np.array([radius, radius, dz]), min_samples)
    pelvis_z = pos[:, _PELVIS, 2] - floor
    facing = _facing(pos)
    clusters = []
    for lab in range(labels.max() + 1 if len(labels) else 0):
        m = labels == lab
        z = pts[m, 2]
        top = float(np.median(z))
        keep = np.abs(z - top) <= dz
        sel = np.flatnonzero(m)[keep]
        if len(np.unique(fi[sel])) < min_frames or len(sel) < min_samples:
            continue
        top = float(np.median(pts[sel, 2]))
        # weight bearing: the leg is extended over the sample and no other stance sample is lower
        f = fi[sel]
        ext = pelvis_z[f] - pts[sel, 2] >= min_extension
        lower = (contacts[f] & (soles[f, :, 2] < top - dz)).any(axis=1)
        if len(np.unique(f[ext & ~lower])) < min_support:
            continue
        clusters.append((top, sel))
    clusters.sort(key=lambda c: (c[0], pts[c[1], 0].mean()))

    yaws = [_box_yaw(pts[sel, :2], facing[np.unique(fi[sel])]) for _, sel in clusters]
    if clusters and snap_deg > 0:  # one shared orientation for the boxes close to the dominant one
        w = np.array([len(sel) for _, sel in clusters], dtype=float)
        a4 = 4 * np.asarray(yaws)
        dom = _wrap90(math.atan2((w * np.sin(a4)).sum(), (w * np.cos(a4)).sum()) / 4.0)
        yaws = [dom if abs(_wrap90(y - dom)) <= math.radians(snap_deg) else y for y in yaws]
    boxes, cores, supports = [], [], []
    for (top, sel), yaw in zip(clusters, yaws):
        xy = pts[sel, :2]
        r = yaw_matrix(yaw)[:2, :2]
        uv = xy @ r  # box axes (R^T xy for row vectors)
        mn, mx = uv.min(0), uv.max(0)
        boxes.append((top, yaw, mn - margin, mx + margin))
        cores.append((mn - core_margin, mx + core_margin))
        supports.append(sel)

    # ---- conflicts with the first (largest) boxes: sole points of the whole clip, body points near
    def make(top, yaw, lo, hi):
        c = yaw_matrix(yaw)[:2, :2] @ ((lo + hi) / 2)
        return Box((float(c[0]), float(c[1]), top / 2),
                   (float((hi[0] - lo[0]) / 2), float((hi[1] - lo[1]) / 2), top / 2), yaw, "obstacle")

    all_soles = soles.reshape(-1, 3)
    stance_pts = soles[contacts]
    floor_pts = stance_pts[stance_pts[:, 2] < min_height / 2]  # with the lower boxes' samples: the hard cuts
    sole_frame = np.repeat(np.arange(t), 4)
    conf_pts: list[list[np.ndarray]] = [[] for _ in boxes]  # (n, 3) points
    conf_frame: list[list[np.ndarray]] = [[] for _ in boxes]
    for b, (top, yaw, lo, hi) in enumerate(boxes):
        own = np.zeros(t * 4, dtype=bool)
        own[fi[supports[b]] * 4 + ki[supports[b]]] = True
        m = _conflicts(make(top, yaw, lo, hi), all_soles, tol) & ~own
        conf_pts[b].append(all_soles[m])
        conf_frame[b].append(sole_frame[m])
    if check_body and boxes:
        first = [make(*bx) for bx in boxes]
        root = clip.root_pos[:, :2]
        near = np.stack([np.linalg.norm(root - np.asarray(bx.centre[:2]), axis=1)
                         < math.hypot(bx.half[0], bx.half[1]) + 1.2 for bx in first])  # (B, T)
        frames = np.flatnonzero(near.any(0))
        for f, bp in _body_points(clip, frames):
            bp = bp.astype(np.float32)
            bp[..., 2] -= np.float32(floor)
            n_p = bp.shape[1]
            for b, bx in enumerate(first):
                rows = np.flatnonzero(near[b, f])
                if len(rows) == 0:
                    continue
                flat = bp[rows].reshape(-1, 3)
                low = np.flatnonzero(flat[:, 2] < bx.top - tol)
                if len(low) == 0:
                    continue
                m = _conflicts(bx, flat[low].astype(np.float64), tol)
                if m.any():
                    conf_pts[b].append(flat[low[m]].astype(np.float64))
                    conf_frame[b].append(f[rows[low[m] // n_p]])

    final: list[Box] = []
    pen_frames: list[np.ndarray] = []
    pen_depth = np.zeros(len(boxes))
    for b, (top, yaw, lo, hi) in enumerate(boxes):
        cp = np.concatenate(conf_pts[b]) if conf_pts[b] else np.zeros((0, 3))
        cf = np.concatenate(conf_frame[b]) if conf_frame[b] else np.zeros(0, dtype=np.int64)
        r = yaw_matrix(yaw)[:2, :2]
        own_uv = pts[supports[b], :2] @ r
        hard = np.concatenate([floor_pts] + [pts[supports[o]] for o in range(len(boxes)) if boxes[o][0] < top - dz])
        lo1, hi1 = _shrink_hard(lo, hi, own_uv, hard[:, :2] @ r, eps=0.005)
        kept = np.all((own_uv >= lo1) & (own_uv <= hi1), axis=1)
        core_lo = np.maximum(own_uv[kept].min(0) - core_margin, lo1) if kept.any() else cores[b][0]
        core_hi = np.minimum(own_uv[kept].max(0) + core_margin, hi1) if kept.any() else cores[b][1]
        lo2, hi2 = _shrink(lo1, hi1, core_lo, core_hi, cp[:, :2] @ r, eps=0.005)
        bx = make(top, yaw, lo2, hi2)
        final.append(bx)
        # penetration left: conflicts inside the final box by more than tol
        m = _conflicts(bx, cp, tol) if len(cp) else np.zeros(0, dtype=bool)
        if m.any():
            local = (cp[m, :2] - np.asarray(bx.centre[:2])) @ yaw_matrix(bx.yaw)[:2, :2]
            d = np.minimum(np.min(np.asarray(bx.half[:2]) - np.abs(local), axis=1), bx.top - cp[m, 2])
            pen_frames.append(np.unique(cf[m][d > tol]))
            pen_depth[b] = float(d.max()) if (d > tol).any() else 0.0
        else:
            pen_frames.append(np.zeros(0, dtype=np.int64))

    tracks: list[ObjectTrack] = []
    for b, bx in enumerate(final):
        for a, e in _visits(fi[supports[b]], t, clip.fps, visit_gap_s, pad_s):
            tracks.append(ObjectTrack(bx, a, e))
    tracks.sort(key=lambda tr: (tr.start, tr.box.top))

    if report is not None:
        high = contacts & (soles[..., 2] > min_height)
        hz = terrain_under(final, soles[..., :2].reshape(-1, 2)).reshape(t, 4)
        err = np.abs(soles[..., 2] - hz)[high & np.isfinite(hz)]
        report.update(
            floor=floor,
            boxes=[dict(box=bx.to_dict(), top=bx.top, size=[2 * bx.half[0], 2 * bx.half[1]],
                        samples=int(len(supports[b])),
                        sole_err_cm=float(100 * np.abs(soles[fi[supports[b]], ki[supports[b]], 2] - bx.top).mean()),
                        pen_frames=int(len(pen_frames[b])), pen_depth_cm=float(100 * pen_depth[b]),
                        pen_in_track=int(_in_tracks(pen_frames[b], [tr for tr in tracks if tr.box == bx]).sum()))
                   for b, bx in enumerate(final)],
            high_samples=int(high.sum()), unexplained=int((high & ~np.isfinite(hz)).sum()),
            sole_top_err_cm=float(100 * err.mean()) if err.size else float("nan"),
            penetration_frames=int(len(np.unique(np.concatenate(pen_frames)))) if pen_frames else 0)
    return tracks


def _in_tracks(frames: np.ndarray, tracks: list[ObjectTrack]) -> np.ndarray:
    f = np.asarray(frames)
    m = np.zeros(f.shape, dtype=bool)
    for tr in tracks:
        m |= (f >= tr.start) & (f < tr.end)
    return m


def unique_boxes(tracks: list[ObjectTrack]) -> list[Box]:
    """The distinct boxes of some tracks, in first-appearance order."""
    out: list[Box] = []
    for tr in tracks:
        if tr.box not in out:
            out.append(tr.box)
    return out


def terrain_under(boxes: list[Box], xy: np.ndarray) -> np.ndarray:
    """(N,) the highest box top over points xy (N, 2); -inf where no box is under a point."""
    from scenic_usd.data.objects import box_top

    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    h = np.full(len(xy), -np.inf)
    for b in boxes:
        h = np.maximum(h, box_top(b, xy))
    return h


# --------------------------------------------------------------------------- climb frames


def _dilate(mask: np.ndarray, n: int) -> np.ndarray:
    if n <= 0 or not mask.any():
        return mask.copy()
    from scipy.ndimage import binary_dilation

    return binary_dilation(mask, iterations=n)


def _close(mask: np.ndarray, n: int) -> np.ndarray:
    """Fill gaps of up to ``n`` frames between True runs."""
    if n <= 0 or not mask.any():
        return mask.copy()
    from scipy.ndimage import binary_closing

    pad = np.pad(mask, n, mode="edge")
    return binary_closing(pad, structure=np.ones(n + 1, dtype=bool))[n:-n] | mask


def obstacle_frames(clip: MotionClip, tracks: list[ObjectTrack], floor: float | None = None, grow: float = 0.1,
                    pad_s: float = 0.3, gap_s: float = 0.7, tol: float = 0.05) -> np.ndarray:
    """(T,) bool: frames climbing onto, standing on, or climbing / vaulting over an obstacle.

    A frame is *on* a box (within one of its tracks) when a sole point, a wrist or the pelvis is
    over the box's footprint grown by ``grow`` and not below its top by more than ``tol``
    (wrists: at most 0.3 m above it, i.e. a hand on the box). On-frames are joined across gaps of
    up to ``gap_s`` and padded by ``pad_s`` on both sides (the step up and the step down).
    """
    t = clip.num_frames
    out = np.zeros(t, dtype=bool)
    if not tracks or t == 0:
        return out
    pos = clip.global_positions()
    if floor is None:
        floor = floor_height(clip)
    soles = sole_points(pos)
    soles[..., 2] -= floor
    wrists = pos[:, [_L_WRIST, _R_WRIST]].copy()
    wrists[..., 2] -= floor
    pelvis = pos[:, _PELVIS].copy()
    pelvis[:, 2] -= floor
    for tr in tracks:
        a, b = max(tr.start, 0), min(tr.end, t)
        if b <= a:
            continue
        bx = tr.box
        g = Box(bx.centre, (bx.half[0] + grow, bx.half[1] + grow, bx.half[2]), bx.yaw, bx.kind)
        top = bx.top

        def over(p, hi=np.inf):
            n = p.shape[1]
            flat = p[a:b].reshape(-1, 3)
            q = np.concatenate([flat[:, :2], np.full((len(flat), 1), g.centre[2])], axis=1)
            ok = points_in_box(q, g) & (flat[:, 2] > top - tol) & (flat[:, 2] < top + hi)
            return ok.reshape(b - a, n).any(axis=1)

        on = over(soles, 0.6) | over(wrists, 0.3) | over(pelvis[:, None], 1.5)
        out[a:b] |= on
    out = _close(out, int(round(gap_s * clip.fps)))
    return _dilate(out, int(round(pad_s * clip.fps)))


def obstacle_report(clips, tracks_per_clip: list | None = None, **fit_opts) -> dict:
    """Per clip: boxes, heights, sizes, minutes labelled climb, sole-top error (cm), penetration.

    ``clips``: MotionClips (or (clip, tracks) pairs via ``tracks_per_clip``); boxes are fitted
    with ``fit_obstacles(**fit_opts)`` when no tracks are given.
    """
    out = {}
    for k, clip in enumerate(clips):
        rep: dict = {}
        if tracks_per_clip is None:
            tracks = fit_obstacles(clip, report=rep, **fit_opts)
        else:
            tracks = tracks_per_clip[k]
        boxes = unique_boxes(tracks)
        climb = obstacle_frames(clip, tracks)
        row = dict(obstacles=len(boxes), tracks=len(tracks),
                   heights_m=[round(b.top, 3) for b in boxes],
                   sizes_m=[[round(2 * b.half[0], 2), round(2 * b.half[1], 2)] for b in boxes],
                   climb_min=float(climb.sum() / clip.fps / 60.0),
                   minutes=float(clip.num_frames / clip.fps / 60.0))
        if rep:
            row.update(floor_m=rep["floor"], sole_top_err_cm=rep["sole_top_err_cm"],
                       high_samples=rep["high_samples"], unexplained=rep["unexplained"],
                       penetration_frames=rep["penetration_frames"],
                       penetration=[(round(b["top"], 2), b["pen_frames"], round(b["pen_depth_cm"], 1))
                                    for b in rep["boxes"] if b["pen_frames"]])
        out[clip.name or f"clip{k}"] = row
    return out


# --------------------------------------------------------------------------- LAFAN1 labels

LAFAN_CLASSES = ("stand", "walk", "run", "crouch", "crawl", "lie", "push", "climb", "jump", "other")
PUSH_FAMILIES = ("push", "pushAndFall", "pushAndStumble")
FALL_FAMILIES = ("fallAndGetUp", "pushAndFall")  # their descents are falls (peak 0.8-1.6 m/s, like a get-down)

# Phrasings per (class, kind); the kind refines the text, the class is the label.
LAFAN_PHRASES: dict[tuple[str, str], tuple[str, ...]] = {
    ("crawl", "fours"): ("a person crawls on all fours", "crawling forward on hands and knees",
                         "someone crawls along the floor", "a person crawls low to the ground",
                         "crawling on the floor"),
    ("crawl", "belly"): ("a person crawls on their belly", "someone crawls flat on the ground",
                         "a person drags themselves along the floor", "crawling on the stomach"),
    ("crawl", "knees"): ("a person moves forward on their knees", "someone shuffles along on their knees",
                         "a person walks on their knees"),
    ("crouch", "squat"): ("a person crouches down", "walking while crouching low", "someone sneaks forward in a crouch",
                          "a person moves in a low crouch", "crouching and moving carefully"),
    ("crouch", "kneel"): ("a person kneels on the floor", "someone kneels down", "a person is kneeling",
                          "kneeling on the ground"),
    ("crouch", "fours"): ("a person stays on all fours", "someone rests on hands and knees",
                          "a person kneels with the hands on the floor"),
    ("lie", ""): ("a person lies on the floor", "someone is lying on the ground", "a person lies still on the floor",
                  "lying flat on the ground", "a person rests lying on the floor"),
    ("lie", "roll"): ("a person rolls on the floor", "someone lies on the ground and rolls over",
                      "a person squirms on the floor", "rolling around on the ground"),
    ("push", ""): ("a person pushes someone", "someone shoves a person with both hands",
                   "a person pushes an opponent away", "pushing someone forward",
                   "a person pushes someone with both arms"),
    ("climb", ""): ("a person climbs over an obstacle", "a person climbs onto a box",
                    "someone climbs up onto a platform", "a person steps up and over the obstacles",
                    "a person climbs up the boxes and down again"),
    ("jump", ""): ("a person jumps", "someone jumps up", "a person jumps forward", "jumping with both feet"),
    ("other", "fall"): ("a person falls to the ground", "someone trips and falls down", "a person falls over",
                        "falling onto the floor"),
    ("other", "down"): ("a person gets down on the floor", "someone lowers themselves to the ground",
                        "a person goes down to the floor", "getting down onto the ground"),
    ("other", "up"): ("a person gets up from the floor", "someone stands up from the ground",
                      "a person gets back on their feet", "getting up off the floor"),
}

_UPRIGHT = 0.70  # m, pelvis above the floor: lower is crouching / on the floor (standing: 0.87-0.95)
_LOW = 0.45  # m: "on the floor" (crawling on all fours ~0.4-0.55, lying 0.1-0.25)
_LIE = 0.35  # m


def lafan_family(name: str) -> str:
    """``"obstacles"`` for ``obstacles1_subject1`` (the name without take number and subject)."""
    import re
    from pathlib import Path

    stem = Path(str(name)).name.split(".")[0]
    return re.sub(r"\d*_subject\d+$", "", stem)


def _smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    from scipy.ndimage import gaussian_filter1d

    return gaussian_filter1d(np.asarray(x, dtype=np.float64), sigma=max(sigma, 1e-3), axis=0, mode="nearest")


def _min_run(mask: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros_like(mask, dtype=bool)
    for a, b in mask_runs(mask):
        if b - a >= n:
            out[a:b] = True
    return out


def _absorb_short(keys: np.ndarray, n: int) -> np.ndarray:
    """Runs shorter than ``n`` frames take the label of their longer neighbour (repeated to a fixpoint)."""
    from scenic_usd.motion.labels import label_segments

    keys = np.asarray(keys).copy()
    for _ in range(50):
        segs = label_segments(keys)
        if len(segs) <= 1:
            break
        short = [(i, s) for i, s in enumerate(segs) if s[1] - s[0] < n]
        if not short:
            break
        i, (a, b, _) = min(short, key=lambda x: x[1][1] - x[1][0])
        prev = segs[i - 1] if i > 0 else None
        nxt = segs[i + 1] if i + 1 < len(segs) else None
        pick = max([s for s in (prev, nxt) if s is not None], key=lambda s: s[1] - s[0])
        keys[a:b] = pick[2]
    return keys


def lafan_features(clip: MotionClip, floor: float | None = None) -> dict[str, np.ndarray]:
    """Per-frame measures of ``lafan_frame_labels``: heights above the floor (m; pelvis, head, lowest
    wrist, knee and sole), torso tilt from vertical (deg), horizontal pelvis speed (m/s; ``speed``
    smoothed over ~0.5 s, ``speed_slow`` over ~2 s), vertical pelvis speed, airborne (no stance
    contact), all (T,); arms (T, 2) left / right: wrist minus shoulder along the facing
    (``arm_fwd``) and in height (``arm_dz``)."""
    pos = clip.global_positions()
    fps = clip.fps
    soles, contacts = stance_samples(pos, fps)
    if floor is None:
        floor = floor_height(clip, soles, contacts)
    z = pos[..., 2] - floor
    up = pos[:, _NECK] - pos[:, _PELVIS]
    tilt = np.degrees(np.arccos(np.clip(up[:, 2] / np.maximum(np.linalg.norm(up, axis=1), 1e-9), -1, 1)))
    t = clip.num_frames
    vel = np.gradient(pos[:, _PELVIS], axis=0) * fps if t > 1 else np.zeros((t, 3))
    speed = _smooth(np.linalg.norm(vel[:, :2], axis=1), fps / 4)
    vz = _smooth(vel[:, 2], fps / 15)
    yaw = _facing(pos)
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    arm_fwd, arm_dz = [], []
    for sh, wr in ((_L_SHO, _L_WRIST), (_R_SHO, _R_WRIST)):
        d = pos[:, wr] - pos[:, sh]
        arm_fwd.append((d[:, :2] * fwd).sum(1))
        arm_dz.append(d[:, 2])
    return dict(
        pelvis=_smooth(z[:, _PELVIS], fps / 15), head=_smooth(z[:, _HEAD], fps / 15), tilt=_smooth(tilt, fps / 15),
        speed=speed, vz=vz, wrist=_smooth(z[:, [_L_WRIST, _R_WRIST]].min(1), fps / 15),
        knee=_smooth(z[:, [_L_KNEE, _R_KNEE]].min(1), fps / 15),
        feet=soles[..., 2].min(axis=1) - floor, speed_slow=_smooth(np.linalg.norm(vel[:, :2], axis=1), fps / 2),
        airborne=~contacts.any(axis=1),
        arm_fwd=np.stack(arm_fwd, axis=1), arm_dz=np.stack(arm_dz, axis=1))


def lafan_frame_labels(clip: MotionClip, family: str | None = None, tracks: list[ObjectTrack] | None = None,
                       seed=None, min_s: float = 0.3, return_kinds: bool = False):
    """Per-frame (labels, texts) for a LAFAN1 clip (or any SMPL22 clip on a floor at ``floor_height``).

    Rules, first match wins (heights are the pelvis above the floor, smoothed):

    * **climb**: ``obstacle_frames(clip, tracks)`` (obstacle clips; ``tracks`` from ``fit_obstacles``).
    * **other** (fall / get down / get up): a sustained vertical pelvis movement (|v_z| > 0.3 m/s)
      that starts upright (> 0.65 m) and ends on the floor (< 0.45 m), or the reverse. A descent
      is a "fall" in the fall families (``FALL_FAMILIES``) or when it peaks above 1.5 m/s, else a
      "down" (measured: LAFAN1's falls peak at 0.8-1.6 m/s, the ground clips' get-downs at
      0.8-1.1, so the family decides).
    * **lie**: pelvis < 0.35 m, torso tilted > 60 deg from vertical and slow (speed smoothed over
      about a second < 0.12 m/s); in the fall families also when moving ("roll": after a fall
      the body rolls and squirms on the floor, it does not belly-crawl).
    * **crawl**: pelvis < 0.70 m, and tilt > 45 deg with a wrist or knee within 0.25 m of the
      floor or a wrist within 0.2 m of it at any tilt (LAFAN1's ground clips crab-walk too), and
      moving (>= 0.12 m/s over about a second: crawling comes in strokes); "belly" when the
      pelvis is below 0.35 m. Also upright on the knees (knee < 0.2 m, tilt < 45 deg, hands up)
      while moving ("knees").
    * **crouch**: pelvis < 0.70 m otherwise (squatting, kneeling, resting on all fours).
    * **push** (push families only): both wrists >= 0.25 m ahead of the shoulders and at most 0.3 m
      below them (or one arm >= 0.35 m ahead and at most 0.2 m below) while upright.
    * **jump**: upright, no foot in contact for >= 0.2 s and both feet >= 0.15 m above the floor
      at some point of it (a run's flight skims the floor).
    * **run**: speed > 2.0 m/s, or > 0.6 m/s with no foot in contact > 30 % of the surrounding
      second (walks: ~0 %; LAFAN1's jogs: 40-65 %).
    * **walk** / **stand**: speed above / below 0.15 m/s (stand only for >= 0.5 s).

    Runs shorter than ``min_s`` join their longer neighbour. Texts: one phrasing per run of equal
    (class, kind), ``LAFAN_PHRASES`` for the refined kinds and ``labels.PHRASES`` for the rest,
    drawn by an rng seeded with ``zlib.crc32(seed or clip.name)``. ``return_kinds`` adds the (T,)
    kinds ("fours", "belly", "fall", ...; "" for none).
    """
    from scenic_usd.motion.labels import PHRASES, label_segments

    t = clip.num_frames
    fps = clip.fps
    family = lafan_family(clip.name) if family is None else family
    if t == 0:
        e = np.zeros(0, dtype=str)
        return (e, e, e) if return_kinds else (e, e)
    f = lafan_features(clip)
    h, tilt, v = f["pelvis"], f["tilt"], f["speed"]
    lab = np.full(t, "walk", dtype="<U8")
    kind = np.full(t, "", dtype="<U8")
    upright = h >= _UPRIGHT

    # locomotion on the feet
    air = f["airborne"].astype(float)
    air_frac = _smooth(air, fps / 2)
    lab[v < 0.15] = "stand"
    lab[(v > 2.0) | ((v > 0.6) & (air_frac > 0.3))] = "run"  # walking: feet off the ground ~0 % of the time
    jump = np.zeros(t, dtype=bool)
    for a, b in mask_runs(_min_run(f["airborne"] & upright, int(round(0.2 * fps)))):
        if f["feet"][a:b].max() >= 0.15:  # both feet well off the floor (a run's flight skims it)
            jump[a:b] = True
    lab[_dilate(jump, int(round(0.1 * fps)))] = "jump"
    if family in PUSH_FAMILIES:
        both = ((f["arm_fwd"] >= 0.25) & (f["arm_dz"] >= -0.3)).all(axis=1)
        one = ((f["arm_fwd"] >= 0.35) & (f["arm_dz"] >= -0.2)).any(axis=1)
        push = _min_run(_close((both | one) & upright, int(round(0.2 * fps))), int(round(0.2 * fps)))
        lab[_dilate(push, int(round(0.15 * fps)))] = "push"
    # stand needs half a second
    st = lab == "stand"
    lab[st & ~_min_run(st, int(round(0.5 * fps)))] = "walk"

    # low postures
    low = ~upright
    moving = f["speed_slow"] >= 0.12  # on the floor motion comes in strokes: a longer window
    near = (f["wrist"] < 0.25) | (f["knee"] < 0.25)
    lab[low] = "crouch"
    kind[low] = "squat"
    hands_down = f["wrist"] < 0.2
    kneel = low & (f["knee"] < 0.2) & (tilt < 45) & ~hands_down
    kind[kneel] = "kneel"
    fours = low & (((tilt >= 45) & near) | hands_down)  # hands down also for a crab walk (torso reclined)
    kind[fours] = "fours"
    crawl = fours & moving
    lab[crawl] = "crawl"
    kind[crawl & (h < _LIE)] = "belly"
    knees = kneel & moving
    lab[knees], kind[knees] = "crawl", "knees"
    lie = (h < _LIE) & (tilt > 60) & ~moving
    lab[lie], kind[lie] = "lie", ""
    if family in FALL_FAMILIES:  # after a fall, moving flat on the floor is rolling over, not crawling
        roll = (h < _LIE) & (tilt > 60) & moving
        lab[roll], kind[roll] = "lie", "roll"

    # falls and get-ups: sustained vertical movement between upright and the floor
    fast = np.abs(f["vz"]) > 0.3
    for a, b in mask_runs(_close(fast, int(round(0.2 * fps)))):
        a0 = max(a - int(0.2 * fps), 0)
        b0 = min(b + int(0.2 * fps), t)
        h0, h1 = h[a0:a0 + 3].mean(), h[b0 - 3:b0].mean()
        if h0 > _UPRIGHT - 0.05 and h1 < _LOW:
            k = "fall" if (family in FALL_FAMILIES or f["vz"][a:b].min() < -1.5) else "down"
        elif h0 < _LOW and h1 > _UPRIGHT - 0.05:
            k = "up"
        else:
            continue
        lab[a0:b0], kind[a0:b0] = "other", k

    if tracks:
        climb = obstacle_frames(clip, tracks)
        lab[climb], kind[climb] = "climb", ""

    keys = np.char.add(np.char.add(lab, "|"), kind)
    keys = _absorb_short(keys, int(round(min_s * fps)))
    lab = np.array([k.split("|")[0] for k in keys], dtype=str)
    kind = np.array([k.split("|")[1] for k in keys], dtype=str)

    rng = np.random.default_rng(zlib.crc32(str(seed if seed is not None else clip.name).encode("utf-8")))
    texts = np.empty(t, dtype=object)
    for a, b, key in label_segments(keys):
        c, k = key.split("|")
        options = LAFAN_PHRASES.get((c, k)) or LAFAN_PHRASES.get((c, "")) or PHRASES.get(c) or ("a person moves",)
        texts[a:b] = options[int(rng.integers(len(options)))]
    texts = texts.astype(str)
    return (lab, texts, kind) if return_kinds else (lab, texts)
