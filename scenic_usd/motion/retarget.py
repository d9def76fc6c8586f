"""Retarget a motion on any skeleton onto SMPL22 by transferring global joint rotations.

Method (``retarget``):

1. **Joint map.** ``JOINT_MAPS[name]`` maps SMPL22 joint names to source joint (or site)
   names. A mapped SMPL joint takes its *position meaning* and its *rotation* from that
   source joint: the source joint's global rotation drives the bone(s) that leave it, which
   are the bones that leave the SMPL joint. A value may be a pair ``(position_joint,
   rotation_joint)`` when the two differ (CMU's zero-length ``Neck`` carries the rotation of
   the bone that starts at ``Spine1``). A site (BVH End Site, DeepMimic toe) gives a position
   only. ``detect_joint_map`` picks the map from the joint names.
2. **Rest alignment (2a).** For each mapped SMPL joint j a constant rotation ``A_j`` takes
   SMPL's rest directions onto the source's rest directions (weighted Wahba/Kabsch): the bones
   from j to its nearest mapped descendant on every branch (weight 1; source bones under 1 cm
   skipped) plus a weak prior (0.02 per axis) towards the parent's ``A``, which fixes the twist
   of a lone bone. The pelvis uses its lateral axis (right hip -> left hip, weight 3) and the
   direction from the hip midpoint to the first spine joint >= 12 cm above it (weight 1),
   not bones from the source root, whose place differs between skeletons. ``TRANSFER_ONLY``
   joints (the neck) are not bone-aligned: they copy the source orientation in the body's
   facing (``A = A_pelvis``), because SMPL's neck->head bone leans 38 deg forward at rest and
   matching it would tilt every head back. The source rest pose is the zero-rotation pose
   (BVH offsets: for CMU a T-pose with arms out like SMPL's, legs 20 deg apart) or
   ``rest=<frame>`` for a file whose frame is a T-pose (chrystianosaraujo's frame 0). With
   rest frame f (global rotations ``G_f``) the transfer is ``R_smpl_j(t) = R_src(t) G_f^T A_j``
   (G = I for the zero pose), so at frame f SMPL stands in its own T-pose.
   **Per-frame fit (2b, ``refine``).** The same direction pairs are then fitted frame by frame
   to the source's *actual* joint positions, with the transferred rotation as a prior (weight
   ``prior_weight``): bones point exactly where the source's point even when the source
   bends through joints SMPL lacks (CMU's LHipJoint/LowerBack rotate 20-30 deg in PFNN) or has
   a rest pose unlike a T-pose (TerrainRLSim Male1: zero pose bent 90 deg); twist still comes
   from the transfer. **Hinge twist (2d, with ``refine``):** a bone's twist is turned so SMPL's
   knees, ankles and elbows bend in the plane the source's do (``_calibrate_hinge_twist``: one
   constant angle per joint, positions unchanged), which a zero pose unlike a T-pose would
   otherwise leave off by up to 180 deg; the toes, a leaf with no bend plane, are turned to lie
   parallel to the ankle in their usual pose (``_align_toes``). **Feet (2c, ``calibrate_feet``).** Where the source foot stands flat
   (heel and toe slow and low), the SMPL foot is turned by one constant pitch so it is flat
   too (source toe joints sit higher or lower above the sole than SMPL's; TerrainRLSim: 15 deg).
3. **Missing SMPL joints.** A joint between two mapped joints on one chain (spine2, or spine1
   and spine2 for DeepMimic) gets the slerp of their global rotations by rest bone length; any
   other unmapped joint (collars, toes, head) keeps the identity local rotation.
4. **Root.** Everything is scaled by the leg ratio (SMPL hip-knee-ankle length / the
   source's). The pelvis is placed so that SMPL's hip midpoint lands on the source's (scaled):
   a source root above or below its hips (Daz, TerrainRLSim) does not sink or lift the feet.
   Local rotations come from ``global_to_local``; the clip is resampled to ``fps`` (30) by
   slerp, then contacts are computed on the SMPL feet.

``RetargetReport`` (metres, centimetres per frame for skate):

* ``joint_error_m``: mean distance between the source joints (times the leg ratio) and the
  corresponding SMPL joints, both relative to their hip midpoint (the root anchor), over the
  mapped joints with a position of their own (not the zero-length CMU LeftShoulder/Neck).
  It includes proportion differences: a CMU torso is ~14 cm shorter than SMPL's after leg
  scaling, so shoulders and head sit 15-20 cm apart even in a perfect retarget.
* ``rest_error_m``: that measure between the two rest poses (the proportion mismatch).
* ``pose_error_m``: per mapped bone, the distance between SMPL's bone vector and the source
  bone's direction at SMPL's bone length, averaged: the retargeting error proper.
* ``skate_src_cm`` / ``skate_smpl_cm``: horizontal foot displacement per output frame while in
  contact, mean over contact frames of the four foot points; contacts are computed once on the
  (scaled, resampled) source feet and used for both, so the two numbers compare.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from scenic_usd.body.kinematics import forward_kinematics, global_to_local
from scenic_usd.body.skeleton import FOOT_JOINT_NAMES, SMPL22, SMPL22_NAMES, SMPL22_PARENTS
from scenic_usd.errors import InputError
from scenic_usd.motion._rot import normalize, resample_times, wahba
from scenic_usd.motion.clip import MotionClip
from scenic_usd.motion.source import SourceMotion

__all__ = ["JOINT_MAPS", "RetargetReport", "retarget", "detect_joint_map", "rest_alignment", "foot_skate_cm"]


def _sided(template: dict[str, str], left: tuple[str, str], right: tuple[str, str]) -> dict[str, str]:
    """Expand "{s}" / "{S}" in a template for both sides: left=("l", "Left") etc."""
    out: dict[str, str] = {}
    for smpl, src in template.items():
        if "{" in smpl:
            for side, (lo, up) in (("left", left), ("right", right)):
                fmt = lambda v: v.format(s=lo, S=up, side=side)  # noqa: E731
                out[smpl.format(side=side)] = fmt(src) if isinstance(src, str) else tuple(map(fmt, src))
        else:
            out[smpl] = src
    return out


# 31-joint CMU MotionBuilder skeleton (PFNN, cgspeed MB release, chrystianosaraujo): Hips, LHipJoint, LeftUpLeg,
# ..., LowerBack, Spine, Spine1, Neck, Neck1, Head, LeftShoulder, LeftArm, ... (zero-length LHipJoint,
# LowerBack, Neck, LeftShoulder).
_CMU_MB = _sided(
    {
        "pelvis": "Hips",
        "{side}_hip": "{S}UpLeg",
        "{side}_knee": "{S}Leg",
        "{side}_ankle": "{S}Foot",
        "{side}_foot": "{S}ToeBase",
        "spine1": "Spine",
        "spine3": ("Spine1", "Neck"),
        "neck": "Neck1",
        "head": "Head",
        "{side}_collar": "{S}Shoulder",
        "{side}_shoulder": "{S}Arm",
        "{side}_elbow": "{S}ForeArm",
        "{side}_wrist": "{S}Hand",
    },
    ("l", "Left"),
    ("r", "Right"),
)
# cgspeed 3dsMax-friendly release (bvh11 131_*; the data README calls them MotionBuilder names, but the files
# say Hips, LHipJoint, LeftHip, LeftKnee, LeftAnkle, LeftToe, lowerback, Chest, Chest2, lowerneck, Neck,
# Head, LeftCollar, LeftShoulder, LeftElbow, LeftWrist, ...).
_CMU_MAX = _sided(
    {
        "pelvis": "Hips",
        "{side}_hip": "{S}Hip",
        "{side}_knee": "{S}Knee",
        "{side}_ankle": "{S}Ankle",
        "{side}_foot": "{S}Toe",
        "spine1": "Chest",
        "spine3": ("Chest2", "lowerneck"),
        "neck": "Neck",
        "head": "Head",
        "{side}_collar": "{S}Collar",
        "{side}_shoulder": "{S}Shoulder",
        "{side}_elbow": "{S}Elbow",
        "{side}_wrist": "{S}Wrist",
    },
    ("l", "Left"),
    ("r", "Right"),
)
# Raw amc2bvh output with CMU ASF names (Przestr 16_*).
_CMU_ASF = _sided(
    {
        "pelvis": "hip",
        "{side}_hip": "{s}femur",
        "{side}_knee": "{s}tibia",
        "{side}_ankle": "{s}foot",
        "{side}_foot": "{s}toes",
        "spine1": "upperback",
        "spine3": ("thorax", "lowerneck"),
        "neck": "upperneck",
        "head": "head",
        "{side}_collar": "{s}clavicle",
        "{side}_shoulder": "{s}humerus",
        "{side}_elbow": "{s}radius",
        "{side}_wrist": "{s}wrist",
    },
    ("l", "l"),
    ("r", "r"),
)
# Daz/Poser-style names (Przestr 13_*): hip, abdomen, chest, neck, head, lCollar, lShldr, ...
_DAZ = _sided(
    {
        "pelvis": "hip",
        "{side}_hip": "{s}Thigh",
        "{side}_knee": "{s}Shin",
        "{side}_ankle": "{s}Foot",
        "{side}_foot": "{s}Foot_end",
        "spine1": "abdomen",
        "spine3": "chest",
        "neck": "neck",
        "head": "head",
        "{side}_collar": "{s}Collar",
        "{side}_shoulder": "{s}Shldr",
        "{side}_elbow": "{s}ForeArm",
        "{side}_wrist": "{s}Hand",
    },
    ("l", "l"),
    ("r", "r"),
)
# TerrainRLSim BVHs: Male1_* (22 joints: Hips, ToSpine, Spine, Spine1, Neck, Head, Left/Right
# Shoulder/Arm/ForeArm/Hand, UpLeg/Leg/Foot/ToeBase) and the walk/run ones (25 joints with
# L_/R_Wrist_End and HandThumb, or 23 without; Spine sits on Hips, LeftShoulder on Neck's level).
# Male1's ToSpine sits 10 cm behind and above the hips (a lumbar joint) and stays unmapped; its
# Spine (~18 cm above the hip midpoint) matches SMPL's spine1 (~20 cm), Spine1 (the shoulders
# hang on it) spine3. One map fits both families.
_TRL = _sided(
    {
        "pelvis": "Hips",
        "{side}_hip": "{S}UpLeg",
        "{side}_knee": "{S}Leg",
        "{side}_ankle": "{S}Foot",
        "{side}_foot": "{S}ToeBase",
        "spine1": "Spine",
        "spine3": "Spine1",
        "neck": "Neck",
        "head": "Head",
        "{side}_collar": "{S}Shoulder",
        "{side}_shoulder": "{S}Arm",
        "{side}_elbow": "{S}ForeArm",
        "{side}_wrist": "{S}Hand",
    },
    ("l", "Left"),
    ("r", "Right"),
)
# DeepMimic humanoid3d (15 joints) with the virtual toe sites deepmimic.py adds.
_DEEPMIMIC = _sided(
    {
        "pelvis": "root",
        "{side}_hip": "{side}_hip",
        "{side}_knee": "{side}_knee",
        "{side}_ankle": "{side}_ankle",
        "{side}_foot": "{side}_toe",
        "spine3": "chest",
        "neck": "neck",
        "{side}_shoulder": "{side}_shoulder",
        "{side}_elbow": "{side}_elbow",
        "{side}_wrist": "{side}_wrist",
    },
    ("", ""),
    ("", ""),
)
# DeepMimic humanoid.txt (20 joints; the 60-value humanoid3d_walk.txt).
_DEEPMIMIC20 = dict(_DEEPMIMIC, spine1="abdomen")
_DEEPMIMIC20["left_elbow"] = "left_forarm"

# Bandai Namco Research (22 joints; the pass-through joint_Root is folded away by the BVH
# reader, so Hips is the root): Spine 15.7 cm above the hips is SMPL's spine1, Chest spine3;
# Shoulder_L is the collar, UpperArm_L the shoulder joint, LowerArm_L the elbow.
_BANDAI = _sided(
    {
        "pelvis": "Hips",
        "{side}_hip": "UpperLeg_{S}",
        "{side}_knee": "LowerLeg_{S}",
        "{side}_ankle": "Foot_{S}",
        "{side}_foot": "Toes_{S}",
        "spine1": "Spine",
        "spine3": "Chest",
        "neck": "Neck",
        "head": "Head",
        "{side}_collar": "Shoulder_{S}",
        "{side}_shoulder": "UpperArm_{S}",
        "{side}_elbow": "LowerArm_{S}",
        "{side}_wrist": "Hand_{S}",
    },
    ("L", "L"),
    ("R", "R"),
)
# Ubisoft LAFAN1 (22 joints, three spine joints like SMPL).
_LAFAN1 = _sided(
    {
        "pelvis": "Hips",
        "{side}_hip": "{S}UpLeg",
        "{side}_knee": "{S}Leg",
        "{side}_ankle": "{S}Foot",
        "{side}_foot": "{S}Toe",
        "spine1": "Spine",
        "spine2": "Spine1",
        "spine3": "Spine2",
        "neck": "Neck",
        "head": "Head",
        "{side}_collar": "{S}Shoulder",
        "{side}_shoulder": "{S}Arm",
        "{side}_elbow": "{S}ForeArm",
        "{side}_wrist": "{S}Hand",
    },
    ("l", "Left"),
    ("r", "Right"),
)
# Blender Rigify deform bones (Quaternius UAL glTF rig: DEF-hips, DEF-spine.001..003, ...).
_RIGIFY = _sided(
    {
        "pelvis": "DEF-hips",
        "{side}_hip": "DEF-thigh.{S}",
        "{side}_knee": "DEF-shin.{S}",
        "{side}_ankle": "DEF-foot.{S}",
        "{side}_foot": "DEF-toe.{S}",
        "spine1": "DEF-spine.001",
        "spine2": "DEF-spine.002",
        "spine3": "DEF-spine.003",
        "neck": "DEF-neck",
        "head": "DEF-head",
        "{side}_collar": "DEF-shoulder.{S}",
        "{side}_shoulder": "DEF-upper_arm.{S}",
        "{side}_elbow": "DEF-forearm.{S}",
        "{side}_wrist": "DEF-hand.{S}",
    },
    ("L", "L"),
    ("R", "R"),
)

# Adobe Mixamo (FBX, glTF and BVH exports: mixamorig:Hips, mixamorig:Spine..Spine2, mixamorig:LeftUpLeg, ...;
# some exports number the namespace, mixamorig1:Hips, or flatten it, mixamorig_Hips: ``scenic_usd.rig.joint_map``
# matches names without their namespace).
_MIXAMO = _sided(
    {
        "pelvis": "mixamorig:Hips",
        "{side}_hip": "mixamorig:{S}UpLeg",
        "{side}_knee": "mixamorig:{S}Leg",
        "{side}_ankle": "mixamorig:{S}Foot",
        "{side}_foot": "mixamorig:{S}ToeBase",
        "spine1": "mixamorig:Spine",
        "spine2": "mixamorig:Spine1",
        "spine3": "mixamorig:Spine2",
        "neck": "mixamorig:Neck",
        "head": "mixamorig:Head",
        "{side}_collar": "mixamorig:{S}Shoulder",
        "{side}_shoulder": "mixamorig:{S}Arm",
        "{side}_elbow": "mixamorig:{S}ForeArm",
        "{side}_wrist": "mixamorig:{S}Hand",
    },
    ("l", "Left"),
    ("r", "Right"),
)
# Unreal Engine 4 mannequin (pelvis, spine_01..03, neck_01, clavicle_l, upperarm_l, lowerarm_l, hand_l, thigh_l,
# calf_l, foot_l, ball_l); UE5's Manny has spine_01..05 and neck_01..02 and takes the middle and top spine joints.
_UE4 = _sided(
    {
        "pelvis": "pelvis",
        "{side}_hip": "thigh_{s}",
        "{side}_knee": "calf_{s}",
        "{side}_ankle": "foot_{s}",
        "{side}_foot": "ball_{s}",
        "spine1": "spine_01",
        "spine2": "spine_02",
        "spine3": "spine_03",
        "neck": "neck_01",
        "head": "head",
        "{side}_collar": "clavicle_{s}",
        "{side}_shoulder": "upperarm_{s}",
        "{side}_elbow": "lowerarm_{s}",
        "{side}_wrist": "hand_{s}",
    },
    ("l", "l"),
    ("r", "r"),
)
_UE5 = dict(_UE4, spine2="spine_03", spine3="spine_05")

JOINT_MAPS: dict[str, dict[str, str | tuple[str, str]]] = {
    "cmu_mb": _CMU_MB,
    "cmu_max": _CMU_MAX,
    "cmu_asf": _CMU_ASF,
    "daz": _DAZ,
    "terrainrlsim": _TRL,
    "deepmimic": _DEEPMIMIC,
    "deepmimic20": _DEEPMIMIC20,
    "bandai": _BANDAI,
    "lafan1": _LAFAN1,
    "rigify": _RIGIFY,
    "mixamo": _MIXAMO,
    "ue5_manny": _UE5,
    "ue4_mannequin": _UE4,
}


def _pos_rot(entry: str | tuple[str, str]) -> tuple[str, str]:
    return (entry, entry) if isinstance(entry, str) else (entry[0], entry[1])


def detect_joint_map(src: SourceMotion) -> str:
    """The name of the ``JOINT_MAPS`` entry whose source names all exist in ``src``.

    When several fit, the one mapping the most SMPL joints wins, then the one naming the most
    source joints (PFNN's skeleton also has every name of the TerrainRLSim map; the CMU map
    uses Neck and Neck1).
    """
    names = set(src.point_names())
    fits = []
    for key, m in JOINT_MAPS.items():
        need = {n for e in m.values() for n in _pos_rot(e)}
        if need <= names:
            fits.append((len(m), len(need), key))
    if not fits:
        raise InputError(src.source or src.name,
                         f"no joint map fits this skeleton (joints: {', '.join(src.names[:8])}, ...)")
    return max(fits)[2]


# --------------------------------------------------------------------------- alignment


def _smpl_children() -> list[list[int]]:
    ch: list[list[int]] = [[] for _ in SMPL22_NAMES]
    for j, p in enumerate(SMPL22_PARENTS):
        if p >= 0:
            ch[p].append(j)
    return ch


_SMPL_CHILDREN = _smpl_children()


def _mapped_below(j: int, mapped: set[int]) -> list[int]:
    """Nearest mapped descendants of SMPL joint j, one per branch (descending through unmapped)."""
    out: list[int] = []
    for c in _SMPL_CHILDREN[j]:
        if c in mapped:
            out.append(c)
        else:
            out.extend(_mapped_below(c, mapped))
    return out


_IDX = {n: i for i, n in enumerate(SMPL22_NAMES)}
# Per-frame fit (step 2b). The pelvis is fitted to its lateral axis (right hip -> left hip,
# weight PELVIS_LATERAL_WEIGHT) and the direction from the hip midpoint up to the first spine
# joint at least 12 cm above it (weight 1) -- not to bones from the source root, whose place
# differs between skeletons (a Daz "hip" sits below the hip joints, TerrainRLSim's between
# them).
PELVIS_LATERAL_WEIGHT = 3.0
# Joints whose bone direction is NOT matched (alignment = the pelvis', no per-frame fit): SMPL's
# neck->head bone leans 38 deg forward at rest where CMU's Neck1->Head is vertical, so matching
# it would tilt every retargeted head back by ~40 deg; the head's orientation is what matters.
TRANSFER_ONLY = frozenset({_IDX["neck"]})
EXTRA_PAIRS: dict[int, tuple[tuple[int, int, float], ...]] = {}  # joint -> extra (from, to, weight) pairs


def _mean_pt(pts: np.ndarray, smpl_ids: tuple[int, ...], smpl_to_pos: dict[int, int], axis: int = 0) -> np.ndarray:
    """Mean of the source points of some SMPL joints; pts (P, 3) (axis 0) or (T, P, 3) (axis 1)."""
    idx = [smpl_to_pos[k] for k in smpl_ids]
    return pts[idx].mean(0) if axis == 0 else pts[:, idx].mean(1)


def _pelvis_up_reference(smpl_to_pos: dict[int, int], src_rest: np.ndarray) -> int | None:
    mid = 0.5 * (src_rest[smpl_to_pos[_IDX["left_hip"]]] + src_rest[smpl_to_pos[_IDX["right_hip"]]])
    for name in ("spine1", "spine2", "spine3", "neck"):
        j = _IDX[name]
        if j in smpl_to_pos and np.linalg.norm(src_rest[smpl_to_pos[j]] - mid) >= 0.12:
            return j
    return None


def _own_position(j: int, smpl_to_pos: dict[int, int], src_rest: np.ndarray) -> bool:
    """False for a source joint sitting on its mapped ancestor (a zero-length CMU LeftShoulder)."""
    p = SMPL22_PARENTS[j]
    while p > 0 and p not in smpl_to_pos:
        p = SMPL22_PARENTS[p]
    return np.linalg.norm(src_rest[smpl_to_pos[j]] - src_rest[smpl_to_pos[max(p, 0)]]) >= 0.01


def _shortest_arc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector a onto unit vector b."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -0.999999:  # opposite: any perpendicular axis
        axis = normalize(np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0]))
        return 2 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


# Hinges whose bend plane fixes the twist of the bones around them (step 2d): (upper joint,
# hinge joint, lower joint, the way the lower bone swings when the hinge bends, rest axes).
# The twist of the joints listed first in each row is corrected.
HINGES: tuple[tuple[tuple[str, ...], str, str, str, tuple[float, float, float]], ...] = tuple(
    row for side in ("left", "right") for row in (
        ((f"{side}_hip", f"{side}_knee"), f"{side}_hip", f"{side}_knee", f"{side}_ankle", (-1.0, 0.0, 0.0)),
        ((f"{side}_ankle",), f"{side}_knee", f"{side}_ankle", f"{side}_foot", (1.0, 0.0, 0.0)),
        ((f"{side}_shoulder", f"{side}_elbow"), f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist",
         (1.0, 0.0, 0.0)),
    ))


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def _calibrate_hinge_twist(g, src_pos, smpl_to_pos, smpl_rest, rotated: set[int], min_weight: float = 3.0
                           ) -> dict[str, float]:
    """Turn bones about themselves so SMPL's knees, ankles and elbows bend in the source's plane.

    Bone directions fix everything but the twist of a lone bone, which comes from the rest
    alignment; a source whose zero pose is not a T-pose (Bandai Namco's skeleton lies along X)
    leaves it off by up to 180 deg, so a knee would bend sideways on the SMPL mesh while every
    joint position is right. Per hinge (upper, hinge, lower joint) the source's bend axis
    n(t) = (hinge - upper) x (lower - hinge) is compared with SMPL's, h = d_upper x flex (the
    rest bone and the way the lower bone swings when the hinge bends), seen in each corrected
    joint's frame; one constant twist about the joint's own rest bone, the circular mean of the
    per-frame angles weighted by sin^2 of the bend, is applied to every frame (in place on
    ``g``). Positions do not change: the twist axis is the bone. Returns degrees per joint.
    """
    idx = {n: i for i, n in enumerate(SMPL22_NAMES)}
    out: dict[str, float] = {}
    for fixed, up, mid, low, flex in HINGES:
        u, m, lo = idx[up], idx[mid], idx[low]
        if not {u, m, lo} <= set(smpl_to_pos):
            continue
        a = src_pos[:, smpl_to_pos[m]] - src_pos[:, smpl_to_pos[u]]
        b = src_pos[:, smpl_to_pos[lo]] - src_pos[:, smpl_to_pos[m]]
        n = np.cross(a, b)
        sin2 = (np.linalg.norm(n, axis=-1) / np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1),
                                                      1e-9)) ** 2
        if sin2.sum() < min_weight:  # hardly ever bent: the bend plane says nothing
            continue
        n = normalize(n)
        d_up, b_rest = normalize(smpl_rest[m] - smpl_rest[u]), normalize(smpl_rest[lo] - smpl_rest[m])
        bent = np.cross(d_up, b_rest)  # SMPL's ankle is bent at rest; its knee and elbow are straight
        h = normalize(bent if np.linalg.norm(bent) > 0.2 else np.cross(d_up, np.asarray(flex)))
        for name in fixed:
            j = idx[name]
            if j not in rotated:
                continue
            child = next(c for c in _SMPL_CHILDREN[j] if c in (m, lo))
            d = normalize(smpl_rest[child] - smpl_rest[j])
            n_loc = np.einsum("tji,tj->ti", g[:, j], n)  # the source bend axis in j's frame
            ang = np.arctan2(np.einsum("i,ti->t", d, np.cross(h, n_loc)), n_loc @ h)
            theta = float(np.angle(np.sum(sin2 * np.exp(1j * ang))))
            g[:, j] = g[:, j] @ _axis_rotation(d, theta)
            out[name] = round(math.degrees(theta), 2)
    return out


def _align_toes(g, rotated: set[int], near_deg: float = 10.0) -> dict[str, float]:
    """Turn each toe frame so it is parallel to its ankle's in the toes' usual (straight) pose.

    The toe joint is a leaf of SMPL22: no bend plane fixes its twist, so a source whose zero
    pose is not a T-pose hands it over turned (Bandai: 87-175 deg), flipping a mesh's toes while
    every position stays right. One constant rotation per side, the trimmed chordal mean of the
    toe-to-ankle rotations (frames within ``near_deg`` of the mean: not the push-off bend),
    applied in place on ``g``; SMPL's rest pose has the toes straight. Returns degrees per joint.
    """
    out: dict[str, float] = {}
    for side in ("left", "right"):
        j, a = _IDX[f"{side}_foot"], _IDX[f"{side}_ankle"]
        if j not in rotated:
            continue
        rel = np.swapaxes(g[:, j], -1, -2) @ g[:, a]  # the toe frame -> the ankle frame
        keep = np.ones(len(rel), bool)
        for _ in range(3):
            u, _, vt = np.linalg.svd(rel[keep].sum(axis=0))
            fix = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
            cos = (np.einsum("tij,ij->t", rel, fix) - 1.0) / 2.0
            near = cos > math.cos(math.radians(near_deg))
            if near.sum() < 5:
                break
            keep = near
        g[:, j] = g[:, j] @ fix
        out[f"{side}_foot"] = round(math.degrees(math.acos(float(np.clip((np.trace(fix) - 1) / 2, -1, 1)))), 2)
    return out


def _calibrate_feet(g, src_pos, smpl_to_pos, smpl_rest, fps, min_frames: int = 5) -> dict[str, float]:
    """Make each SMPL foot flat where the source foot stands flat (in place on ``g``).

    Flat frames: the source ankle and toe both slower than 1 cm per 30 fps frame and both within
    3 cm of their lowest heights (5th percentile). There the SMPL ankle->foot bone should have
    its rest elevation (the SMPL foot is flat at rest) with the heading it has; the mean of that
    target in the ankle's frame gives one constant correction, applied to every frame.
    Returns the correction angle (degrees) per side.
    """
    out: dict[str, float] = {}
    for side in ("left", "right"):
        a, f = _IDX[f"{side}_ankle"], _IDX[f"{side}_foot"]
        if a not in smpl_to_pos or f not in smpl_to_pos or src_pos.shape[0] < 3:
            continue
        heel, toe = src_pos[:, smpl_to_pos[a]], src_pos[:, smpl_to_pos[f]]
        scale30 = fps / 30.0
        slow = (np.linalg.norm(np.gradient(heel, axis=0), axis=-1) * scale30 < 0.01) & (
            np.linalg.norm(np.gradient(toe, axis=0), axis=-1) * scale30 < 0.01)
        low = (heel[:, 2] < np.percentile(heel[:, 2], 5) + 0.03) & (toe[:, 2] < np.percentile(toe[:, 2], 5) + 0.03)
        flat = slow & low
        if flat.sum() < min_frames:
            continue
        d = normalize(smpl_rest[f] - smpl_rest[a])
        elev = np.arcsin(np.clip(d[2], -1, 1))
        ga = g[flat, a]
        w = ga @ d
        head = normalize(w[:, :2])
        target = np.concatenate([head * np.cos(elev), np.full((len(w), 1), np.sin(elev))], axis=1)
        d_new = normalize((np.swapaxes(ga, -1, -2) @ target[:, :, None])[..., 0].mean(0))
        c = _shortest_arc(d, d_new)
        g[:, a] = g[:, a] @ c
        out[side] = float(np.degrees(np.arccos(np.clip(np.dot(d, d_new), -1, 1))))
    return out


def _wahba_batch(b: np.ndarray) -> np.ndarray:
    """(T, 3, 3) attitude profile matrices B = sum w dst src^T -> the optimal rotations (T, 3, 3)."""
    u, _, vt = np.linalg.svd(b)
    d = np.sign(np.linalg.det(u @ vt))
    d[d == 0] = 1.0
    fix = np.broadcast_to(np.eye(3), b.shape).copy()
    fix[:, 2, 2] = d
    return u @ fix @ vt


def _fit_pairs(j: int, mapped: set[int], smpl_to_pos: dict[int, int], src_rest: np.ndarray,
               transfer_only: frozenset[int]) -> list[tuple[tuple[int, ...], tuple[int, ...], float]]:
    """Direction pairs (from SMPL joints, to SMPL joints, weight) that orient SMPL joint j.

    A direction runs from the mean of the first joints to the mean of the second, in SMPL and
    (through ``smpl_to_pos``) in the source. Pairs whose source direction is shorter than 1 cm
    are dropped by the callers.
    """
    if j in transfer_only:
        return []
    lh, rh = _IDX["left_hip"], _IDX["right_hip"]
    if j == 0 and lh in mapped and rh in mapped:
        up = _pelvis_up_reference(smpl_to_pos, src_rest)
        if up is not None:
            return [((rh,), (lh,), PELVIS_LATERAL_WEIGHT), ((lh, rh), (up,), 1.0)]
    pairs = [((j,), (c,), 1.0) for c in _mapped_below(j, mapped)]
    pairs += [((a,), (c,), w) for a, c, w in EXTRA_PAIRS.get(j, ()) if a in mapped and c in mapped]
    return pairs


def rest_alignment(
    smpl_rest: np.ndarray, src_rest: np.ndarray, smpl_to_pos: dict[int, int], min_bone: float = 0.01,
    transfer_only: frozenset[int] = frozenset(),
) -> dict[int, np.ndarray]:
    """A_j per mapped SMPL joint: A_j @ (SMPL rest direction) ~ (source rest direction).

    smpl_rest: (22, 3) SMPL rest positions. src_rest: (P, 3) source rest points (joints and sites,
    world axes of the rest pose). smpl_to_pos: SMPL joint -> source point index. Pairs from
    ``_fit_pairs`` (weight as given) and a prior towards the parent's alignment (0.02 per axis;
    the pelvis' for transfer-only joints, identity for the root), which sets the twist of a
    lone bone: the foot below is deliberately not used, or a straight-footed source would
    twist SMPL's knees to undo SMPL's 12 deg toe-out.
    """
    mapped = set(smpl_to_pos)
    align: dict[int, np.ndarray] = {}
    for j in range(len(SMPL22_NAMES)):  # parents first, so the parent's A is known
        if j not in mapped:
            continue
        src_v, dst_v, w = [], [], []

        def add(a: tuple[int, ...], b: tuple[int, ...], weight: float) -> None:
            d_src = _mean_pt(src_rest, b, smpl_to_pos) - _mean_pt(src_rest, a, smpl_to_pos)
            d_smpl = smpl_rest[list(b)].mean(0) - smpl_rest[list(a)].mean(0)
            if np.linalg.norm(d_src) < min_bone or np.linalg.norm(d_smpl) < 1e-6:
                return
            src_v.append(normalize(d_smpl))
            dst_v.append(normalize(d_src))
            w.append(weight)

        for a, b, weight in _fit_pairs(j, mapped, smpl_to_pos, src_rest, transfer_only):
            add(a, b, weight)
        p = SMPL22_PARENTS[j]
        while p >= 0 and p not in align:
            p = SMPL22_PARENTS[p]
        # transfer-only joints copy the source orientation in the body's facing (the pelvis')
        prior = np.eye(3) if p < 0 else (align.get(0, align[p]) if j in transfer_only else align[p])
        for k in range(3):
            src_v.append(np.eye(3)[k])
            dst_v.append(prior[:, k])
            w.append(0.02)
        align[j] = wahba(np.array(src_v), np.array(dst_v), np.array(w))
    return align


# --------------------------------------------------------------------------- report


@dataclass
class RetargetReport:
    """Quality numbers of one retarget (see the module doc for their definitions)."""

    joint_map: str
    leg_ratio: float
    joint_error_m: float
    rest_error_m: float
    pose_error_m: float
    skate_src_cm: float
    skate_smpl_cm: float
    contact_fraction: float
    per_joint_error_m: dict[str, float] = field(default_factory=dict)
    per_bone_pose_error_m: dict[str, float] = field(default_factory=dict)
    fps_in: float = 0.0
    fps_out: float = 0.0
    frames_in: int = 0
    frames_out: int = 0

    def summary(self) -> str:
        return (
            f"map={self.joint_map} leg_ratio={self.leg_ratio:.3f} joint_err={100 * self.joint_error_m:.1f}cm "
            f"(rest {100 * self.rest_error_m:.1f}cm, pose {100 * self.pose_error_m:.1f}cm) "
            f"skate src={self.skate_src_cm:.2f} smpl={self.skate_smpl_cm:.2f} cm/frame "
            f"contact={self.contact_fraction:.2f} "
            f"frames {self.frames_in}@{self.fps_in:g}->{self.frames_out}@{self.fps_out:g}"
        )


def foot_skate_cm(feet: np.ndarray, contacts: np.ndarray) -> float:
    """Mean horizontal displacement (cm per frame) of foot points while in contact.

    feet: (T, K, 3) positions; contacts: (T, K) 0/1. A frame pair counts when the point is in
    contact in both frames.
    """
    if feet.shape[0] < 2:
        return 0.0
    step = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1)  # (T-1, K)
    both = (contacts[1:] > 0.5) & (contacts[:-1] > 0.5)
    if not both.any():
        return 0.0
    return float(100.0 * step[both].mean())


_FEET = FOOT_JOINT_NAMES


# --------------------------------------------------------------------------- retarget


def retarget(
    src: SourceMotion,
    joint_map: str | dict | None = None,
    rest: str | int = "zero",
    fps: float | None = 30.0,
    compute_contacts: bool = True,
    refine: bool = True,
    prior_weight: float = 0.05,
    calibrate_feet: bool = True,
    labels: np.ndarray | None = None,
    skip_frames: int = 0,
) -> tuple[MotionClip, RetargetReport]:
    """Retarget ``src`` onto SMPL22; returns the clip (at ``fps``; None keeps the source rate) and a report.

    joint_map: a ``JOINT_MAPS`` key, a mapping dict, or None to detect it from the names.
    rest: "zero" (zero-rotation pose), "first_frame", or a frame index whose pose is a T-pose.
    refine: per frame, re-fit each mapped joint's global rotation so its SMPL bones point along
    the source's actual bones (step 2b of the module doc); prior_weight: the pull towards the
    transferred rotation in that fit.
    calibrate_feet: turn each SMPL foot by a constant pitch so it is flat where the source foot
    stands flat (step 2c).
    labels: optional (T,) per-source-frame class names, carried onto the clip.
    skip_frames: drop this many leading frames after taking the rest pose (a T-pose frame 0).
    """
    where = src.source or src.name
    match = _match_skeletons(src, joint_map, where)
    if src.num_frames == 0:
        raise InputError(where, "the motion has no frames")
    src_rest, g_rest = _source_rest_pose(src, rest, where)
    src, labels = _drop_leading_frames(src, labels, skip_frames, where)
    smpl_rest = SMPL22.rest_positions()
    align = rest_alignment(smpl_rest, src_rest, match.pos, transfer_only=TRANSFER_ONLY)
    ratio = _leg_ratio(smpl_rest, src_rest, match.pos)
    src_pos, src_grot = src.forward()
    g = _transfer_rotations(src_grot, g_rest, align, match)
    if refine:
        _fit_bone_directions(g, src_pos, src_rest, smpl_rest, match, prior_weight)
    twist_fix, foot_fix = _calibrate_twist_and_feet(g, src_pos, smpl_rest, match, src.fps, refine, calibrate_feet)
    _fill_unmapped(g, smpl_rest, match)
    local = global_to_local(np.ascontiguousarray(g))
    root, src_anchor = _place_root(g, src_pos, smpl_rest, match, ratio)
    clip = MotionClip(root_pos=root, local_rot=local, fps=src.fps, name=src.name, source=src.source, labels=labels,
                      meta=dict(src.meta, joint_map=match.name, leg_ratio=ratio, retargeted_from_fps=src.fps,
                                foot_pitch_correction_deg=foot_fix, hinge_twist_correction_deg=twist_fix))
    pose = _pose_metrics(root, local, src_pos, src_rest, smpl_rest, src_anchor, align[0], match, ratio)
    out_fps = src.fps if fps is None else float(fps)
    if fps is not None:
        clip = clip.resample(out_fps)
    feet = _foot_metrics(clip, src_pos, src.fps, out_fps, match, ratio, compute_contacts)
    report = RetargetReport(joint_map=match.name, leg_ratio=ratio, **pose, **feet, fps_in=src.fps, fps_out=out_fps,
                            frames_in=src.num_frames, frames_out=clip.num_frames)
    clip.meta["retarget"] = report.summary()
    return clip, report


@dataclass
class _JointMatch:
    """How SMPL22 joints read a source skeleton: ``pos`` SMPL joint -> source point (joint or
    site) giving its position; ``rot`` SMPL joint -> source joint giving its rotation (sites
    give none)."""

    name: str
    pos: dict[int, int]
    rot: dict[int, int]

    @property
    def hips(self) -> bool:
        """Both hips mapped: the hip midpoint, not the root, anchors the body (step 4)."""
        return _IDX["left_hip"] in self.pos and _IDX["right_hip"] in self.pos


def _match_skeletons(src: SourceMotion, joint_map: str | dict | None, where: str) -> _JointMatch:
    """Step 1: resolve the joint map (named, custom or detected) against the source's joints;
    every name it uses must exist, and the pelvis must be mapped."""
    if isinstance(joint_map, dict):
        map_name, mapping = "custom", joint_map
    else:
        map_name = joint_map or detect_joint_map(src)
        if map_name not in JOINT_MAPS:
            raise InputError(where, f"unknown joint map {map_name!r}; known: {', '.join(JOINT_MAPS)}")
        mapping = JOINT_MAPS[map_name]
    pidx = {n: i for i, n in enumerate(src.point_names())}
    match = _JointMatch(map_name, {}, {})
    for smpl_name, entry in mapping.items():
        if smpl_name not in SMPL22_NAMES:
            raise InputError(where, f"joint map names {smpl_name!r}, not an SMPL22 joint")
        pos_name, rot_name = _pos_rot(entry)
        if pos_name not in pidx or rot_name not in pidx:
            missing = pos_name if pos_name not in pidx else rot_name
            raise InputError(where, f"joint map {map_name!r} needs source joint {missing!r}, which the skeleton lacks")
        j = SMPL22_NAMES.index(smpl_name)
        match.pos[j] = pidx[pos_name]
        if rot_name in src.names:  # a site gives a position only; the SMPL joint keeps identity local
            match.rot[j] = src.index(rot_name)
    if 0 not in match.pos:
        raise InputError(where, "the joint map must map the pelvis")
    return match


def _source_rest_pose(src: SourceMotion, rest: str | int, where: str) -> tuple[np.ndarray, np.ndarray]:
    """The source rest pose the alignment is measured in: (points (P, 3) relative to the root,
    global joint rotations (J, 3, 3)); the zero-rotation pose or a chosen T-pose frame."""
    if rest == "zero":
        return src.rest_positions(), np.broadcast_to(np.eye(3), (src.num_joints, 3, 3))
    f = 0 if rest == "first_frame" else int(rest)
    if not 0 <= f < src.num_frames:
        raise InputError(where, f"rest frame {f} outside the clip's {src.num_frames} frames")
    pos_f, rot_f = src.forward(src.local_rot[f : f + 1], src.root_pos[f : f + 1])
    return pos_f[0] - pos_f[0, 0], rot_f[0]


def _drop_leading_frames(src: SourceMotion, labels, skip_frames: int, where: str):
    """(src, labels) without the first ``skip_frames`` frames (taken after the rest pose, which
    may be one of them); the labels must then match the frames one to one."""
    if skip_frames:
        if skip_frames >= src.num_frames:
            raise InputError(where, f"skip_frames={skip_frames} leaves no frames of {src.num_frames}")
        src = src.slice(skip_frames, src.num_frames)
        labels = None if labels is None else np.asarray(labels)[skip_frames:]
    if labels is not None and len(labels) != src.num_frames:
        raise InputError(where, f"{len(labels)} labels for {src.num_frames} frames")
    return src, labels


def _leg_ratio(smpl_rest: np.ndarray, src_rest: np.ndarray, smpl_to_pos: dict[int, int]) -> float:
    """Step 4's scale: SMPL's hip-knee-ankle length over the source's, both legs summed (1
    without a mapped leg); legs, not height, since the feet are what must land right."""

    def chain_len(pts: np.ndarray, names_idx: list[int]) -> float:
        return float(sum(np.linalg.norm(pts[b] - pts[a]) for a, b in zip(names_idx, names_idx[1:])))

    legs = []
    for side in ("left", "right"):
        ids = [SMPL22_NAMES.index(f"{side}_{n}") for n in ("hip", "knee", "ankle")]
        if all(i in smpl_to_pos for i in ids):
            legs.append((chain_len(smpl_rest, ids), chain_len(src_rest, [smpl_to_pos[i] for i in ids])))
    if legs and sum(s for _, s in legs) > 0:
        return sum(a for a, _ in legs) / sum(s for _, s in legs)
    return 1.0


def _transfer_rotations(src_grot: np.ndarray, g_rest: np.ndarray, align: dict[int, np.ndarray],
                        match: _JointMatch) -> np.ndarray:
    """Step 2a: global SMPL rotations (T, 22, 3, 3) ``R_src(t) G_rest^T A_j`` of the joints with
    a source rotation, all frames at once; the other joints' entries are left unset."""
    g = np.empty((src_grot.shape[0], 22, 3, 3))
    for j, r in match.rot.items():
        g[:, j] = src_grot[:, r] @ (g_rest[r].T @ align[j])
    return g


