"""Read a composed stage into plain arrays for the previewer: scene geometry with colours,
goals, the character start and, when the stage has motion, the posed character per frame.

Scene meshes are coloured by semantic class (``preview.palette``) where the stage labels them
(``UsdSemantics`` labels of the ``class`` taxonomy, else ``mpcat40``, on ``GeomSubset``s of
family ``semantics`` or on the mesh or an ancestor): a labelled mesh is split into one mesh
per class, each with its class colour, so the renderer draws each with one constant colour.
Unlabelled geometry keeps its ``displayColor``.

Everything here is in internal coordinates (metres, Z up), whatever the stage's own units and
up axis. The input file is never modified: a motion sample is chosen on the stage's session
layer, which is in memory only.

Posing is done by USD itself (``UsdSkel``): the skinned body's points at a time code are
``skinningQuery.ComputeSkinnedPoints(skelQuery.ComputeSkinningTransforms(t), restPoints, t)``
(skeleton space), then the skeleton prim's local-to-world transform and the stage frame.
A SkelRoot without a skinned mesh is drawn as its skeleton.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom, UsdSemantics, UsdSkel, Vt

from scenic_usd.body.skeleton import FOOT_JOINT_NAMES
from scenic_usd.errors import InputError
from scenic_usd.geometry import triangulate
from scenic_usd.goal import Goal
from scenic_usd.stage.character import CharacterStart, character_prim, read_character
from scenic_usd.stage.contract import StageFrame, open_stage
from scenic_usd.stage.goals import read_goals
from scenic_usd.stage.motion_layers import sample_name
from scenic_usd.stage.scene import read_texts
from scenic_usd.stage.summary import MOTION_VARIANT_SET
from scenic_usd.stage.surface import scene_point_prims

from .palette import class_color, class_group

CONTACT_ATTR = "scenic:motion:footContacts"
# Order of the four contact values (schemas/README.md): left heel, right heel, left toe, right toe.
CONTACT_JOINTS = FOOT_JOINT_NAMES
DEFAULT_SCENE_COLOR = (0.7, 0.7, 0.7)
DEFAULT_BODY_COLOR = (0.35, 0.55, 0.85)
# Above this many scene triangles in total, meshes are decimated (quadric decimation) for the
# preview; above this many cloud points, clouds are subsampled with a fixed stride.
MAX_SCENE_TRIANGLES = 400_000
MAX_CLOUD_POINTS = 1_000_000
SEMANTIC_TAXONOMIES = ("class", "mpcat40")  # the labels that name a class, preferred first
SEMANTIC_FAMILY = "semantics"  # the GeomSubset family that carries labels (schemas/README.md)


@dataclass
class SceneMesh:
    name: str
    points: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int64
    point_colors: np.ndarray | None = None  # (V, 3) float in [0, 1]
    face_colors: np.ndarray | None = None  # (F, 3)
    color: tuple[float, float, float] = DEFAULT_SCENE_COLOR
    label: str | None = None  # semantic class (then ``color`` is its palette colour); None: unlabelled


@dataclass
class SceneCloud:
    name: str
    points: np.ndarray  # (P, 3)
    point_colors: np.ndarray | None = None
    color: tuple[float, float, float] = DEFAULT_SCENE_COLOR
    width: float = 0.02  # metres


@dataclass
class MotionTrack:
    """The character of one motion sample, sampled at integer time codes ``frames``."""

    frames: np.ndarray  # (T,) int time codes
    joint_names: list[str]
    parents: np.ndarray  # (J,) -1 for the root
    joints: np.ndarray  # (T, J, 3) world joint positions
    facing: np.ndarray  # (T,) pelvis heading about +Z, radians (0 = +X)
    contacts: np.ndarray | None  # (T, 4) in [0, 1]: left heel, right heel, left toe, right toe
    contact_joints: list[int]  # joint index of each contact value ([] when the feet are unnamed)
    texts: list[tuple[str, int, int]]  # (prompt, first frame, last frame)
    body_faces: np.ndarray | None  # (F, 3) of the skinned body, None: draw the skeleton
    body_color: tuple[float, float, float] = DEFAULT_BODY_COLOR
    ground: np.ndarray | None = None  # (T,) height of the walkable surface under the pelvis (NaN: none)
    pelvis_index: int = 0  # the pelvis joint: the root for SMPL, the hips below a rig's root joint
    _poser: "_BodyPoser | None" = field(default=None, repr=False)

    @property
    def num_frames(self) -> int:
        return len(self.frames)

    @property
    def pelvis(self) -> np.ndarray:
        return self.joints[:, self.pelvis_index]

    def body_points(self, i: int) -> np.ndarray | None:
        """Skinned body vertices (V, 3) at frame index ``i`` (not time code), or None."""
        return None if self._poser is None else self._poser.points(float(self.frames[i]))

    def text_at(self, i: int) -> str:
        f = int(self.frames[i])
        for text, a, b in self.texts:
            if a <= f <= b:
                return text
        return ""


@dataclass
class PreviewData:
    path: str
    meshes: list[SceneMesh]
    clouds: list[SceneCloud]
    goals: list[Goal]
    start: CharacterStart | None
    motion: MotionTrack | None
    sample: str | None  # the selected motionSample variant
    samples: list[str]  # every variant of the set
    decimated: str = ""  # what was simplified for the preview, in words
    guides: list[np.ndarray] = field(default_factory=list)  # (N, 3) polylines: planned paths (BasisCurves guides)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds of scene, goals, character start and trajectory."""
        pts = [m.points for m in self.meshes] + [c.points for c in self.clouds]
        extra = [g.position for g in self.goals]
        if self.start is not None:
            extra.append(self.start.position)
        if self.motion is not None:
            pts.append(self.motion.joints.reshape(-1, 3))
        if extra:
            pts.append(np.asarray(extra, dtype=np.float64))
        pts = [np.asarray(p, np.float64).reshape(-1, 3) for p in pts if len(p)]
        if not pts:
            return np.array([-1.0, -1, 0]), np.array([1.0, 1, 2])
        lo = np.min([p.min(0) for p in pts], axis=0)
        hi = np.max([p.max(0) for p in pts], axis=0)
        return lo, hi


