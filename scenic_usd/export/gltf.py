"""A shot as one glTF 2.0 file (``.glb`` or ``.gltf``): the scene, the goals, the planned path
and the character as a skin with one animation per motion sample.

glTF is metres and Y up. Everything is read in the internal frame (metres, Z up: the stage's
units and up axis undone, ``stage.contract.StageFrame``) and mapped by ``TO_GLTF``
(x, y, z) -> (x, z, -y), a proper rotation, so the shot lands upright in any engine.

The character: the skeleton's joints become nodes under a node "character" whose transform
takes the Skeleton prim's space to glTF's world (the prim's world transform, the stage frame,
``TO_GLTF``). Their animated values are UsdSkel's own joint-local transforms
(``SkeletonQuery.ComputeJointLocalTransforms``, decomposed by ``UsdSkel.DecomposeTransforms``),
so whatever the SkelAnimation's joint order, every joint is in skeleton order. The skinned body
is placed in glTF's world at its bind pose (rest points through the geomBindTransform and the
character transform), and each joint's inverse bind matrix is the inverse of its bind transform
in that world, so glTF's skinning equals UsdSkel's linear blend skinning.

Layout (what ``export.viewer`` and engines read; the GLB contract in docs/export.md):
- "scene": one node per scene mesh (named by its semantic class, else its prim), with
  ``extras.usdPath`` / ``extras.semanticClass``; point clouds as POINTS primitives;
- "goals": empty nodes "goal_00" ... at each goal, turned to its heading, their text and action
  in ``extras``;
- "planned_path" nodes: the shot's planned path (LINE_STRIP), 2 cm above it;
- "character" (the joints) and "body" (the skinned mesh, at the scene root as glTF asks);
- one animation per ``motionSample`` variant, named like it, its prompts in ``extras.texts``.
Nothing is written half: the file is assembled in memory and renamed into place.
"""

from __future__ import annotations

import base64
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pygltflib as gl
from pxr import Usd, UsdGeom, UsdSkel, Vt

from scenic_usd.errors import InputError
from scenic_usd.geometry import triangulate
from scenic_usd.goal import Goal
from scenic_usd.io.atomic import write_bytes_atomic
from scenic_usd.preview.scene import (SceneCloud, SceneMesh, animated_skeleton, display_color, limit_scene,
                                      motion_variant_prim, open_with_sample, read_guides, read_scene,
                                      rig_pelvis)
from scenic_usd.stage.contract import StageFrame
from scenic_usd.stage.goals import read_goals
from scenic_usd.stage.motion_layers import sample_name
from scenic_usd.stage.scene import read_texts
from scenic_usd.stage.scene_writer import vertex_normals
from scenic_usd.stage.skel_writer import hemisphere_continuous
from scenic_usd.stage.summary import MOTION_VARIANT_SET

# Row vectors: p_gltf = p_internal @ TO_GLTF, i.e. (x, y, z) -> (x, z, -y).
TO_GLTF = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
SUFFIXES = (".glb", ".gltf")
PATH_LIFT_M = 0.02  # the planned path is drawn this far above the surface it was planned on
PATH_COLOR = (1.0, 0.55, 0.0)
INFLUENCES = 4  # joints per vertex in one JOINTS_n / WEIGHTS_n pair
VARYING_EPS = 1e-6  # a joint's translation / scale channel is written only when it moves more


@dataclass
class ExportResult:
    path: Path
    samples: list[str]
    frames: int  # frames of the longest sample
    joints: int
    scene_triangles: int
    goals: int
    paths: int
    bytes: int
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        return (f"{len(self.samples)} animation(s) of {self.joints} joints, {self.frames} frames; "
                f"{self.scene_triangles} scene triangles, {self.goals} goal(s), {self.paths} path(s); "
                f"{self.bytes / 1e6:.1f} MB")


# ---------------------------------------------------------------------- reading the character