def _fit_bone_directions(g: np.ndarray, src_pos: np.ndarray, src_rest: np.ndarray, smpl_rest: np.ndarray,
                         match: _JointMatch, prior_weight: float) -> None:
    """Step 2b, in place on ``g``: per frame, turn each rotated joint so its SMPL bones point
    along the source's actual bones (the rest alignment's direction pairs), with the
    transferred rotation as a weak prior that keeps the twist."""
    mapped = set(match.pos)
    for j in sorted(match.rot):
        b = prior_weight * g[:, j]
        used = 0
        for a, c, w in _fit_pairs(j, mapped, match.pos, src_rest, TRANSFER_ONLY):
            d_src_rest = _mean_pt(src_rest, c, match.pos) - _mean_pt(src_rest, a, match.pos)
            if np.linalg.norm(d_src_rest) < 0.01:
                continue
            u = normalize(_mean_pt(src_pos, c, match.pos, axis=1) - _mean_pt(src_pos, a, match.pos, axis=1))
            d = normalize(smpl_rest[list(c)].mean(0) - smpl_rest[list(a)].mean(0))
            b = b + w * u[:, :, None] * d[None, None, :]
            used += 1
        if used:
            g[:, j] = _wahba_batch(b)


def _calibrate_twist_and_feet(g, src_pos, smpl_rest, match: _JointMatch, src_fps: float, refine: bool,
                              calibrate_feet: bool) -> tuple[dict[str, float], dict[str, float]]:
    """Steps 2d and 2c, in place on ``g``: hinge twist (with ``refine``), foot pitch (with
    ``calibrate_feet``), then the toes (with ``refine``; after the pitch, so they lie along the
    final ankle frame). Returns (twist corrections, foot corrections) in degrees."""
    twist_fix = _calibrate_hinge_twist(g, src_pos, match.pos, smpl_rest, set(match.rot)) if refine else {}
    foot_fix = _calibrate_feet(g, src_pos, match.pos, smpl_rest, src_fps) if calibrate_feet else {}
    if refine:
        twist_fix.update(_align_toes(g, set(match.rot)))
    return twist_fix, foot_fix


