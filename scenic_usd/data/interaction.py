"""SAMP sit / lie clips: import check, per-frame phases and the seat / sofa boxes the motion implies.

The counterpart of ``data.fitting`` for motion that uses objects other than the floor. Numeric
only (no USD). Data: the SAMP capture as AMASS-style ``.npz`` (``/work/shared/data/samp/``, its
README: 30 fps, SMPL-X pose layout (T, 165), ``trans``, Z up, metres). SAMP may not be
redistributed: nothing read from those files is ever written into the repository.

1. **Import** (``load_samp``): through ``smpl_params.load_amass`` (poses[:, :66]), so the pelvis
   is ``trans + SMPL_PELVIS_REST``, the j0 the conversion subtracted (data README, step 5).
   ``verify_samp_joints`` compares our forward kinematics with the stored world joints
   (``joints`` on the ``joints_frames``): the pelvis agrees to float precision; the other joints
   differ by the skeletons (SAMP's male SMPL-X rig vs our neutral SMPL: legs ~5 cm longer).
   **Floor**: the median over the standing / walking frames (authors' Idle / Walk, no Sit or
   Liedown weight) of the lowest of the four sole points (``fitting.sole_points``) in each frame;
   our shorter legs put it ~2-4 cm above the source's z = 0. The clip stays in its world frame
   but is moved down by that height so the floor is z = 0; ``meta["samp"]`` records
   ``floor_z`` (the height found, in the imported frame) and ``floor_shift`` (added to z).

2. **Phases** (``samp_segments``): per frame one of ``PHASES``, grouped as

   * sit group: ``sit_down`` (pelvis leaves standing height .. lands on the seat), ``seated``,
     ``stand_up`` (leaves the seat .. back at standing height);
   * lie group (``lie_down_*`` clips: the performer sits on the sofa, then lies): ``sit_down``,
     ``seated`` (often a few frames), ``lie_down`` (torso tips back .. settled lying),
     ``lying``, ``get_up`` (torso rises .. settled upright, seated), ``seated``, ``stand_up``;
   * outside groups: ``stand`` (authors' Idle) and walking: ``walk_up`` before a group,
     ``walk_away`` after one (``walk`` when there is neither).

   Classes (``PHASE_CLASS``): ``sit`` = sit_down + seated + stand_up, ``lie`` = lie_down + lying
   + get_up, else ``walk`` / ``stand``. With the authors' ``label_weights`` a group is a run of
   frames with Sit + Liedown weight > 0; its plateau (weight 1) gives the seated (Sit) or lying
   (Liedown) height. The weights ramp linearly over ~2-3 s around the transitions, wider than
   the motion, so the boundaries come from the motion inside a window around the ramp
   (pelvis height h, Gaussian-smoothed over 2 frames at 30 fps; vertical speed vz; torso
   inclination = pelvis->neck angle from vertical, and its rate):

   * sit down: ``mid`` = first frame below half way from the standing height before the group
     (median h over the second before it) to the seated height (median h over the first second
     of the plateau); it *starts* after the last frame before ``mid`` with vz >= -5 cm/s and
     *ends* at the first frame after ``mid`` with vz >= -5 cm/s within 3 cm (or 10 % of the
     drop) of the seated height;
   * stand up: mirrored (the last crossing of half way up; vz <= 5 cm/s; the standing height
     after the group);
   * lie down: the torso passes 45 deg on its way to the lying plateau; starts after the last
     frame before that with an inclination rate <= 15 deg/s, ends at the first frame with
     |rate| <= 15 deg/s within 10 deg of the lying inclination (median over the plateau);
     get up mirrored (ends upright: < 45 deg and |rate| <= 15 deg/s).

   Without weights (``samp_segments_from_motion``) groups and plateaus come from per-frame
   states instead (the data README's estimate): standing ``h > h_stand - 4 cm`` (h_stand = 95th
   percentile of h), static = horizontal speed < 0.15 m/s, |vz| < 0.1 m/s, inclination rate
   < 15 deg/s; seated = static, ``h < h_stand - 8 cm``, inclination <= 65 deg; lying = static,
   ``h < h_stand - 25 cm``, inclination > 65 deg. A group is a run of non-standing frames with
   >= 0.5 s seated or lying; then the same boundary search runs, so both paths give the same
   boundaries when their groups agree. Walking vs standing there: ``labels.stand_frames``.

   Texts: per phase run, one of several phrasings with the object from the clip name
   (``samp_object``): "a person sits down on the armchair", "a person lies on the sofa", ...,
   picked by an rng seeded with ``zlib.crc32(clip name)`` (as ``motion.labels`` does).

3. **Objects** (``fit_interaction_objects``), in the clip's world frame (floor z = 0 after
   ``load_samp``), one ``ObjectTrack`` per box, from the body proxy (``body.proxy``: rigid
   surface points per joint) on up to ``MAX_FIT_FRAMES`` evenly spaced frames:

   * ``seat`` per sit group, from its seated frames: yaw = the facing of the hips (left hip -
     right hip, crossed with up), averaged; top = median over frames of the lowest *buttock*
     point (``buttock_points``: the pelvis sphere and the thigh capsules' points within
     ``BUTTOCK_REACH`` = 12 cm of the hip joint along the thigh); footprint, in the seat frame
     (x forward from the mean pelvis): the 2-98 % extent of the pelvis and thigh points less
     than 3 cm above the top, reaching back at least to the back of the buttocks, plus 2 cm; its
     front edge is then pulled back to the 2nd percentile x of the non-buttock points (thighs
     sloping to the knees, shins, feet) more than ``DIP_TOL`` = 3 cm below the top that lie
     over the seat ahead of the pelvis (but it stays >= 5 cm ahead of the pelvis): a high
     stool's sloping thighs, feet in front of a chair. Bottom at the floor;
   * ``backrest`` when the torso leans back (pelvis->neck, against the facing) by more than
     ``BACK_LEAN_DEG`` = 15 deg on at least ``BACK_FRACTION`` = 30 % of the seated frames (never
     for the high and low stools): on those frames, front face at the 5th percentile of the
     per-frame rearmost torso / head / arm point, 10 cm deep, from the seat top to the 98th
     percentile height of the torso and head points, as wide as the seat;
   * ``lie`` per lie group, from its lying frames: yaw = the body's long axis (pelvis -> neck),
     top = median over frames of the 1st percentile z of the trunk points (pelvis, spine,
     collars, buttock); footprint = the 2-98 % extent of the body points without the arms that
     are at most 5 cm below the top, plus 3 cm, then edges with arms / legs hanging more than
     5 cm below the top pulled in (never past the trunk points touching the top). Bottom at the
     floor.

   Frame range: the group's frames (first sit_down .. last stand_up), extended back over the
   walk-up right before it (``extend="walk_up"``, the default: windows of the approach see
   the target); ``extend="none"`` keeps the group only, ``"clip"`` the whole clip.

4. **Report** (``seat_fit_report``, ``samp_report``): per seated frame the gap (lowest buttock
   point - seat top), per lying frame (1st percentile of the trunk points - lie top), in cm:
   mean, mean |gap| and the 95th percentile of |gap|; penetration = the deepest proxy point
   inside a box per frame (distance to its nearest face), for the pelvis / thighs / torso /
   head, the arms and the lower legs apart: mean / 95th percentile / share of frames over 2 cm.
   The lower legs are apart because a box down to the floor fills the space under a chair,
   where feet are often tucked.
"""

