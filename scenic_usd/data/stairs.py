"""Stair-climbing windows made by motion-warping real walks onto stairs (there is no stair mocap).

Frame: the clip's own world frame, metres, Z up, the walk going along **+X** (turn it first,
e.g. ``fitting.to_frame`` with ``canonical_frame``'s yaw) and its floor at z = ``floor`` (0).
Stairs are ``objects.Box`` es of kind ``"step"`` in that frame (``make_stairs``), so they travel
with the clip through ``transform_boxes`` / ``rasterize`` like any terrain box.

Pipeline (``random_stair_warp`` = ``shorten_steps`` + ``plan_flight`` + ``make_stairs`` +
``warp_onto_stairs``):

0. **Joint conventions.** A retargeted clip's joint frames may carry any constant twist about
   their bones (Bandai Namco walks on ``motion.retarget``: the thighs ~90 / ~180 deg, the ankles
   50 - 140 deg), so nothing here trusts SMPL's axes: the knee hinge is measured on the clip
   (``ik.knee_hinge``; SMPL's thigh +Y is the lateral axis only for SMPL-convention data) and so
   is the foot's frame for the heel and toe points (``foot_frame_fix``). With SMPL's axes
   taken literally on those walks the IK bent knees sideways or backwards (the knee "folded"
   to ~178 deg) and the heel points sat 10 - 15 cm above the sole.
1. **Stances** (``detect_stances``) of the original walk, per foot: frames where the heel or the
   toe sole point (``fitting.sole_points``) is still (``fitting.fit_contacts``, 0.25 m/s) and
   within 6 cm of the clip's floor; gaps of <= 2 frames closed, runs < 3 frames dropped unless a
   clip end cuts them.
2. **Shorter steps** (``shorten_steps``): people take one tread per footfall, 0.26 - 0.34 m,
   against a walking step of 0.5 - 0.8 m, so the forward coordinate is remapped (piecewise
   linear) to make each footfall advance exactly one tread (``treads_per_step``); the pelvis
   follows the map, each stance foot moves rigidly with its stance, a swing is scaled in
   proportion to its progress, the pelvis is raised to keep the support legs as extended as
   they were, and IK puts the legs there. The cadence is kept, the forward speed drops.
3. **Placement** (``plan_flight``): a *fixed tread* with the step edges put between
   footfalls; the phase of the edges (where the flight starts) is searched on a 5 mm grid so
   that every stance's foot (heel to ball, plus the toe tip going up / the back of the heel
   going down) lies inside one tread with 2 cm to spare, minimising the largest correction; a
   stance that still straddles an edge is **shifted along X** by the smallest amount that
   clears it (``warp_onto_stairs``, at most ``max_shift`` = 8 cm; the shift is blended in over
   the neighbouring swings). The rise is U(0.12, 0.18) m and the tread follows the stair rule
   2 rise + tread ~ 0.63 m.
4. **Warp** (``warp_onto_stairs``, any terrain: boxes or a height function ``h(xy) -> z``):
   each stance gets a constant vertical offset putting its contact point (the lower of the heel
   and toe sole heights, mid-range of its 10th-90th percentiles over the stance, since a source
   foot rolls up by 2-3 cm over a stance) on the tread under it; during a swing the
   offset goes from the lift-off to the landing offset along the foot's forward progress u
   (smoothstep, blended with an ease-out going up and an ease-in going down, so the foot rises
   with the steps ahead and leaves a tread's height only past its nosing), plus a clearance
   bump: wherever a foot point (back of heel, heel, ball, toe tip) would come within
   ``clearance`` (3 cm) of a surface higher than the lower of the two treads it goes between
   (none on flat ground), or below any surface, the foot is raised by a smoothed envelope of
   the shortfall; the clearance grows over the first ``clear_ramp`` (5 cm) a point moves from
   where it lifted off and shrinks over the last 5 cm before it lands (a toe still pivoting on
   its tread is not lifted off it). The pelvis follows the support heights: at every footfall
   (double support) it passes the lower of the two feet's stance offsets (going up, the
   trailing foot, whose leg is straight then; going down, the landing foot), and between two
   footfalls it moves by a smoothstep over a window of the interval (``pelvis_window``, 5 - 70
   % going up: the leading knee, bent at contact, extends and the leg is straight well before
   the next footfall; mirrored, 30 - 95 %, going down: the support knee bends late, as the
   other foot reaches down), smoothed; where an ankle target would still be out of the leg's
   reach (``ik.leg_reach``, 4 mm spare) the curve is lowered by a smoothed envelope of the
   shortfall. Finally two-bone IK (``ik.solve_leg_ik``, the measured hinge) puts each ankle on
   its target; the feet keep their world orientation (the toes follow rigidly), the upper body
   keeps its local pose and only moves up and down with the pelvis.
5. **Labels**: every frame becomes class ``climb``; one text per clip from ``STAIR_TEXTS``
   (up or down), chosen by the rng.
6. **Gate** (``random_stair_warp``, ``gate=True``): a result whose knee flexion leaves
   [0, ``max_knee``] (150 deg), whose contact error passes ``max_contact_cm`` (2 cm) or whose
   swing feet sink more than ``max_penetration_cm`` (2 cm) into a step raises ValueError
   (the dataset build skips the clip with that message).

``stair_contact_check`` measures the result: the signed sole-to-step distance in contact
frames, swing-foot penetration, knee flexion (never < 0: hyper-extended) and the leg extension.
On the 100 Bandai Namco walks of the dataset build: knee flexion peaks at 98 - 124 deg (median
113), contact errors <= 1.4 cm, swing penetration <= 1.9 cm (the source's stiff toe at a push-off
cut by a clip end).

Known limits: the original foot orientation is kept (heel-strike landings, also going down;
no plantar flexion push-off added); no torso lean; the arms keep the walk's swing at its
cadence while the body moves forward at about half the walking speed; the swing knee peaks
10 - 20 deg higher than in measured stair climbing (the foot is lifted over two risers with the
walk's own swing timing).
"""

from __future__ import annotations

import zlib

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d

from scenic_usd.body.ik import LEG_JOINTS, axis_angle_matrix, knee_flexion, knee_hinge, leg_reach, solve_leg_ik
from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.skeleton import SMPL22
from scenic_usd.data.fitting import SOLE_HEIGHTS, fit_contacts, sole_points
from scenic_usd.data.objects import MAX_BOXES, TERRAIN_KINDS, Box, box_top
from scenic_usd.motion.clip import CONTACT_JOINTS, MotionClip
from scenic_usd.motion.labels import mask_runs
from scenic_usd.motion.contacts import foot_contacts