# ---------------------------------------------------------------------- opening


def open_with_sample(path: str | os.PathLike, sample: int | None = None) -> tuple[Usd.Stage, str | None, list[str]]:
    """Open the stage with motion sample ``sample`` selected (None: the authored selection).

    The selection is authored on the session layer, so the file on disk is untouched; the
    stage is opened unloaded first so that only the chosen sample's payload is ever read.
    """
    stage = open_stage(path)  # validates the path, the suffix and readability (InputError)
    stage.Unload(stage.GetPseudoRoot().GetPath())
    prim = motion_variant_prim(stage)
    names: list[str] = []
    selected = None
    if prim is not None:
        vset = prim.GetVariantSets().GetVariantSet(MOTION_VARIANT_SET)
        names = sorted(vset.GetVariantNames())
        if sample is not None:
            want = sample_name(sample)
            if want not in names:
                have = f"{names[0]} .. {names[-1]}" if len(names) > 1 else (names[0] if names else "none")
                raise InputError("--sample", f"no motion sample {sample} ({want}) on this stage; it has {have}")
            with Usd.EditContext(stage, stage.GetSessionLayer()):
                vset.SetVariantSelection(want)
        selected = vset.GetVariantSelection() or None
    elif sample is not None:
        raise InputError("--sample", f"the stage has no motion samples (no '{MOTION_VARIANT_SET}' variant set)")
    stage.Load(stage.GetPseudoRoot().GetPath())
    return stage, selected, names


def motion_variant_prim(stage: Usd.Stage) -> Usd.Prim | None:
    prim = character_prim(stage)
    candidates = [prim] if prim is not None else []
    candidates += [p for p in stage.Traverse() if p.HasVariantSets()]
    for p in candidates:
        if p and p.GetVariantSets().HasVariantSet(MOTION_VARIANT_SET):
            return p
    return None


