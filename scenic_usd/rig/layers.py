"""The stage side of retargeting: reading a shot's SMPL samples, writing the rig's animation
layers and composing the shot layer that shows the rig.

Reading (``read_shot``): every ``motionSample`` variant of ``/World/Character``, selected in
turn on the session layer (the file is only read): the SMPL SkelAnimation bound to
``/World/Character/Motion/Skeleton`` at integer frames up to the sample's own end
(``scenic_usd:motionEndTimeCode``), and its ``scenic:motion:footContacts``.

One **animation layer** per sample (``write_animation_layer``), defaultPrim ``/Rig`` (an
``over``, payloaded onto ``/World/Character/Rig`` by the sample's variant)::

    over "Rig"
        def SkelAnimation "Animation"       joints = the rig's; translations, rotations, scales every frame
        over "<model>"/.../"<Skeleton>"     SkelBindingAPI, skel:animationSource = </Rig/Animation>
        over "<model>"/.../"<SkelRoot>"     extent per frame (the skinned meshes, UsdSkel's own skinning)

As the SMPL layers do (``stage.skel_writer``): translations, rotations and scales are authored
together at every frame, quaternions (x, y, z, w) go through ``Vt.QuatfArray.FromNumpy``, each
joint's stay on one hemisphere over time, samples are bulk-written with Sdf in one
``Sdf.ChangeBlock``, and a sample shorter than the shot holds its last pose with one more time
sample at the shot's end.

The **shot layer** (``compose_rig_shot``) sublayers the shot and adds, under
``/World/Character``: ``Rig`` (an Xform whose ``xformOp:transform`` takes the rig file's units
and up axis to metres, Z up) holding ``<model>``, a reference to the rig's prim; in each
``motionSample`` variant a payload of that sample's animation layer onto ``Rig``; an ``over``
of the SMPL proxy ``Motion`` with ``visibility = invisible`` (hidden, not deleted); and the
character's ``extentsHint`` over the rig's samples. The variants and their selection stay the
shot's.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdSkel, Vt

from scenic_usd.body.rotations import matrix_to_quaternion
from scenic_usd.body.skeleton import SMPL22
from scenic_usd.errors import InputError
from scenic_usd.rig.rig import Rig
from scenic_usd.rig.solve import RigMotion, SmplMotion
from scenic_usd.stage.contract import CHARACTER, author_root_metadata, export_layer, open_stage
from scenic_usd.stage.skel_writer import SKEL_ROOT, hemisphere_continuous, joint_paths
from scenic_usd.stage.summary import MOTION_VARIANT_SET

__all__ = ["ShotSample", "Shot", "read_shot", "write_animation_layer", "compose_rig_shot", "RIG_PRIM", "ANIMATION",
           "MOTION_END_KEY"]

RIG_PRIM = CHARACTER.AppendChild("Rig")
LAYER_ROOT = Sdf.Path("/Rig")
ANIMATION = LAYER_ROOT.AppendChild("Animation")
MOTION_END_KEY = "scenic_usd:motionEndTimeCode"
CONTACT_ATTR = "scenic:motion:footContacts"
WRITE_CHUNK = 64  # frames per progress event while writing


@dataclass
class ShotSample:
    variant: str
    motion: SmplMotion
    end: int  # the sample's own last frame


@dataclass
class Shot:
    path: Path
    stage: Usd.Stage
    samples: list[ShotSample]
    selected: str | None
    start: float
    end: float

    def surface(self):
        """The walkable surface of the shot's scene, or None when it has none."""
        from scenic_usd.stage.surface import surface_for_stage

        try:
            return surface_for_stage(self.stage)
        except InputError:
            return None