__all__ = ["STAIR_TEXTS", "STAIR_LABEL", "FOOT_POINT_NAMES", "make_stairs", "stair_edges", "stair_height_fn",
           "detect_stances", "foot_frame_fix", "foot_points", "shorten_steps", "step_length", "plan_flight",
           "warp_onto_stairs", "random_stair_warp", "stair_contact_check", "stair_text"]

STAIR_LABEL = "climb"
STAIR_TEXTS = {
    1: ("a person walks up the stairs", "someone climbs the stairs", "a person goes upstairs",
        "walking up a flight of stairs", "a person climbs up the steps", "someone walks upstairs"),
    -1: ("a person walks down the stairs", "a person goes downstairs", "someone descends the stairs",
         "walking down a flight of stairs", "a person steps down the stairs", "someone walks downstairs"),
}
SIDES = ("left", "right")
_SOLE_COLS = {"left": (0, 2), "right": (1, 3)}  # heel, toe columns of fitting.sole_points
FOOT_POINT_NAMES = ("heel_back", "heel", "ball", "tip")


def _foot_offsets(side: str) -> np.ndarray:
    """(4, 3) heel_back, heel, ball, tip at sole level, in the ankle's frame (the SMPL foot boxes)."""
    off = SMPL22.offsets[SMPL22.index(f"{side}_foot")]
    heel_z = -SOLE_HEIGHTS[0]
    ball = off + np.array([0.0, 0.0, -SOLE_HEIGHTS[2]])
    return np.array([[-0.061, 0.0, heel_z], [0.0, 0.0, heel_z], ball, ball + np.array([0.074, 0.0, 0.0])])


_FOOT_OFFSETS = {s: _foot_offsets(s) for s in SIDES}


# --------------------------------------------------------------------------- stairs


def make_stairs(start_x: float, n_steps: int, rise: float, tread: float, width: float = 1.2, direction: int = 1,
                y: float = 0.0, landing: float = 1.0, floor: float = 0.0) -> list[Box]:
    """A straight flight of ``n_steps`` risers as solid ``step`` boxes, the walk going along +X.

    The risers stand at x = start_x + m * tread, m = 0 .. n_steps - 1. ``direction=+1`` (up):
    floor before start_x, treads at floor + rise, + 2 rise, ..., and the last riser tops a
    landing ``landing`` metres long at floor + n_steps * rise. ``direction=-1`` (down): the walk
    starts on a top landing (x in [start_x - landing, start_x], height floor + n_steps * rise),
    the treads descend and the floor follows the last riser. Either way n_steps boxes, centred
    on ``y`` across a ``width``.
    """
    n = int(n_steps)
    if n < 1 or rise <= 0 or tread <= 0 or width <= 0 or landing <= 0:
        raise ValueError("n_steps >= 1 and positive rise, tread, width and landing are required")
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 (up) or -1 (down), got {direction!r}")
    if n > MAX_BOXES:
        raise ValueError(f"at most {MAX_BOXES} steps fit a window's boxes, got {n}")
    spans = []  # (x0, x1, top)
    if direction == 1:
        for k in range(n):
            x0 = start_x + k * tread
            spans.append((x0, x0 + (tread if k < n - 1 else landing), floor + (k + 1) * rise))
    else:
        spans.append((start_x - landing, start_x, floor + n * rise))
        for k in range(1, n):
            x0 = start_x + (k - 1) * tread
            spans.append((x0, x0 + tread, floor + (n - k) * rise))
    return [Box((float((x0 + x1) / 2), float(y), float((floor + top) / 2)),
                (float((x1 - x0) / 2), float(width / 2), float((top - floor) / 2)), 0.0, "step")
            for x0, x1, top in spans]


def stair_edges(start_x: float, n_steps: int, tread: float) -> np.ndarray:
    """(n_steps,) x of the risers of ``make_stairs`` (either direction)."""
    return start_x + tread * np.arange(int(n_steps))


def stair_height_fn(boxes: list[Box], floor: float = 0.0):
    """h(xy (..., 2)) -> (...): the floor raised to the top of every terrain box over xy."""
    terrain = [b for b in boxes if b.kind in TERRAIN_KINDS]

    def height(xy):
        xy = np.asarray(xy, dtype=np.float64)
        flat = xy.reshape(-1, 2)
        out = np.full(len(flat), float(floor))
        for b in terrain:
            out = np.maximum(out, box_top(b, flat))
        return out.reshape(xy.shape[:-1])

    return height


def _height_fn(terrain, floor: float):
    return terrain if callable(terrain) else stair_height_fn(list(terrain), floor)


# --------------------------------------------------------------------------- the walk


def detect_stances(clip: MotionClip, positions: np.ndarray | None = None, speed: float = 0.25, height: float = 0.06,
                   min_frames: int = 3, max_gap: int = 2) -> dict[str, list[tuple[int, int]]]:
    """Stance runs [a, b) per foot ("left", "right") of a walk on flat ground (see the module doc)."""
    pos = clip.global_positions() if positions is None else positions
    soles = sole_points(pos)
    still = fit_contacts(soles, clip.fps, speed) > 0.5
    ground = float(np.percentile(soles[..., 2].min(axis=1), 5.0))
    c = still & (soles[..., 2] < ground + height)
    out = {}
    for side in SIDES:
        h, t = _SOLE_COLS[side]
        m = c[:, h] | c[:, t]
        runs = mask_runs(m)
        for (a0, b0), (a1, b1) in zip(runs[:-1], runs[1:]):  # close short gaps
            if a1 - b0 <= max_gap:
                m[b0:a1] = True
        # a run cut by a clip end counts whatever its length: it is a landing or a push-off
        out[side] = [(a, b) for a, b in mask_runs(m) if b - a >= min_frames or a == 0 or b == len(m)]
    return out