def load_preview(path: str | os.PathLike, sample: int | None = None,
                 max_triangles: int = MAX_SCENE_TRIANGLES, semantic_colors: bool = True) -> PreviewData:
    """Everything the previewer draws, read from the stage at ``path``. ``semantic_colors``:
    colour labelled scene meshes by class (False: the stage's ``displayColor`` everywhere)."""
    stage, selected, names = open_with_sample(path, sample)
    frame = StageFrame.of(stage)
    meshes, clouds = read_scene(stage, frame, semantic_colors)
    decimated = limit_scene(meshes, clouds, max_triangles)
    goals = read_goals(stage)
    start = read_character(stage)
    motion = read_motion(stage, frame)
    if motion is not None:
        motion.ground = _ground_under(stage, motion.pelvis)
    return PreviewData(str(Path(path)), meshes, clouds, goals, start, motion, selected, names, decimated,
                       read_guides(stage, frame))


def read_guides(stage: Usd.Stage, frame: StageFrame) -> list[np.ndarray]:
    """World-space polylines of every BasisCurves of purpose guide (the planned path of a shot)."""
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    out = []
    for p in stage.Traverse():
        if not p.IsA(UsdGeom.BasisCurves) or UsdGeom.Imageable(p).ComputePurpose() != UsdGeom.Tokens.guide:
            continue
        curves = UsdGeom.BasisCurves(p)
        pts = np.asarray(curves.GetPointsAttr().Get() or [], dtype=np.float64).reshape(-1, 3)
        world = np.array(cache.GetLocalToWorldTransform(p), dtype=np.float64)
        pts = frame.to_internal(pts @ world[:3, :3] + world[3, :3])
        start = 0
        for n in curves.GetCurveVertexCountsAttr().Get() or [len(pts)]:
            if n >= 2 and start + n <= len(pts):
                out.append(pts[start:start + n])
            start += n
    return out


# ---------------------------------------------------------------------- scene


def read_scene(stage: Usd.Stage, frame: StageFrame,
               semantic_colors: bool = True) -> tuple[list[SceneMesh], list[SceneCloud]]:
    """Scene meshes and point clouds in world space with their colours: by semantic class where
    labelled (``semantic_colors``), else the display colours. Guides, proxies, characters
    (SkelRoots) and goals are not scene (as in ``stage.surface.scene_geometry``)."""
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    meshes: list[SceneMesh] = []
    clouds: list[SceneCloud] = []
    for p in scene_point_prims(stage):
        if UsdGeom.Imageable(p).ComputeVisibility() == UsdGeom.Tokens.invisible:
            continue
        pts = UsdGeom.PointBased(p).GetPointsAttr().Get()
        if not pts:
            continue
        world = np.array(cache.GetLocalToWorldTransform(p), dtype=np.float64)
        pts = np.asarray(pts, dtype=np.float64) @ world[:3, :3] + world[3, :3]
        pts = frame.to_internal(pts).astype(np.float32)
        colors, interp = display_color(UsdGeom.Gprim(p))
        name = str(p.GetPath())
        if p.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(p)
            counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
            indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
            if len(counts) == 0 or counts.sum() != len(indices) or indices.max(initial=-1) >= len(pts) \
                    or indices.min(initial=0) < 0:
                raise InputError(name, "mesh topology is malformed")
            faces = triangulate(counts, indices).astype(np.int64)
            m = SceneMesh(name, pts, faces)
            _assign_mesh_colors(m, colors, interp, counts, indices)
            meshes += _by_class(m, p, counts) if semantic_colors else [m]
        elif p.IsA(UsdGeom.Points):
            widths = UsdGeom.Points(p).GetWidthsAttr().Get()
            width = float(np.median(np.asarray(widths))) * frame.meters_per_unit if widths else 0.02
            c = SceneCloud(name, pts, width=width)
            if colors is not None and interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) \
                    and len(colors) == len(pts):
                c.point_colors = colors
            elif colors is not None and len(colors):
                c.color = tuple(float(v) for v in colors[0])
            clouds.append(c)
    return meshes, clouds