from __future__ import annotations

import math
import os
import re
import time
import zlib
from pathlib import Path

import numpy as np

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.proxy import default_proxy
from scenic_usd.body.skeleton import FOOT_JOINTS, SMPL22
from scenic_usd.data.fitting import sole_points
from scenic_usd.data.objects import Box, ObjectTrack
from scenic_usd.errors import InputError
from scenic_usd.motion._rot import wrap_angle, yaw_matrix
from scenic_usd.motion.clip import MotionClip
from scenic_usd.motion.labels import PHRASES, label_segments, stand_frames
from scenic_usd.motion.smpl_params import load_amass

__all__ = ["SAMP_OBJECTS", "PHASES", "PHASE_CLASS", "PHASE_TEXTS", "STOOLS", "BUTTOCK_REACH", "BACK_LEAN_DEG",
           "BACK_FRACTION", "samp_object", "read_samp_labels", "load_samp", "verify_samp_joints", "floor_height",
           "samp_segments", "samp_segments_from_motion", "phase_texts", "fit_interaction_objects", "seat_fit_report",
           "samp_report", "buttock_points", "box_depth"]

# (regex on the clip name, the object in words); lie_down_* clips lie on SAMP's large sofa.
SAMP_OBJECTS: tuple[tuple[str, str], ...] = (
    (r"^armchair", "armchair"),
    (r"^chair_mo", "chair"),
    (r"^highstool", "high stool"),
    (r"^reebokstep", "low stool"),
    (r"^sofa", "sofa"),
    (r"^table", "chair at the table"),
    (r"^lie_down", "sofa"),
)
STOOLS = frozenset({"high stool", "low stool"})  # no backrest

PHASES = ("stand", "walk", "walk_up", "walk_away", "run", "sit_down", "seated", "stand_up", "lie_down", "lying",
          "get_up")
PHASE_CLASS = {"stand": "stand", "walk": "walk", "walk_up": "walk", "walk_away": "walk", "run": "run",
               "sit_down": "sit", "seated": "sit", "stand_up": "sit",
               "lie_down": "lie", "lying": "lie", "get_up": "lie"}
_GROUP_PHASES = frozenset(k for k, v in PHASE_CLASS.items() if v in ("sit", "lie"))

PHASE_TEXTS: dict[str, tuple[str, ...]] = {
    "walk_up": ("a person walks up to the {o}", "someone walks over to the {o}", "a person approaches the {o}",
                "walking towards the {o}"),
    "walk_away": ("a person walks away from the {o}", "someone walks off, leaving the {o}",
                  "a person leaves the {o} and walks away", "walking away from the {o}"),
    "sit_down": ("a person sits down on the {o}", "someone takes a seat on the {o}",
                 "a person lowers themselves onto the {o}", "sitting down on the {o}"),
    "seated": ("a person sits on the {o}", "someone is sitting on the {o}", "a person stays seated on the {o}",
               "sitting on the {o}"),
    "stand_up": ("a person stands up from the {o}", "someone gets up from the {o}", "a person rises from the {o}",
                 "standing up from the {o}"),
    "lie_down": ("a person lies down on the {o}", "someone lies down on the {o}",
                 "a person stretches out on the {o}", "lying down on the {o}"),
    "lying": ("a person lies on the {o}", "someone is lying on the {o}", "a person rests lying on the {o}",
              "lying on the {o}"),
    "get_up": ("a person gets up from lying on the {o}", "someone sits up from lying on the {o}",
               "a person rises from lying on the {o}", "getting up from lying on the {o}"),
}

# Segmentation thresholds (see the module doc).
V_EPS = 0.05  # m/s, vertical pelvis speed that counts as "not moving down / up"
SEAT_TOL = 0.03  # m, "at the seated height" (or 10 % of the drop, if more)
MIN_DROP = 0.05  # m, less than this between standing and seated: no refinement (ramp bounds)
INCL_MID = 45.0  # deg, torso inclination half way between upright and lying
INCL_RATE = 15.0  # deg/s, torso "not turning"
LIE_TOL = 10.0  # deg, "at the lying inclination"
STAND_DROP, SEAT_DROP, LIE_DROP = 0.04, 0.08, 0.25  # m below h_stand (fallback states)
STATIC_V, STATIC_VZ, LIE_INCL = 0.15, 0.10, 65.0  # m/s, m/s, deg
MIN_STATE_S = 0.5  # s of seated / lying that make a group (fallback)

# Object fitting.
BUTTOCK_REACH = 0.12  # m along the thigh from the hip joint: the thigh points that count as buttock
SUPPORT_TOL = 0.03  # m above the seat top: points the seat carries (footprint)
DIP_TOL = 0.03  # m below the seat top: points that end the seat's front (proxy is rigid, flesh is not)
SEAT_MIN_FRONT = 0.05  # m ahead of the pelvis the seat reaches at least
SEAT_MARGIN, LIE_MARGIN = 0.02, 0.03  # m
LIE_SUPPORT_TOL = 0.05  # m below the lie top: points left out of the footprint (hanging legs)
BACK_LEAN_DEG = 15.0  # deg the torso leans back on the seated frames that count
BACK_FRACTION = 0.3  # share of seated frames leaning back that implies a backrest
BACK_DEPTH = 0.10  # m
MAX_FIT_FRAMES = 240  # seated / lying frames used per group (evenly spaced) for the boxes

_PELVIS, _L_HIP, _R_HIP, _SPINE, _L_KNEE, _R_KNEE, _NECK = 0, 1, 2, (3, 6, 9), 4, 5, 12
_ARMS = (16, 17, 18, 19, 20, 21)
_LIE_SUPPORT = (_PELVIS, *_SPINE, 13, 14)  # pelvis, spine, collars (+ the buttock points)
LIE_PCT = 1.0  # percentile of the trunk points' z per lying frame: the lie top
_TORSO = (3, 6, 9, 12, 13, 14, 15)  # spine, neck, collars, head
_BACK = _TORSO + _ARMS  # what may touch a backrest
_FOREARMS = (18, 19, 20, 21)


# --------------------------------------------------------------------------- names


def samp_object(name: str | os.PathLike) -> str:
    """The object a SAMP clip uses, in words, from its name ("armchair002" -> "armchair"); "seat" if unknown."""
    stem = Path(name).name
    stem = stem[:-4] if stem.lower().endswith(".npz") else stem
    for pattern, obj in SAMP_OBJECTS:
        if re.search(pattern, stem, flags=re.IGNORECASE):
            return obj
    return "seat"