def _fill_unmapped(g: np.ndarray, smpl_rest: np.ndarray, match: _JointMatch) -> None:
    """Step 3, in place on ``g``: a joint without a source rotation between two that have one
    on a single chain gets their slerp by rest bone length; any other copies its parent's
    global rotation (identity local), the root the identity."""
    from scenic_usd.body.rotations import matrix_to_quaternion, quaternion_slerp, quaternion_to_matrix

    t = g.shape[0]
    have = set(match.rot)
    for j in range(22):  # parents first: a joint's parent is always filled before it
        if j in have:
            continue
        p = SMPL22_PARENTS[j]
        below = _mapped_below(j, set(match.rot))
        if p >= 0 and p in have and len(_SMPL_CHILDREN[j]) == 1 and len(below) == 1:
            c = below[0]
            l_up = np.linalg.norm(smpl_rest[j] - smpl_rest[p])
            l_down = np.linalg.norm(smpl_rest[c] - smpl_rest[j])
            w = l_up / max(l_up + l_down, 1e-9)
            q0 = matrix_to_quaternion(np.ascontiguousarray(g[:, p]))
            q1 = matrix_to_quaternion(np.ascontiguousarray(g[:, c]))
            g[:, j] = quaternion_to_matrix(quaternion_slerp(q0, q1, np.full(t, w)))
        else:
            g[:, j] = g[:, p] if p >= 0 else np.eye(3)
        have.add(j)