def display_color(gprim: UsdGeom.Gprim) -> tuple[np.ndarray | None, str]:
    primvar = gprim.GetDisplayColorPrimvar()
    if not primvar or not primvar.HasValue():
        return None, ""
    values = primvar.ComputeFlattened()
    if values is None or len(values) == 0:
        return None, ""
    colors = np.clip(np.asarray(values, dtype=np.float32).reshape(-1, 3), 0.0, 1.0)
    return colors, str(primvar.GetInterpolation())


def _assign_mesh_colors(m: SceneMesh, colors, interp, counts, indices) -> None:
    if colors is None:
        return
    n_v, n_faces = len(m.points), len(counts)
    if interp == UsdGeom.Tokens.constant or len(colors) == 1:
        m.color = tuple(float(v) for v in colors[0])
    elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(colors) == n_v:
        m.point_colors = colors
    elif interp == UsdGeom.Tokens.uniform and len(colors) == n_faces:
        m.face_colors = colors[_triangle_polygons(counts)] if len(m.faces) else None
    elif interp == UsdGeom.Tokens.faceVarying and len(colors) == len(indices):
        pc = np.zeros((n_v, 3), np.float32)
        pc[indices] = colors  # a preview: one colour per vertex, the last corner wins
        m.point_colors = pc
    else:
        m.color = tuple(float(v) for v in colors.mean(0))


def _triangle_polygons(counts: np.ndarray) -> np.ndarray:
    """The polygon of each triangle ``geometry.triangulate`` makes: for fan position k = 1, 2,
    ..., the polygons with more than k + 1 corners, in polygon order."""
    counts = np.asarray(counts, np.int64)
    if len(counts) and counts.min() == 3 and counts.max() == 3:
        return np.arange(len(counts))
    order = [np.flatnonzero(counts > k + 1) for k in range(1, int(counts.max(initial=0)) - 1)]
    return np.concatenate(order) if order else np.zeros(0, np.int64)


def _class_label(prim: Usd.Prim) -> str | None:
    """The semantic class on ``prim`` itself: the first label, of the first taxonomy of
    ``SEMANTIC_TAXONOMIES`` whose label the palette knows, else of the first one there is."""
    have = {str(t) for t in UsdSemantics.LabelsAPI.GetDirectTaxonomies(prim)}
    labels = []
    for taxonomy in SEMANTIC_TAXONOMIES:
        if taxonomy in have:
            values = UsdSemantics.LabelsAPI(prim, taxonomy).GetLabelsAttr().Get()
            labels += [str(values[0])] if values else []
    return next((lab for lab in labels if class_group(lab)), labels[0] if labels else None)


def _inherited_label(prim: Usd.Prim) -> str | None:
    """The class on ``prim`` or its nearest labelled ancestor."""
    while prim and not prim.IsPseudoRoot():
        label = _class_label(prim)
        if label is not None:
            return label
        prim = prim.GetParent()
    return None


def _by_class(m: SceneMesh, prim: Usd.Prim, counts: np.ndarray) -> list[SceneMesh]:
    """``m`` as one mesh per semantic class of its faces, each in its class colour (faces of
    no labelled subset take the mesh's own or inherited label; with none, they keep their
    display colours). A mesh with no label anywhere comes back as it is."""
    labels: list[str | None] = [_inherited_label(prim)]  # index 0: faces of no labelled subset
    poly = np.zeros(len(counts), np.int64)
    for s in UsdGeom.Subset.GetGeomSubsets(UsdGeom.Imageable(prim), UsdGeom.Tokens.face, SEMANTIC_FAMILY):
        label = _class_label(s.GetPrim())
        if label is None:
            continue
        if label not in labels:
            labels.append(label)
        idx = np.asarray(s.GetIndicesAttr().Get() or [], np.int64)
        poly[idx[(idx >= 0) & (idx < len(counts))]] = labels.index(label)
    if labels == [None]:
        return [m]
    tri_class = poly[_triangle_polygons(counts)]
    parts = []
    for k, label in enumerate(labels):
        tris = np.flatnonzero(tri_class == k)
        if len(tris) == 0:
            continue
        if len(tris) == len(m.faces) and label is not None:  # one class: no copy
            m.label, m.color, m.point_colors, m.face_colors = label, class_color(label), None, None
            return [m]
        parts.append(_submesh(m, tris, label))
    return parts