# --------------------------------------------------------------------------- import


def _read_npz(where: str) -> dict:
    try:
        with np.load(where, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as e:
        raise InputError(where, f"not a readable npz ({type(e).__name__}: {e})") from None


def read_samp_labels(path: str | os.PathLike, data: dict | None = None
                     ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(label_names (5,) str, label_weights (T, 5) float) of a SAMP file, or (None, None) without them."""
    where = os.fspath(path)
    data = _read_npz(where) if data is None else data
    if "label_weights" not in data:
        return None, None
    w = np.asarray(data["label_weights"], dtype=np.float64)
    names = np.asarray(data.get("label_names", np.array(["Idle", "Walk", "Run", "Sit", "Liedown"])), dtype=str)
    t = len(np.asarray(data["poses"]))
    if w.ndim != 2 or w.shape != (t, len(names)):
        raise InputError(where, f"label_weights must be ({t}, {len(names)}) (frames x label_names), got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise InputError(where, "non-finite label_weights")
    return names, w


def floor_height(positions: np.ndarray, standing: np.ndarray | None = None) -> float:
    """Median over ``standing`` frames (default all) of the lowest sole point per frame (m)."""
    low = sole_points(positions)[..., 2].min(axis=1)
    if standing is not None and np.count_nonzero(standing) >= 10:
        low = low[np.asarray(standing, dtype=bool)]
    return float(np.median(low)) if len(low) else 0.0


def _engaged(names, weights) -> np.ndarray | None:
    """(T,) Sit + Liedown weight, or None without labels."""
    if weights is None or names is None:
        return None
    names = [str(n) for n in names]
    cols = [names.index(k) for k in ("Sit", "Liedown") if k in names]
    return weights[:, cols].sum(axis=1) if cols else np.zeros(len(weights))


def load_samp(path: str | os.PathLike, floor: bool = True, segment: bool = True, _fk: dict | None = None
              ) -> MotionClip:
    """A SAMP ``.npz`` as a ``MotionClip`` (via ``load_amass``), floor at z = 0, phases labelled.

    floor: move the clip down by the floor height found (``meta["samp"]["floor_shift"]``).
    segment: fill ``labels`` / ``texts`` (``samp_segments``) and ``meta["samp"]["phases"]``
    ([start, end, phase] lists). ``meta["samp"]`` also holds ``object``, ``floor_z`` and
    ``labelled`` (whether the file had the authors' weights).
    """
    where = os.fspath(path)
    data = _read_npz(where)
    for key in ("poses", "trans"):
        if key not in data:
            raise InputError(where, f"no {key!r} array: not a SAMP / AMASS motion file "
                                    f"(keys: {', '.join(sorted(data)) or 'none'})")
    poses = np.asarray(data["poses"])
    if poses.ndim != 2 or poses.shape[1] not in (66, 72, 156, 165) or len(poses) < 2:
        raise InputError(where, f"poses must be (T, 165) SMPL-X axis-angle values (or 66/72/156), got {poses.shape}")
    if np.asarray(data["trans"]).shape != (len(poses), 3):
        raise InputError(where, f"trans must be ({len(poses)}, 3), got {np.asarray(data['trans']).shape}")
    clip = load_amass(where, fps=None if any(k in data for k in ("mocap_framerate", "mocap_frame_rate")) else 30.0)
    names, weights = read_samp_labels(where, data)
    pos, rot = forward_kinematics(clip.root_pos, clip.local_rot)
    eng = _engaged(names, weights)
    if eng is not None:
        standing = eng <= 0
    else:
        h = clip.root_pos[:, 2]
        standing = h > np.percentile(h, 95) - STAND_DROP
    fz = floor_height(pos, standing)
    shift = -fz if floor else 0.0
    clip.root_pos[:, 2] += shift
    pos = pos.copy()
    pos[..., 2] += shift
    clip.meta["samp"] = {"object": samp_object(clip.name), "floor_z": fz, "floor_shift": shift,
                         "floor_method": "median of the lowest sole point per standing/walking frame",
                         "labelled": weights is not None}
    if segment:
        labels, texts, phases = samp_segments(clip, names, weights, positions=pos)
        clip.labels, clip.texts = labels, texts
        clip.meta["samp"]["phases"] = [[a, b, p] for a, b, p in phases]
    if _fk is not None:
        _fk.update(positions=pos, rotations=rot, names=names, weights=weights)
    return clip


def verify_samp_joints(path: str | os.PathLike, clip: MotionClip, tol: float = 1e-4) -> dict:
    """Check the import against the file's stored world joints (``joints`` at ``joints_frames``).

    The floor shift in ``clip.meta["samp"]`` is undone first. Raises ``InputError`` when the
    pelvis is more than ``tol`` metres off (a wrong pelvis convention). Returns the pelvis error
    and the per-joint mean / max error of the other joints (skeleton differences) in metres.
    """
    where = os.fspath(path)
    data = _read_npz(where)
    if "joints" not in data or "joints_frames" not in data:
        raise InputError(where, "no stored joints / joints_frames to verify against")
    joints = np.asarray(data["joints"], dtype=np.float64)
    frames = np.asarray(data["joints_frames"], dtype=np.int64)
    if joints.ndim != 3 or joints.shape[1:] != (22, 3) or frames.shape != (len(joints),):
        raise InputError(where, f"joints must be (K, 22, 3) with joints_frames (K,), got {joints.shape}, "
                                f"{frames.shape}")
    if len(frames) and (frames.min() < 0 or frames.max() >= clip.num_frames):
        raise InputError(where, f"joints_frames outside the clip's {clip.num_frames} frames")
    shift = float(clip.meta.get("samp", {}).get("floor_shift", 0.0))
    pos = forward_kinematics(clip.root_pos[frames], clip.local_rot[frames])[0]
    pos[..., 2] -= shift
    err = np.linalg.norm(pos - joints, axis=-1)  # (K, 22)
    pelvis = float(err[:, 0].max()) if len(err) else 0.0
    out = {"frames": int(len(frames)), "pelvis_max_m": pelvis,
           "joint_mean_m": err.mean(axis=0).round(5).tolist(), "joint_max_m": err.max(axis=0).round(5).tolist(),
           "mean_m": float(err[:, 1:].mean()), "max_m": float(err[:, 1:].max())}
    if pelvis > tol:
        raise InputError(where, f"imported pelvis is {pelvis:.2e} m from the stored joints[:, 0] (> {tol:g} m): "
                                "wrong pelvis convention")
    return out


# --------------------------------------------------------------------------- motion features


def _features(clip: MotionClip, positions: np.ndarray | None = None) -> dict[str, np.ndarray]:
    from scipy.ndimage import gaussian_filter1d

    pos = clip.global_positions() if positions is None else positions
    fps = clip.fps
    sig = max(fps / 15.0, 1.0)
    root = pos[:, _PELVIS]
    h = gaussian_filter1d(root[:, 2], sig, mode="nearest")
    xy = gaussian_filter1d(root[:, :2], sig, axis=0, mode="nearest")
    if len(h) >= 2:
        vz = np.gradient(h) * fps
        v = np.linalg.norm(np.gradient(xy, axis=0), axis=1) * fps
    else:
        vz = v = np.zeros(len(h))
    d = pos[:, _NECK] - root
    incl = np.degrees(np.arctan2(np.linalg.norm(d[:, :2], axis=1), d[:, 2]))
    incl = gaussian_filter1d(incl, sig, mode="nearest")
    rate = np.gradient(incl) * fps if len(h) >= 2 else np.zeros(len(h))
    return {"h": h, "vz": vz, "v": v, "incl": incl, "rate": rate}


def _first(mask: np.ndarray, a: int, b: int) -> int | None:
    a, b = max(int(a), 0), min(int(b), len(mask))
    idx = np.flatnonzero(mask[a:b]) if b > a else []
    return int(a + idx[0]) if len(idx) else None


def _last(mask: np.ndarray, a: int, b: int) -> int | None:
    a, b = max(int(a), 0), min(int(b), len(mask))
    idx = np.flatnonzero(mask[a:b]) if b > a else []
    return int(a + idx[-1]) if len(idx) else None


def _median(x: np.ndarray) -> float | None:
    return float(np.median(x)) if len(x) else None


# --------------------------------------------------------------------------- one group


def _sit_down(f: dict, fps: float, g0: int, p0: int, p1: int) -> tuple[int, int] | None:
    """(start, end) of the descent onto the plateau [p0, p1) of a group starting at g0, or None."""
    h, vz = f["h"], f["vz"]
    win = int(round(fps))
    lo = max(0, g0 - win)
    h_before = _median(h[lo:g0]) if g0 - lo >= fps / 3 else None
    h_seat = _median(h[p0:min(p1, p0 + win)])
    if h_before is None or h_seat is None or h_before - h_seat < MIN_DROP:
        return None
    drop = h_before - h_seat
    mid = _first(h < h_before - drop / 2, lo, p1)
    if mid is None:
        return None
    s0 = _last(vz >= -V_EPS, lo, mid)
    s0 = lo if s0 is None else s0 + 1
    s1 = _first((vz >= -V_EPS) & (h <= h_seat + max(SEAT_TOL, 0.1 * drop)), mid, p1)
    return s0, (max(p0, mid + 1) if s1 is None else s1)


def _stand_up(f: dict, fps: float, g1: int, h_seat: float | None, after: int) -> tuple[int, int] | None:
    """(start, end) of the rise from the seated height ``h_seat`` of a group ending at g1, or None.
    ``after``: the earliest frame the rise may start (the end of the phase before)."""
    h, vz = f["h"], f["vz"]
    t = len(h)
    win = int(round(fps))
    hi = min(t, g1 + win)
    h_after = _median(h[g1:hi]) if hi - g1 >= fps / 3 else None
    if h_after is None or h_seat is None or h_after - h_seat < MIN_DROP:
        return None
    rise = h_after - h_seat
    below = _last(h < h_seat + rise / 2, after, hi)
    if below is None or below + 1 >= hi:
        return None
    mid = below + 1
    u0 = _last(vz <= V_EPS, after, mid)
    u0 = after if u0 is None else u0 + 1
    u1 = _first((vz <= V_EPS) & (h >= h_after - max(SEAT_TOL, 0.1 * rise)), mid, hi)
    return u0, (max(g1, mid + 1) if u1 is None else u1)


def _lie_span(f: dict, fps: float, q0: int, q1: int, after: int, before: int) -> tuple[int, int, int, int] | None:
    """(lie_down start, lying start, get_up start, get_up end) around the lying plateau [q0, q1)."""
    incl, rate = f["incl"], f["rate"]
    lying_incl = _median(incl[q0:q1])
    if lying_incl is None or lying_incl < INCL_MID + LIE_TOL:
        return None
    up = incl < INCL_MID
    half = (q0 + q1) // 2  # the plateau's weights may lead the motion: search up to its middle
    b = _last(up, after, half)  # last upright frame before lying
    mid = after if b is None else b + 1
    l0 = _last(rate <= INCL_RATE, after, mid)
    l0 = after if l0 is None else l0 + 1
    settled = (np.abs(rate) <= INCL_RATE) & (incl >= lying_incl - LIE_TOL)
    l1 = _first(settled, mid, q1)
    l1 = mid if l1 is None else l1
    m2 = _first(up, max(l1, half), before)
    if m2 is None:
        return l0, l1, before, before
    g0 = _last(settled, l1, m2)
    g0 = l1 if g0 is None else g0 + 1
    g1 = _first((np.abs(rate) <= INCL_RATE) & up, m2, before)
    return l0, l1, g0, (before if g1 is None else g1)


def _group_phases(f: dict, fps: float, g0: int, g1: int, kind: str, p0: int, p1: int) -> list[tuple[int, int, str]]:
    """Phases of one group [g0, g1) (the search may reach 1 s past either end); plateau [p0, p1)."""
    t = len(f["h"])
    out: list[tuple[int, int, str]] = []
    down = _sit_down(f, fps, g0, p0, p1)
    s0, s1 = down if down else (g0, p0)
    s1 = max(s1, s0)
    if kind == "lie":
        span = _lie_span(f, fps, p0, p1, s1, min(t, g1 + int(round(fps))))
        if span is None:  # no lying inclination after all: treat as a sit group
            kind = "sit"
        else:
            l0, l1, q0, q1 = span
            l0 = max(l0, s1)
            l1, q0 = max(l1, l0), max(q0, l1)
            q1 = max(q1, q0)
            rise = _stand_up(f, fps, g1, _median(f["h"][q1:q1 + int(round(fps / 2))]), q1)
            u0, u1 = rise if rise else (max(q1, g1), max(q1, g1))
            u0, u1 = max(u0, q1), max(u1, u0, q1)
            out = [(s0, s1, "sit_down"), (s1, l0, "seated"), (l0, l1, "lie_down"), (l1, q0, "lying"),
                   (q0, q1, "get_up"), (q1, u0, "seated"), (u0, u1, "stand_up")]
    if kind == "sit":
        rise = _stand_up(f, fps, g1, _median(f["h"][max(p0, p1 - int(round(fps))):p1]), s1)
        u0, u1 = rise if rise else (p1, g1)
        u0 = max(u0, s1)
        u1 = max(u1, u0)
        out = [(s0, s1, "sit_down"), (s1, u0, "seated"), (u0, u1, "stand_up")]
    return [(a, min(b, t), n) for a, b, n in out if min(b, t) > a]


def _assemble(t: int, base: np.ndarray, groups: list[list[tuple[int, int, str]]]) -> list[tuple[int, int, str]]:
    """Per-frame phases: ``base`` (stand / walk / run per frame) overwritten by the groups' phases;
    walk runs before a group become walk_up, after one walk_away."""
    ph = np.asarray(base, dtype="<U12").copy()
    for g in groups:
        for a, b, n in g:
            ph[a:b] = n
    segs = label_segments(ph)
    out = []
    for k, (a, b, n) in enumerate(segs):
        if n == "walk":
            nxt = next((s[2] for s in segs[k + 1:] if s[2] not in ("walk", "stand", "run")), None)
            prv = next((s[2] for s in segs[:k][::-1] if s[2] not in ("walk", "stand", "run")), None)
            n = "walk_up" if nxt in _GROUP_PHASES else "walk_away" if prv in _GROUP_PHASES else "walk"
        out.append((a, b, n))
    merged: list[tuple[int, int, str]] = []
    for a, b, n in out:
        if merged and merged[-1][2] == n:
            merged[-1] = (merged[-1][0], b, n)
        else:
            merged.append((a, b, n))
    return merged


def phase_texts(phases: list[tuple[int, int, str]], t: int, obj: str, seed: int | str = 0) -> np.ndarray:
    """(T,) texts: one phrasing per phase run (``PHASE_TEXTS`` with the object ``obj``, else
    ``labels.PHRASES`` of its class), picked by an rng seeded with ``seed`` (a str -> its crc32)."""
    if isinstance(seed, str):
        seed = zlib.crc32(seed.encode("utf-8"))
    rng = np.random.default_rng(seed)
    out = np.empty(t, dtype=object)
    out[:] = ""
    for a, b, n in phases:
        options = PHASE_TEXTS.get(n) or PHRASES[PHASE_CLASS[n]]
        out[a:b] = options[int(rng.integers(len(options)))].format(o=obj)
    return out.astype(str) if t else np.zeros(0, dtype=str)


def _finish(clip: MotionClip, phases) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int, str]]]:
    t = clip.num_frames
    labels = np.empty(t, dtype="<U8")
    for a, b, n in phases:
        labels[a:b] = PHASE_CLASS[n]
    obj = clip.meta.get("samp", {}).get("object") or samp_object(clip.name)
    return labels.astype(str), phase_texts(phases, t, obj, clip.name), phases


def _plateau(mask: np.ndarray, a: int, b: int) -> tuple[int, int] | None:
    idx = np.flatnonzero(mask[a:b])
    return (a + int(idx[0]), a + int(idx[-1]) + 1) if len(idx) else None


def samp_segments(clip: MotionClip, label_names=None, label_weights=None, positions: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int, str]]]:
    """Per-frame (labels (T,) class names, texts (T,), phases [(start, end exclusive, phase)]).

    label_names / label_weights: the file's ``label_names`` (5,) and ``label_weights`` (T, 5)
    (``read_samp_labels``); without weights, ``samp_segments_from_motion``. positions: the
    clip's FK joint positions if already computed. See the module doc for the rules.
    """
    if label_weights is None or label_names is None:
        return samp_segments_from_motion(clip, positions)
    w = np.asarray(label_weights, dtype=np.float64)
    names = [str(n) for n in label_names]
    t = clip.num_frames
    if w.shape != (t, len(names)):
        raise ValueError(f"label_weights must be ({t}, {len(names)}), got {w.shape}")
    f = _features(clip, positions)
    col = {n: names.index(n) for n in names}
    zero = np.zeros(t)
    w_sit = w[:, col["Sit"]] if "Sit" in col else zero
    w_lie = w[:, col["Liedown"]] if "Liedown" in col else zero
    eng = w_sit + w_lie
    # Outside the groups: the largest of Idle / Walk / Run.
    loco = np.stack([w[:, col[n]] if n in col else zero for n in ("Idle", "Walk", "Run")], axis=1)
    base = np.array(["stand", "walk", "run"])[np.argmax(loco, axis=1)]
    base[loco.max(axis=1) <= 0] = "stand"
    groups = []
    for a, b, on in label_segments(eng > 1e-6):
        if on != "True":
            continue
        lie = w_lie[a:b].max() > 0.5
        wk = w_lie if lie else eng
        top = wk[a:b].max()
        pl = _plateau(wk >= min(0.999, top - 1e-3), a, b)
        if pl is None:
            continue
        groups.append(_group_phases(f, clip.fps, a, b, "lie" if lie else "sit", *pl))
    return _finish(clip, _assemble(t, base, groups))


def samp_segments_from_motion(clip: MotionClip, positions: np.ndarray | None = None
                              ) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int, str]]]:
    """``samp_segments`` from pelvis height / speed and torso inclination alone (no labels)."""
    t = clip.num_frames
    f = _features(clip, positions)
    fps = clip.fps
    h, v, vz, incl, rate = f["h"], f["v"], f["vz"], f["incl"], f["rate"]
    base = np.where(stand_frames(clip.root_pos, fps), "stand", "walk")
    if t < 3:
        return _finish(clip, _assemble(t, base, []))
    h_stand = float(np.percentile(h, 95))
    static = (v < STATIC_V) & (np.abs(vz) < STATIC_VZ) & (np.abs(rate) < INCL_RATE)
    seated = static & (h < h_stand - SEAT_DROP) & (incl <= LIE_INCL)
    lying = static & (h < h_stand - LIE_DROP) & (incl > LIE_INCL)
    need = MIN_STATE_S * fps
    groups = []
    for a, b, low in label_segments(h < h_stand - STAND_DROP):
        if low != "True":
            continue
        n_lie, n_sit = int(lying[a:b].sum()), int(seated[a:b].sum())
        if n_lie >= need:
            pl, kind = _plateau(lying, a, b), "lie"
        elif n_sit >= need:
            pl, kind = _plateau(seated, a, b), "sit"
        else:
            continue
        groups.append(_group_phases(f, fps, a, b, kind, *pl))
    return _finish(clip, _assemble(t, base, groups))


# --------------------------------------------------------------------------- objects


class _Proxy:
    """The default proxy's surface points sorted by joint (one slice per joint), float32."""

    def __init__(self):
        pr = default_proxy()
        order = np.argsort(pr.point_joint, kind="stable")
        self.joint = pr.point_joint[order]
        self.local = pr.points_local[order].astype(np.float32)
        cut = np.flatnonzero(np.diff(self.joint)) + 1
        self.slices = [(int(self.joint[a]), int(a), int(b))
                       for a, b in zip(np.r_[0, cut], np.r_[cut, len(self.joint)])]
        # Buttock: the pelvis sphere and the hip end of the thighs (local -z runs down the thigh).
        self.buttock = (self.joint == _PELVIS) | (np.isin(self.joint, (_L_HIP, _R_HIP))
                                                  & (self.local[:, 2] >= -BUTTOCK_REACH))
        self.legs = np.isin(self.joint, _LOWER_LEGS)

    def pose(self, rot, pos, frames, joints=None) -> tuple[np.ndarray, np.ndarray]:
        """(points (F, P', 3) float32 on ``frames``, their index into the sorted points) for
        the points of ``joints`` (default all): one batched product per joint."""
        keep = [s for s in self.slices if joints is None or s[0] in joints]
        r = np.asarray(rot[frames], dtype=np.float32)
        p = np.asarray(pos[frames], dtype=np.float32)
        out = np.empty((len(frames), sum(b - a for _, a, b in keep), 3), dtype=np.float32)
        idx, k = [], 0
        for j, a, b in keep:
            out[:, k:k + b - a] = np.matmul(self.local[a:b][None], r[:, j].transpose(0, 2, 1)) + p[:, j, None, :]
            idx.append(np.arange(a, b))
            k += b - a
        return out, np.concatenate(idx) if idx else np.zeros(0, dtype=np.int64)


_LOWER_LEGS = (_L_KNEE, _R_KNEE, *FOOT_JOINTS)
_PROXY: _Proxy | None = None


def _proxy() -> _Proxy:
    global _PROXY
    if _PROXY is None:
        _PROXY = _Proxy()
    return _PROXY


def buttock_points() -> np.ndarray:
    """(P,) bool over ``default_proxy().points_local``: the pelvis sphere and the thigh points
    within ``BUTTOCK_REACH`` of the hip joint along the thigh (its local -z)."""
    pr = default_proxy()
    j, loc = pr.point_joint, pr.points_local
    return (j == _PELVIS) | (np.isin(j, (_L_HIP, _R_HIP)) & (loc[:, 2] >= -BUTTOCK_REACH))


def box_depth(points: np.ndarray, box: Box) -> np.ndarray:
    """(..., N) penetration depth of points (..., N, 3) in a box: distance to its nearest face inside, else 0."""
    p = np.asarray(points)
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    dx, dy = p[..., 0] - box.centre[0], p[..., 1] - box.centre[1]
    d = box.half[2] - np.abs(p[..., 2] - box.centre[2])
    np.minimum(d, box.half[0] - np.abs(dx * c + dy * s), out=d)
    np.minimum(d, box.half[1] - np.abs(dy * c - dx * s), out=d)
    return np.maximum(d, 0.0, out=d)


def _groups(phases) -> list[list[tuple[int, int, str]]]:
    out, cur = [], []
    for seg in phases:
        if seg[2] in _GROUP_PHASES:
            cur.append(tuple(seg))
        elif cur:
            out.append(cur)
            cur = []
    if cur:
        out.append(cur)
    return out


def _frames_of(group, name: str) -> np.ndarray:
    return np.concatenate([np.arange(a, b) for a, b, n in group if n == name] or [np.zeros(0, dtype=np.int64)])


def _even(frames: np.ndarray, n: int = MAX_FIT_FRAMES) -> np.ndarray:
    if len(frames) <= n:
        return frames
    return frames[np.linspace(0, len(frames) - 1, n).round().astype(np.int64)]


def _extent(vals: np.ndarray, lo: float = 2.0, hi: float = 98.0) -> tuple[float, float]:
    return float(np.percentile(vals, lo)), float(np.percentile(vals, hi))


def _facing(pos: np.ndarray) -> float:
    across = pos[:, _L_HIP] - pos[:, _R_HIP]
    fwd = np.cross(across, np.array([0.0, 0.0, 1.0]))[:, :2]
    fwd = (fwd / np.maximum(np.linalg.norm(fwd, axis=1, keepdims=True), 1e-9)).mean(axis=0)
    return math.atan2(fwd[1], fwd[0]) if np.linalg.norm(fwd) > 1e-6 else 0.0


def _box(origin, r, x0, x1, y0, y1, z0, z1, yaw, kind) -> Box:
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0]) @ r + origin
    return Box((float(c[0]), float(c[1]), float((z0 + z1) / 2)),
               (float((x1 - x0) / 2), float((y1 - y0) / 2), float(max((z1 - z0) / 2, 0.005))), wrap_angle(yaw), kind)


def _seat(pos, rot, frames, floor: float, kind: str | None) -> tuple[list[Box], dict]:
    px = _proxy()
    fr = _even(frames)
    yaw = _facing(pos[fr])
    origin = np.array([*pos[fr, _PELVIS, :2].mean(axis=0), 0.0])
    r = yaw_matrix(-yaw)
    pts, idx = px.pose(rot, pos, fr, (_PELVIS, _L_HIP, _R_HIP, *_BACK, *_LOWER_LEGS))
    sub = px.joint[idx]
    local = (pts - origin.astype(np.float32)) @ r.T.astype(np.float32)  # seat frame: x forward, y left, z up
    butt = px.buttock[idx]
    top = float(np.median(local[:, butt, 2].min(axis=1)))
    thigh = np.isin(sub, (_PELVIS, _L_HIP, _R_HIP))
    support = thigh[None, :] & (local[..., 2] <= top + SUPPORT_TOL)
    sx, sy = local[..., 0][support], local[..., 1][support]
    if len(sx) < 10:  # nothing near the top: the buttock points
        sx, sy = local[:, butt, 0].ravel(), local[:, butt, 1].ravel()
    x0, x1 = _extent(sx)
    y0, y1 = _extent(sy)
    x0 = min(x0, float(np.median(local[:, sub == _PELVIS, 0].min(axis=1))))  # back of the buttocks
    x0, x1, y0, y1 = x0 - SEAT_MARGIN, x1 + SEAT_MARGIN, y0 - SEAT_MARGIN, y1 + SEAT_MARGIN
    # Points in front of the pelvis more than DIP_TOL below the top (thighs sloping down to the
    # knees, shins, feet) end the seat there, but it reaches SEAT_MIN_FRONT ahead of the pelvis.
    dip = ~butt[None, :] & (local[..., 2] < top - DIP_TOL) & (local[..., 0] > SEAT_MIN_FRONT) \
        & (np.abs(local[..., 1] - (y0 + y1) / 2) < (y1 - y0) / 2)
    if dip.any():
        x1 = min(x1, max(float(np.percentile(local[..., 0][dip], 2)), SEAT_MIN_FRONT))
    boxes = [_box(origin, r, x0, x1, y0, y1, floor, top, yaw, "seat")]
    # Backrest: the torso leaning back (pelvis -> neck, against the facing).
    d = pos[fr, _NECK] - pos[fr, _PELVIS]
    fwd = np.array([math.cos(yaw), math.sin(yaw)])
    lean = np.degrees(np.arctan2(-(d[:, :2] @ fwd), d[:, 2]))
    leaning = lean > BACK_LEAN_DEG
    info = {"yaw_deg": math.degrees(yaw), "top": top, "lean_back_frac": float(leaning.mean()),
            "lean_median_deg": float(np.median(lean))}
    if kind not in STOOLS and leaning.mean() >= BACK_FRACTION:
        lean_pts = local[leaning]
        xb = float(np.percentile(lean_pts[:, np.isin(sub, _BACK), 0].min(axis=1), 5))  # rearmost per frame
        zt = float(np.percentile(lean_pts[:, np.isin(sub, _TORSO), 2], 98))
        if xb < 0 and zt > top + 0.1:
            boxes.append(_box(origin, r, xb - BACK_DEPTH, xb, y0, y1, top, zt, yaw, "backrest"))
            info["backrest_front_x"] = xb
    return boxes, info


def _lie(pos, rot, frames, floor: float) -> tuple[list[Box], dict]:
    px = _proxy()
    fr = _even(frames)
    d = (pos[fr, _NECK] - pos[fr, _PELVIS])[:, :2]
    d = (d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)).mean(axis=0)
    yaw = math.atan2(d[1], d[0]) if np.linalg.norm(d) > 1e-6 else _facing(pos[fr])
    origin = np.array([*pos[fr, _PELVIS, :2].mean(axis=0), 0.0])
    r = yaw_matrix(-yaw)
    pts, idx = px.pose(rot, pos, fr, tuple(k for k in range(22) if k not in _FOREARMS))
    sub = px.joint[idx]
    local = (pts - origin.astype(np.float32)) @ r.T.astype(np.float32)
    trunk = np.isin(sub, _LIE_SUPPORT) | px.buttock[idx]
    top = float(np.median(np.percentile(local[:, trunk, 2], LIE_PCT, axis=1)))
    keep = (local[..., 2] >= top - LIE_SUPPORT_TOL) & ~np.isin(sub, _ARMS)[None, :]
    x0, x1 = _extent(local[..., 0][keep])
    y0, y1 = _extent(local[..., 1][keep])
    bounds = [x0 - LIE_MARGIN, x1 + LIE_MARGIN, y0 - LIE_MARGIN, y1 + LIE_MARGIN]
    # Arms or legs hanging over an edge (more than LIE_SUPPORT_TOL below the top) pull that
    # edge in, but the box keeps covering the trunk points that touch it (within SUPPORT_TOL).
    touch = trunk[None, :] & (local[..., 2] <= top + SUPPORT_TOL)
    tx, ty = local[..., 0][touch], local[..., 1][touch]
    inner = [float(np.percentile(tx, 2)), float(np.percentile(tx, 98)), float(np.percentile(ty, 2)),
             float(np.percentile(ty, 98))]
    low = local[..., 2] < top - LIE_SUPPORT_TOL
    x0, x1, y0, y1 = _trim(local[..., 0][low], local[..., 1][low], bounds, inner, len(fr))
    return [_box(origin, r, x0, x1, y0, y1, floor, top, yaw, "lie")], {"yaw_deg": math.degrees(yaw), "top": top}




