"""Motion arrays → a UsdSkel layer: SkelRoot, Skeleton, SkelAnimation and the skinned body.

One layer holds one motion sample of one character, under ``/Character`` (its defaultPrim),
so a stage can payload it into a ``motionSample`` variant. The layer also carries the
root-layer metadata (USD ignores it in sublayers and payloads, but a user may open the
layer on its own).

UsdSkel details that matter (see the brief in schemas/README.md):
- joints are ordered parents first and named by their path (``pelvis/left_hip/...``);
- translations, rotations and scales are authored together at every frame: a missing
  component silently falls back to the rest pose;
- ``Vt.QuatfArray.FromNumpy`` takes (x, y, z, w); our quaternions are (w, x, y, z);
- time samples are bulk-written through the Sdf API inside one ``Sdf.ChangeBlock``;
- each joint's quaternions stay on one hemisphere over time (``hemisphere_continuous``);
- extents are per frame, from the posed body; ``/Character``'s extentsHint spans the sample.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdSkel, Vt

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.proxy import BodyProxy
from scenic_usd.body.rotations import matrix_to_quaternion
from scenic_usd.body.skeleton import SMPL22, Skeleton
from scenic_usd.stage import scene as stage_scene
from scenic_usd.stage.apischemas import apply_api, schema_attr, set_attr
from scenic_usd.stage.contract import FPS, author_root_metadata, export_layer
from scenic_usd.stage.prims import define_mesh

CHARACTER_ROOT = Sdf.Path("/Character")
SKEL_ROOT = CHARACTER_ROOT.AppendChild("Motion")
SKELETON = SKEL_ROOT.AppendChild("Skeleton")
ANIMATION = SKEL_ROOT.AppendChild("Animation")
BODY = SKEL_ROOT.AppendChild("Body")
BODY_COLOR = (0.35, 0.55, 0.85)  # displayColor of the skinned body

MOTION_API = "ScenicMotionAPI"
TEXT_API = stage_scene.TEXT_API
MOTION_END_KEY = "scenic_usd:motionEndTimeCode"  # customData key path: the sample's own last frame


@dataclass
class MotionProvenance:
    model_id: str = ""
    model_hash: str = ""
    seed: int = 0
    steps: int = 0
    sampler: str = ""
    text_guidance: float = 1.0
    physics_guidance: bool = False
    tool_version: str = ""


@dataclass
class SkelMotion:
    """What the writer needs: internal metres, Z up, frames at ``fps``."""

    root_pos: np.ndarray  # (T, 3)
    local_rot: np.ndarray  # (T, J, 3, 3)
    contacts: np.ndarray | None = None  # (T, 4) left heel, right heel, left toe, right toe
    texts: list[tuple[str, int, int]] = field(default_factory=list)  # (text, first frame, last frame)
    fps: float = FPS

    def __post_init__(self):
        # Plain ndarray copies: memory-mapped inputs expose a buffer format USD's Vt refuses.
        self.root_pos = np.array(self.root_pos, dtype=np.float64)
        self.local_rot = np.array(self.local_rot, dtype=np.float64)
        if self.contacts is not None:
            self.contacts = np.array(self.contacts, dtype=np.float32)
        t = len(self.root_pos)
        if t == 0 or self.root_pos.shape != (t, 3) or self.local_rot.shape[0] != t or self.local_rot.shape[2:] != (3, 3):
            raise ValueError(f"motion arrays have inconsistent shapes {self.root_pos.shape}, {self.local_rot.shape}")
        if not (np.isfinite(self.root_pos).all() and np.isfinite(self.local_rot).all()):
            raise ValueError("motion arrays contain NaN or infinite values")

    @property
    def num_frames(self) -> int:
        return len(self.root_pos)


def text_ranges(texts) -> list[tuple[str, int, int]]:
    """Per-frame texts → (text, first frame, last frame) runs, as ScenicTextAnnotationAPI stores them."""
    out: list[tuple[str, int, int]] = []
    for i, t in enumerate(texts):
        t = str(t)
        if out and out[-1][0] == t:
            out[-1] = (t, out[-1][1], i)
        else:
            out.append((t, i, i))
    return out


def joint_paths(skeleton: Skeleton = SMPL22) -> list[str]:
    paths: list[str] = []
    for j, name in enumerate(skeleton.names):
        p = skeleton.parents[j]
        paths.append(name if p < 0 else f"{paths[p]}/{name}")
    return paths


def _matrix(translation) -> Gf.Matrix4d:
    m = Gf.Matrix4d(1.0)
    m.SetTranslateOnly(Gf.Vec3d(*[float(v) for v in translation]))
    return m


def author_skel_motion(
    stage: Usd.Stage,
    motion: SkelMotion,
    body: BodyProxy,
    prov: MotionProvenance,
    skeleton: Skeleton = SMPL22,
    root: Sdf.Path = CHARACTER_ROOT,
    mesh_override: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    hold_until: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Author the character under ``root`` on ``stage``'s edit target; returns the (min, max)
    corners of the posed body over every frame.

    The body mesh and the SkelRoot carry an extent per frame (from the posed body). With
    ``hold_until`` past the last frame, every time-sampled attribute gets one more sample there
    equal to the last frame's, so a sample shorter than the shot holds its last pose.

    ``mesh_override`` = (vertices_bind (V, 3), faces (F, 3), joint_indices (V, K), joint_weights
    (V, K)) replaces the rigid proxy (a user's SMPL mesh with linear blend weights).
    """
    skel_root_path = root.AppendChild(SKEL_ROOT.name)
    skel_path = skel_root_path.AppendChild(SKELETON.name)
    anim_path = skel_root_path.AppendChild(ANIMATION.name)
    body_path = skel_root_path.AppendChild(BODY.name)
    n_frames, n_joints = motion.num_frames, skeleton.num_joints
    if motion.local_rot.shape[1] != n_joints:
        raise ValueError(f"motion has {motion.local_rot.shape[1]} joints, skeleton {n_joints}")

    rest_world = body.joints_rest  # bind pose: identity rotations, pelvis where the feet touch z = 0
    offsets = np.asarray(skeleton.offsets, dtype=np.float64)
    paths = joint_paths(skeleton)

    UsdGeom.Xform.Define(stage, root)
    skel_root = UsdSkel.Root.Define(stage, skel_root_path)
    skel = UsdSkel.Skeleton.Define(stage, skel_path)
    anim = UsdSkel.Animation.Define(stage, anim_path)

    skel.CreateJointsAttr().Set(Vt.TokenArray(paths))
    skel.CreateJointNamesAttr().Set(Vt.TokenArray(list(skeleton.names)))
    skel.CreateBindTransformsAttr().Set(Vt.Matrix4dArray([_matrix(p) for p in rest_world]))
    rest_local = [rest_world[0]] + [offsets[j] for j in range(1, n_joints)]
    skel.CreateRestTransformsAttr().Set(Vt.Matrix4dArray([_matrix(p) for p in rest_local]))
    UsdGeom.Imageable(skel).CreatePurposeAttr().Set(UsdGeom.Tokens.guide)
    anim.CreateJointsAttr().Set(Vt.TokenArray(paths))

    binding = UsdSkel.BindingAPI.Apply(skel.GetPrim())
    binding.CreateAnimationSourceRel().SetTargets([anim_path])
    root_binding = UsdSkel.BindingAPI.Apply(skel_root.GetPrim())
    root_binding.CreateSkeletonRel().SetTargets([skel_path])

    # Body mesh, skinned in the bind pose.
    if mesh_override is None:
        verts, faces = body.vertices_rest, body.faces
        joint_idx = body.vertex_joint.reshape(-1, 1)
        joint_w = np.ones_like(joint_idx, dtype=np.float32)
    else:
        verts, faces, joint_idx, joint_w = mesh_override
    mesh = define_mesh(stage, body_path, verts, np.full(len(faces), 3, np.int32), np.asarray(faces).reshape(-1),
                       display_color=BODY_COLOR, animated_extent=True)  # extent time-sampled below, from the posed body
    mesh_binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    mesh_binding.CreateSkeletonRel().SetTargets([skel_path])
    k = joint_idx.shape[1]
    mesh_binding.CreateJointIndicesPrimvar(False, k).Set(Vt.IntArray.FromNumpy(np.ascontiguousarray(joint_idx.reshape(-1), np.int32)))
    mesh_binding.CreateJointWeightsPrimvar(False, k).Set(Vt.FloatArray.FromNumpy(np.ascontiguousarray(joint_w.reshape(-1), np.float32)))
    mesh_binding.CreateGeomBindTransformAttr().Set(Gf.Matrix4d(1.0))

    # Provenance and texts on the SkelRoot.
    prim = skel_root.GetPrim()
    apply_api(prim, MOTION_API)
    set_attr(prim, "scenic:motion:modelId", prov.model_id)
    set_attr(prim, "scenic:motion:modelHash", prov.model_hash)
    set_attr(prim, "scenic:motion:seed", int(prov.seed))
    set_attr(prim, "scenic:motion:steps", int(prov.steps))
    set_attr(prim, "scenic:motion:sampler", prov.sampler)
    set_attr(prim, "scenic:motion:textGuidance", float(prov.text_guidance))
    set_attr(prim, "scenic:motion:physicsGuidance", bool(prov.physics_guidance))
    set_attr(prim, "scenic:motion:toolVersion", prov.tool_version)
    stage_scene.author_texts(prim, [t for t, _, _ in motion.texts], [(a, b) for _, a, b in motion.texts],
                             [""] * len(motion.texts))

    # Per-frame values, computed up front in numpy.
    glob_pos, glob_rot = forward_kinematics(motion.root_pos, motion.local_rot, skeleton)
    if mesh_override is None:
        lo, hi = _proxy_bounds(body, glob_rot, glob_pos)
    else:
        lo, hi = _skinned_bounds(verts, joint_idx, joint_w, rest_world, glob_rot, glob_pos)
    shot_lo, shot_hi = lo.min(axis=0), hi.max(axis=0)

    quats = hemisphere_continuous(matrix_to_quaternion(motion.local_rot))  # (T, J, 4) as (w, x, y, z)
    xyzw = np.ascontiguousarray(quats[..., [1, 2, 3, 0]], dtype=np.float32)
    translations = np.broadcast_to(offsets, (n_frames, n_joints, 3)).copy()
    translations[:, 0] = motion.root_pos
    translations = translations.astype(np.float32)
    scales = Vt.Vec3hArray.FromNumpy(np.ones((n_joints, 3), dtype=np.float16))
    contacts = None if motion.contacts is None else np.asarray(motion.contacts, np.float32)
    extents = np.ascontiguousarray(np.stack([lo, hi], axis=1), dtype=np.float32)  # (T, 2, 3)

    t_attr = anim.CreateTranslationsAttr()
    r_attr = anim.CreateRotationsAttr()
    s_attr = anim.CreateScalesAttr()
    c_attr = schema_attr(prim, "scenic:motion:footContacts")
    e_mesh = mesh.GetExtentAttr()
    e_root = skel_root.CreateExtentAttr()
    target = stage.GetEditTarget()
    layer = target.GetLayer()
    spec = {name: target.MapToSpecPath(a.GetPath())
            for name, a in (("t", t_attr), ("r", r_attr), ("s", s_attr), ("c", c_attr), ("em", e_mesh), ("er", e_root))}
    # A sample shorter than the shot holds its last pose: the last frame's values again at hold_until.
    frames = [(float(f), f) for f in range(n_frames)]
    if hold_until is not None and hold_until > n_frames - 1:
        frames.append((float(hold_until), n_frames - 1))
    with Sdf.ChangeBlock():
        for tc, f in frames:
            layer.SetTimeSample(spec["t"], tc, Vt.Vec3fArray.FromNumpy(translations[f]))
            layer.SetTimeSample(spec["r"], tc, Vt.QuatfArray.FromNumpy(xyzw[f]))
            layer.SetTimeSample(spec["s"], tc, scales)
            extent = Vt.Vec3fArray.FromNumpy(extents[f])
            layer.SetTimeSample(spec["em"], tc, extent)
            layer.SetTimeSample(spec["er"], tc, extent)
            if contacts is not None:
                layer.SetTimeSample(spec["c"], tc, Vt.FloatArray.FromNumpy(contacts[f]))
    return shot_lo, shot_hi


