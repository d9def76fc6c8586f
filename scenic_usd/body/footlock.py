"""Contact-aware clean-up of generated motion: stable contact labels, then feet pinned by IK.

A diffusion model's feet slide while they should stand (foot skate), and its per-frame contact
channel flickers. Motion-matching systems and DART clean both after generation, in two steps,
and so does this module (plain batched numpy, no torch; a few ms per 100 frames):

1. ``clean_contacts``: labels from the model's contact channel (T, 4) (left heel, right heel,
   left toe, right toe = ``body.skeleton.FOOT_JOINTS``).

   * **evidence** (when the feet's positions are given): a point more than ``max_height``
     above its standing height over the ground, or moving faster than ``max_speed``, cannot
     bear weight; its label is forced off first. The bounds are loose on purpose (10 cm,
     1.8 m/s): a skating foot *is* in contact, and holding it is the point of step 2.
   * **hysteresis**: a label turns on at ``p >= on`` (0.6) and off at ``p <= off`` (0.4), and
     keeps its state in between, so a probability hovering at 0.5 does not toggle every frame.
     0/1 labels pass unchanged.
   * **no short runs**: every run (of contact or of no contact) shorter than ``min_run`` (3)
     frames is flipped, i.e. merged with its neighbours, shortest first (of equally short
     runs, the least confident first), until none is left. Flipping a run only lengthens its
     neighbours, so this ends with every run >= ``min_run`` -- the clip's first and last runs
     included (a contact cut by the clip's start is a contact all the same, and a 1-2 frame
     pin or release at the edge pops as much as one in the middle). The one exception: a clip
     shorter than ``min_run`` ends as a single run.
   * **slides cut** (with the feet's positions): one pin cannot hold a foot that the clip
     slides 40 cm along the ground (the shipped model's feet glide like that under labels
     that say contact): the leg would over-stretch, and the blend would snap it back at the
     release. As motion-matching foot locks do (an "unlock distance"), a contact run is cut
     into pieces within which the foot's middle stays within ``max_slide`` (10 cm) of where
     the piece began, with the foot released for ``min_run`` frames between pieces: a short
     shuffle step instead of a glide. Mocap walks are never cut (measured: PFNN
     LocomotionFlat04, also with 3 cm of added root sway).

2. ``pin_feet``: per leg, a *contact run* is a run of frames where the heel or the toe is in
   contact. Inside it the foot is held still, in phases:

   * **heel down** (toe either way): the ankle is held on one point A.
   * **toe only** (heel lifted: push-off, or toe-walking): the toe joint is held on one point
     P, and the ankle goes where the foot's rotation puts it, A(t) = P - F'(t) o (F' the
     foot's world rotation, o the toe's offset in the foot's frame): the heel rises by rolling
     about the ball of the foot rather than being held down.
   * **flat** (both down): A and P both hold, so the foot itself is turned by the smallest
     rotation G(t) that points it from A at P (its roll about that line stays the clip's).
     Mocap feet turn 2-3 mm a frame at the toe while flat (up to 2 cm: PFNN walk), so keeping
     the clip's foot orientation would leave the toe sliding by that. G fades out over
     ``blend_frames`` around the flat frames (into heel-only, toe-only and free frames); outside
     them the foot keeps its world orientation, as ``ik.solve_leg_ik`` does.

   Pins: a pin whose run starts with the other point not down comes from the clip, as the
   mean position of its joint over its run (``anchor="mean"``: half the drift of holding the
   first frame, so the leg stretches least; ``"first"``: the landing spot). A pin whose run
   starts while the other point is down (heel-strike then toe-down, or flat then heel-off)
   is put where the clip's foot orientation at that frame puts it, P = A + F(t0) o or
   A = P - F(t0) o: the held point does not move across the switch and G starts at the
   identity. Both landing at once, P is put one foot length from A. With
   ``height_fn(points (N, 3)) -> z (N,)`` (the ground below each point: points, not xy, so a
   scene with stairs or storeys answers for the level the foot is on), the pins taken from
   the clip also stand at their
   standing height over the ground (``heights``: ankle 7 cm, toe 1.45 cm above the sole, as
   ``motion.contacts``); without it the clip's own height is kept.

   **Blend**: a pin is an offset of the ankle target from the clip's ankle, d(t) = A(t) - a(t).
   Before and after each contact run it fades to zero over ``blend_frames`` frames with a
   smoothstep (zero slope at both ends: no pop, no kink); when two runs of a foot are closer
   than two blends, it is interpolated between them instead (a shuffle step stays near its
   pins rather than snapping back in between). The blend adds at most 1.5 |d| /
   (blend_frames + 1) per frame to the foot's own motion. Its vertical part never pushes a
   free foot down (and lifts the ankle as far as G would lower the toe): a pin below a
   hovering clip foot would otherwise drag the swing along the ground before touch-down and
   after lift-off (DART's skate metric on the PFNN walk, ground given, went up 0.24 -> 0.34 cm;
   with the rule it goes down, to 0.21). Such a foot drops onto its pin at the first contact
   frame and leaves it at once after the last, the way it is moving anyway.

   **IK**: ``ik.two_bone_ik`` moves each ankle onto clip ankle + d, on the frames where d or G
   is not zero, with the knee hinge measured on the clip (``ik.knee_hinge``), both legs in one
   batched call. The hip and knee local rotations change, the ankle's is recomputed so the
   foot's world orientation is G F, and nothing else moves (root, pelvis, toes' local
   rotations, the other leg). A pin out of reach (the root went too far from it) is clamped
   by the IK: the ankle lands on the hip -> pin ray at ``max_extension`` (0.999) of the leg's
   reach, so the foot slides less rather than not at all, and nothing turns NaN.

3. ``cleanup_motion``: both, sharing one forward-kinematics pass; the generation pipeline's
   entry point. It returns the cleaned labels too: they are what gets written as
   ``scenic:motion:footContacts``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.skeleton import FOOT_JOINTS
from scenic_usd.body.ik import LEG_JOINTS, _hinge_world, _resolve_hinge, axis_angle_matrix, two_bone_ik

__all__ = ["FOOT_HEIGHTS", "clean_contacts", "pin_feet", "cleanup_motion"]

# joint over the sole, standing: heel L/R, toe L/R -- motion.contacts.SMPL_FOOT_HEIGHTS, re-typed
# because body/ sits below motion/ (a test keeps the two equal)
FOOT_HEIGHTS = (0.070, 0.070, 0.0145, 0.0145)
_SIDES = ("left", "right")
_TOE = {"left": 10, "right": 11}  # the toe (SMPL "foot") joint of each side
_COLUMNS = {"left": (0, 2), "right": (1, 3)}  # heel, toe columns of the contact array
HeightFn = Callable[[np.ndarray], np.ndarray]
MAX_EXTENSION = 0.999  # a pin is reached with the leg at most this straight (``ik.two_bone_ik``)


# --------------------------------------------------------------------------- helpers


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _runs(flags: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run-length encoding of a (T,) array: (starts, lengths, values)."""
    t = len(flags)
    if t == 0:
        return np.zeros(0, int), np.zeros(0, int), flags[:0]
    starts = np.concatenate([[0], np.flatnonzero(flags[1:] != flags[:-1]) + 1])
    lengths = np.diff(np.concatenate([starts, [t]]))
    return starts, lengths, flags[starts]