def _submesh(m: SceneMesh, tris: np.ndarray, label: str | None) -> SceneMesh:
    """Triangles ``tris`` of ``m`` with only the points they use; in the colour of ``label``
    (None: ``m``'s own colours)."""
    faces = m.faces[tris]
    used = np.zeros(len(m.points), bool)
    used[faces] = True
    remap = np.cumsum(used) - 1
    sub = SceneMesh(f"{m.name}:{label}" if label else m.name, m.points[used], remap[faces], label=label)
    if label is not None:
        sub.color = class_color(label)
    else:
        sub.color = m.color
        sub.point_colors = None if m.point_colors is None else m.point_colors[used]
        sub.face_colors = None if m.face_colors is None else m.face_colors[tris]
    return sub


def limit_scene(meshes: list[SceneMesh], clouds: list[SceneCloud], max_triangles: int) -> str:
    """Decimate meshes and thin clouds that would make the preview slow. Returns a note."""
    notes = []
    total = sum(len(m.faces) for m in meshes)
    if max_triangles and total > max_triangles:
        import pyvista as pv

        keep = max_triangles / total
        after = 0
        for m in meshes:
            if len(m.faces) < 1000:
                after += len(m.faces)
                continue
            poly = pv.PolyData.from_regular_faces(m.points, m.faces)
            if m.point_colors is not None:
                poly.point_data["rgb"] = m.point_colors
            # vtkQuadricDecimation; point colours are carried (interpolated) onto the kept points.
            dec = poly.decimate(1.0 - keep, scalars=m.point_colors is not None)
            dec = dec.triangulate()
            m.points = np.asarray(dec.points, np.float32)
            m.faces = np.asarray(dec.regular_faces, np.int64)
            m.point_colors = np.asarray(dec.point_data["rgb"], np.float32) if "rgb" in dec.point_data else None
            if m.face_colors is not None:  # faces are new: keep the average colour
                m.color = tuple(float(v) for v in m.face_colors.mean(0))
                m.face_colors = None
            after += len(m.faces)
        notes.append(f"scene meshes decimated from {total} to {after} triangles (quadric decimation)")
    n_pts = sum(len(c.points) for c in clouds)
    if n_pts > MAX_CLOUD_POINTS:
        stride = int(np.ceil(n_pts / MAX_CLOUD_POINTS))
        for c in clouds:
            c.points = c.points[::stride]
            if c.point_colors is not None:
                c.point_colors = c.point_colors[::stride]
        notes.append(f"point clouds thinned from {n_pts} points (every {stride}th kept)")
    return "; ".join(notes)


# ---------------------------------------------------------------------- motion


class _BodyPoser:
    """Skinned points of one body mesh at a time code, through UsdSkel."""

    def __init__(self, keep_alive: tuple, skinning: UsdSkel.SkinningQuery, skel_query: UsdSkel.SkeletonQuery,
                 rest: np.ndarray, to_world: np.ndarray, frame: StageFrame):
        self._keep_alive = keep_alive  # the queries are only valid while their stage and cache live
        self._skinning = skinning
        self._skel_query = skel_query
        self._rest = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(rest, np.float32))
        # Skinned points come out in skeleton space; then skeleton-to-world, then stage-to-internal.
        self._m = to_world @ frame.matrix

    def points(self, t: float) -> np.ndarray:
        xforms = self._skel_query.ComputeSkinningTransforms(t)
        pts = Vt.Vec3fArray(self._rest)  # a copy: skinning writes in place
        if not self._skinning.ComputeSkinnedPoints(xforms, pts, t):
            raise InputError(str(self._skinning.GetPrim().GetPath()), f"UsdSkel could not skin the body at {t:g}")
        p = np.asarray(pts, dtype=np.float64)
        return (p @ self._m[:3, :3] + self._m[3, :3]).astype(np.float32)


@dataclass
class AnimatedSkeleton:
    """The character's animated UsdSkel skeleton, as ``read_motion`` and the glTF export read it.
    The queries are valid while ``cache`` (and the stage) live."""

    root: Usd.Prim  # the SkelRoot
    cache: UsdSkel.Cache
    query: UsdSkel.SkeletonQuery
    skinning: UsdSkel.SkinningQuery | None  # the first skinned Mesh bound to it, None: a bare skeleton
    meshes: list = field(default_factory=list)  # every skinned Mesh bound to it (a rig may have several)