def hemisphere_continuous(quats) -> np.ndarray:
    """(T, J, 4) quaternions -> the same rotations with each joint's quaternions kept on one
    hemisphere over time: q_t is negated when dot(q_t, q_t-1) < 0 (after q_t-1's own flip), so
    a heading crossing 180 degrees does not jump from q to -q and tools that interpolate
    components (retiming, game engines) do not spin the character."""
    q = np.array(quats, dtype=np.float64)
    if len(q) < 2:
        return q
    dots = np.einsum("tjc,tjc->tj", q[1:], q[:-1])
    sign = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    q[1:] *= sign[..., None]
    return q


def _proxy_bounds(body: BodyProxy, glob_rot, glob_pos, chunk: int = 64):
    """Per-frame (T, 3) min and max of the posed proxy body, a chunk of frames at a time: posed
    all at once, a 1,231-frame shot held 0.2 GB of points (peak memory grew with the shot)."""
    lo, hi = [], []
    for a in range(0, len(glob_rot), chunk):
        posed = np.asarray(body.pose(glob_rot[a:a + chunk], glob_pos[a:a + chunk]), dtype=np.float64)
        lo.append(posed.min(axis=1))
        hi.append(posed.max(axis=1))
    return np.concatenate(lo), np.concatenate(hi)