def _check_motion(root_pos, local_rot, contacts):
    root_pos = np.asarray(root_pos)
    local_rot = np.asarray(local_rot)
    contacts = np.asarray(contacts, dtype=np.float64)
    t = root_pos.shape[0] if root_pos.ndim == 2 else -1
    if root_pos.shape != (t, 3) or local_rot.shape != (t, 22, 3, 3) or contacts.shape != (t, 4):
        raise ValueError(f"need root_pos (T, 3), local_rot (T, 22, 3, 3) and contacts (T, 4); got {root_pos.shape}, "
                         f"{local_rot.shape}, {contacts.shape}")
    return root_pos, local_rot, contacts


# --------------------------------------------------------------------------- labels


def _hysteresis(p: np.ndarray, on: float, off: float) -> np.ndarray:
    """(T, K) probabilities -> (T, K) bool: on at p >= on, off at p <= off, else the previous state.

    Frame 0 has no previous state; it is decided at the midpoint. Vectorised: each frame takes
    the value of the last decisive frame at or before it (a running max of decisive indices).
    """
    decided = np.where(p >= on, 1, np.where(p <= off, 0, -1))
    decided[0] = np.where(decided[0] >= 0, decided[0], p[0] >= 0.5 * (on + off))
    idx = np.where(decided >= 0, np.arange(len(p))[:, None], 0)
    last = np.maximum.accumulate(idx, axis=0)
    return np.take_along_axis(decided, last, axis=0).astype(bool)