@dataclass
class _Skin:
    """The character in glTF's world at its bind pose."""

    joint_paths: list[str]
    names: list[str]  # valid glTF node names: the last element of each joint path
    parents: np.ndarray  # (J,) -1 for a root
    to_gltf: np.ndarray  # (4, 4) row-vector matrix: Skeleton prim space -> glTF world
    bind_world: np.ndarray  # (J, 4, 4) row-vector joint bind transforms in glTF's world
    rest_local: np.ndarray  # (J, 4, 4) row-vector rest transforms (the nodes' default pose)
    pelvis: int  # the joint a camera follows (SMPL's root; a retargeted rig's hips)
    bodies: list["_Body"] = field(default_factory=list)  # the skinned meshes; none: a bare skeleton


@dataclass
class _Body:
    """One skinned mesh at the bind pose, in glTF's world."""

    name: str
    points: np.ndarray  # (V, 3)
    faces: np.ndarray  # (F, 3)
    joints: np.ndarray  # (V, K) skeleton joint index per influence, K a multiple of 4
    weights: np.ndarray  # (V, K) summing to 1
    color: tuple[float, float, float] = (0.35, 0.55, 0.85)


@dataclass
class _Clip:
    """One motion sample: joint-local TRS at each frame, in skeleton joint order."""

    name: str
    frames: np.ndarray  # (T,) integer time codes
    translations: np.ndarray  # (T, J, 3)
    rotations: np.ndarray  # (T, J, 4) x, y, z, w
    scales: np.ndarray  # (T, J, 3)
    texts: list[dict]


def _rows(m) -> np.ndarray:
    return np.array(m, dtype=np.float64)


def _read_skin(found, frame: StageFrame, where: str) -> _Skin:
    q = found.query
    order = [str(j) for j in q.GetJointOrder()]
    topo = q.GetTopology()
    parents = np.array([topo.GetParent(i) for i in range(len(order))], np.int64)
    skel_prim = q.GetSkeleton().GetPrim()
    skel_world = _rows(UsdGeom.XformCache(Usd.TimeCode.Default()).GetLocalToWorldTransform(skel_prim))
    g = np.eye(4)
    g[:3, :3] = TO_GLTF
    to_gltf = skel_world @ frame.matrix @ g
    bind = q.GetJointWorldBindTransforms()
    if bind is None or len(bind) != len(order):
        raise InputError(where, "the skeleton has no bind transform for every joint")
    bind_world = _rows(bind) @ to_gltf
    rest_local = _rows(q.ComputeJointLocalTransforms(Usd.TimeCode.Default(), True))
    names = [p.split("/")[-1] for p in order]
    pelvis, _ = rig_pelvis(q, names, parents, skel_world @ frame.matrix)
    bodies = [_read_body(to_gltf, m, order) for m in found.meshes]
    return _Skin(order, names, parents, to_gltf, bind_world, rest_local, pelvis, bodies)