def read_shot(path: str | os.PathLike) -> Shot:
    """The shot's SMPL samples (module doc). InputError when it has none."""
    where = os.fspath(path)
    stage = open_stage(where)
    prim = stage.GetPrimAtPath(CHARACTER)
    if not prim or not prim.GetVariantSets().HasVariantSet(MOTION_VARIANT_SET):
        raise InputError(where, f"no motion samples ('{MOTION_VARIANT_SET}' variants on {CHARACTER}): "
                                f"run 'scenic-usd generate' on it first")
    vset = prim.GetVariantSets().GetVariantSet(MOTION_VARIANT_SET)
    names = sorted(vset.GetVariantNames())
    selected = vset.GetVariantSelection() or None
    fps = stage.GetTimeCodesPerSecond() or 30.0
    shot_end = stage.GetEndTimeCode()
    want = joint_paths(SMPL22)
    samples = []
    for name in names:
        with Usd.EditContext(stage, stage.GetSessionLayer()):
            vset.SetVariantSelection(name)
        skel_prim = stage.GetPrimAtPath(CHARACTER.AppendChild(SKEL_ROOT.name).AppendChild("Skeleton"))
        root_prim = skel_prim.GetParent() if skel_prim else None
        what = f"{where}: sample {name}"
        if not skel_prim or not skel_prim.IsA(UsdSkel.Skeleton):
            raise InputError(what, f"no SMPL skeleton at {CHARACTER}/Motion/Skeleton")
        source = UsdSkel.BindingAPI(skel_prim).GetAnimationSourceRel().GetForwardedTargets() \
            if skel_prim.HasAPI(UsdSkel.BindingAPI) else []
        anim = UsdSkel.Animation(stage.GetPrimAtPath(source[0])) if source else None
        if not anim:
            raise InputError(what, "the SMPL skeleton has no SkelAnimation bound")
        joints = [str(j) for j in (anim.GetJointsAttr().Get() or [])]
        if joints != want:
            raise InputError(what, f"the animation is not SMPL22's 22 joints (it has {len(joints)})")
        own_end = prim.GetCustomDataByKey(MOTION_END_KEY)
        end = int(round(own_end)) if own_end is not None else int(shot_end)
        frames = range(0, end + 1)
        tr = np.array([np.asarray(anim.GetTranslationsAttr().Get(float(f)), np.float64) for f in frames])
        q = np.array([np.asarray(anim.GetRotationsAttr().Get(float(f)), np.float64) for f in frames])
        if tr.shape != (len(frames), 22, 3) or q.shape != (len(frames), 22, 4):
            raise InputError(what, "the SMPL animation does not have a value at every frame")
        rot = _quat_matrix(q[..., [3, 0, 1, 2]])
        contacts = None
        attr = root_prim.GetAttribute(CONTACT_ATTR) if root_prim else None
        if attr and attr.HasValue():
            vals = [attr.Get(float(f)) for f in frames]
            if all(v is not None and len(v) == 4 for v in vals):
                contacts = np.asarray([list(v) for v in vals], np.float64)
        samples.append(ShotSample(name, SmplMotion(tr[:, 0], rot, contacts, fps), end))
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        vset.ClearVariantSelection()
    if not samples:
        raise InputError(where, f"the '{MOTION_VARIANT_SET}' variant set has no samples")
    return Shot(Path(where).resolve(), stage, samples, selected, stage.GetStartTimeCode(), shot_end)


def _quat_matrix(wxyz: np.ndarray) -> np.ndarray:
    from scenic_usd.body.rotations import quaternion_to_matrix

    return quaternion_to_matrix(np.ascontiguousarray(wxyz))


# --------------------------------------------------------------------------- animation layer


def model_name(rig: Rig) -> str:
    from scenic_usd.stage.prims import child_name

    return child_name(rig.ref_prim.name, "Character")


def _in_layer(rig: Rig, path: Sdf.Path) -> Sdf.Path:
    """A prim of the rig file at its place under /Rig/<model> (the animation layer's namespace)."""
    return LAYER_ROOT.AppendChild(model_name(rig)).AppendPath(path.MakeRelativePath(rig.ref_prim))


def write_animation_layer(path: str | os.PathLike, rig: Rig, motion: RigMotion, shot_end: int,
                          info: dict | None = None, progress: Callable[[int], None] | None = None) -> tuple[Path, np.ndarray]:
    """Write one sample's rig animation (module doc) atomically; returns (path, (2, 3) bounds of
    the skinned rig over the sample in character space)."""
    path = Path(path)
    layer = Sdf.Layer.CreateAnonymous(path.suffix)
    stage = Usd.Stage.Open(layer)
    n = len(motion.translations)
    last = n - 1
    end = max(last, shot_end)
    author_root_metadata(layer, 0, end)
    top = stage.OverridePrim(LAYER_ROOT)
    stage.SetDefaultPrim(top)
    anim = UsdSkel.Animation.Define(stage, ANIMATION)
    anim.CreateJointsAttr().Set(Vt.TokenArray(rig.joints))
    skel = stage.OverridePrim(_in_layer(rig, rig.skeleton))
    UsdSkel.BindingAPI.Apply(skel).CreateAnimationSourceRel().SetTargets([ANIMATION])
    root = stage.OverridePrim(_in_layer(rig, rig.skel_root))
    e_attr = UsdGeom.Boundable(root).CreateExtentAttr()
    if info:
        anim.GetPrim().SetCustomDataByKey("scenic_usd:retarget", info)
    top.SetCustomDataByKey(MOTION_END_KEY, float(last))

    quats = hemisphere_continuous(matrix_to_quaternion(np.ascontiguousarray(motion.rotations)))
    xyzw = np.ascontiguousarray(quats[..., [1, 2, 3, 0]], dtype=np.float32)
    trans = np.ascontiguousarray(motion.translations, dtype=np.float32)
    scales = Vt.Vec3hArray.FromNumpy(np.ascontiguousarray(motion.scales, dtype=np.float16))
    to_root, to_char = rig.skel_to_skel_root, rig.skel_to_char
    ext_root = np.empty((n, 2, 3), np.float32)
    lo_c, hi_c = np.full(3, np.inf), np.full(3, -np.inf)
    for f in range(n):
        pts = rig.skinned_points(motion.skel[f])
        if pts:
            p = np.concatenate(pts)
        else:
            p = motion.skel[f][:, :3, 3]
        pr = p @ to_root[:3, :3].T + to_root[:3, 3]
        pc = p @ to_char[:3, :3].T + to_char[:3, 3]
        ext_root[f] = pr.min(0), pr.max(0)
        lo_c, hi_c = np.minimum(lo_c, pc.min(0)), np.maximum(hi_c, pc.max(0))
        if progress and (f + 1) % WRITE_CHUNK == 0:
            progress(WRITE_CHUNK)
    target = stage.GetEditTarget()
    spec = {k: target.MapToSpecPath(a.GetPath()) for k, a in (
        ("t", anim.CreateTranslationsAttr()), ("r", anim.CreateRotationsAttr()), ("s", anim.CreateScalesAttr()),
        ("e", e_attr))}
    frames = [(float(f), f) for f in range(n)]
    if end > last:
        frames.append((float(end), last))
    with Sdf.ChangeBlock():
        for tc, f in frames:
            layer.SetTimeSample(spec["t"], tc, Vt.Vec3fArray.FromNumpy(trans[f]))
            layer.SetTimeSample(spec["r"], tc, Vt.QuatfArray.FromNumpy(xyzw[f]))
            layer.SetTimeSample(spec["s"], tc, scales)
            layer.SetTimeSample(spec["e"], tc, Vt.Vec3fArray.FromNumpy(ext_root[f]))
    if progress and n % WRITE_CHUNK:
        progress(n % WRITE_CHUNK)
    export_layer(layer, path)
    return path, np.stack([lo_c, hi_c])


