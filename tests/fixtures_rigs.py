"""Rigs built in code for the retargeting tests: a Mixamo-named character as a Mixamo export
writes it (Y up, centimetres, facing +Z, each joint's frame along its bone), in an A-pose and
with other proportions than SMPL's; and a rig without legs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from scenic_usd.body.skeleton import SMPL22

# SMPL22 joint -> Mixamo joint name (without the namespace), plus end joints (name, parent, offset from it in
# SMPL's internal axes, metres).
MIXAMO_OF = {
    "pelvis": "Hips", "spine1": "Spine", "spine2": "Spine1", "spine3": "Spine2", "neck": "Neck", "head": "Head",
    "left_collar": "LeftShoulder", "left_shoulder": "LeftArm", "left_elbow": "LeftForeArm", "left_wrist": "LeftHand",
    "right_collar": "RightShoulder", "right_shoulder": "RightArm", "right_elbow": "RightForeArm",
    "right_wrist": "RightHand", "left_hip": "LeftUpLeg", "left_knee": "LeftLeg", "left_ankle": "LeftFoot",
    "left_foot": "LeftToeBase", "right_hip": "RightUpLeg", "right_knee": "RightLeg", "right_ankle": "RightFoot",
    "right_foot": "RightToeBase",
}  # fmt: skip
ENDS = (("HeadTop_End", "Head", (0.0, 0.0, 0.18)), ("LeftToe_End", "LeftToeBase", (0.05, 0.0, 0.0)),
        ("RightToe_End", "RightToeBase", (0.05, 0.0, 0.0)), ("LeftHandIndex1", "LeftHand", (0.0, 0.08, 0.0)),
        ("RightHandIndex1", "RightHand", (0.0, -0.08, 0.0)))
# internal (X forward, Y left, Z up) -> Mixamo's Y-up file axes (X left, Y up, Z forward): a proper rotation
TO_FILE = np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]])


def _frame(d: np.ndarray, hint: np.ndarray) -> np.ndarray:
    """A rotation whose Y axis is d (Mixamo's joint frames point Y down the bone)."""
    y = d / np.linalg.norm(d)
    x = np.cross(y, hint)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(y, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def mixamo_skeleton(leg_scale: float = 1.2, arm_down_deg: float = 45.0, prefix: str = "mixamorig_"):
    """(names, parents, world rest positions (J, 3) in file axes, centimetres, soles on y = 0)."""
    rest = SMPL22.rest_positions().copy()
    names = list(SMPL22.names)
    parents = list(SMPL22.parents)
    for side in ("left", "right"):  # longer legs
        for j in (f"{side}_knee", f"{side}_ankle"):
            i = names.index(j)
            off = SMPL22.offsets[i] * leg_scale
            rest[i] = rest[parents[i]] + off
        for j in (f"{side}_foot",):
            i = names.index(j)
            rest[i] = rest[parents[i]] + SMPL22.offsets[i]
    # A-pose: arms down about the forward axis at the shoulder
    for side, sign in (("left", -1.0), ("right", 1.0)):
        s = names.index(f"{side}_shoulder")
        a = np.radians(arm_down_deg) * sign
        rx = np.array([[1.0, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        for j in (f"{side}_elbow", f"{side}_wrist"):
            i = names.index(j)
            rest[i] = rest[s] + rx @ (rest[i] - rest[s])
    out_names = [prefix + MIXAMO_OF[n] for n in names]
    pts = list(rest)
    for end, parent, off in ENDS:
        p = out_names.index(prefix + parent)
        off = np.asarray(off, np.float64)
        if end.endswith("HandIndex1"):  # along the (lowered) forearm
            e = out_names.index(prefix + parent)
            d = rest[e] - rest[parents[e]]
            off = d / np.linalg.norm(d) * 0.08
        out_names.append(prefix + end)
        parents.append(p)
        pts.append(pts[p] + off)
    pts = np.asarray(pts)
    pts[:, 2] -= rest[names.index("left_ankle"), 2] - 0.07  # the ankle 7 cm above the floor, as SMPL's
    return out_names, parents, (pts @ TO_FILE.T) * 100.0


def _box(a: np.ndarray, b: np.ndarray, width: float, depth: float | None = None):
    """8 corners and 12 triangles of a box from a to b (file axes)."""
    d = b - a
    length = np.linalg.norm(d)
    f = _frame(d, np.array([0.0, 0.0, 1.0]))
    depth = width if depth is None else depth
    corners = []
    for k in range(8):
        x = (width / 2) * (1 if k & 1 else -1)
        y = length if k & 2 else 0.0
        z = (depth / 2) * (1 if k & 4 else -1)
        corners.append(a + f @ np.array([x, y, z]))
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6),
             (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    return np.array(corners), np.array(faces)


def _slab(x: float, z0: float, z1: float, height: float, width: float):
    """A box standing on the floor (y = 0), x in x +- width / 2, z from z0 to z1 (file axes)."""
    lo, hi = np.array([x - width / 2, 0.0, z0]), np.array([x + width / 2, height, z1])
    corners = np.array([[(lo, hi)[k & 1][0], (lo, hi)[(k >> 1) & 1][1], (lo, hi)[(k >> 2) & 1][2]]
                        for k in range(8)])
    faces = [(0, 2, 3), (0, 3, 1), (4, 5, 7), (4, 7, 6), (0, 1, 5), (0, 5, 4), (2, 6, 7), (2, 7, 3),
             (0, 4, 6), (0, 6, 2), (1, 3, 7), (1, 7, 5)]
    return corners, np.array(faces)


def write_rig(path: Path, names, parents, world_cm: np.ndarray, meters_per_unit: float = 0.01,
              up_axis: str = "Y", joint_names: bool = False) -> Path:
    """A UsdSkel character: /Character (defaultPrim) / Rig (SkelRoot) / Skeleton + Body."""
    k = len(names)
    kids = {i: [j for j in range(k) if parents[j] == i] for i in range(k)}
    rot = np.empty((k, 3, 3))
    for i in range(k):
        child = kids[i][0] if kids[i] else None
        d = world_cm[child] - world_cm[i] if child is not None else world_cm[i] - world_cm[parents[i]]
        rot[i] = _frame(d, np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 * np.linalg.norm(d) else
                        np.array([0.0, 0.0, 1.0]))
    world = np.tile(np.eye(4), (k, 1, 1))
    world[:, :3, :3] = rot
    world[:, :3, 3] = world_cm
    local = np.empty_like(world)
    for i, p in enumerate(parents):
        local[i] = world[i] if p < 0 else np.linalg.inv(world[p]) @ world[i]
    paths = []
    for i, n in enumerate(names):
        paths.append(n if parents[i] < 0 else f"{paths[parents[i]]}/{n}")

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    top = UsdGeom.Xform.Define(stage, "/Character")
    stage.SetDefaultPrim(top.GetPrim())
    root = UsdSkel.Root.Define(stage, "/Character/Rig")
    skel = UsdSkel.Skeleton.Define(stage, "/Character/Rig/Skeleton")
    skel.CreateJointsAttr().Set(Vt.TokenArray(paths))
    if joint_names:
        skel.CreateJointNamesAttr().Set(Vt.TokenArray(names))
    gf = lambda m: Gf.Matrix4d(np.asarray(m).T.tolist())  # noqa: E731
    skel.CreateRestTransformsAttr().Set(Vt.Matrix4dArray([gf(m) for m in local]))
    skel.CreateBindTransformsAttr().Set(Vt.Matrix4dArray([gf(m) for m in world]))
    UsdSkel.BindingAPI.Apply(root.GetPrim()).CreateSkeletonRel().SetTargets([skel.GetPath()])

    pts, faces, joint = [], [], []
    base = 0
    idx = {n.split("_", 1)[-1] if n.startswith("mixamorig_") else n: i for i, n in enumerate(names)}
    for i in range(k):
        for c in kids[i]:
            short = names[i].split("_", 1)[-1]
            if short.endswith(("Foot", "ToeBase")):
                continue
            width = 24.0 if short in ("Hips", "Spine", "Spine1", "Spine2") else 8.0
            corners, f = _box(world_cm[i], world_cm[c], width)
            pts.append(corners)
            faces.append(f + base)
            joint.append(np.full(8, i))
            base += 8
    for side in ("Left", "Right"):
        if f"{side}Foot" not in idx:
            continue
        a, t, e = idx[f"{side}Foot"], idx[f"{side}ToeBase"], idx[f"{side}Toe_End"]
        # heel (5 cm behind the ankle) to the ball on the ankle, ball to the toe end on the toe
        for part, owner in (((world_cm[a][2] - 5.0, world_cm[t][2], world_cm[a][1]), a),
                            ((world_cm[t][2], world_cm[e][2], 3.0), t)):
            corners, f = _slab(world_cm[a][0], part[0], part[1], part[2], 9.0)
            pts.append(corners)
            faces.append(f + base)
            joint.append(np.full(8, owner))
            base += 8
    pts = np.concatenate(pts)
    faces = np.concatenate(faces)
    joint = np.concatenate(joint)
    mesh = UsdGeom.Mesh.Define(stage, "/Character/Rig/Body")
    mesh.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr().Set(Vt.IntArray([3] * len(faces)))
    mesh.CreateFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(faces.reshape(-1).astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
    mesh.CreateExtentAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*pts.min(0).tolist()), Gf.Vec3f(*pts.max(0).tolist())]))
    mesh.CreateDisplayColorPrimvar().Set(Vt.Vec3fArray([Gf.Vec3f(0.9, 0.55, 0.25)]))
    b = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    b.CreateSkeletonRel().SetTargets([skel.GetPath()])
    b.CreateJointIndicesPrimvar(False, 1).Set(Vt.IntArray.FromNumpy(joint.astype(np.int32)))
    b.CreateJointWeightsPrimvar(False, 1).Set(Vt.FloatArray([1.0] * len(joint)))
    b.CreateGeomBindTransformAttr().Set(Gf.Matrix4d(1.0))
    root.CreateExtentAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*pts.min(0).tolist()), Gf.Vec3f(*pts.max(0).tolist())]))
    stage.GetRootLayer().Export(str(path))
    return Path(path)