def _trim(px: np.ndarray, py: np.ndarray, bounds: list[float], inner: list[float], frames: int,
          per_frame: float = 5.0) -> list[float]:
    """Move the edges of [x0, x1, y0, y1] ``bounds`` in until fewer than ``per_frame`` points
    (px, py: all frames pooled) per frame are left inside, greedily: each step the edge that
    removes the most points, cut to their 2nd / 98th percentile, but not past ``inner``."""
    b = list(bounds)
    for _ in range(4):
        m = (px >= b[0]) & (px <= b[1]) & (py >= b[2]) & (py <= b[3])
        if m.sum() < per_frame * frames:
            break
        x, y = px[m], py[m]
        cands = [(0, min(float(np.percentile(x, 98)), inner[0]), x), (1, max(float(np.percentile(x, 2)), inner[1]), x),
                 (2, min(float(np.percentile(y, 98)), inner[2]), y), (3, max(float(np.percentile(y, 2)), inner[3]), y)]
        best, gain = None, 0
        for k, v, c in cands:
            out = int((c < v).sum()) if k % 2 == 0 else int((c > v).sum())
            moves_in = v > b[k] if k % 2 == 0 else v < b[k]
            if moves_in and out > gain:
                best, gain = (k, v), out
        if best is None:
            break
        b[best[0]] = best[1]
    return b