def _place_root(g: np.ndarray, src_pos: np.ndarray, smpl_rest: np.ndarray, match: _JointMatch,
                ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Step 4: the SMPL root path (T, 3), placed so SMPL's hip midpoint goes where the source's
    (times the leg ratio) is, whatever the source calls its root; without both hips the root
    follows the source root. Returns (root path, the scaled source anchor)."""
    lh, rh = _IDX["left_hip"], _IDX["right_hip"]
    if match.hips:
        src_anchor = 0.5 * (src_pos[:, match.pos[lh]] + src_pos[:, match.pos[rh]]) * ratio
        smpl_anchor_off = 0.5 * (smpl_rest[lh] + smpl_rest[rh])  # from the pelvis, rest axes
        return src_anchor - g[:, 0] @ smpl_anchor_off, src_anchor
    src_anchor = src_pos[:, match.pos[0]] * ratio
    return src_anchor.copy(), src_anchor


# --------------------------------------------------------------------------- retarget: report


def _pose_metrics(root, local, src_pos, src_rest, smpl_rest, src_anchor, align_pelvis, match: _JointMatch,
                  ratio: float) -> dict:
    """The report's position numbers at the source rate (before resampling, so no
    interpolation enters them): joint, rest and per-bone pose errors (module doc)."""
    smpl_pos, _ = forward_kinematics(root, local)
    # joints with a position of their own (not a zero-length copy of their mapped parent); no root
    ids = [j for j in sorted(match.pos) if j != 0 and _own_position(j, match.pos, src_rest)]
    per_joint, rest_err = _joint_errors(ids, smpl_pos, src_pos, src_rest, smpl_rest, src_anchor, align_pelvis, match,
                                        ratio)
    bones = _report_bones(ids, src_rest, match)
    pose_per_bone = []
    for p, j in bones:
        length = np.linalg.norm(smpl_rest[j] - smpl_rest[p])
        want = normalize(src_pos[:, match.pos[j]] - src_pos[:, match.pos[p]]) * length
        pose_per_bone.append(np.linalg.norm((smpl_pos[:, j] - smpl_pos[:, p]) - want, axis=-1).mean())
    return {
        "joint_error_m": float(per_joint.mean()),
        "rest_error_m": rest_err,
        "pose_error_m": float(np.mean(pose_per_bone)) if pose_per_bone else 0.0,
        "per_joint_error_m": {SMPL22_NAMES[j]: float(e) for j, e in zip(ids, per_joint)},
        "per_bone_pose_error_m": {f"{SMPL22_NAMES[p]}->{SMPL22_NAMES[j]}": float(e)
                                  for (p, j), e in zip(bones, pose_per_bone)},
    }


def _joint_errors(ids, smpl_pos, src_pos, src_rest, smpl_rest, src_anchor, align_pelvis, match: _JointMatch,
                  ratio: float) -> tuple[np.ndarray, float]:
    """(mean distance per joint over the clip, mean distance at rest): source joints (scaled)
    vs SMPL joints, both relative to their hip midpoint; at rest the source pose is first
    turned into SMPL's facing by the pelvis alignment."""
    lh, rh = _IDX["left_hip"], _IDX["right_hip"]
    hips = match.hips
    smpl_anchor = 0.5 * (smpl_pos[:, lh] + smpl_pos[:, rh]) if hips else smpl_pos[:, 0]
    src_anchor_r = 0.5 * (src_rest[match.pos[lh]] + src_rest[match.pos[rh]]) if hips else src_rest[match.pos[0]]
    smpl_anchor_r = 0.5 * (smpl_rest[lh] + smpl_rest[rh]) if hips else smpl_rest[0]
    src_rel = src_pos[:, [match.pos[j] for j in ids]] * ratio - src_anchor[:, None]
    smpl_rel = smpl_pos[:, ids] - smpl_anchor[:, None]
    per_joint = np.linalg.norm(src_rel - smpl_rel, axis=-1).mean(0)
    rest_rel_src = ((src_rest[[match.pos[j] for j in ids]] - src_anchor_r) * ratio) @ align_pelvis
    rest_err = float(np.linalg.norm(rest_rel_src - (smpl_rest[ids] - smpl_anchor_r), axis=-1).mean())
    return per_joint, rest_err