def _read_body(to_gltf: np.ndarray, skinning: UsdSkel.SkinningQuery, order: list[str]) -> _Body:
    prim = skinning.GetPrim()
    mesh = UsdGeom.Mesh(prim)
    rest = np.asarray(mesh.GetPointsAttr().Get() or [], np.float64)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], np.int64)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], np.int64)
    if not len(rest) or not len(counts) or counts.sum() != len(indices) or indices.max() >= len(rest):
        raise InputError(str(prim.GetPath()), "the skinned body's topology is malformed")
    ok = skinning.ComputeJointInfluences()
    if not ok:
        raise InputError(str(prim.GetPath()), "the skinned body has no joint influences")
    idx, wts = (np.asarray(a) for a in ok)
    k = int(skinning.GetNumInfluencesPerComponent())
    idx, wts = idx.reshape(-1, k).astype(np.int64), wts.reshape(-1, k).astype(np.float64)
    if skinning.IsRigidlyDeformed():  # one set of influences for the whole mesh
        idx, wts = np.repeat(idx, len(rest), 0), np.repeat(wts, len(rest), 0)
    if len(idx) != len(rest):
        raise InputError(str(prim.GetPath()), f"{len(idx)} joint influences for {len(rest)} points")
    mesh_order = skinning.GetJointOrder()
    if mesh_order:  # the mesh's own skel:joints: map to the skeleton's order
        lookup = {p: i for i, p in enumerate(order)}
        missing = [str(j) for j in mesh_order if str(j) not in lookup]
        if missing:
            raise InputError(str(prim.GetPath()), f"skinned to joints the skeleton lacks: {', '.join(missing[:3])}")
        idx = np.array([lookup[str(j)] for j in mesh_order], np.int64)[idx]
    geom_bind = _rows(skinning.GetGeomBindTransform())
    pts = np.c_[rest, np.ones(len(rest))] @ geom_bind @ to_gltf
    # Four (or eight ...) influences per vertex, the largest first, summing to 1 in float32.
    pad = (-k) % INFLUENCES
    idx = np.pad(idx, ((0, 0), (0, pad)))
    wts = np.pad(wts, ((0, 0), (0, pad)))
    wts[wts < 0] = 0
    total = wts.sum(1, keepdims=True)
    if (total <= 0).any():
        raise InputError(str(prim.GetPath()), "a body point has no joint weight")
    wts = (wts / total).astype(np.float32)
    first = np.argmax(wts, 1)
    wts[np.arange(len(wts)), first] += np.float32(1.0) - wts.sum(1, dtype=np.float32)
    idx[wts == 0] = 0  # unused slots name joint 0 with weight 0, as the validator likes
    body = _Body(prim.GetName(), pts[:, :3], triangulate(counts, indices).astype(np.int64), idx, wts)
    colors, _ = display_color(UsdGeom.Gprim(prim))
    if colors is not None:
        body.color = tuple(float(v) for v in colors.mean(0))
    return body


def _read_clip(name: str, found, where: str) -> _Clip:
    q = found.query
    anim = q.GetAnimQuery()
    times = anim.GetJointTransformTimeSamples() if anim else []
    if not times:
        raise InputError(where, f"motion sample {name} has no animated joints")
    frames = np.arange(int(np.floor(min(times))), int(np.ceil(max(times))) + 1)
    n = len(q.GetJointOrder())
    t = np.empty((len(frames), n, 3), np.float32)
    r = np.empty((len(frames), n, 4), np.float32)
    s = np.empty((len(frames), n, 3), np.float32)
    for i, f in enumerate(frames):
        xf = q.ComputeJointLocalTransforms(float(f))
        tr, rot, sc = UsdSkel.DecomposeTransforms(xf)
        t[i], r[i], s[i] = np.asarray(tr), np.asarray(rot), np.asarray(sc, np.float32)
    if not (np.isfinite(t).all() and np.isfinite(r).all() and np.isfinite(s).all()):
        raise InputError(where, f"motion sample {name} has NaN or infinite joint transforms")
    r /= np.linalg.norm(r, axis=-1, keepdims=True)
    texts = [{"text": x["text"], "startFrame": x["frames"][0], "endFrame": x["frames"][1]}
             for x in read_texts(found.root)]
    # each joint on one hemisphere over time: engines interpolate between neighbouring keys
    return _Clip(name, frames, t, hemisphere_continuous(r).astype(np.float32), s, texts)


def _select(stage: Usd.Stage, prim: Usd.Prim | None, name: str) -> None:
    if prim is None:
        return
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        prim.GetVariantSets().GetVariantSet(MOTION_VARIANT_SET).SetVariantSelection(name)


# ---------------------------------------------------------------------- writing glTF