def fit_interaction_objects(clip: MotionClip, phases, kind: str | None = None, extend: str = "walk_up",
                            positions: np.ndarray | None = None, rotations: np.ndarray | None = None,
                            floor: float | None = None) -> list[ObjectTrack]:
    """Seat / backrest / lie boxes per sit or lie group of ``phases``, as ``ObjectTrack``s.

    kind: the object in words (``samp_object``; default from the clip name): high and low
    stools get no backrest. extend: the track's frames, "walk_up" (group plus the walk-up right
    before it), "none" (the group) or "clip". floor: the floor height for the boxes' bottoms
    (default: where ``load_samp`` put it, z = 0, or the clip's ``floor_z`` if it was not
    moved). Boxes are in the clip's world frame. A group with lying frames gives a ``lie`` box,
    one with seated frames only a ``seat`` box (and maybe a ``backrest``).
    """
    if extend not in ("walk_up", "none", "clip"):
        raise ValueError(f"extend must be 'walk_up', 'none' or 'clip', got {extend!r}")
    meta = clip.meta.get("samp", {})
    kind = kind or meta.get("object") or samp_object(clip.name)
    if floor is None:
        floor = float(meta.get("floor_z", 0.0)) + float(meta.get("floor_shift", 0.0))
    if positions is None or rotations is None:
        positions, rotations = forward_kinematics(clip.root_pos, clip.local_rot)
    phases = [tuple(p) for p in phases]
    tracks = []
    for g in _groups(phases):
        start, end = g[0][0], g[-1][1]
        if extend == "walk_up":
            k = phases.index(g[0])
            if k > 0 and phases[k - 1][2] == "walk_up":
                start = phases[k - 1][0]
        elif extend == "clip":
            start, end = 0, clip.num_frames
        lying, seated = _frames_of(g, "lying"), _frames_of(g, "seated")
        if len(lying):
            boxes, _ = _lie(positions, rotations, lying, floor)
        elif len(seated):
            boxes, _ = _seat(positions, rotations, seated, floor, kind)
        else:
            continue
        tracks += [ObjectTrack(b, int(start), int(end)) for b in boxes]
    return tracks