def foot_frame_fix(global_rot: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray]:
    """(ankle, toe) constant (3, 3) corrections taking a clip's foot frames to SMPL's convention.

    ``foot_points`` places the heel and the sole in the ankle's frame as SMPL's rest pose has it
    (+Z up through a flat foot). A retargeted clip's ankle frame may carry any constant twist about
    the ankle -> foot (toe joint) bone (Bandai Namco walks on ``motion.retarget``: 50 - 140 deg),
    which turns the heel sideways or up while the joint positions stay right. The ankle's fix is
    the rotation about that bone (in the ankle's frame) that best turns the frame's +Z, averaged
    over the clip, onto the world up (a foot pitching about its lateral axis does not move that
    estimate); the toe's fix is the constant rotation making the toe frame parallel to the fixed
    ankle frame in the toes' usual pose (a mean over the frames within 10 deg of it: the toes
    are straight but at push-off). Identity-like for SMPL data.
    """
    ja = LEG_JOINTS[side][2]
    jf = CONTACT_JOINTS[2 + SIDES.index(side)]
    ra = np.asarray(global_rot[:, ja], dtype=np.float64)
    a = SMPL22.offsets[jf] / np.linalg.norm(SMPL22.offsets[jf])
    up = ra[:, 2, :]  # world +Z in the ankle's frame: R^T e_z, per frame
    m = np.mean(up - (up @ a)[:, None] * a, axis=0)
    r = np.array([0.0, 0.0, 1.0]) - a[2] * a
    if np.linalg.norm(m) < 1e-6:
        fix_a = np.eye(3)
    else:
        tau = np.arctan2(np.dot(np.cross(r, m), a), np.dot(r, m))
        fix_a = axis_angle_matrix(a, tau)
    rel = np.swapaxes(global_rot[:, jf], -1, -2) @ ra @ fix_a  # toe frame -> fixed ankle frame
    keep = np.ones(len(rel), bool)
    for _ in range(3):  # a trimmed chordal mean: the toes' usual (straight) pose, not the push-off bend
        u, _, vt = np.linalg.svd(rel[keep].sum(axis=0))
        fix_t = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
        cos = (np.einsum("tij,ij->t", rel, fix_t) - 1.0) / 2.0  # cos of each frame's angle from the mean
        near = cos > np.cos(np.radians(10.0))
        if near.sum() < max(3, len(rel) // 4):
            break
        keep = near
    return fix_a, fix_t


def foot_points(positions: np.ndarray, global_rot: np.ndarray, fixes: dict | None = None) -> dict[str, np.ndarray]:
    """Per side (T, 4, 3): back of the heel, heel, ball, toe tip at sole level.

    The first three are rigid with the ankle, the toe tip with the foot (toe) joint, so it
    follows the toes when they bend at the ball. The frames are first brought to SMPL's
    convention (``foot_frame_fix``, measured on the given frames unless ``fixes``, per side
    (ankle, toe), is given).
    """
    out = {}
    for side in SIDES:
        ja = LEG_JOINTS[side][2]
        jf = CONTACT_JOINTS[2 + SIDES.index(side)]
        fa, ft = foot_frame_fix(global_rot, side) if fixes is None else fixes[side]
        off = _FOOT_OFFSETS[side]
        back = positions[:, ja, None, :] + np.einsum("tij,pj->tpi", global_rot[:, ja] @ fa, off[:3])
        tip = positions[:, jf] + np.einsum("tij,j->ti", global_rot[:, jf] @ ft,
                                           off[3] - off[2] + [0, 0, -SOLE_HEIGHTS[2]])
        out[side] = np.concatenate([back, tip[:, None]], axis=1)
    return out


def _sorted_stances(stances: dict) -> list[tuple[int, int, str]]:
    return sorted(((a, b, s) for s in SIDES for a, b in stances[s]), key=lambda r: (r[0], r[1]))


def step_length(clip: MotionClip, stances: dict | None = None, positions: np.ndarray | None = None) -> float:
    """Median X distance between consecutive footfalls (alternating feet) of a walk along +X."""
    pos = clip.global_positions() if positions is None else positions
    stances = detect_stances(clip, pos) if stances is None else stances
    rows = _sorted_stances(stances)
    x = {s: 0.5 * (pos[:, LEG_JOINTS[s][2], 0] + pos[:, CONTACT_JOINTS[2 + SIDES.index(s)], 0]) for s in SIDES}
    centres = [(float(np.mean(x[s][a:b])), s) for a, b, s in rows]
    d = [abs(c1 - c0) for (c0, s0), (c1, s1) in zip(centres[:-1], centres[1:]) if s0 != s1]
    if not d:
        raise ValueError("need at least two alternating footfalls to measure a step length")
    return float(np.median(d))


def _swing_blend(t_len: int, rows: list[tuple[int, int, float]], ball_x: np.ndarray, before=None,
                 after=None, ease=None) -> np.ndarray:
    """(T,) a per-stance value held over each stance [a, b) and blended over the swings between them
    along the foot's forward progress u in [0, 1] (``ease(u)``, default linear; by time where the
    foot hardly moves).

    A swing cut by a clip end blends towards a virtual stance: ``before`` / ``after`` = (value,
    forward distance of the whole swing), the progress measured over that distance (a constant
    value when None).
    """
    ease = (lambda u: np.clip(u, 0.0, 1.0)) if ease is None else ease  # noqa: E731
    out = np.zeros(t_len)
    if not rows:
        return out
    frames = np.arange(t_len, dtype=np.float64)
    for a, b, v in rows:
        out[a:b] = v
    for (_, a, z0), (b, _, z1) in zip(rows[:-1], rows[1:]):
        if b <= a:
            continue
        f0, f1 = a - 1, b
        span_x = ball_x[f1] - ball_x[f0]
        if abs(span_x) > 0.05:
            w = ease((ball_x[a:b] - ball_x[f0]) / span_x)
        else:
            w = ease((frames[a:b] - f0) / max(f1 - f0, 1))
        out[a:b] = z0 + (z1 - z0) * w
    first, last = rows[0], rows[-1]
    if first[0] > 0:
        z1, b = first[2], first[0]
        if before is None or before[1] <= 0.05:
            out[:b] = z1
        else:
            u = 1.0 - (ball_x[b] - ball_x[:b]) / before[1]
            out[:b] = before[0] + (z1 - before[0]) * ease(u)
    if last[1] < t_len:
        z0, a = last[2], last[1]
        if after is None or after[1] <= 0.05:
            out[a:] = z0
        else:
            u = (ball_x[a:] - ball_x[a - 1]) / after[1]
            out[a:] = z0 + (after[0] - z0) * ease(u)
    return out


def shorten_steps(clip: MotionClip, step: float, stances: dict | None = None, positions=None, global_rot=None,
                  pelvis_sigma: float = 2.0) -> tuple[MotionClip, dict]:
    """The walk ``clip`` (along +X, flat floor) with every footfall advancing exactly ``step`` metres.

    Stairs take one tread per footfall, shorter than a walking step (0.26 - 0.34 m against
    0.5 - 0.8 m), so the walk is shortened before it is put on them. A piecewise-linear map X
    of the forward coordinate takes the stance centres (mean ankle x over each stance, in
    time order) to c_0, c_0 + step, c_0 + 2 step, ... (a stance of the same foot as the one
    before it, a detection split, keeps its scaled distance; beyond the first and last
    centre the slope is step / the median step length). The pelvis follows X (its forward
    speed drops, the cadence is kept), each stance foot is moved rigidly by its centre's shift
    (still feet stay still, foot size and orientation are kept) and a swing blends from the
    lift-off to the landing shift in proportion to its forward progress (so a swing is
    scaled uniformly: its speed profile is kept). The pelvis is raised by the least height
    that keeps the support legs' hip-ankle distances as they were (their horizontal spread
    shrinks), smoothed (``pelvis_sigma`` frames) and kept within both legs' reach, so the
    stance knees bend about as in the original walk; two-bone IK (``ik.solve_leg_ik``, the knee
    hinges measured on the walk) puts the ankles on their new places, the feet keeping their
    world orientation.
    Returns (shortened clip, info): scale (step / the walk's median step), centres, new_centres,
    pelvis_raise (T,).
    """
    if step <= 0:
        raise ValueError(f"step must be positive, got {step}")
    pos, grot = (forward_kinematics(clip.root_pos, clip.local_rot) if positions is None or global_rot is None
                 else (positions, global_rot))
    stances = detect_stances(clip, pos) if stances is None else stances
    rows = _sorted_stances(stances)
    length = step_length(clip, stances, pos)
    scale = float(step / length)
    ankle = {s: pos[:, LEG_JOINTS[s][2]] for s in SIDES}
    cent = np.array([float(np.mean(ankle[s][a:b, 0])) for a, b, s in rows])
    new = np.empty_like(cent)
    new[0] = cent[0]
    for i in range(1, len(rows)):
        d = cent[i] - cent[i - 1]
        new[i] = new[i - 1] + (step if rows[i][2] != rows[i - 1][2] and d > 0 else d * scale)
    order = np.argsort(cent, kind="stable")
    kx, ky = cent[order], new[order]
    if np.any(np.diff(kx) <= 1e-3) or np.any(np.diff(ky) <= 1e-3):
        raise ValueError("the walk's footfalls do not advance steadily along +X: cannot shorten its steps")

    def x_map(x):
        x = np.asarray(x, dtype=np.float64)
        y = np.interp(x, kx, ky)
        y = np.where(x < kx[0], ky[0] + (x - kx[0]) * scale, y)
        return np.where(x > kx[-1], ky[-1] + (x - kx[-1]) * scale, y)

    t_len = clip.num_frames
    out = clip.copy()
    out.root_pos[:, 0] = x_map(clip.root_pos[:, 0])
    root_dx = out.root_pos[:, 0] - clip.root_pos[:, 0]
    targets, shift = {}, {}
    pts = foot_points(pos, grot)
    for side in SIDES:
        mine = [(a, b, float(new[i] - cent[i])) for i, (a, b, s) in enumerate(rows) if s == side]
        # a swing cut by a clip end: as if it went on to (came from) a stance one stride away
        stride = 2.0 * length
        ext = (mine[0][2] - 2.0 * (step - length), stride), (mine[-1][2] + 2.0 * (step - length), stride)
        shift[side] = _swing_blend(t_len, mine, pts[side][:, 2, 0], *ext) if mine else np.zeros(t_len)
        targets[side] = ankle[side] + np.stack([shift[side], np.zeros(t_len), np.zeros(t_len)], axis=-1)
    # the pelvis rise that keeps the support legs' hip-ankle distances (the hips move with the
    # pelvis), within both legs' reach
    hinges = {s: knee_hinge(pos, grot, s) for s in SIDES}
    keep = np.full(t_len, np.inf)
    ub = np.full(t_len, np.inf)
    support = np.zeros((len(SIDES), t_len), bool)
    for k, side in enumerate(SIDES):
        for a, b in stances[side]:
            support[k, a:b] = True
    support[:, ~support.any(axis=0)] = True
    for k, side in enumerate(SIDES):
        hip = pos[:, LEG_JOINTS[side][0]]
        v = ankle[side] - hip
        d2 = np.sum(v * v, axis=-1)
        hv = targets[side][:, :2] - (hip[:, :2] + np.stack([root_dx, np.zeros(t_len)], axis=-1))
        h2 = np.sum(hv * hv, axis=-1)
        need = np.sqrt(np.maximum(d2 - h2, 0.0)) + v[:, 2]
        keep = np.where(support[k], np.minimum(keep, need), keep)
        reach = leg_reach(pos, grot, side, hinge=hinges[side]) - 0.004
        ub = np.minimum(ub, np.sqrt(np.maximum(reach * reach - h2, 0.0)) + v[:, 2])
    raise_ = gaussian_filter1d(keep, pelvis_sigma, mode="nearest") if pelvis_sigma > 0 else keep
    raise_ = np.minimum(raise_, ub)
    out.root_pos[:, 2] += raise_
    pos2, grot2 = forward_kinematics(out.root_pos, out.local_rot)
    for side in SIDES:
        out, _ = solve_leg_ik(out, side, targets[side], positions=pos2, global_rot=grot2, hinge=hinges[side])
    out.contacts = None if clip.contacts is None else clip.contacts.copy()
    return out, {"scale": scale, "step_length": length, "centres": cent, "new_centres": new,
                 "pelvis_raise": raise_}


def _stance_spans(pts: dict, stances: dict, direction: int, margin: float) -> list[tuple[int, str, float, float]]:
    """(start frame, side, lo, hi): the X range of a stance's foot that must lie on one tread."""
    out = []
    for a, b, s in _sorted_stances(stances):
        p = pts[s][a:b, :, 0]  # (n, 4) x of heel_back, heel, ball, tip
        if direction == 1:  # the heel may overhang the lower edge, the toes must not enter the next riser
            lo, hi = p[:, 1].min() - margin, max(p[:, 2].max() + margin, p[:, 3].max() + 0.005)
        else:  # the toes may overhang the nosing, the heel must not enter the riser behind
            lo, hi = min(p[:, 1].min() - margin, p[:, 0].min() - 0.005), p[:, 2].max() + margin
        out.append((a, s, float(lo), float(hi)))
    return out


def _fit_shift(lo: float, hi: float, edges: np.ndarray) -> float:
    """Smallest |s| with no edge strictly inside (lo + s, hi + s); inf if none."""
    inside = lambda s: np.any((edges > lo + s) & (edges < hi + s))  # noqa: E731
    if not inside(0.0):
        return 0.0
    cands = sorted([e - hi - 1e-4 for e in edges] + [e - lo + 1e-4 for e in edges], key=abs)
    for s in cands:
        if not inside(s):
            return float(s)
    return float("inf")


def plan_flight(clip: MotionClip, tread: float, direction: int = 1, n_steps: int | None = None, margin: float = 0.02,
                max_shift: float = 0.08, landing_stances: int = 1, positions=None, global_rot=None,
                stances: dict | None = None, grid: float = 0.005) -> dict:
    """Where a flight of treads ``tread`` should start so the walk's footfalls land on treads.

    The first stance stays on the start level (floor going up, top landing going down) and the
    last ``landing_stances`` stances on the end level; ``n_steps=None`` takes as many risers as
    fit between them. Over the edge phase (one tread, ``grid`` steps), the choice minimises the
    largest X shift any stance needs to clear the edges with ``margin`` to spare (then the sum).
    Returns start_x, n_steps, shifts (per stance in time order), max_shift_needed, feasible.
    """
    if positions is None or global_rot is None:
        positions, global_rot = forward_kinematics(clip.root_pos, clip.local_rot)
    stances = detect_stances(clip, positions) if stances is None else stances
    spans = _stance_spans(foot_points(positions, global_rot), stances, direction, margin)
    if len(spans) < 2:
        raise ValueError("the walk needs at least two stances to place stairs under it")
    first_hi = spans[0][3]
    k_end = min(max(int(landing_stances), 1), len(spans) - 1)
    end_lo = min(lo for _, _, lo, _ in spans[-k_end:])
    best = None
    for start in first_hi + np.arange(0.0, tread + 1e-9, grid):
        n = n_steps if n_steps is not None else int(np.floor((end_lo - start) / tread)) + 1
        n = min(int(n), MAX_BOXES)
        if n < 1:
            continue
        edges = stair_edges(start, n, tread)
        shifts = [_fit_shift(lo, hi, edges) for _, _, lo, hi in spans]
        worst = max(abs(s) for s in shifts)
        key = (worst, sum(abs(s) for s in shifts), -n)
        if best is None or key < best[0]:
            best = (key, float(start), n, shifts)
    if best is None:
        raise ValueError("no room for a flight between the first and the last stance")
    (worst, _, _), start, n, shifts = best
    return {"start_x": start, "n_steps": n, "shifts": [float(s) for s in shifts], "max_shift_needed": float(worst),
            "feasible": bool(worst <= max_shift), "tread": float(tread), "direction": int(direction)}


# --------------------------------------------------------------------------- warp


def _smoothstep(w):
    w = np.clip(w, 0.0, 1.0)
    return w * w * (3.0 - 2.0 * w)


def stair_text(direction: int, rng=None) -> str:
    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(0 if rng is None else rng)
    options = STAIR_TEXTS[1 if direction >= 0 else -1]
    return options[int(g.integers(len(options)))]


def _resolve_stance(hfun, pts: np.ndarray, soles: np.ndarray, margin: float, max_shift: float, step: float):
    """(shift, tread height, resolved) of one stance: pts (n, 4, 3) rigid foot points, soles (n, 2, 3)."""
    contact = np.concatenate([pts[:, 1:3, :2], soles[..., :2]], axis=1).reshape(-1, 2)
    contact = np.concatenate([contact + [margin, 0.0], contact, contact - [margin, 0.0]])
    free = pts[:, [0, 3], :2].reshape(-1, 2)
    k = int(np.floor(max_shift / step + 1e-9))
    cands = sorted((step * np.arange(-k, k + 1)).tolist(), key=lambda s: (abs(s), s))
    best = None
    for s in cands:
        hc = hfun(contact + [s, 0.0])
        hn = hfun(free + [s, 0.0])
        top = float(hc.max())
        bad = float(np.ptp(hc)) + max(float(hn.max()) - top, 0.0)
        if bad < 1e-3:
            return s, top, True
        if best is None or bad < best[0] - 1e-9:
            best = (bad, s, top)
    return best[1], best[2], False


def warp_onto_stairs(clip: MotionClip, terrain, *, floor: float = 0.0, clearance: float = 0.03, margin: float = 0.02,
                     max_shift: float = 0.08, shift_step: float = 0.005, pelvis_sigma: float = 2.0,
                     clear_ramp: float = 0.05, pelvis_window: tuple[float, float] = (0.05, 0.7),
                     pelvis_reach_radius: int = 4, reach_margin: float = 0.004, stances: dict | None = None,
                     direction: int | None = None, rng=None, labels: bool = True) -> tuple[MotionClip, dict]:
    """The walk ``clip`` (along +X, floor at z = ``floor``) warped onto ``terrain`` (boxes or h(xy)).

    See the module doc for the steps. ``stances``: per-foot stance runs of the original (else
    ``detect_stances``). ``direction`` (+1 up, -1 down) only picks the text; None infers it from
    the support heights. Returns (warped clip, info): info holds the per-stance shifts, heights
    and offsets, ``unresolved`` (stances no shift within ``max_shift`` put on a single tread),
    the pelvis offset curve, IK clamp counts and the largest ankle target miss.
    """
    hfun = _height_fn(terrain, floor)
    t_len = clip.num_frames
    pos, grot = forward_kinematics(clip.root_pos, clip.local_rot)
    pts = foot_points(pos, grot)
    soles = sole_points(pos)
    stances = detect_stances(clip, pos) if stances is None else stances
    ground0 = float(np.percentile(soles[..., 2].min(axis=1), 5.0))
    frames = np.arange(t_len, dtype=np.float64)

    dz, dx, held, end_val, env_max = {}, {}, {}, {}, {}
    stance_info = {}
    for side in SIDES:
        cols = list(_SOLE_COLS[side])
        runs = sorted(stances.get(side, []))
        p_all = np.concatenate([pts[side], soles[:, cols]], axis=1)  # (T, 6, 3): 4 rigid + heel, toe soles
        rows = []
        for a, b in runs:
            s, h, ok = _resolve_stance(hfun, pts[side][a:b], soles[a:b][:, cols], margin, max_shift, shift_step)
            low = soles[a:b][:, cols, 2].min(axis=1)  # the lower of heel and toe, per frame
            base = float(np.mean(np.percentile(low, [10.0, 90.0])))  # mid-range: least worst-case error
            rows.append({"start": a, "end": b, "shift": float(s), "height": float(h), "offset": float(h - base),
                         "resolved": bool(ok)})
        stance_info[side] = rows
        z = np.zeros(t_len)
        x = np.zeros(t_len)
        hold = np.zeros(t_len)  # the offset of the stance a foot is on, or last left (its support)
        level = np.full(t_len, -np.inf)  # the lower of the treads a swing leaves and lands on
        z_end = None
        in_stance = np.zeros(t_len, bool)

        def under(t, s):  # start / end level under a foot caught in the air at a clip end
            return float(hfun(p_all[t, :4, :2] + [s, 0.0]).max()) - ground0

        if not rows:
            z[:] = hfun(p_all[:, :4, :2]).max(axis=1) - ground0
            hold[:] = z
        else:
            for r in rows:
                z[r["start"]:r["end"]] = r["offset"]
                x[r["start"]:r["end"]] = r["shift"]
                hold[r["start"]:r["end"]] = r["offset"]
                in_stance[r["start"]:r["end"]] = True
            # swings: (first frame, end frame, state before, state after, frame of the state before/after)
            gaps = []
            if rows[0]["start"] > 0:
                r1, s0 = rows[0], rows[0]["shift"]
                gaps.append((0, r1["start"], (under(0, s0), s0), (r1["offset"], s0), 0, r1["start"],
                             min(under(0, s0) + ground0, r1["height"])))
            for r0, r1 in zip(rows[:-1], rows[1:]):
                gaps.append((r0["end"], r1["start"], (r0["offset"], r0["shift"]), (r1["offset"], r1["shift"]),
                             r0["end"] - 1, r1["start"], min(r0["height"], r1["height"])))
            if rows[-1]["end"] < t_len:
                r0, s1 = rows[-1], rows[-1]["shift"]
                gaps.append((r0["end"], t_len, (r0["offset"], s1), (under(t_len - 1, s1), s1), r0["end"] - 1,
                             t_len - 1, min(r0["height"], under(t_len - 1, s1) + ground0)))
            ball_x = pts[side][:, 2, 0]
            for a, b, (z0, x0), (z1, x1), f0, f1, low in gaps:
                level[a:b] = low
                tt = frames[a:b]
                span_x = ball_x[f1] - ball_x[f0]
                wt = _smoothstep((tt - f0) / max(f1 - f0, 1))
                u = np.clip((ball_x[a:b] - ball_x[f0]) / span_x, 0.0, 1.0) if abs(span_x) > 0.05 else None
                if u is None:
                    wx = wt
                elif z1 > z0 + 1e-3:  # going up: rise early, with the stairs ahead
                    wx = 0.5 * (_smoothstep(u) + 1.0 - (1.0 - u) ** 2)
                elif z1 < z0 - 1e-3:  # going down: keep height until past the nosing
                    wx = 0.5 * (_smoothstep(u) + u ** 2)
                else:
                    wx = _smoothstep(u)
                z[a:b] = z0 + (z1 - z0) * wx
                x[a:b] = x0 + (x1 - x0) * wx
                hold[a:b] = z0
                if b == t_len:
                    z_end = z1
        # clearance over the swings: raise the foot where a point would come within ``clearance`` of
        # a surface higher than the lower of the two treads it goes between (so not on flat ground)
        env = np.zeros(t_len)
        low = soles[:, cols, 2].min(axis=1) < ground0 + 0.03  # a swing cut by a clip end at a foot near the floor
        for a, b in mask_runs(~in_stance):
            tt = frames[a:b]
            p = p_all[a:b] + np.stack([x[a:b], np.zeros(b - a), z[a:b]], axis=-1)[:, None, :]
            hp = hfun(p[..., :2])
            # the clearance grows as each foot point leaves where it was at lift-off (a toe still
            # pivoting on its tread is not lifted) and shrinks as it nears where it lands
            ramp = np.ones(p.shape[:2])
            px = p[..., 0]
            if a > 0:
                ramp = np.minimum(ramp, np.abs(px - (p_all[a - 1, :, 0] + x[a - 1])) / clear_ramp)
            else:
                ramp = np.minimum(ramp, np.abs(px - px[0]) / clear_ramp)
            if b < t_len:
                ramp = np.minimum(ramp, np.abs((p_all[b, :, 0] + x[b]) - px) / clear_ramp)
            bump = clearance * np.clip(ramp, 0, 1) * (hp > level[a:b, None] + 1e-3)
            need = np.maximum((hp - p[..., 2] + bump).max(axis=1), 0.0)
            if need.max() <= 0:
                continue
            smooth = gaussian_filter1d(maximum_filter1d(need, size=5, mode="nearest"), 1.5, mode="nearest")
            taper = np.ones(b - a)
            if a > 0 or low[0]:
                taper = np.minimum(taper, _smoothstep((tt - a + 1) / 4.0))
            if b < t_len or low[-1]:
                taper = np.minimum(taper, _smoothstep((b - tt) / 4.0))
            env[a:b] = np.maximum(smooth * taper, need)
        dz[side], dx[side], held[side], env_max[side] = z + env, x, hold, float(env.max())
        end_val[side] = float(hold[-1] if z_end is None else z_end)

    # ---- pelvis: a smooth curve through the support heights, kept within both legs' reach
    targets = {s: pos[:, LEG_JOINTS[s][2]] + np.stack([dx[s], np.zeros(t_len), dz[s]], axis=-1) for s in SIDES}
    knots = {0: min(held[s][0] for s in SIDES)}
    for a, _, side in _sorted_stances({s: [(r["start"], r["end"]) for r in stance_info[s]] for s in SIDES}):
        if a > 0:
            other = SIDES[1 - SIDES.index(side)]
            knots[a] = min(held[side][a], held[other][a])
    knots[t_len - 1] = min(end_val.values())
    kt = np.array(sorted(knots), dtype=np.float64)
    kv = np.array([knots[k] for k in sorted(knots)])
    desired = np.full(t_len, kv[0])
    for t0, t1, v0, v1 in zip(kt[:-1], kt[1:], kv[:-1], kv[1:]):
        # between footfalls (f: 0 -> 1) the body rises over a window early in the support (up: the
        # leading knee extends after contact and the leg is nearly straight well before the next
        # footfall) or sinks over the mirrored window late in it (down: the support knee bends
        # as the other foot reaches down to the next tread)
        f = (frames - t0) / max(t1 - t0, 1e-9)
        sel = (f >= 0) & (f <= 1)
        w0, w1 = pelvis_window if v1 >= v0 else (1.0 - pelvis_window[1], 1.0 - pelvis_window[0])
        desired[sel] = v0 + (v1 - v0) * _smoothstep((f[sel] - w0) / max(w1 - w0, 1e-6))
    desired = gaussian_filter1d(desired, pelvis_sigma, mode="nearest")
    hinges = {s: knee_hinge(pos, grot, s) for s in SIDES}  # the knee axes, measured on the walk
    ub = np.full(t_len, np.inf)
    for s in SIDES:
        reach = leg_reach(pos, grot, s, hinge=hinges[s]) - reach_margin
        v = targets[s] - pos[:, LEG_JOINTS[s][0]]
        horiz2 = v[:, 0] ** 2 + v[:, 1] ** 2
        ub = np.minimum(ub, v[:, 2] + np.sqrt(np.maximum(reach * reach - horiz2, 0.0)))
    deficit = np.maximum(desired - ub, 0.0)
    if deficit.max() > 0:  # lower the curve smoothly around where a leg could not reach
        wide = gaussian_filter1d(maximum_filter1d(deficit, size=2 * pelvis_reach_radius + 1, mode="nearest"),
                                 pelvis_sigma, mode="nearest")
        desired = desired - np.maximum(wide, deficit)
    dp = np.minimum(gaussian_filter1d(desired, 1.0, mode="nearest"), ub)

    out = clip.copy()
    out.root_pos[:, 2] += dp
    pos2, grot2 = forward_kinematics(out.root_pos, out.local_rot)
    res = {}
    for s in SIDES:
        out, res[s] = solve_leg_ik(out, s, targets[s], positions=pos2, global_rot=grot2, hinge=hinges[s])
    pos3 = out.global_positions()
    miss = max(float(np.abs(pos3[:, LEG_JOINTS[s][2]] - targets[s]).max()) for s in SIDES)

    out.contacts = foot_contacts(pos3[:, list(CONTACT_JOINTS)], out.fps, ground=hfun)
    first = [r[0]["offset"] for r in stance_info.values() if r]
    last = [r[-1]["offset"] for r in stance_info.values() if r]
    net = (np.mean(last) - np.mean(first)) if first else 0.0
    if direction is None:
        direction = 1 if net >= 0 else -1
    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(
        zlib.crc32((clip.name or "stairs").encode("utf-8")) if rng is None else rng)
    text = stair_text(direction, g)
    if labels:
        out.labels = np.full(t_len, STAIR_LABEL, dtype="<U16")
        out.texts = np.full(t_len, text)
    all_rows = [r for rows in stance_info.values() for r in rows]
    summary = {"direction": int(direction), "text": text, "net_height": float(net),
               "stances": int(len(all_rows)), "unresolved": int(sum(not r["resolved"] for r in all_rows)),
               "max_shift_used": float(max([abs(r["shift"]) for r in all_rows], default=0.0)),
               "pelvis_rise": float(dp[-1] - dp[0]), "max_clearance_added": float(max(env_max.values())),
               "ik_clamped_frames": {s: int(res[s].clamped.sum()) for s in SIDES}, "max_target_miss": miss}
    out.meta = dict(out.meta, stairs_warp=summary)
    out.name = f"{clip.name}_stairs_{'up' if direction >= 0 else 'down'}" if clip.name else out.name
    info = dict(summary, stance_rows=stance_info, pelvis_offset=dp, ankle_targets=targets, ground=ground0)
    return out, info


def random_stair_warp(clip: MotionClip, rng=None, direction: int = 1, treads_per_step: int | None = None,
                      landing_stances: int = 2, shorten: bool = True, gate: bool = True, max_knee: float = 150.0,
                      max_contact_cm: float = 2.0, max_penetration_cm: float = 2.0, max_stretch: float = 1.3,
                      **opts) -> tuple[MotionClip, list[Box], dict]:
    """A random flight under a walk (along +X, floor at 0) and the walk warped onto it.

    rise ~ U(0.12, 0.18) m; tread from the usual stair rule 2 rise + tread ~ 0.63 m:
    0.63 - 2 rise + U(-2, 2) cm, clipped to [0.26, 0.34] m; width ~ U(1.0, 1.6) m. With
    ``shorten`` (default) the walk's steps are first shortened (``shorten_steps``) so that each
    footfall advances exactly ``treads_per_step`` (default 1) treads, as people climb stairs;
    ``shorten=False`` keeps the walk's steps, the tread then being its step length L / k
    (k = ``treads_per_step``, default 2 when L >= 0.5 m, else 1) + U(-1, 1) cm, clipped to
    [0.26, 0.34] m or wider when L / k is (taking long walking steps two treads at a time
    needs deep knee bends). ``plan_flight`` places the flight: the first stance on the start
    level (floor going up, top landing going down), the last ``landing_stances`` stances
    (default 2: both feet) on the end level, as many risers as fit between (at most
    ``MAX_BOXES``); the landing reaches 0.6 m past the walk. Up to four tread draws are tried
    until every stance fits a tread within ``max_shift``. ``direction``: +1 up, -1 down.
    ``opts`` go to ``warp_onto_stairs``.
    With ``gate`` the result is checked (``stair_contact_check``) and rejected when a knee
    flexes past ``max_knee`` degrees or hyper-extends, a contact is off its step by more than
    ``max_contact_cm``, or a swing foot sinks into a step by more than ``max_penetration_cm``.
    Returns (warped clip, boxes, info); info also has rise, tread, n_steps, start_x,
    treads_per_step, step_length (the walk's), step_scale (the shortening, 1 without), and with
    ``gate`` knee_max_deg, knee_min_deg, contact_max_cm, penetration_cm.
    Raises ValueError (a message saying why) when the walk has too few footfalls, they do not
    advance steadily, its steps are so short that one tread needs them stretched by more than
    ``max_stretch``, no flight fits under it, or the gate rejects the result.
    """
    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    direction = 1 if direction >= 0 else -1
    pos0, grot0 = forward_kinematics(clip.root_pos, clip.local_rot)
    stances = opts.pop("stances", None) or detect_stances(clip, pos0)
    length = step_length(clip, stances, pos0)
    rise = float(g.uniform(0.12, 0.18))
    if shorten:
        k = int(treads_per_step) if treads_per_step else 1
    else:
        k = int(treads_per_step) if treads_per_step else (2 if length >= 0.5 else 1)
    plan = best = None
    for _ in range(4):  # a few tread draws, until the footfalls fit the treads within max_shift
        if shorten:
            tread = float(np.clip(0.63 - 2.0 * rise + g.uniform(-0.02, 0.02), 0.26, 0.34))
            if k * tread > max_stretch * length:
                raise ValueError(f"the walk's steps ({length:.2f} m) are too short for {k} tread(s) of "
                                 f"{tread:.2f} m per footfall (stretch {k * tread / length:.2f} > {max_stretch})")
            walk, _ = shorten_steps(clip, k * tread, stances, pos0, grot0)
            pos, grot = forward_kinematics(walk.root_pos, walk.local_rot)
        else:
            base = length / k
            tread = float(np.clip(base + g.uniform(-0.01, 0.01), 0.26, max(0.34, base + 0.01)))
            walk, pos, grot = clip, pos0, grot0
        cand = plan_flight(walk, tread, direction, positions=pos, global_rot=grot, stances=stances,
                           max_shift=opts.get("max_shift", 0.08), landing_stances=landing_stances)
        if plan is None or cand["max_shift_needed"] < plan["max_shift_needed"]:
            plan, best = cand, (walk, pos)
        if plan["feasible"]:
            break
    walk, pos = best
    tread = plan["tread"]
    n = plan["n_steps"]
    start = plan["start_x"]
    width = float(g.uniform(1.0, 1.6))
    y = float(np.mean(walk.root_pos[:, 1]))
    xs = pos[..., 0]
    if direction == 1:
        landing = max(tread, float(xs.max()) + 0.6 - (start + (n - 1) * tread))
    else:
        landing = max(tread, start - float(xs.min()) + 0.6)
    boxes = make_stairs(start, n, rise, tread, width, direction, y, landing, opts.get("floor", 0.0))
    warped, info = warp_onto_stairs(walk, boxes, stances=stances, direction=direction, rng=g, **opts)
    params = {"rise": rise, "tread": tread, "n_steps": int(n), "start_x": start, "treads_per_step": k,
              "step_length": length, "step_scale": float(k * tread / length) if shorten else 1.0, "width": width,
              "landing": landing, "plan_max_shift": plan["max_shift_needed"]}
    if gate:
        chk = stair_contact_check(warped, boxes, floor=opts.get("floor", 0.0))
        params.update(knee_max_deg=chk["knee_max_deg"], knee_min_deg=chk["knee_min_deg"],
                      contact_max_cm=chk["max_abs_cm"], penetration_cm=chk["penetration_cm"])
        why = []
        if chk["knee_max_deg"] > max_knee:
            why.append(f"a knee flexes to {chk['knee_max_deg']:.0f} deg (> {max_knee:.0f})")
        if chk["knee_min_deg"] < 0.0:
            why.append(f"a knee hyper-extends ({chk['knee_min_deg']:.0f} deg)")
        if chk["max_abs_cm"] > max_contact_cm:
            why.append(f"a contact is {chk['max_abs_cm']:.1f} cm off its step (> {max_contact_cm:g})")
        if chk["penetration_cm"] > max_penetration_cm:
            why.append(f"a swing foot sinks {chk['penetration_cm']:.1f} cm into a step (> {max_penetration_cm:g})")
        if why:
            raise ValueError(f"no plausible stair warp ({'up' if direction > 0 else 'down'}, rise {rise:.2f} m, "
                             f"tread {tread:.2f} m, step {length:.2f} m): " + "; ".join(why))
    info.update(params)
    warped.meta["stairs_warp"].update(params)
    return warped, boxes, info


# --------------------------------------------------------------------------- check


def stair_contact_check(clip: MotionClip, terrain, tol: float = 0.02, speed: float = 0.25,
                        floor: float = 0.0, transition: int = 2) -> dict:
    """How well a (warped) clip stands on stairs: contact distances, penetration, knees.

    Contact frames: a foot's heel or toe sole point (``fitting.sole_points``) is near-still
    (``fit_contacts``, ``speed`` m/s). In those frames the foot's signed distance is the lower
    of its heel and toe sole heights minus the surface under each (> 0 floats, < 0 sinks).
    Also: the deepest any foot point (``foot_points``: back of heel, heel, ball, toe tip) goes
    below the surface in the foot's swing frames more than ``transition`` frames from a contact
    frame (``penetration_cm``: stepping into an edge), and in the others
    (``stance_penetration_cm``: mostly the toe tip of a stiff-toed source foot at push-off, or
    the back of the heel at heel strike, which the warp keeps as they are), the signed knee
    flexion (``ik.knee_flexion``; < 0 = hyper-extended)
    and the largest hip-ankle distance over the straight-leg length. Distances in cm.
    """
    hfun = _height_fn(terrain, floor)
    pos, grot = forward_kinematics(clip.root_pos, clip.local_rot)
    soles = sole_points(pos)
    still = fit_contacts(soles, clip.fps, speed) > 0.5
    d = soles[..., 2] - hfun(soles[..., :2])
    dist = []
    frames = {}
    pts = foot_points(pos, grot)
    pen_swing, pen_stance = 0.0, 0.0
    for side in SIDES:
        cols = list(_SOLE_COLS[side])
        m = still[:, cols].any(axis=1)
        frames[side] = int(m.sum())
        dist.append(d[m][:, cols].min(axis=1))
        below = (hfun(pts[side][..., :2]) - pts[side][..., 2]).max(axis=1)  # (T,) deepest foot point
        near = maximum_filter1d(m.astype(np.int8), size=2 * transition + 1, mode="nearest") > 0
        if (~near).any():
            pen_swing = max(pen_swing, float(below[~near].max()))
        if near.any():
            pen_stance = max(pen_stance, float(below[near].max()))
    dist = np.concatenate(dist) if dist else np.zeros(0)
    flex = {s: knee_flexion(pos, grot, s) for s in SIDES}
    ext = []
    for s in SIDES:
        jh, jk, ja = LEG_JOINTS[s]
        full = np.linalg.norm(pos[:, jk] - pos[:, jh], axis=-1) + np.linalg.norm(pos[:, ja] - pos[:, jk], axis=-1)
        ext.append(np.linalg.norm(pos[:, ja] - pos[:, jh], axis=-1) / full)
    ext = np.concatenate(ext)
    out = {
        "contact_frames": frames,
        "sink_cm": float(max(0.0, -dist.min()) * 100) if dist.size else 0.0,
        "float_cm": float(max(0.0, dist.max()) * 100) if dist.size else 0.0,
        "max_abs_cm": float(np.abs(dist).max() * 100) if dist.size else 0.0,
        "within_tol": float(np.mean(np.abs(dist) <= tol)) if dist.size else 1.0,
        "penetration_cm": float(max(pen_swing, 0.0) * 100),
        "stance_penetration_cm": float(max(pen_stance, 0.0) * 100),
        "knee_min_deg": float(min(f.min() for f in flex.values())),
        "knee_max_deg": float(max(f.max() for f in flex.values())),
        "extension_max": float(ext.max()),
        "distances": dist,
        "knee_flexion": flex,
    }
    out["ok"] = bool(out["max_abs_cm"] <= tol * 100 and out["knee_min_deg"] >= 0.0 and out["extension_max"] < 1.0)
    return out