def _report_bones(ids: list[int], src_rest: np.ndarray, match: _JointMatch) -> list[tuple[int, int]]:
    """The (parent, child) SMPL joint pairs the pose error measures: the hip line, and each
    joint of ``ids`` from its nearest mapped ancestor (not the root) when the source bone is
    at least 1 cm long."""
    bones = [(_IDX["right_hip"], _IDX["left_hip"])] if match.hips else []
    for j in ids:
        p = SMPL22_PARENTS[j]
        while p > 0 and p not in match.pos:
            p = SMPL22_PARENTS[p]
        if p > 0 and np.linalg.norm(src_rest[match.pos[j]] - src_rest[match.pos[p]]) >= 0.01:
            bones.append((p, j))
    return bones


def _foot_metrics(clip: MotionClip, src_pos, src_fps: float, out_fps: float, match: _JointMatch, ratio: float,
                  compute_contacts: bool) -> dict:
    """Foot skate of source and SMPL (cm per output frame) and the contact fraction, NaN
    unless all four foot points are mapped. Contacts come once from the scaled, resampled
    source feet and serve both, so the two skate numbers compare; with ``compute_contacts``
    the clip's own contacts are computed on the SMPL feet (in place)."""
    feet_ids = [SMPL22_NAMES.index(n) for n in _FEET]
    if not all(f in match.pos for f in feet_ids):
        return {"skate_src_cm": float("nan"), "skate_smpl_cm": float("nan"), "contact_fraction": float("nan")}
    from scenic_usd.motion.contacts import foot_contacts

    src_feet = src_pos[:, [match.pos[f] for f in feet_ids]] * ratio
    src_t, new_t = resample_times(src_pos.shape[0], src_fps, out_fps)
    src_feet_rs = np.stack([[np.interp(new_t, src_t, src_feet[:, k, d]) for d in range(3)] for k in range(4)])
    src_feet_rs = src_feet_rs.transpose(2, 0, 1)  # (T', 4, 3)
    smpl_feet = clip.global_positions()[:, feet_ids]
    cts = foot_contacts(src_feet_rs, out_fps, heights="auto")  # the source's own joint heights
    if compute_contacts:
        clip.contacts = foot_contacts(smpl_feet, out_fps)
    return {"skate_src_cm": foot_skate_cm(src_feet_rs, cts), "skate_smpl_cm": foot_skate_cm(smpl_feet, cts),
            "contact_fraction": float(cts.mean())}