# --------------------------------------------------------------------------- report


def _stats_cm(gaps: list[np.ndarray]) -> dict:
    g = np.concatenate(gaps).astype(np.float64) if gaps else np.zeros(0)
    if not len(g):
        return {"frames": 0}
    return {"frames": int(len(g)), "mean_cm": float(100 * g.mean()), "abs_mean_cm": float(100 * np.abs(g).mean()),
            "p95_abs_cm": float(100 * np.percentile(np.abs(g), 95))}


def _pen_stats(depths: list[np.ndarray], prefix: str = "pen") -> dict:
    d = np.concatenate(depths).astype(np.float64) if depths else np.zeros(0)
    if not len(d):
        return {}
    return {f"{prefix}_mean_cm": float(100 * d.mean()), f"{prefix}_p95_cm": float(100 * np.percentile(d, 95)),
            f"{prefix}_over_2cm": float((d > 0.02).mean())}


def _gaps(clip: MotionClip, tracks, phases, positions=None, rotations=None) -> dict[str, list[np.ndarray]]:
    """Per-frame gaps and penetration depths of one clip (see ``seat_fit_report``)."""
    if positions is None or rotations is None:
        positions, rotations = forward_kinematics(clip.root_pos, clip.local_rot)
    px = _proxy()
    out: dict[str, list[np.ndarray]] = {}

    def add(k, v):
        out.setdefault(k, []).append(v)

    for g in _groups([tuple(p) for p in phases]):
        a, b = g[0][0], g[-1][1]
        mine = [tr.box for tr in tracks if tr.start <= a and tr.end >= b]
        seated, lying = _frames_of(g, "seated"), _frames_of(g, "lying")
        for kind, frames in (("seat", seated), ("lie", lying)):
            box = next((x for x in mine if x.kind == kind), None)
            if box is None or not len(frames):
                continue
            pts, idx = px.pose(rotations, positions, frames)
            legs, arms = px.legs[idx], np.isin(px.joint[idx], _ARMS)
            body = ~legs & ~arms
            if kind == "seat":
                add("sit", pts[:, px.buttock[idx], 2].min(axis=1) - box.top)
                name = "sit"
            else:
                trunk = np.isin(px.joint[idx], _LIE_SUPPORT) | px.buttock[idx]
                add("lie", np.percentile(pts[:, trunk, 2], LIE_PCT, axis=1) - box.top)
                name = "lie"
            for b2 in [x for x in mine if x.kind in (kind, "backrest")]:
                d = box_depth(pts, b2)
                tag = name if b2.kind == kind else "back"
                add(f"{tag}_pen_body", d[:, body].max(axis=1))
                add(f"{tag}_pen_arms", d[:, arms].max(axis=1))
                add(f"{tag}_pen_legs", d[:, legs].max(axis=1))
    return out