def _drop_short_runs(state: np.ndarray, confidence: np.ndarray, min_run: int) -> np.ndarray:
    """(T,) bool -> (T,) bool with every run >= min_run (see the module doc), one column.

    Shortest first, vectorised over runs: each pass flips every run shorter than ``min_run``
    that is a local minimum of (length + 0.5 mean confidence) -- strictly below its left
    neighbour, so no two are adjacent -- and merges the equal neighbours that makes. The
    leftmost global minimum always qualifies, so each pass removes at least one short run;
    a flickering column needs a few passes.
    """
    starts, lengths, values = _runs(state)
    if len(lengths) < 2 or lengths.min() >= min_run:  # the common case: nothing to drop
        return state.copy()
    conf = np.add.reduceat(confidence, starts) / lengths
    inf = np.full(1, np.inf)
    while len(lengths) > 1:
        key = lengths + 0.5 * conf  # conf in [0, 1]: never outweighs a frame of length
        # (np.concatenate, not np.r_: this runs for every segment's guidance, np.r_ costs 5 us)
        flip = (lengths < min_run) & (key < np.concatenate([inf, key[:-1]])) & (key <= np.concatenate([key[1:], inf]))
        if not flip.any():
            break
        values = values ^ flip
        first = np.concatenate([[0], np.flatnonzero(values[1:] != values[:-1]) + 1])
        merged = np.add.reduceat(lengths, first)
        conf = np.add.reduceat(conf * lengths, first) / merged
        values, lengths = values[first], merged
    return np.repeat(values, lengths)


def _foot_ground(feet, height_fn, heights) -> np.ndarray:
    """(T, 4) the ground below each foot point: ``height_fn``, or the clip's own estimate."""
    from scenic_usd.motion.contacts import estimate_ground

    if height_fn is None:
        return np.full(feet.shape[:2], estimate_ground(feet, np.asarray(heights, dtype=np.float64)))
    return np.asarray(height_fn(feet.reshape(-1, 3)), dtype=np.float64).reshape(feet.shape[:2])


def _evidence_veto(feet, ground, fps, heights, max_height, max_speed) -> np.ndarray:
    """(T, 4) bool: the foot point is too high above the ground or too fast to be in contact."""
    veto = feet[..., 2] - ground - np.asarray(heights, dtype=np.float64) > max_height
    if len(feet) > 1 and max_speed is not None:
        speed = np.linalg.norm(np.gradient(feet, axis=0), axis=-1) * (fps / 30.0)  # per frame at 30 fps
        veto |= speed > max_speed
    return veto


