"""SMPL22 motion -> a rig's joint transforms.

Everything is solved in the shot's character space (metres, Z up; the SMPL skeleton's space),
then written in the rig's skeleton space (``Rig.skel_to_char`` inverted). Per frame t:

1. **Rotations in a shared rest frame.** ``A_j`` (``motion.retarget.rest_alignment``, the same
   weighted Wahba fit the importers use, with SMPL as the target and the rig as the source)
   turns SMPL's rest bone directions onto the rig's rest bones: the pelvis by its hip line and
   spine, every other mapped joint by its bones to the next mapped joints, the twist of a lone
   bone pulled towards its parent's. The rig joint driven by SMPL joint j gets the world
   rotation ``G_j(t) A_j^T R_k`` (``G_j`` SMPL's world rotation, its rest being the identity;
   ``R_k`` the rig joint's rest world rotation), so SMPL's T-pose puts every rig bone along
   SMPL's rest bones whatever the rig's rest (an A-pose, another facing), and SMPL's motion
   turns the rig's bones as it turns its own. The feet share the ground's frame instead
   (``_align_feet``: both rests stand flat, so a flat SMPL foot gives a flat rig foot however
   high its ankle sits). Unmapped rig joints keep their rest local rotation; bone lengths
   never change.
2. **Root scaled by leg length.** The rig's hip midpoint follows SMPL's: horizontally the same
   path (the scene decides where the character goes), vertically its height above the ankles'
   level scaled by ``leg_ratio`` (rig hip-knee-ankle length / SMPL's), over a ground reference
   ``g(t)`` (the soles of SMPL's contact points, interpolated between contacts and smoothed
   over ``GROUND_SMOOTH_S``): ``z = g + (z_smpl - g - ankle_smpl) * leg_ratio + ankle_rig``.
   A skeleton root above the pelvis that no SMPL joint drives (Rigify's and UE's ``root``)
   carries the root motion: it follows the hips on ``g(t)`` and turns with the pelvis' heading.
3. **Feet on their contacts** (two-bone IK, ``body.ik.two_bone_ik``, knee hinge = SMPL's
   measured knee axis carried by SMPL's thigh). ``contact_targets``: SMPL's heel (ankle joint)
   and toe (foot joint) with each joint's height above the sole replaced by the rig's, the
   heel moved along toe -> heel by the feet's length ratio (the ball stays where SMPL's is),
   and where SMPL's own foot is in a step, moved onto it: slid along the foot off a step's side,
   raised onto a tread (``SolveReport.target_shift_cm`` says how far). On frames where a
   foot is in contact (``scenic:motion:footContacts`` > 0.5) the rig's foot turns about the
   vertical so heel -> toe points where SMPL's does, and its ankle goes where it puts the
   contact points best: the heel target (heel only), the toe target minus the rig's foot (toe
   only), halfway between the two (both). Between contacts the offset from the transferred
   pose to the target is interpolated, so the swing joins the stances smoothly.
   With the scene's walkable surface, the heel and ball sole points (below the ankle and the
   toe joint at rest) are then kept out of it, in this order: a point against a step's side
   (more than ``STEP_SIDE_M`` below the surface there) slides the foot along its length off
   the riser (``_clear_steps``); a ball below the surface pitches the foot up about the ankle
   (``_toes_up``); what is left lifts the ankle. Each fix is spread over its neighbouring
   frames (``_settle``) but not into contact frames, which keep their own. The hands and the
   head are left free.

``SolveReport`` measures the result on the rig's own joints (centimetres): ``heel_error_cm`` /
``toe_error_cm`` the largest distance of a contact joint from its target over its contact
frames (mean beside it), ``sink_cm`` the deepest a sole point goes below the surface (a sole
point ``SINK_TOL_M`` below it is left there), and how many frames each fix touched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from scenic_usd.body.ik import knee_hinge, two_bone_ik
from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.skeleton import FOOT_JOINTS, SMPL22
from scenic_usd.motion.retarget import TRANSFER_ONLY, rest_alignment
from scenic_usd.rig.joint_map import RigJointMap
from scenic_usd.rig.rig import Rig, polar

__all__ = ["RigSetup", "SmplMotion", "RigMotion", "SolveReport", "prepare", "solve", "smpl_sole_heights"]

GROUND_SMOOTH_S = 0.2  # sigma of the ground reference's Gaussian smoothing
SOLE_QUERY_UP_M = 0.3  # surface lookups start this far above a sole point (a sunk point still finds its step)
STEP_SIDE_M = 0.05  # a sole point deeper than this below the surface is against a step's side (_clear_steps)
MAX_SLIDE_M = 0.12  # the farthest a foot slides off a step's side
SLIDE_STEP_M = 0.01
SINK_TOL_M = 0.005  # a sole point this far below the surface is not lifted (SMPL's own feet touch it so)
_IDX = {n: i for i, n in enumerate(SMPL22.names)}


def smpl_sole_heights() -> np.ndarray:
    """(22,) height of each SMPL joint above the sole in the rest pose (the proxy body's)."""
    from scenic_usd.body.proxy import default_proxy

    body = default_proxy()
    return body.joints_rest[:, 2] - float(body.vertices_rest[:, 2].min())


@dataclass
class SmplMotion:
    root_pos: np.ndarray  # (T, 3)
    local_rot: np.ndarray  # (T, 22, 3, 3)
    contacts: np.ndarray | None  # (T, 4) left heel, right heel, left toe, right toe
    fps: float = 30.0


@dataclass
class SolveReport:
    leg_ratio: float
    frames: int
    heel_error_cm: float = 0.0
    heel_error_mean_cm: float = 0.0
    toe_error_cm: float = 0.0
    toe_error_mean_cm: float = 0.0
    sink_cm: float | None = None  # None: no walkable surface to measure against
    target_shift_cm: float = 0.0  # the most a contact target moved to stand on the surface (SMPL's foot in a step)
    ik_clamped_frames: int = 0  # frames where an ankle target was out of the leg's reach
    lifted_frames: int = 0  # frames where a foot was lifted onto the surface
    slid_frames: int = 0  # frames where a foot slid off a step's side (_clear_steps)
    pitched_frames: int = 0  # frames where a foot's toes were pitched up out of the surface (_toes_up)

    def summary(self) -> str:
        sink = "n/a" if self.sink_cm is None else f"{self.sink_cm:.2f} cm"
        return (f"{self.frames} frames, leg ratio {self.leg_ratio:.3f}, contact error heel {self.heel_error_cm:.2f} "
                f"/ toe {self.toe_error_cm:.2f} cm (max), sink {sink}")


@dataclass
class RigMotion:
    translations: np.ndarray  # (T, K, 3) local, rig units
    rotations: np.ndarray  # (T, K, 3, 3) local
    scales: np.ndarray  # (K, 3)
    skel: np.ndarray  # (T, K, 4, 4) skel transforms (column vectors)
    positions: np.ndarray  # (T, K, 3) joint positions, character space
    report: SolveReport
    targets: dict = field(default_factory=dict)  # "heel"/"toe" -> (T, 2, 3) contact targets (left, right)


@dataclass
class RigSetup:
    """What the solve needs of a rig and its map, computed once per rig (character space)."""

    rig: Rig
    jmap: RigJointMap
    rest_pos: np.ndarray  # (K, 3)
    rest_rot: np.ndarray  # (K, 3, 3)
    floor_z: float
    offsets: np.ndarray  # (K, 3) rest offset from the parent in the parent's frame (metres)
    rel_rot: np.ndarray  # (K, 3, 3) rest rotation relative to the parent
    align: dict[int, np.ndarray]  # SMPL joint -> A_j
    leg_ratio: float
    scales: np.ndarray  # (K, 3) rest local scales (authored as they are)
    rest_trans: np.ndarray  # (K, 3) rest local translations, rig units
    rot_s: np.ndarray  # (3, 3) the rotation of skel -> character space
    pelvis: int  # rig joint placed by the root (the pelvis' position joint)
    forward: np.ndarray  # (3,) the rig's rest facing (SMPL's +X through the pelvis alignment)
    root_motion: bool  # the skeleton's root is an unmapped joint above the pelvis: it carries root motion
    driven: dict[int, int] = field(default_factory=dict)  # rig joint -> SMPL joint

    def subtree(self, k: int) -> list[int]:
        out = [k]
        for j in range(k + 1, self.rig.num_joints):
            if self.rig.parents[j] in out:
                out.append(j)
        return out


def prepare(rig: Rig, jmap: RigJointMap) -> RigSetup:
    pos, rot = rig.rest_char()
    parents = rig.parents
    k = rig.num_joints
    offsets = np.zeros((k, 3))
    rel = np.broadcast_to(np.eye(3), (k, 3, 3)).copy()
    for j in range(k):
        p = parents[j]
        if p >= 0:
            offsets[j] = rot[p].T @ (pos[j] - pos[p])
            rel[j] = rot[p].T @ rot[j]
    smpl_rest = SMPL22.rest_positions()
    align = rest_alignment(smpl_rest, pos, jmap.pos, transfer_only=TRANSFER_ONLY)
    _align_feet(align, smpl_rest, pos, jmap)
    leg_ratio = _leg_ratio(smpl_rest, pos, jmap)
    lin = rig.rest_local[:, :3, :3]
    r_loc = polar(lin)
    scales = np.einsum("kji,kjl->kil", r_loc, lin)[:, [0, 1, 2], [0, 1, 2]]
    pelvis = jmap.pos[0]
    fwd = align[0] @ np.array([1.0, 0.0, 0.0])
    fwd[2] = 0.0
    return RigSetup(rig=rig, jmap=jmap, rest_pos=pos, rest_rot=rot, floor_z=rig.floor_z(), offsets=offsets,
                    rel_rot=rel, align=align, leg_ratio=leg_ratio, scales=scales,
                    rest_trans=rig.rest_local[:, :3, 3].copy(), rot_s=polar(rig.skel_to_char[:3, :3]),
                    pelvis=pelvis, forward=fwd / max(np.linalg.norm(fwd), 1e-9),
                    root_motion=bool(parents[pelvis] >= 0 and 0 not in jmap.rot.values()),
                    driven={r: j for j, r in jmap.rot.items()})


def _align_feet(align: dict[int, np.ndarray], smpl_rest, rig_rest, jmap: RigJointMap) -> None:
    """The feet share the ground's frame, not their bones' direction (in place on ``align``).

    Both rest poses stand flat-footed, but ankle -> toe points 21 deg down on SMPL and 31 deg
    on a Rigify mannequin (a higher ankle): matching the bones would tip the rig's toes up
    10 deg whenever SMPL stands flat. So an ankle's (and its toe's) alignment is the turn about
    the vertical taking SMPL's foot heading onto the rig's: a flat SMPL foot gives a flat rig
    foot, and the foot's pitch and roll follow SMPL's exactly."""
    for side in ("left", "right"):
        a, t = _IDX[f"{side}_ankle"], _IDX[f"{side}_foot"]
        if a not in jmap.pos:
            continue
        d_s = smpl_rest[t] - smpl_rest[a]
        d_r = rig_rest[jmap.pos[t]] - rig_rest[jmap.pos[a]] if t in jmap.pos else None
        if d_r is None or np.linalg.norm(d_r[:2]) < 0.01:  # no toe: keep the pelvis' heading
            yaw = _yaw(align[0] @ np.array([1.0, 0.0, 0.0]))
        else:
            yaw = _yaw(d_r) - _yaw(d_s)
        align[a] = _rz(np.asarray(yaw))
        if t in jmap.pos:
            align[t] = align[a]


def _yaw(v: np.ndarray) -> float:
    return float(math.atan2(v[1], v[0]))


def _leg_ratio(smpl_rest, rig_rest, jmap: RigJointMap) -> float:
    def length(pts, ids):
        return sum(float(np.linalg.norm(pts[b] - pts[a])) for a, b in zip(ids, ids[1:]))

    rig_len = smpl_len = 0.0
    for side in ("left", "right"):
        ids = [_IDX[f"{side}_{n}"] for n in ("hip", "knee", "ankle")]
        smpl_len += length(smpl_rest, ids)
        rig_len += length(rig_rest, [jmap.pos[i] for i in ids])
    return rig_len / smpl_len if smpl_len > 0 else 1.0


# --------------------------------------------------------------------------- kinematics


def _fill(setup: RigSetup, driven_rot: dict[int, np.ndarray], t: int) -> np.ndarray:
    """(T, K, 3, 3) world rotations: driven joints as given, the others at their rest local rotation."""
    parents = setup.rig.parents
    w = np.empty((t, setup.rig.num_joints, 3, 3))
    for k, p in enumerate(parents):
        if k in driven_rot:
            w[:, k] = driven_rot[k]
        elif p < 0:
            w[:, k] = setup.rest_rot[k]
        else:
            w[:, k] = w[:, p] @ setup.rel_rot[k]
    return w


def _fk(setup: RigSetup, w: np.ndarray, placed: dict[int, np.ndarray]) -> np.ndarray:
    """(T, K, 3) joint positions: the ``placed`` joints where given, the others by their rest offsets."""
    parents = setup.rig.parents
    t = w.shape[0]
    pos = np.empty((t, setup.rig.num_joints, 3))
    for k, p in enumerate(parents):
        if k in placed:
            pos[:, k] = placed[k]
        elif p < 0:
            pos[:, k] = setup.rest_pos[k]
        else:
            pos[:, k] = pos[:, p] + w[:, p] @ setup.offsets[k]
    return pos


def _interp_frames(values: np.ndarray, have: np.ndarray) -> np.ndarray:
    """(T, ...) values known on frames ``have`` -> linearly interpolated (held at the ends)."""
    if not have.any():
        return np.zeros_like(values)
    t = np.arange(len(values))
    flat = values.reshape(len(values), -1)
    out = np.stack([np.interp(t, t[have], flat[have, c]) for c in range(flat.shape[1])], axis=1)
    return out.reshape(values.shape)


def _smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    if sigma <= 0 or len(x) < 3:
        return x
    from scipy.ndimage import gaussian_filter1d

    return gaussian_filter1d(x, sigma, axis=0, mode="nearest")


def _rz(theta: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    out = np.zeros(theta.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1], out[..., 2, 2] = c, -s, s, c, 1.0
    return out


# --------------------------------------------------------------------------- solve


def _ground_reference(smpl_pos, contacts, sole, fps) -> np.ndarray | None:
    """(T,) the height SMPL stands on: mean sole height of the contact points, interpolated, smoothed."""
    if contacts is None:
        return None
    c = contacts > 0.5
    have = c.any(axis=1)
    if not have.any():
        return None
    soles = smpl_pos[:, FOOT_JOINTS, 2] - sole[list(FOOT_JOINTS)]
    g = np.where(have, (soles * c).sum(1) / np.maximum(c.sum(1), 1), 0.0)
    g = _interp_frames(g, have)
    return _smooth(g, GROUND_SMOOTH_S * fps)


def contact_targets(setup: RigSetup, smpl_pos: np.ndarray, sole: np.ndarray, surface=None) -> dict[str, np.ndarray]:
    """SMPL's contact points carried onto the rig's feet: {"heel": (T, 2, 3), "toe": (T, 2, 3)}
    (left, right; the heel is the ankle joint, the toe the foot joint, as in
    ``FOOT_JOINT_NAMES``). Heights: SMPL's joint height with its height above the sole replaced
    by the rig's joint's. Horizontally the toe (the ball of the foot, what stands on a stair's
    tread) is SMPL's and the heel is moved along toe -> heel by the ratio of the feet's rest
    lengths (heel to toe, rig / SMPL): a longer foot reaches further back, not into the riser
    ahead. A rig without toe joints gets SMPL's heel position (and NaN toes). With the scene's
    ``surface`` the targets are moved where a foot can stand: where a sole point (straight below
    a target by the rig joint's height) is against a step's side, both slide along the foot off
    it (``_riser_slide``), and a sole point below the surface is raised onto it: where SMPL's
    own foot sinks into a step, its contact point is on the step."""
    jm = setup.jmap.pos
    smpl_rest = SMPL22.rest_positions()
    t = len(smpl_pos)
    heel, toe = np.full((t, 2, 3), np.nan), np.full((t, 2, 3), np.nan)
    for s, side in enumerate(("left", "right")):
        a, f = _IDX[f"{side}_ankle"], _IDX[f"{side}_foot"]
        ha = setup.rest_pos[jm[a], 2] - setup.floor_z
        heel[:, s] = smpl_pos[:, a] + [0.0, 0.0, ha - sole[a]]
        if f not in jm:
            continue
        ht = setup.rest_pos[jm[f], 2] - setup.floor_z
        toe[:, s] = smpl_pos[:, f] + [0.0, 0.0, ht - sole[f]]
        rig_len = np.linalg.norm(setup.rest_pos[jm[f], :2] - setup.rest_pos[jm[a], :2])
        smpl_len = np.linalg.norm(smpl_rest[f, :2] - smpl_rest[a, :2])
        k = rig_len / smpl_len if smpl_len > 1e-6 else 1.0
        heel[:, s, :2] = toe[:, s, :2] + (heel[:, s, :2] - toe[:, s, :2]) * k
    out = {"heel": heel, "toe": toe}
    if surface is None:
        return out
    for s, side in enumerate(("left", "right")):
        a, f = _IDX[f"{side}_ankle"], _IDX[f"{side}_foot"]
        down = {n: np.array([0.0, 0.0, setup.rest_pos[jm[n], 2] - setup.floor_z]) for n in (a, f) if n in jm}
        if f in jm:  # SMPL's foot against a step's side: both points slide off it
            slide, axis = _riser_slide(surface, np.stack([heel[:, s] - down[a], toe[:, s] - down[f]], axis=1))
            heel[:, s] += slide[:, None] * axis
            toe[:, s] += slide[:, None] * axis
        for tgt, n in ((heel, a), (toe, f)):
            if n in down:
                depth = _below_surface(surface, tgt[:, s] - down[n])
                tgt[:, s, 2] += np.where(depth <= STEP_SIDE_M, depth, 0.0)
    return out


def solve(setup: RigSetup, motion: SmplMotion, surface=None) -> RigMotion:
    """The rig's motion for one SMPL22 sample (module doc); ``surface`` a ``SurfaceField`` or None."""
    jm = setup.jmap
    g_pos, g_rot = forward_kinematics(np.asarray(motion.root_pos, np.float64), np.asarray(motion.local_rot, np.float64))
    t = len(g_pos)
    sole = smpl_sole_heights()
    contacts = motion.contacts
    if contacts is None:
        from scenic_usd.motion.contacts import foot_contacts

        contacts = foot_contacts(g_pos[:, list(FOOT_JOINTS)], motion.fps)
    contacts = np.asarray(contacts, np.float64)

    # 1. rotations
    driven = {r: g_rot[:, j] @ (setup.align[j].T @ setup.rest_rot[r]) for j, r in jm.rot.items()}
    w = _fill(setup, driven, t)

    # 2. the root
    lh, rh = _IDX["left_hip"], _IDX["right_hip"]
    hip_mid_s = 0.5 * (g_pos[:, lh] + g_pos[:, rh])
    hip_mid_r = 0.5 * (setup.rest_pos[jm.pos[lh]] + setup.rest_pos[jm.pos[rh]])
    ankle_s = 0.5 * (sole[_IDX["left_ankle"]] + sole[_IDX["right_ankle"]])
    ankle_r = 0.5 * (setup.rest_pos[jm.pos[_IDX["left_ankle"]], 2] + setup.rest_pos[jm.pos[_IDX["right_ankle"]], 2]) \
        - setup.floor_z
    ground = _ground_reference(g_pos, contacts, sole, motion.fps)
    if ground is None:  # never in contact: as if standing
        ground = hip_mid_s[:, 2] - 0.5 * (sole[lh] + sole[rh])
    want = hip_mid_s.copy()
    want[:, 2] = ground + (hip_mid_s[:, 2] - ground - ankle_s) * setup.leg_ratio + ankle_r
    p = setup.pelvis
    o = setup.rest_rot[p].T @ (hip_mid_r - setup.rest_pos[p])
    placed = {p: want - w[:, p] @ o}
    if setup.root_motion:  # the skeleton's root joint (Rigify's, UE's "root") carries the root motion
        _root_motion(setup, driven, placed, want, ground, hip_mid_r, w[:, p])
        w = _fill(setup, driven, t)
    pos = _fk(setup, w, placed)

    # 3. feet
    targets = contact_targets(setup, g_pos, sole, surface)
    report = SolveReport(leg_ratio=setup.leg_ratio, frames=t)
    if surface is not None:  # how far the scene moved SMPL's contact points (out of steps)
        raw = contact_targets(setup, g_pos, sole)
        shift = [np.linalg.norm(targets[k][:, s] - raw[k][:, s], axis=-1)[contacts[:, i] > 0.5]
                 for i, (k, s) in enumerate((("heel", 0), ("heel", 1), ("toe", 0), ("toe", 1)))]
        shift = np.concatenate(shift)
        report.target_shift_cm = float(100 * np.nanmax(shift)) if len(shift) and np.isfinite(shift).any() else 0.0
    ik_input = []
    for s, side in enumerate(("left", "right")):
        ik_input.append(_foot_targets(setup, side, s, pos, w, driven, contacts, targets, surface, report))
    if any(x is not None for x in ik_input):  # the yaw aims changed driven ankles
        w = _fill(setup, driven, t)
        pos = _fk(setup, w, placed)
    for s, side in enumerate(("left", "right")):
        if ik_input[s] is None:
            continue
        ankle_des = ik_input[s]
        jh, jk, ja = (jm.pos[_IDX[f"{side}_{n}"]] for n in ("hip", "knee", "ankle"))
        hinge = np.einsum("tij,j->ti", g_rot[:, _IDX[f"{side}_hip"]], knee_hinge(g_pos, g_rot, side))
        res = two_bone_ik(pos[:, jh], pos[:, jk], pos[:, ja], ankle_des, hinge=hinge)
        report.ik_clamped_frames += int(res.clamped.sum())
        rh_, rk_ = jm.rot[_IDX[f"{side}_hip"]], jm.rot[_IDX[f"{side}_knee"]]
        driven[rh_] = res.thigh_delta @ w[:, rh_]
        driven[rk_] = res.shin_delta @ w[:, rk_]
    w = _fill(setup, driven, t)
    pos = _fk(setup, w, placed)
    _measure(setup, pos, w, contacts, targets, surface, report)
    return _to_skel(setup, w, pos, placed, report, targets)


def _root_motion(setup: RigSetup, driven: dict, placed: dict, hip_mid: np.ndarray, ground: np.ndarray,
                 hip_mid_rest: np.ndarray, pelvis_rot: np.ndarray) -> None:
    """Root motion on the skeleton's root joint, when it is above the pelvis and unmapped: it
    follows the hips on the ground reference (its rest height above the floor kept) and turns
    with the pelvis' heading, so engines and the previewer see where the character is."""
    heading = (pelvis_rot @ setup.rest_rot[setup.pelvis].T) @ setup.forward
    yaw = np.unwrap(np.arctan2(heading[:, 1], heading[:, 0]) - _yaw(setup.forward))
    rz = _rz(yaw)
    driven[0] = rz @ setup.rest_rot[0]
    off = setup.rest_pos[0] - hip_mid_rest
    root = hip_mid + rz @ np.array([off[0], off[1], 0.0])
    root[:, 2] = ground + (setup.rest_pos[0, 2] - setup.floor_z)
    placed[0] = root


def _sole_points(setup: RigSetup, ankle: np.ndarray, w: np.ndarray, ja: int, jt: int | None) -> np.ndarray:
    """(T, S, 3) the heel sole point (below the ankle, on the floor at rest, carried by the ankle)
    and the ball sole point (below the toe joint, carried by the toe) with the ankle at ``ankle``."""
    a = setup.rest_pos[ja]
    heel = setup.rest_rot[ja].T @ np.array([0.0, 0.0, setup.floor_z - a[2]])
    pts = [ankle + w[:, ja] @ heel]
    if jt is not None:
        b = setup.rest_pos[jt]
        toe = setup.rest_rot[ja].T @ (b - a)  # the toe joint in the ankle's frame (rigid when only the ankle is driven)
        ball = setup.rest_rot[jt].T @ np.array([0.0, 0.0, setup.floor_z - b[2]])
        pts.append(ankle + w[:, ja] @ toe + w[:, jt] @ ball)
    return np.stack(pts, axis=1)


def _below_surface(surface, pts: np.ndarray) -> np.ndarray:
    """(...,) how far each point is below the walkable surface (0 above it or off the field)."""
    flat = pts.reshape(-1, 3)
    h = np.asarray(surface.height_below(flat + [0.0, 0.0, SOLE_QUERY_UP_M]), np.float64)
    depth = np.where(np.isfinite(h), h - flat[:, 2], 0.0)
    return np.maximum(depth, 0.0).reshape(pts.shape[:-1])


def _foot_targets(setup, side, s, pos, w, driven, contacts, targets, surface, report):
    """Step 3 for one leg: aims the driven foot joints (in ``driven``) and returns the (T, 3)
    ankle targets, or None when the leg is never in contact and no surface is given."""
    jm = setup.jmap
    ja = jm.pos[_IDX[f"{side}_ankle"]]
    jt = jm.pos.get(_IDX[f"{side}_foot"])
    ch = contacts[:, s] > 0.5
    ct = contacts[:, 2 + s] > 0.5 if jt is not None else np.zeros(len(ch), bool)
    heel, toe = targets["heel"][:, s], targets["toe"][:, s]
    on = ch | ct
    if not on.any() and surface is None:
        return None
    if jt is not None and on.any():  # turn the foot about the vertical so heel -> toe points where SMPL's does
        v_rig = pos[:, jt, :2] - pos[:, ja, :2]
        v_tgt = toe[:, :2] - heel[:, :2]
        ang = np.arctan2(v_rig[:, 0] * v_tgt[:, 1] - v_rig[:, 1] * v_tgt[:, 0], (v_rig * v_tgt).sum(1))
        ok = on & (np.linalg.norm(v_rig, axis=1) > 0.01) & (np.linalg.norm(v_tgt, axis=1) > 0.01)
        if ok.any():
            ang = np.unwrap(np.where(ok, ang, 0.0))
            theta = _interp_frames(ang, ok)
            _turn_foot(setup, ja, _rz(theta), driven, pos, w)
    ankle = pos[:, ja]
    tgt = np.where(ch[:, None], heel, np.nan)
    if jt is not None:
        foot = pos[:, jt] - ankle
        from_toe = toe - foot
        tgt = np.where((ch & ct)[:, None], 0.5 * (heel + from_toe), np.where(ct[:, None] & ~ch[:, None], from_toe, tgt))
    offset = _interp_frames(np.where(on[:, None], tgt - ankle, 0.0), on)
    want = ankle + offset
    if surface is not None:
        soles = lambda at: _sole_points(setup, at, w, ja, jt)  # noqa: E731
        want = _clear_steps(surface, want, soles, on, report)
        if jt is not None:
            _toes_up(setup, surface, want, soles, on, ja, driven, pos, w, report)
        sole_pts = soles(want)
        lift = np.maximum(_below_surface(surface, sole_pts).max(axis=1) - SINK_TOL_M, 0.0)
        report.lifted_frames += int((lift > 1e-4).sum())
        if lift.any():
            want = want + _settle(lift, on)[:, None] * [0.0, 0.0, 1.0]
    return want


def _turn_foot(setup: RigSetup, ja: int, rot: np.ndarray, driven: dict, pos: np.ndarray, w: np.ndarray) -> None:
    """Turn the foot (the ankle's subtree) by world rotations ``rot`` (T, 3, 3) about the ankle:
    in ``driven`` (what the solve keeps) and in this pass's ``pos`` and ``w``."""
    sub = setup.subtree(ja)
    for k in sub:
        if k in driven:
            driven[k] = rot @ driven[k]
    pos[:, sub] = pos[:, ja:ja + 1] + np.einsum("tij,tkj->tki", rot, pos[:, sub] - pos[:, ja:ja + 1])
    w[:, sub] = rot[:, None] @ w[:, sub]


def _toes_up(setup, surface, want, soles, on, ja, driven, pos, w, report) -> None:
    """Pitch the foot up about the ankle where its ball sole point would sink into the surface
    (a longer or lower foot than SMPL's copying a toe-down pose), by the angle that lifts the
    ball onto it (at most 30 deg; ``_settle``d); steps' sides are left to the lift."""
    pts = soles(want)
    depth = _below_surface(surface, pts)
    need = np.where(depth[:, 1] <= STEP_SIDE_M, depth[:, 1] - SINK_TOL_M, 0.0)
    if not (need > 0).any():
        return
    fwd = pts[:, 1] - want
    fwd[:, 2] = 0.0
    reach = np.maximum(np.linalg.norm(fwd, axis=1), 1e-3)
    phi = _settle(np.arcsin(np.clip(np.maximum(need, 0.0) / reach, 0.0, 0.5)), on)
    axis = np.cross(fwd / reach[:, None], [0.0, 0.0, 1.0])  # foot direction x up: a positive turn lifts the toes
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-9)
    from scenic_usd.body.ik import axis_angle_matrix

    _turn_foot(setup, ja, axis_angle_matrix(axis, phi), driven, pos, w)
    report.pitched_frames += int((phi > 1e-4).sum())


def _settle(raw: np.ndarray, on: np.ndarray, n: int = 5, ramp: int = 3) -> np.ndarray:
    """A correction (T,) >= 0 made smooth where it may spread: a running maximum then a running
    mean over ``n`` frames (smooth and >= ``raw`` everywhere), eased in over ``ramp`` frames from
    the contact frames ``on``, which keep their own (``raw``): a swinging foot's large fix does
    not move a neighbouring standing foot off its contact."""
    from scipy.ndimage import distance_transform_edt, maximum_filter1d, uniform_filter1d

    smooth = uniform_filter1d(maximum_filter1d(raw, n, mode="nearest"), n, mode="nearest")
    if not on.any():
        return smooth
    away = distance_transform_edt(~on) if (~on).any() else np.zeros(len(on))
    return raw + np.clip(away / ramp, 0.0, 1.0) * (smooth - raw)


def _riser_slide(surface, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(slide (T,), axis (T, 3)): how far to move a foot along its heel -> ball line (``axis``,
    horizontal) so that neither sole point of ``pts`` (T, 2, 3: heel, ball) is against a step's
    side, i.e. more than ``STEP_SIDE_M`` below the surface at its (x, y): back for the ball, ahead
    for the heel; the least distance up to ``MAX_SLIDE_M`` (1 cm steps, then bisection), 0 where
    nothing is against a step or both points are."""
    axis = pts[:, 1] - pts[:, 0]
    axis[:, 2] = 0.0
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-9)
    slide = np.zeros(len(pts))
    deep = _below_surface(surface, pts) > STEP_SIDE_M
    for sign, hit, k in ((-1.0, deep[:, 1] & ~deep[:, 0], 1), (1.0, deep[:, 0] & ~deep[:, 1], 0)):
        clears = lambda idx, d: _below_surface(surface, pts[idx, k] + sign * d[:, None] * axis[idx]) <= STEP_SIDE_M  # noqa: E731
        todo = hit.copy()
        for d in np.arange(SLIDE_STEP_M, MAX_SLIDE_M + 1e-9, SLIDE_STEP_M):
            if not todo.any():
                break
            idx = np.flatnonzero(todo)
            idx = idx[clears(idx, np.full(len(idx), d))]
            lo, hi = np.full(len(idx), d - SLIDE_STEP_M), np.full(len(idx), d)
            for _ in range(5):  # bisect down to SLIDE_STEP_M / 32
                mid = 0.5 * (lo + hi)
                ok = clears(idx, mid)
                hi, lo = np.where(ok, mid, hi), np.where(ok, lo, mid)
            slide[idx] = sign * hi
            todo[idx] = False
    return slide, axis


def _clear_steps(surface, want: np.ndarray, soles, on: np.ndarray, report) -> np.ndarray:
    """Slide a foot off a step's side (``_riser_slide``: a longer foot than SMPL's reaching past
    a tread's edge, a swinging foot catching a nosing), ``_settle``d."""
    pts = soles(want)
    if pts.shape[1] < 2:
        return want
    slide, axis = _riser_slide(surface, pts)
    if not slide.any():
        return want
    report.slid_frames += int((slide != 0).sum())
    slide = _settle(np.maximum(slide, 0), on) - _settle(np.maximum(-slide, 0), on)
    return want + slide[:, None] * axis


def _measure(setup, pos, w, contacts, targets, surface, report: SolveReport) -> None:
    jm = setup.jmap
    heel_err, toe_err, sink = [], [], []
    for s, side in enumerate(("left", "right")):
        ja = jm.pos[_IDX[f"{side}_ankle"]]
        jt = jm.pos.get(_IDX[f"{side}_foot"])
        ch = contacts[:, s] > 0.5
        heel_err.append(np.linalg.norm(pos[ch, ja] - targets["heel"][ch, s], axis=-1))
        if jt is not None:
            ct = contacts[:, 2 + s] > 0.5
            toe_err.append(np.linalg.norm(pos[ct, jt] - targets["toe"][ct, s], axis=-1))
        if surface is not None:
            pts = _sole_points(setup, pos[:, ja], w, ja, jt)
            sink.append(_below_surface(surface, pts).ravel())
    he, te = np.concatenate(heel_err), np.concatenate(toe_err) if toe_err else np.zeros(0)
    report.heel_error_cm = float(100 * he.max()) if len(he) else 0.0
    report.heel_error_mean_cm = float(100 * he.mean()) if len(he) else 0.0
    report.toe_error_cm = float(100 * te.max()) if len(te) else 0.0
    report.toe_error_mean_cm = float(100 * te.mean()) if len(te) else 0.0
    report.sink_cm = float(100 * np.concatenate(sink).max()) if sink else None


def _to_skel(setup: RigSetup, w, pos, placed, report, targets) -> RigMotion:
    """Character-space world rotations and the placed joints' positions -> local transforms in
    the rig's skeleton space (rest translations and scales kept; the placed joints' -- the
    pelvis', the root's with root motion -- translations animated)."""
    rig = setup.rig
    t, k = w.shape[:2]
    rot = np.empty_like(w)
    for j, p in enumerate(rig.parents):
        rot[:, j] = setup.rot_s.T @ w[:, j] if p < 0 else np.swapaxes(w[:, p], -1, -2) @ w[:, j]
    rot = polar(rot)
    local = np.zeros((t, k, 4, 4))
    local[..., :3, :3] = rot * setup.scales[None, :, None, :]
    local[..., :3, 3] = setup.rest_trans
    local[..., 3, 3] = 1.0
    inv_s = np.linalg.inv(rig.skel_to_char)
    skel = np.empty_like(local)
    for j, p in enumerate(rig.parents):
        if j in placed:
            at = placed[j] @ inv_s[:3, :3].T + inv_s[:3, 3]
            if p >= 0:
                inv_p = np.linalg.inv(skel[:, p])
                at = np.einsum("tij,tj->ti", inv_p[:, :3, :3], at) + inv_p[:, :3, 3]
            local[:, j, :3, 3] = at
        skel[:, j] = local[:, j] if p < 0 else skel[:, p] @ local[:, j]
    return RigMotion(translations=local[..., :3, 3].copy(), rotations=rot, scales=setup.scales, skel=skel,
                     positions=pos, report=report, targets=targets)