_FLOAT, _UBYTE, _USHORT, _UINT = gl.FLOAT, gl.UNSIGNED_BYTE, gl.UNSIGNED_SHORT, gl.UNSIGNED_INT
_TYPES = {1: gl.SCALAR, 2: gl.VEC2, 3: gl.VEC3, 4: gl.VEC4, 16: gl.MAT4}
_COMPONENT = {np.dtype(np.float32): _FLOAT, np.dtype(np.uint8): _UBYTE, np.dtype(np.uint16): _USHORT,
              np.dtype(np.uint32): _UINT}
UNLIT = "KHR_materials_unlit"


class _Builder:
    """One glTF document and its binary buffer, grown an accessor at a time (each accessor in
    its own 4-byte aligned buffer view)."""

    def __init__(self):
        self.doc = gl.GLTF2(asset=gl.Asset(version="2.0", generator="scenic-usd"), scene=0,
                            scenes=[gl.Scene(nodes=[])])
        self.blob = bytearray()
        self._materials: dict[tuple, int] = {}

    def accessor(self, array: np.ndarray, target: int | None = None, minmax: bool = False,
                 normalized: bool = False) -> int:
        a = np.ascontiguousarray(array)
        width = int(np.prod(a.shape[1:])) if a.ndim > 1 else 1
        self.blob += b"\0" * ((-len(self.blob)) % 4)
        view = gl.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=a.nbytes, target=target)
        self.blob += a.tobytes()
        self.doc.bufferViews.append(view)
        acc = gl.Accessor(bufferView=len(self.doc.bufferViews) - 1, componentType=_COMPONENT[a.dtype],
                          count=len(a), type=_TYPES[width], normalized=normalized or None)
        if minmax:
            flat = a.reshape(len(a), width)
            acc.min, acc.max = flat.min(0).tolist(), flat.max(0).tolist()
        self.doc.accessors.append(acc)
        return len(self.doc.accessors) - 1

    def indices(self, faces: np.ndarray) -> int:
        dtype = np.uint16 if faces.max(initial=0) < 65535 else np.uint32
        return self.accessor(faces.reshape(-1).astype(dtype), gl.ELEMENT_ARRAY_BUFFER)

    def positions(self, points: np.ndarray) -> int:
        return self.accessor(np.asarray(points, np.float32), gl.ARRAY_BUFFER, minmax=True)

    def material(self, color, vertex_colors: bool = False, unlit: bool = False) -> int:
        rgb = (1.0, 1.0, 1.0) if vertex_colors else tuple(round(float(c), 4) for c in color)
        key = (rgb, unlit)
        if key not in self._materials:
            pbr = gl.PbrMetallicRoughness(baseColorFactor=[*rgb, 1.0], metallicFactor=0.0, roughnessFactor=0.9)
            m = gl.Material(pbrMetallicRoughness=pbr, doubleSided=True)
            if unlit:
                m.extensions = {UNLIT: {}}
                if UNLIT not in self.doc.extensionsUsed:
                    self.doc.extensionsUsed.append(UNLIT)
            self.doc.materials.append(m)
            self._materials[key] = len(self.doc.materials) - 1
        return self._materials[key]

    def mesh(self, name: str, primitive: gl.Primitive) -> int:
        self.doc.meshes.append(gl.Mesh(name=name, primitives=[primitive]))
        return len(self.doc.meshes) - 1

    def node(self, parent: int | None = None, **fields) -> int:
        """A node; a child of ``parent``, else of the scene."""
        self.doc.nodes.append(gl.Node(**fields))
        i = len(self.doc.nodes) - 1
        if parent is None:
            self.doc.scenes[0].nodes.append(i)
        else:
            self.doc.nodes[parent].children.append(i)
        return i

    def to_bytes(self, suffix: str) -> bytes:
        self.blob += b"\0" * ((-len(self.blob)) % 4)
        self.doc.buffers = [gl.Buffer(byteLength=len(self.blob))]
        if suffix == ".glb":
            self.doc.set_binary_blob(bytes(self.blob))
            return b"".join(self.doc.save_to_bytes())
        self.doc.buffers[0].uri = "data:application/octet-stream;base64," + base64.b64encode(self.blob).decode()
        return self.doc.to_json(separators=(",", ":")).encode("utf-8")