def _summary(acc: dict, key: str) -> dict:
    return dict(_stats_cm(acc.get(key, [])) if key != "back" else {},
                **_pen_stats(acc.get(f"{key}_pen_body", []), "pen"),
                **_pen_stats(acc.get(f"{key}_pen_arms", []), "arms"),
                **_pen_stats(acc.get(f"{key}_pen_legs", []), "legs"))


def seat_fit_report(clips_and_tracks) -> dict:
    """Gaps between the body and its boxes over all seated / lying frames, in cm.

    clips_and_tracks: (clip, tracks) pairs, the phases taken from ``clip.meta["samp"]["phases"]``,
    or (clip, tracks, phases) triples (a fourth item may hold precomputed FK ``positions`` /
    ``rotations``). sit gap = lowest buttock proxy point - seat top per seated frame; lie gap
    = 5th percentile of the back / pelvis points' z - lie top per lying frame. Returns
    {"sit", "lie", "backrest"}: frames, mean_cm, abs_mean_cm (mean |gap|), p95_abs_cm, and the
    penetration per frame (deepest point inside the box) of the pelvis, thighs, torso and head
    (``pen_*``: mean, p95, share of frames over 2 cm), of the arms (``arms_*``) and of the shins
    and feet (``legs_*``: the space under a chair, which a box down to the floor fills).
    """
    acc: dict[str, list[np.ndarray]] = {}
    for item in clips_and_tracks:
        clip, tracks = item[0], item[1]
        phases = item[2] if len(item) > 2 else clip.meta.get("samp", {}).get("phases", [])
        extra = item[3] if len(item) > 3 else {}
        for k, v in _gaps(clip, tracks, phases, extra.get("positions"), extra.get("rotations")).items():
            acc.setdefault(k, []).extend(v)
    out = {}
    for name, key in (("sit", "sit"), ("lie", "lie"), ("backrest", "back")):
        out[name] = _summary(acc, key)
    return out