def _moving_average(p: np.ndarray, frames: int) -> np.ndarray:
    """(T, K) -> centred mean over ``frames`` (odd) frames; the edges average what they have."""
    if frames <= 1 or len(p) < 2:
        return p
    h = frames // 2
    c = np.cumsum(np.pad(p, ((1, 0), (0, 0))), axis=0)
    lo = np.clip(np.arange(len(p)) - h, 0, len(p))
    hi = np.clip(np.arange(len(p)) + h + 1, 0, len(p))
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def clean_contacts(contacts: np.ndarray, min_run: int = 3, on: float = 0.6, off: float = 0.4,
                   feet: np.ndarray | None = None, fps: float = 30.0, height_fn: HeightFn | None = None,
                   heights=FOOT_HEIGHTS, max_height: float = 0.10, max_speed: float | None = 0.06,
                   max_slide: float | None = 0.10, smooth_frames: int = 1) -> np.ndarray:
    """Stable 0/1 contact labels from a model's contact channel (method: module doc, step 1).

    contacts: (T, 4) probabilities or 0/1 (left heel, right heel, left toe, right toe).
    min_run: the shortest run of either state kept (frames). on / off: hysteresis thresholds.
    feet: optional (T, 4, 3) world positions of the ``FOOT_JOINTS`` (metres, Z up), for the
    evidence veto: a point more than ``max_height`` above ground + ``heights`` (the ground is
    ``height_fn(points (N, 3)) -> (N,)``, or the clip's own estimate, ``motion.contacts.estimate_ground``)
    or faster than ``max_speed`` metres per frame at 30 fps (``fps`` converts; None: no speed
    test) is not in contact, and a contact run in which the foot slides further than
    ``max_slide`` metres is cut into pieces that one pin each can hold (``_split_slides``; None:
    never cut). smooth_frames: the probabilities are first averaged over that many frames
    (centred; 1: as given).
    Returns (T, 4) float64 in {0, 1}; every run >= min_run frames when T >= min_run.
    """
    p = np.asarray(contacts, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 4:
        raise ValueError(f"contacts must be (T, 4), got {p.shape}")
    if not 0.0 <= off <= on <= 1.0:
        raise ValueError(f"need 0 <= off <= on <= 1, got on={on}, off={off}")
    if min_run < 1:
        raise ValueError(f"min_run must be >= 1, got {min_run}")
    if len(p) == 0:
        return np.zeros((0, 4))
    p = _moving_average(np.nan_to_num(p, nan=0.0), int(smooth_frames))
    if feet is not None:
        feet = np.asarray(feet, dtype=np.float64)
        if feet.shape != (len(p), 4, 3):
            raise ValueError(f"feet must be (T, 4, 3) = {(len(p), 4, 3)}, got {feet.shape}")
        p = np.where(_evidence_veto(feet, _foot_ground(feet, height_fn, heights), fps, heights, max_height, max_speed),
                     0.0, p)
    state = _hysteresis(p, on, off)
    confidence = np.abs(2.0 * np.clip(p, 0.0, 1.0) - 1.0)
    out = np.stack([_drop_short_runs(state[:, k], confidence[:, k], min_run) for k in range(4)], axis=1)
    if feet is not None and max_slide is not None:
        out = _split_slides(out, feet, max_slide, min_run)
        # the cuts may leave a heel or toe run shorter than min_run inside a piece: one more pass
        out = np.stack([_drop_short_runs(out[:, k], confidence[:, k], min_run) for k in range(4)], axis=1)
    return out.astype(np.float64)


def _split_slides(state: np.ndarray, feet: np.ndarray, max_slide: float, min_run: int) -> np.ndarray:
    """(T, 4) bool labels -> the same with every leg's contact runs cut where the clip's foot slides.

    Per leg, a contact run (heel or toe down) is walked greedily: a piece lasts while the foot's
    middle (halfway from ankle to toe) stays within ``max_slide`` (horizontally) of where it was
    at the piece's first frame; then the foot is released for ``min_run`` frames and a new piece
    starts. A piece that would be shorter than ``min_run`` is not a contact (the foot moves too
    fast): its first frame is released and the walk goes on. A leftover shorter than
    ``min_run`` stays with the last piece.
    """
    out = state.copy()
    for side in _SIDES:
        ch, ct = _COLUMNS[side]
        mid = 0.5 * (feet[:, ch, :2] + feet[:, ct, :2])
        starts, lengths, values = _runs(state[:, ch] | state[:, ct])
        if not len(starts):
            continue
        # each frame's distance from its run's first frame, the largest per run: the common case,
        # one pin holding the whole run, costs no loop
        slide = np.linalg.norm(mid - np.repeat(mid[starts], lengths, axis=0), axis=-1)
        sliding = values & (np.maximum.reduceat(slide, starts) > max_slide)
        for s0, n in zip(starts[sliding], lengths[sliding]):
            e = s0 + n
            keep = np.zeros(n, bool)
            s = s0
            while e - s >= min_run:
                far = np.flatnonzero(np.linalg.norm(mid[s:e] - mid[s], axis=-1) > max_slide)
                stop = s + int(far[0]) if len(far) else e
                if e - stop < min_run:
                    stop = e
                if stop - s >= min_run:
                    keep[s - s0:stop - s0] = True
                    s = stop + min_run
                else:
                    s += 1
            out[s0:e, ch] &= keep
            out[s0:e, ct] &= keep
    return out


# --------------------------------------------------------------------------- pins


def _pins(ankle, toe_arm, heel, toe, anchor, height_fn, heights):
    """One leg's pins (module doc, step 2): ankle pin A (T, 3) on heel frames, toe pin P (T, 3) on toe
    frames, NaN elsewhere; one value per run of each label.

    ankle, toe_arm: (T, 3) the clip's ankle and toe - ankle (= F(t) o); heel, toe: (T,) bool.
    heights: (heel, toe) standing heights, used with ``height_fn``.
    """
    t = len(ankle)
    pin_a, pin_p = np.full((t, 3), np.nan), np.full((t, 3), np.nan)
    pick = (lambda x: x.mean(axis=0)) if anchor == "mean" else (lambda x: x[0].copy())

    def runs_of(flags):
        s, n, v = _runs(flags)
        return [(int(a), int(a + m)) for a, m, on in zip(s, n, v) if on]

    h_runs, t_runs = runs_of(heel), runs_of(toe)
    # a run starting while the other point is down (or was, the frame before) chains from its pin
    chained_h = [s > 0 and toe[s - 1] for s, _ in h_runs]
    chained_t = [s > 0 and heel[s - 1] for s, _ in t_runs]
    # fresh pins come from the clip: mean (or first) of their own joint over the run
    fresh_a = {k: pick(ankle[s:e]) for k, ((s, e), c) in enumerate(zip(h_runs, chained_h)) if not c}
    fresh_p = {k: pick(ankle[s:e] + toe_arm[s:e]) for k, ((s, e), c) in enumerate(zip(t_runs, chained_t)) if not c}
    if height_fn is not None and (fresh_a or fresh_p):
        pins = [*fresh_a.values(), *fresh_p.values()]
        z = np.asarray(height_fn(np.array([v[:3] for v in pins])), dtype=np.float64).reshape(-1)
        for i, (v, g) in enumerate(zip(pins, z)):
            v[2] = g + heights[0 if i < len(fresh_a) else 1]
    for k, v in fresh_a.items():
        s, e = h_runs[k]
        pin_a[s:e] = v
    for k, v in fresh_p.items():
        s, e = t_runs[k]
        if heel[s]:  # landing flat (both fresh): the toe pin one foot length from the ankle pin
            d = v - pin_a[s]
            v = pin_a[s] + d * (np.linalg.norm(toe_arm[s]) / max(np.linalg.norm(d), 1e-9))
        pin_p[s:e] = v
    # chained pins, in time order (each needs the other point's pin, set earlier): the point that
    # lands is put where the clip's foot orientation at that frame puts it, so nothing jumps
    events = sorted([(s, e, "a") for (s, e), c in zip(h_runs, chained_h) if c]
                    + [(s, e, "p") for (s, e), c in zip(t_runs, chained_t) if c])
    for s, e, kind in events:
        other = pin_p if kind == "a" else pin_a
        base = other[s] if not np.isnan(other[s, 0]) else other[s - 1]
        if kind == "a":
            pin_a[s:e] = base - toe_arm[s]
        else:
            pin_p[s:e] = base + toe_arm[s]
    return pin_a, pin_p


def _rotvec_between(a, b):
    """(..., 3) rotation vectors of the shortest rotations turning directions a onto b."""
    c = np.cross(a, b)
    sin = np.linalg.norm(c, axis=-1, keepdims=True)
    ang = np.arctan2(sin, np.sum(a * b, axis=-1, keepdims=True))
    return np.where(sin > 1e-12, c / np.maximum(sin, 1e-12) * ang, 0.0)


def _blend_offsets(offset: np.ndarray, contact: np.ndarray, blend_frames: int) -> np.ndarray:
    """(T, 3) offsets given on contact frames -> offsets on every frame (module doc, "Blend").

    Vectorised over frames: each free frame finds the last contact frame before it and the
    first after it (running max / min of indices) and fades or interpolates their offsets.
    """
    t = len(offset)
    idx = np.arange(t)
    prev = np.maximum.accumulate(np.where(contact, idx, -1))
    nxt = np.minimum.accumulate(np.where(contact, idx, t)[::-1])[::-1]
    has_p, has_n = prev >= 0, nxt < t
    d_prev = np.where(has_p[:, None], offset[np.clip(prev, 0, t - 1)], 0.0)
    d_next = np.where(has_n[:, None], offset[np.clip(nxt, 0, t - 1)], 0.0)
    span = blend_frames + 1.0
    w_out = np.where(has_p, 1.0 - _smoothstep((idx - prev) / span), 0.0)
    w_in = np.where(has_n, 1.0 - _smoothstep((nxt - idx) / span), 0.0)
    fade = w_out[:, None] * d_prev + w_in[:, None] * d_next
    gap = nxt - prev
    short = has_p & has_n & (gap <= 2.0 * span)
    u = _smoothstep((idx - prev) / np.maximum(gap, 1))
    lerp = d_prev + u[:, None] * (d_next - d_prev)
    out = np.where(short[:, None], lerp, fade)
    return np.where(contact[:, None], offset, out)


def pin_feet(root_pos: np.ndarray, local_rot: np.ndarray, contacts: np.ndarray, height_fn: HeightFn | None = None,
             blend_frames: int = 4, anchor: str = "mean", heights=FOOT_HEIGHTS, hinge=None,
             max_extension: float = MAX_EXTENSION, _fk=None) -> tuple[np.ndarray, np.ndarray]:
    """Hold each foot still while it is in contact, by two-bone IK (method: module doc, step 2).

    root_pos (T, 3), local_rot (T, 22, 3, 3): an SMPL22 motion (metres, Z up). contacts:
    (T, 4) cleaned 0/1 labels (``clean_contacts``; > 0.5 counts as contact). height_fn:
    optional ground ``xy (N, 2) -> z (N,)``; pins taken from the clip then stand at ``heights``
    (heel, heel, toe, toe) above it. blend_frames: frames of fade before and after each contact
    run. anchor: "mean" or "first", which frames of a run a pin is taken from. hinge: the knee
    axis as for ``ik.solve_leg_ik`` (None: measured on the clip). max_extension: as
    ``ik.two_bone_ik``. _fk: internal, ``cleanup_motion``'s forward kinematics, shared.
    The labels are used as given: a run that the clip's foot slides far along is held at one
    pin all the same (``clean_contacts`` with ``feet`` cuts such runs).
    Returns (root_pos, local_rot): root_pos is the input itself (never changed); local_rot a
    new array of the input's dtype in which only the hip, knee and ankle rotations of a leg
    with contacts differ, and only on its contact and blend frames.
    """
    root_pos, local_rot, contacts = _check_motion(root_pos, local_rot, contacts)
    if anchor not in ("mean", "first"):
        raise ValueError(f"anchor must be 'mean' or 'first', got {anchor!r}")
    if blend_frames < 0:
        raise ValueError(f"blend_frames must be >= 0, got {blend_frames}")
    out = local_rot.copy()
    if len(root_pos) == 0:
        return root_pos, out
    if _fk is None:
        _fk = forward_kinematics(np.asarray(root_pos, np.float64), np.asarray(local_rot, np.float64))
    pos, grot = _fk
    con = contacts > 0.5
    legs = []  # per leg with contacts: its IK inputs on the frames that change
    for side in _SIDES:
        jh, jk, ja = LEG_JOINTS[side]
        ch, ct = _COLUMNS[side]
        heel, toe = con[:, ch], con[:, ct]
        contact = heel | toe
        if not contact.any():
            continue
        ankle = pos[:, ja]
        arm = pos[:, _TOE[side]] - ankle  # F(t) o: the toe seen from the ankle
        pin_a, pin_p = _pins(ankle, arm, heel, toe, anchor, height_fn, (heights[ch], heights[ct]))
        # flat foot: turn it (G) so the toe stays on its pin too, and fade G out around those frames
        flat = heel & toe
        g_vec = _rotvec_between(arm, np.where(flat[:, None], pin_p - pin_a, arm))
        g_vec = _blend_offsets(np.where(flat[:, None], g_vec, 0.0), flat, blend_frames)
        g_ang = np.linalg.norm(g_vec, axis=-1)
        g_rot = axis_angle_matrix(g_vec / np.maximum(g_ang, 1e-12)[:, None], g_ang)
        arm_g = (g_rot @ arm[..., None])[..., 0]
        # ankle targets: on its pin while the heel is down, where the toe pin puts it on the toe alone
        target = np.where(heel[:, None], pin_a, pin_p - arm_g)
        offset = _blend_offsets(np.where(contact[:, None], target - ankle, 0.0), contact, blend_frames)
        # a free foot is never pushed down (neither its ankle nor, turned by G, its toe): the blend
        # may lift it off the ground, never skim it along
        lowest = np.maximum(0.0, arm[:, 2] - arm_g[:, 2])
        offset[:, 2] = np.where(contact, offset[:, 2], np.maximum(offset[:, 2], lowest))
        f = np.flatnonzero(contact | np.any(offset != 0.0, axis=1) | (g_ang > 0.0))  # only these frames change
        hinge_w = _hinge_world(grot[f], side, _resolve_hinge(pos, grot, side, hinge))
        legs.append({"joints": (jh, jk, ja), "frames": f, "hip": pos[f, jh], "knee": pos[f, jk], "ankle": ankle[f],
                     "target": ankle[f] + offset[f], "hinge": hinge_w, "thigh_rot": grot[f, jh],
                     "shin_rot": grot[f, jk], "turn": g_rot[f]})
    if not legs:
        return root_pos, out
    cat = lambda key: np.concatenate([leg[key] for leg in legs])  # noqa: E731  (both legs, one IK call)
    res = two_bone_ik(cat("hip"), cat("knee"), cat("ankle"), cat("target"), hinge=cat("hinge"),
                      thigh_rot=cat("thigh_rot"), shin_rot=cat("shin_rot"), max_extension=max_extension)
    swap = lambda r: np.swapaxes(r, -1, -2)  # noqa: E731
    k = 0
    for leg in legs:
        (jh, jk, ja), f = leg["joints"], leg["frames"]
        thigh, shin = res.thigh_rot[k:k + len(f)], res.shin_rot[k:k + len(f)]
        k += len(f)
        out[f, jh] = swap(grot[f, 0]) @ thigh
        out[f, jk] = swap(thigh) @ shin
        out[f, ja] = swap(shin) @ leg["turn"] @ grot[f, ja]  # the foot's world orientation: G F
    return root_pos, out


def cleanup_motion(root_pos: np.ndarray, local_rot: np.ndarray, contacts_raw: np.ndarray,
                   height_fn: HeightFn | None = None, fps: float = 30.0, min_run: int = 3, on: float = 0.6,
                   off: float = 0.4, evidence: bool = True, blend_frames: int = 4, anchor: str = "mean",
                   heights=FOOT_HEIGHTS, snap_pins: bool = True, **label_opts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``clean_contacts`` then ``pin_feet`` on one forward-kinematics pass (module doc, step 3).

    root_pos (T, 3), local_rot (T, 22, 3, 3), contacts_raw (T, 4) as the model gives them
    (probabilities or 0/1). evidence: use the feet's positions in the labels: the height and
    speed veto and the slide cuts (``label_opts``: max_height, max_speed, max_slide, as
    ``clean_contacts``). snap_pins=False: ``height_fn`` serves the labels only and the pins keep
    the clip's heights (for motion whose feet something else has put on the ground). Returns (root_pos, local_rot, contacts_clean):
    the root untouched, the legs pinned, and the (T, 4) 0/1 labels the pins used.
    """
    root_pos, local_rot, contacts_raw = _check_motion(root_pos, local_rot, contacts_raw)
    fk = forward_kinematics(np.asarray(root_pos, np.float64), np.asarray(local_rot, np.float64))
    feet = fk[0][:, list(FOOT_JOINTS)] if evidence else None
    clean = clean_contacts(contacts_raw, min_run, on, off, feet=feet, fps=fps, height_fn=height_fn, heights=heights,
                           **label_opts)
    pinned = local_rot
    for _ in range(3):  # a release moves the run's pin (its mean), which may need one more
        _, pinned = pin_feet(root_pos, local_rot, clean, height_fn=height_fn if snap_pins else None,
                             blend_frames=blend_frames, anchor=anchor, heights=heights, _fk=fk)
        released = _release_out_of_reach(clean, root_pos, pinned, fk, min_run)
        if released is clean:
            break
        clean = released
    return root_pos, pinned, clean


def _release_out_of_reach(labels: np.ndarray, root_pos, pinned_rot, fk, min_run: int, slack: float = 1e-3) -> np.ndarray:
    """The labels with contact released where the pinned leg is stretched straight.

    A pin the leg cannot reach (the body has moved on: a push-off toe held while the pelvis
    travels forward) is clamped by the IK at full extension, and the foot then slides after it
    by up to the overshoot (2-8 cm a frame on the stairs sample). Motion-matching foot locks
    unlock there; here each contact run of a leg keeps its longest stretch of frames on which
    the pinned leg is short of ``MAX_EXTENSION`` (by ``slack`` metres), and is released
    entirely when that is shorter than ``min_run``; a released piece at the clip's edge is made
    ``min_run`` long, and heel or toe runs left shorter than ``min_run`` are released too, so
    the labels keep every run >= ``min_run``. Returns ``labels`` itself when nothing changes."""
    pos, _ = forward_kinematics(np.asarray(root_pos, np.float64), np.asarray(pinned_rot, np.float64))
    rest, _ = fk
    t = len(labels)
    out = labels > 0.5
    changed = False
    for side in _SIDES:
        jh, jk, ja = LEG_JOINTS[side]
        ch, ct = _COLUMNS[side]
        reach = np.linalg.norm(rest[:, jk] - rest[:, jh], axis=-1) + np.linalg.norm(rest[:, ja] - rest[:, jk], axis=-1)
        straight = np.linalg.norm(pos[:, ja] - pos[:, jh], axis=-1) >= MAX_EXTENSION * reach - slack
        starts, lengths, values = _runs(out[:, ch] | out[:, ct])
        for s0, n, v in zip(starts, lengths, values):
            if not v or not straight[s0:s0 + n].any():
                continue
            changed = True
            fs, fl, fv = _runs(~straight[s0:s0 + n])
            ok = fl * fv
            a = b = 0  # the kept stretch [a, b) within the run
            if ok.max(initial=0) >= min_run:
                i = int(np.argmax(ok))
                a, b = fs[i], fs[i] + fl[i]
                if s0 == 0 and 0 < a < min_run:  # a released piece at the clip's start: min_run long
                    a = min_run
                if s0 + n == t and 0 < n - b < min_run:
                    b = n - min_run
            keep = np.zeros(n, bool)
            if b - a >= min_run:
                keep[a:b] = True
            out[s0:s0 + n, ch] &= keep
            out[s0:s0 + n, ct] &= keep
    if not changed:
        return labels
    for k in range(4):  # a heel or toe run cut short by a release goes too
        starts, lengths, values = _runs(out[:, k])
        for s0, n, v in zip(starts, lengths, values):
            if v and n < min_run:
                out[s0:s0 + n, k] = False
    return out.astype(labels.dtype)