def animated_skeleton(stage: Usd.Stage) -> AnimatedSkeleton | None:
    """The first visible SkelRoot under the character (else anywhere) with an animated skeleton."""
    root = _find_skel_root(stage)
    if root is None:
        return None
    cache = UsdSkel.Cache()
    skel_root = UsdSkel.Root(root)
    cache.Populate(skel_root, Usd.TraverseInstanceProxies())
    for b in cache.ComputeSkelBindings(skel_root, Usd.TraverseInstanceProxies()):
        q = cache.GetSkelQuery(b.GetSkeleton())
        if q and q.GetAnimQuery():
            targets = [s for s in b.GetSkinningTargets() if s.GetPrim().IsA(UsdGeom.Mesh)]
            return AnimatedSkeleton(root, cache, q, targets[0] if targets else None, targets)
    for p in Usd.PrimRange(root):
        if p.IsA(UsdSkel.Skeleton):
            q = cache.GetSkelQuery(UsdSkel.Skeleton(p))
            if q and q.GetAnimQuery():
                return AnimatedSkeleton(root, cache, q, None)
    return None


def read_motion(stage: Usd.Stage, frame: StageFrame) -> MotionTrack | None:
    """The posed character of ``animated_skeleton``, None when the stage has none."""
    found = animated_skeleton(stage)
    if found is None:
        return None
    root, cache, skel_query, skinning = found.root, found.cache, found.query, found.skinning
    where = str(root.GetPath())
    anim = skel_query.GetAnimQuery()
    times = anim.GetJointTransformTimeSamples()
    if not times:
        times = [stage.GetStartTimeCode()]
    lo, hi = int(np.floor(min(times))), int(np.ceil(max(times)))
    frames = np.arange(lo, hi + 1, dtype=np.int64)

    topo = skel_query.GetTopology()
    order = list(skel_query.GetJointOrder())
    names = [str(j).split("/")[-1] for j in order]
    parents = np.array([topo.GetParent(i) for i in range(len(order))], dtype=np.int64)
    skel_prim = skel_query.GetSkeleton().GetPrim()
    xf = UsdGeom.XformCache(Usd.TimeCode.Default())
    to_world = np.array(xf.GetLocalToWorldTransform(skel_prim), dtype=np.float64)
    m = to_world @ frame.matrix  # row vectors: skel space -> world -> internal

    pelvis, forward = rig_pelvis(skel_query, names, parents, m)
    joints = np.empty((len(frames), len(order), 3))
    facing = np.empty(len(frames))
    for i, t in enumerate(frames):
        xfs = np.array(skel_query.ComputeJointSkelTransforms(float(t)), dtype=np.float64)  # (J, 4, 4)
        if len(xfs) != len(order):
            raise InputError(where, f"skeleton has {len(order)} joints but the animation gave {len(xfs)}")
        joints[i] = xfs[:, 3, :3] @ m[:3, :3] + m[3, :3]
        x_axis = forward @ xfs[pelvis, :3, :3] @ m[:3, :3]  # the pelvis' rest facing, posed, in internal axes
        facing[i] = np.arctan2(x_axis[1], x_axis[0])
    if not np.isfinite(joints).all():
        raise InputError(where, "the animation has NaN or infinite joint transforms")

    contacts = None
    attr = root.GetAttribute(CONTACT_ATTR)
    if attr and attr.HasValue():
        vals = [attr.Get(float(t)) for t in frames]
        if all(v is not None and len(v) == 4 for v in vals):
            contacts = np.clip(np.asarray([list(v) for v in vals], dtype=np.float32), 0.0, 1.0)
    contact_joints = [names.index(n) for n in CONTACT_JOINTS] if all(n in names for n in CONTACT_JOINTS) else []

    texts = [(x["text"], *x["frames"]) for x in read_texts(root)]

    faces = None
    poser = None
    color = DEFAULT_BODY_COLOR
    if skinning is not None:
        mesh = UsdGeom.Mesh(skinning.GetPrim())
        rest = np.asarray(mesh.GetPointsAttr().Get() or [], dtype=np.float32)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
        indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
        if len(rest) and len(counts) and counts.sum() == len(indices) and indices.max() < len(rest):
            faces = triangulate(counts, indices).astype(np.int64)
            poser = _BodyPoser((stage, cache), skinning, skel_query, rest, to_world, frame)
            colors, _ = display_color(UsdGeom.Gprim(mesh.GetPrim()))
            if colors is not None:
                color = tuple(float(v) for v in colors.mean(0))
    return MotionTrack(frames=frames, joint_names=names, parents=parents, joints=joints, facing=facing,
                       contacts=contacts, contact_joints=contact_joints, texts=texts, body_faces=faces,
                       body_color=color, pelvis_index=pelvis, _poser=poser)