def _gltf(points: np.ndarray) -> np.ndarray:
    """Internal (metres, Z up) points -> glTF (metres, Y up)."""
    return np.asarray(points, np.float64) @ TO_GLTF


def _add_scene(b: _Builder, meshes: list[SceneMesh], clouds: list[SceneCloud]) -> int:
    group = b.node(name="scene")
    for m in meshes:
        if not len(m.faces):
            continue
        pts, faces = _gltf(m.points), m.faces
        colors = m.point_colors
        if m.face_colors is not None:  # per-face colours: one vertex per corner
            pts, faces = pts[faces].reshape(-1, 3), np.arange(3 * len(faces)).reshape(-1, 3)
            colors = np.repeat(m.face_colors, 3, axis=0)
        attrs = gl.Attributes(POSITION=b.positions(pts))
        if colors is not None:
            attrs.COLOR_0 = b.accessor(np.asarray(colors, np.float32), gl.ARRAY_BUFFER)
        prim = gl.Primitive(attributes=attrs, indices=b.indices(faces),
                            material=b.material(m.color, vertex_colors=colors is not None))
        name = m.label or m.name.rsplit("/", 1)[-1]
        b.node(group, name=name, mesh=b.mesh(name, prim), extras={"usdPath": m.name.split(":")[0],
                                                                 "semanticClass": m.label})
    for c in clouds:
        attrs = gl.Attributes(POSITION=b.positions(_gltf(c.points)))
        if c.point_colors is not None:
            attrs.COLOR_0 = b.accessor(np.asarray(c.point_colors, np.float32), gl.ARRAY_BUFFER)
        prim = gl.Primitive(attributes=attrs, mode=gl.POINTS,
                            material=b.material(c.color, vertex_colors=c.point_colors is not None, unlit=True))
        name = c.name.rsplit("/", 1)[-1]
        b.node(group, name=name, mesh=b.mesh(name, prim), extras={"usdPath": c.name, "semanticClass": None})
    return sum(len(m.faces) for m in meshes)


def _add_goals(b: _Builder, goals: list[Goal]) -> None:
    if not goals:
        return
    group = b.node(name="goals")
    for i, g in enumerate(goals):
        h = np.radians(float(g.heading_deg)) / 2  # a heading about internal +Z is one about glTF +Y
        b.node(group, name=f"goal_{i:02d}", translation=_gltf(g.position).tolist(),
               rotation=[0.0, float(np.sin(h)), 0.0, float(np.cos(h))],
               extras={"index": i, "name": g.name, "text": g.text, "action": g.action, "target": g.target,
                       "toleranceM": float(g.tolerance_m), "headingDeg": float(g.heading_deg)})


def _add_paths(b: _Builder, paths: list[np.ndarray]) -> None:
    for i, p in enumerate(paths):
        pts = _gltf(np.asarray(p, np.float64) + [0.0, 0.0, PATH_LIFT_M])
        prim = gl.Primitive(attributes=gl.Attributes(POSITION=b.positions(pts)), mode=gl.LINE_STRIP,
                            material=b.material(PATH_COLOR, unlit=True))
        name = "planned_path" if i == 0 else f"planned_path_{i}"
        b.node(name=name, mesh=b.mesh(name, prim))


def _constant(channel: list[np.ndarray]) -> np.ndarray | None:
    """The one value a joint channel has in every clip and frame, else None."""
    first = channel[0][0]
    if all(np.abs(c - first).max() <= VARYING_EPS for c in channel):
        return first
    return None