# --------------------------------------------------------------------------- shot layer


def compose_rig_shot(output: Path, shot: Shot, rig: Rig, rig_file: Path, samples: list[tuple[str, Path]],
                     bounds: list[np.ndarray]) -> Path:
    """Write the shot layer (module doc) to ``output``, atomically."""
    output = Path(output).resolve()
    base = output.parent
    rel = lambda p: Path(os.path.relpath(Path(p).resolve(), base)).as_posix()  # noqa: E731
    layer = Sdf.Layer.CreateAnonymous(output.suffix)
    layer.subLayerPaths.append(rel(shot.path))
    default = shot.stage.GetRootLayer().defaultPrim or CHARACTER.GetPrefixes()[0].name
    layer.defaultPrim = default
    author_root_metadata(layer, shot.start, shot.end)

    char = Sdf.CreatePrimInLayer(layer, CHARACTER)  # overs down to it
    vset = Sdf.VariantSetSpec(char, MOTION_VARIANT_SET)
    for name, path in samples:
        variant = Sdf.VariantSpec(vset, name)
        over = Sdf.PrimSpec(variant.primSpec, RIG_PRIM.name, Sdf.SpecifierOver)
        over.payloadList.prependedItems = [Sdf.Payload(rel(path), LAYER_ROOT)]
    char.variantSetNameList.prependedItems = [MOTION_VARIANT_SET]

    motion = Sdf.CreatePrimInLayer(layer, CHARACTER.AppendChild(SKEL_ROOT.name))
    vis = Sdf.AttributeSpec(motion, UsdGeom.Tokens.visibility, Sdf.ValueTypeNames.Token)
    vis.default = UsdGeom.Tokens.invisible

    holder = Sdf.PrimSpec(char, RIG_PRIM.name, Sdf.SpecifierDef, "Xform")
    op = Sdf.AttributeSpec(holder, "xformOp:transform", Sdf.ValueTypeNames.Matrix4d)
    op.default = Gf.Matrix4d(np.asarray(rig.ref_to_char, np.float64).T.tolist())
    order = Sdf.AttributeSpec(holder, UsdGeom.Tokens.xformOpOrder, Sdf.ValueTypeNames.TokenArray,
                              Sdf.VariabilityUniform)
    order.default = Vt.TokenArray(["xformOp:transform"])
    model = Sdf.PrimSpec(holder, model_name(rig), Sdf.SpecifierDef)
    model.referenceList.prependedItems = [Sdf.Reference(rel(rig_file), rig.ref_prim)]
    model.kind = Kind.Tokens.subcomponent  # the character above is the model

    if bounds:
        lo = np.min([b[0] for b in bounds], axis=0)
        hi = np.max([b[1] for b in bounds], axis=0)
        hint = Sdf.AttributeSpec(char, "extentsHint", Sdf.ValueTypeNames.Float3Array)
        hint.default = Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())])
    export_layer(layer, output)
    existing = Sdf.Layer.Find(str(output))
    if existing:
        existing.Reload()
    return output