def _skinned_bounds(verts, joint_idx, joint_w, rest_world, glob_rot, glob_pos, chunk: int = 64):
    """Per-frame (T, 3) min and max of a linear-blend-skinned mesh, as UsdSkel poses it: the bind
    transforms are translations to ``rest_world`` and the geomBindTransform is the identity."""
    verts = np.asarray(verts, np.float64)
    idx = np.asarray(joint_idx, np.int64).reshape(len(verts), -1)
    w = np.asarray(joint_w, np.float64).reshape(len(verts), -1)
    local = verts[:, None, :] - np.asarray(rest_world, np.float64)[idx]  # (V, K, 3)
    rot, pos = np.asarray(glob_rot, np.float64), np.asarray(glob_pos, np.float64)
    lo, hi = [], []
    for a in range(0, len(rot), chunk):
        r, p = rot[a:a + chunk][:, idx], pos[a:a + chunk][:, idx]  # (t, V, K, 3, 3), (t, V, K, 3)
        pts = (w[None, ..., None] * (np.einsum("tvkab,vkb->tvka", r, local) + p)).sum(axis=2)
        lo.append(pts.min(axis=1))
        hi.append(pts.max(axis=1))
    return np.concatenate(lo), np.concatenate(hi)


def write_motion_layer(
    path: str | os.PathLike,
    motion: SkelMotion,
    body: BodyProxy,
    prov: MotionProvenance,
    skeleton: Skeleton = SMPL22,
    mesh_override=None,
    hold_until: int | None = None,
) -> Path:
    """Write one sample as its own layer (usdc or usda by extension), atomically.

    ``/Character`` is a model (kind ``component``) whose ``extentsHint`` bounds the posed body
    over every frame. ``hold_until`` is the shot's last frame when this sample is shorter: the
    sample then holds its last pose to there (schemas/README.md), its layer spans the shot, and
    ``customData.scenic_usd.motionEndTimeCode`` on ``/Character`` says where its own motion ends."""
    path = Path(path)
    layer = Sdf.Layer.CreateAnonymous(path.suffix)
    stage = Usd.Stage.Open(layer)
    last = motion.num_frames - 1
    end = max(last, hold_until) if hold_until is not None else last
    author_root_metadata(layer, 0, end)
    lo, hi = author_skel_motion(stage, motion, body, prov, skeleton, CHARACTER_ROOT, mesh_override, hold_until)
    character = stage.GetPrimAtPath(CHARACTER_ROOT)
    Usd.ModelAPI(character).SetKind(Kind.Tokens.component)
    UsdGeom.ModelAPI(character).SetExtentsHint(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
    character.SetCustomDataByKey(MOTION_END_KEY, float(last))
    stage.SetDefaultPrim(character)
    return export_layer(layer, path)