def _add_character(b: _Builder, skin: _Skin, clips: list[_Clip], start: int, fps: float) -> int:
    """The joints, the skinned body and one animation per clip. Returns the pelvis node."""
    m = skin.to_gltf
    char = b.node(name="character", matrix=None if np.allclose(m, np.eye(4)) else m.reshape(-1).tolist())
    rest_t, rest_r, rest_s = (np.asarray(a, np.float64) for a in UsdSkel.DecomposeTransforms(
        Vt.Matrix4dArray.FromNumpy(skin.rest_local)))
    nodes = []
    animated: list[dict[str, bool]] = []
    for j, name in enumerate(skin.names):
        fields = {"name": name, "rotation": [float(v) for v in rest_r[j] / np.linalg.norm(rest_r[j])]}
        t = _constant([c.translations[:, j] for c in clips])
        s = _constant([c.scales[:, j] for c in clips])
        fields["translation"] = [float(v) for v in (rest_t[j] if t is None else t)]
        scale = rest_s[j] if s is None else s
        if not np.allclose(scale, 1.0, atol=1e-6):
            fields["scale"] = [float(v) for v in scale]
        parent = char if skin.parents[j] < 0 else nodes[skin.parents[j]]
        nodes.append(b.node(parent, **fields))
        animated.append({"translation": t is None, "scale": s is None})
    ibm = np.linalg.inv(skin.bind_world)  # row-major of the row-vector inverse = glTF's column-major
    ibm[:, :3, 3], ibm[:, 3, 3] = 0.0, 1.0  # affine exactly, as the validator requires (not 1e-17)
    ibm = ibm.astype(np.float32)
    b.doc.skins.append(gl.Skin(name="character", joints=nodes, skeleton=char,
                               inverseBindMatrices=b.accessor(ibm.reshape(len(nodes), 16))))
    for i, body in enumerate(skin.bodies):  # SMPL's one body; a rig's meshes, each with the one skin
        normals = vertex_normals(body.points, np.full(len(body.faces), 3), body.faces.reshape(-1))
        attrs = gl.Attributes(POSITION=b.positions(body.points), NORMAL=b.accessor(normals, gl.ARRAY_BUFFER))
        jdtype = np.uint8 if len(nodes) < 256 else np.uint16
        for k in range(body.joints.shape[1] // INFLUENCES):
            cols = slice(INFLUENCES * k, INFLUENCES * (k + 1))
            setattr(attrs, f"JOINTS_{k}", b.accessor(body.joints[:, cols].astype(jdtype), gl.ARRAY_BUFFER))
            setattr(attrs, f"WEIGHTS_{k}", b.accessor(body.weights[:, cols], gl.ARRAY_BUFFER))
        prim = gl.Primitive(attributes=attrs, indices=b.indices(body.faces), material=b.material(body.color))
        name = "body" if i == 0 else f"body_{i}"
        b.node(name=name, mesh=b.mesh(name, prim), skin=0, extras={"usdName": body.name})
    for clip in clips:
        times = b.accessor(((clip.frames - start) / fps).astype(np.float32), minmax=True)
        samplers, channels = [], []

        def channel(node: int, path: str, values: np.ndarray) -> None:
            samplers.append(gl.AnimationSampler(input=times, output=b.accessor(values.astype(np.float32)),
                                                interpolation=gl.ANIM_LINEAR))
            channels.append(gl.AnimationChannel(sampler=len(samplers) - 1,
                                                target=gl.AnimationChannelTarget(node=node, path=path)))

        for j, node in enumerate(nodes):
            if animated[j]["translation"]:
                channel(node, gl.TRANSLATION, clip.translations[:, j])
            channel(node, gl.ROTATION, clip.rotations[:, j])
            if animated[j]["scale"]:
                channel(node, gl.SCALE, clip.scales[:, j])
        b.doc.animations.append(gl.Animation(
            name=clip.name, samplers=samplers, channels=channels,
            extras={"fps": fps, "startFrame": int(clip.frames[0]), "endFrame": int(clip.frames[-1]),
                    "texts": clip.texts}))
    return nodes[skin.pelvis]


# ---------------------------------------------------------------------- the command


def check_output(out_path: str | os.PathLike, shot_path: str | os.PathLike) -> Path:
    out = Path(out_path)
    if out.suffix.lower() not in SUFFIXES:
        raise InputError(out, f"the output must end in {' or '.join(SUFFIXES)}")
    if out.exists() and Path(shot_path).exists() and out.resolve() == Path(shot_path).resolve():
        raise InputError(out, "the output would overwrite the shot")
    if out.is_dir():
        raise InputError(out, "is a folder")
    return out


def build_gltf(shot_path: str | os.PathLike, suffix: str = ".glb", sample: int | None = None,
               max_triangles: int | None = None,
               progress: Callable[[int, int], None] | None = None) -> tuple[bytes, ExportResult]:
    """The shot as glTF bytes (``suffix`` ``.glb``: binary, ``.gltf``: JSON with the buffer
    inline) and what they hold. ``sample``: that motion sample only; ``max_triangles``: decimate
    the scene to about this many triangles."""
    if max_triangles is not None and max_triangles < 1:
        raise InputError("--max-triangles", f"must be at least 1, got {max_triangles}")
    stage, selected, names = open_with_sample(shot_path, sample)
    where = str(shot_path)
    frame = StageFrame.of(stage)
    motion_prim = motion_variant_prim(stage)
    wanted = [sample_name(sample)] if sample is not None else (names or [None])
    skin, clips = None, []
    for k, name in enumerate(wanted):
        if name is not None:
            _select(stage, motion_prim, name)
        found = animated_skeleton(stage)
        if found is None:
            what = f"motion sample {name}" if name else "it"
            raise InputError(where, f"{what} has no generated motion (no animated UsdSkel skeleton); "
                                    "run scenic-usd generate first")
        if skin is None:
            skin = _read_skin(found, frame, where)
        elif [str(j) for j in found.query.GetJointOrder()] != skin.joint_paths:
            raise InputError(where, f"motion sample {name} has another skeleton than {wanted[0]}")
        clips.append(_read_clip(name or "motion", found, where))
        if progress is not None:
            progress(k + 1, len(wanted))
    meshes, clouds = read_scene(stage, frame)
    notes = [limit_scene(meshes, clouds, max_triangles)] if max_triangles else []
    fps = float(stage.GetTimeCodesPerSecond()) or 30.0
    start = int(min(c.frames[0] for c in clips))
    end = int(max(c.frames[-1] for c in clips))

    b = _Builder()
    triangles = _add_scene(b, meshes, clouds)
    goals = read_goals(stage)
    _add_goals(b, goals)
    paths = read_guides(stage, frame)
    _add_paths(b, paths)
    pelvis = _add_character(b, skin, clips, start, fps)
    b.doc.asset.extras = {"generator": "scenic-usd", "fps": fps, "startFrame": start, "endFrame": end,
                          "followNode": pelvis, "samples": [c.name for c in clips],
                          "source": Path(shot_path).name}
    data = b.to_bytes(suffix.lower())
    result = ExportResult(Path(), [c.name for c in clips], max(len(c.frames) for c in clips), len(skin.names),
                          triangles, len(goals), len(paths), len(data), [n for n in notes if n])
    return data, result


def export_gltf(shot_path: str | os.PathLike, out_path: str | os.PathLike, sample: int | None = None,
                max_triangles: int | None = None,
                progress: Callable[[int, int], None] | None = None) -> ExportResult:
    """Write the shot at ``shot_path`` to ``out_path`` (``.glb`` or ``.gltf``), atomically."""
    out = check_output(out_path, shot_path)
    data, result = build_gltf(shot_path, out.suffix, sample, max_triangles, progress)
    write_bytes_atomic(out, data)
    result.path = out
    return result