def samp_report(samp_dir: str | os.PathLike) -> dict:
    """Import check, segmentation minutes, object fits and gaps over every ``*.npz`` of ``samp_dir``.

    Returns a JSON-able dict: clips, frames, seconds (run time), pelvis_max_m, joint_mean_m /
    joint_max_m (joints 1-21 vs the stored ones) and per_joint_mean_m, floor_z_cm (min / median / max), minutes per
    class and per phase, backrests (clips with one), ``fit`` (the ``seat_fit_report``) and
    per_clip (object, box tops).
    """
    t0 = time.perf_counter()
    files = sorted(Path(samp_dir).glob("*.npz"))
    fits_acc: dict[str, list[np.ndarray]] = {}
    per_clip, pelvis, joint_err, joint_max, floors, backrests, per_joint = {}, [], [], [], [], [], []
    minutes_class: dict[str, float] = {}
    minutes_phase: dict[str, float] = {}
    frames = 0
    for fpath in files:
        fk: dict = {}
        clip = load_samp(fpath, _fk=fk)
        chk = verify_samp_joints(fpath, clip)
        pelvis.append(chk["pelvis_max_m"])
        joint_err.append(chk["mean_m"])
        joint_max.append(chk["max_m"])
        per_joint.append(chk["joint_mean_m"])
        floors.append(clip.meta["samp"]["floor_z"])
        phases = clip.meta["samp"]["phases"]
        tracks = fit_interaction_objects(clip, phases, positions=fk["positions"], rotations=fk["rotations"])
        for k, v in _gaps(clip, tracks, phases, fk["positions"], fk["rotations"]).items():
            fits_acc.setdefault(k, []).extend(v)
        frames += clip.num_frames
        for a, b, n in phases:
            minutes_phase[n] = minutes_phase.get(n, 0.0) + (b - a) / clip.fps / 60
            c = PHASE_CLASS[n]
            minutes_class[c] = minutes_class.get(c, 0.0) + (b - a) / clip.fps / 60
        if any(tr.box.kind == "backrest" for tr in tracks):
            backrests.append(clip.name)
        per_clip[clip.name] = {"object": clip.meta["samp"]["object"],
                               "tops": {tr.box.kind: round(tr.box.top, 3) for tr in tracks}}
    fits = {}
    for name, key in (("sit", "sit"), ("lie", "lie"), ("backrest", "back")):
        fits[name] = _summary(fits_acc, key)
    return {"clips": len(files), "frames": frames, "seconds": round(time.perf_counter() - t0, 2),
            "pelvis_max_m": float(max(pelvis)) if pelvis else 0.0,
            "joint_mean_m": float(np.mean(joint_err)) if joint_err else 0.0,
            "joint_max_m": float(max(joint_max)) if joint_max else 0.0,
            "per_joint_mean_m": dict(zip(SMPL22.names, np.mean(per_joint, axis=0).round(4).tolist()))
            if per_joint else {},
            "floor_z_cm": [round(100 * min(floors), 2), round(100 * float(np.median(floors)), 2),
                           round(100 * max(floors), 2)] if floors else [],
            "minutes_class": {k: round(v, 2) for k, v in sorted(minutes_class.items())},
            "minutes_phase": {k: round(v, 2) for k, v in sorted(minutes_phase.items())},
            "backrests": backrests, "fit": fits, "per_clip": per_clip}