def mixamo_rig(path: Path, leg_scale: float = 1.2, arm_down_deg: float = 45.0, **kw) -> Path:
    names, parents, world = mixamo_skeleton(leg_scale, arm_down_deg)
    return write_rig(path, names, parents, world, **kw)


def legless_rig(path: Path) -> Path:
    """The Mixamo rig with everything below the hips cut off."""
    names, parents, world = mixamo_skeleton()
    drop = {i for i, n in enumerate(names) if any(s in n for s in ("UpLeg", "Leg", "Foot", "Toe"))}
    keep = [i for i in range(len(names)) if i not in drop]
    remap = {o: n for n, o in enumerate(keep)}
    return write_rig(path, [names[i] for i in keep], [remap.get(parents[i], -1) for i in keep], world[keep])


def renamed(path_in: Path, path_out: Path, rename) -> Path:
    """A copy of a rig layer whose joints are renamed by ``rename(name) -> name``."""
    layer = Sdf.Layer.FindOrOpen(str(path_in))
    text = layer.ExportToString()
    stage = Usd.Stage.Open(Sdf.Layer.CreateAnonymous(".usda"))
    stage.GetRootLayer().ImportFromString(text)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Character/Rig/Skeleton"))
    joints = [str(j) for j in skel.GetJointsAttr().Get()]
    skel.GetJointsAttr().Set(Vt.TokenArray(["/".join(rename(p) for p in j.split("/")) for j in joints]))
    stage.GetRootLayer().Export(str(path_out))
    return Path(path_out)