def rig_pelvis(skel_query, names: list[str], parents: np.ndarray, m: np.ndarray) -> tuple[int, np.ndarray]:
    """(pelvis joint, its rest facing in its own frame, a row vector). SMPL's pelvis is the root
    and faces its +X; any other skeleton (a rig from ``scenic-usd retarget``) is read by its rest
    pose (``rig.joint_map.structural_map``): the pelvis where the legs meet, facing left x up
    from its hips."""
    x = np.array([1.0, 0.0, 0.0])
    if "left_hip" in names and "right_hip" in names:
        return 0, x
    from scenic_usd.rig.joint_map import structural_map

    rest = np.array(skel_query.ComputeJointSkelTransforms(Usd.TimeCode.Default(), True), dtype=np.float64)
    pos = rest[:, 3, :3] @ m[:3, :3] + m[3, :3]
    found = structural_map(parents, pos, float(pos[:, 2].min()))
    if not {0, 1, 2} <= set(found):
        return 0, x
    pelvis = found[0]
    left = pos[found[1]] - pos[found[2]]
    fwd = np.cross(left, [0.0, 0.0, 1.0])  # left x up
    if np.linalg.norm(fwd) < 1e-9:
        return pelvis, x
    fwd_skel = (fwd / np.linalg.norm(fwd)) @ np.linalg.inv(m[:3, :3])  # internal -> skeleton space
    return pelvis, fwd_skel @ np.linalg.inv(rest[pelvis, :3, :3])  # -> the pelvis' own frame


def _ground_under(stage: Usd.Stage, pelvis: np.ndarray) -> np.ndarray | None:
    """The supporting surface under each pelvis position: the stage's baked surface field, or
    one rasterised from its geometry; None when the stage has nothing to walk on."""
    from scenic_usd.stage.surface import surface_for_stage

    try:
        field = surface_for_stage(stage)
    except InputError:
        return None
    return np.asarray(field.height_below(np.asarray(pelvis, np.float64)), np.float64)


def _find_skel_root(stage: Usd.Stage) -> Usd.Prim | None:
    """The first visible SkelRoot under the character (else anywhere): a retargeted shot hides the
    SMPL proxy and shows the user's rig beside it (``scenic-usd retarget``)."""
    char = character_prim(stage)
    for start in ([char] if char is not None else []) + [stage.GetPseudoRoot()]:
        for p in Usd.PrimRange(start):
            if p.IsA(UsdSkel.Root) and UsdGeom.Imageable(p).ComputeVisibility() != UsdGeom.Tokens.invisible:
                return p
    return None


def rest_body(start: CharacterStart) -> tuple[np.ndarray, np.ndarray]:
    """The proxy body in its rest pose standing at the character start, facing its heading."""
    from scenic_usd.body.proxy import default_proxy

    body = default_proxy()
    h = np.radians(start.heading_deg)
    rz = np.array([[np.cos(h), -np.sin(h), 0], [np.sin(h), np.cos(h), 0], [0, 0, 1.0]])
    pelvis = body.joints_rest[0]
    v = (body.vertices_rest - [pelvis[0], pelvis[1], 0.0]) @ rz.T + np.asarray(start.position)
    return v.astype(np.float32), body.faces


