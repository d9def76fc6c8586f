"""Reading a user's rig: a UsdSkel stage (SkelRoot, Skeleton, skinned meshes), or a glTF file
converted to one on the way.

Conventions. USD matrices act on row vectors (``p' = p M``); everything here is the
column-vector transpose (``p' = M p``), ``(..., 4, 4)`` numpy. A joint's *local* transform is
relative to its parent joint (the root joint's to the skeleton's space), its *skel* transform
the product down from the root, as UsdSkel defines them. The rig's skeleton space reaches the
shot's character space through ``skel_to_char``: the skeleton prim's transform inside the rig
file (relative to the referenced prim's parent), then ``StageFrame`` of the rig file (its
``metersPerUnit`` and ``upAxis`` to metres, Z up), which the shot layer authors on the prim
that holds the reference (``/World/Character/Rig``).

Which prim is referenced: the rig file's ``defaultPrim`` when it holds the SkelRoot, else the
SkelRoot's top-level ancestor, so materials and other prims beside the SkelRoot come along.
With several SkelRoots, the one whose skeleton skins the most meshes is used.

Rest pose: ``restTransforms`` (derived from ``bindTransforms`` when not authored). The floor
the rig stands on is the lowest point of its meshes skinned in the rest pose (the lowest joint
without meshes).

glTF (``gltf_rig_layer``): the skin's joints (plus the nodes that keep them one tree, as
``motion.gltf`` reads them) become the Skeleton, named by valid prim names with the original
names in ``jointNames``; rest transforms are the nodes' TRS (the root joint's includes every
node above it), bind transforms the inverse bind matrices inverted; every mesh node skinned
by that skin becomes one Mesh (primitives merged, triangles only), with ``JOINTS_n`` /
``WEIGHTS_n`` as ``primvars:skel:jointIndices`` / ``jointWeights`` (weights renormalised),
vertex normals and one ``displayColor`` per face from the material's base colour. The layer
keeps glTF's axes and units (``upAxis = "Y"``, ``metersPerUnit = 1``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt

from scenic_usd.body.rotations import nearest_rotation
from scenic_usd.errors import InputError
from scenic_usd.stage.contract import StageFrame, USD_SUFFIXES, usd_error_message
from scenic_usd.stage.prims import child_name

__all__ = ["Rig", "load_rig", "read_usd_rig", "gltf_rig_layer", "polar", "RIG_SUFFIXES"]

RIG_SUFFIXES = USD_SUFFIXES + (".glb", ".gltf", ".glb.gz", ".gltf.gz")


polar = nearest_rotation  # the one owner: body.rotations


def _np(m) -> np.ndarray:
    """Gf.Matrix4d (row vectors) -> (4, 4) column-vector numpy."""
    return np.array(m, dtype=np.float64).T


def _gf(m: np.ndarray) -> Gf.Matrix4d:
    return Gf.Matrix4d(np.asarray(m, dtype=np.float64).T.tolist())


@dataclass(eq=False)
class Rig:
    """A rig, read. Joint arrays are in skeleton order (parents first)."""

    source: str  # what the user gave (names errors)
    stage: Usd.Stage  # kept open: the skinning queries live on it
    layer: Sdf.Layer | None  # a converted rig (glTF), written beside the shot; None: ``source`` is referenced
    ref_prim: Sdf.Path  # the prim the shot references
    skel_root: Sdf.Path
    skeleton: Sdf.Path
    joints: list[str]  # UsdSkel joint paths (tokens)
    names: list[str]  # joint names (``jointNames`` where authored, else the last path element)
    parents: np.ndarray  # (K,) -1 for the root
    rest_local: np.ndarray  # (K, 4, 4) column-vector local rest transforms, rig units
    bind_skel: np.ndarray  # (K, 4, 4) bind transforms (skeleton space)
    skel_to_ref: np.ndarray  # (4, 4) skeleton space -> the referenced prim's parent space (rig units and axes)
    skel_to_skel_root: np.ndarray  # (4, 4) skeleton space -> the SkelRoot's local space
    frame: StageFrame  # the rig file's units and up axis
    skinning: list = field(default_factory=list)  # UsdSkel.SkinningQuery per skinned mesh
    mesh_points: list = field(default_factory=list)  # Vt.Vec3fArray rest points per skinned mesh
    _keep: tuple = field(default=(), repr=False)  # the cache the queries need alive

    # ------------------------------------------------------------------ derived
    @property
    def num_joints(self) -> int:
        return len(self.joints)

    @property
    def ref_to_char(self) -> np.ndarray:
        """(4, 4) the transform the shot puts on the prim holding the reference: rig units and
        axes -> metres, Z up (column vectors)."""
        return self.frame.matrix.T

    @property
    def skel_to_char(self) -> np.ndarray:
        return self.ref_to_char @ self.skel_to_ref

    def skel_transforms(self, local: np.ndarray) -> np.ndarray:
        """(..., K, 4, 4) local joint transforms -> skel transforms (products down from the root)."""
        out = np.empty_like(local)
        for k, p in enumerate(self.parents):
            out[..., k, :, :] = local[..., k, :, :] if p < 0 else out[..., p, :, :] @ local[..., k, :, :]
        return out

    def rest_skel(self) -> np.ndarray:
        return self.skel_transforms(self.rest_local)

    def rest_char(self) -> tuple[np.ndarray, np.ndarray]:
        """Rest-pose joint positions (K, 3) and rotations (K, 3, 3), character space (metres, Z up)."""
        m = self.skel_to_char @ self.rest_skel()
        return m[:, :3, 3].copy(), polar(m[:, :3, :3])

    def skinned_points(self, skel: np.ndarray, time: float = 0.0) -> list[np.ndarray]:
        """The meshes posed by (K, 4, 4) skel transforms, each (V, 3) in skeleton space (UsdSkel's
        own linear blend skinning, with the meshes' joint orders and geomBindTransforms)."""
        xf = np.swapaxes(skel @ np.linalg.inv(self.bind_skel), -1, -2)  # row-vector inverse(bind) * skel
        xforms = Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(xf))
        out = []
        for query, rest in zip(self.skinning, self.mesh_points):
            pts = Vt.Vec3fArray(rest)  # a copy: skinning writes in place (rigidly bound meshes too)
            if not query.ComputeSkinnedPoints(xforms, pts, time):
                raise InputError(self.source, f"UsdSkel could not skin {query.GetPrim().GetPath()}")
            out.append(np.asarray(pts, np.float64))
        return out

    def floor_z(self) -> float:
        """Height (character space) of the lowest point of the rest-pose meshes (joints without meshes)."""
        s = self.skel_to_char
        pts = self.skinned_points(self.rest_skel())
        if pts:
            allp = np.concatenate(pts)
            return float((allp @ s[:3, :3].T + s[:3, 3])[:, 2].min())
        return float(self.rest_char()[0][:, 2].min())


# --------------------------------------------------------------------------- USD


def load_rig(path: str | os.PathLike) -> Rig:
    """A rig from a USD stage or (``.glb``/``.gltf``, optionally gzip'd) a glTF file."""
    where = os.fspath(path)
    p = Path(where)
    if not p.exists():
        raise InputError(where, "no such file")
    if p.is_dir():
        raise InputError(where, "is a folder, not a rig file")
    lower = where.lower()
    if lower.endswith((".glb", ".gltf", ".glb.gz", ".gltf.gz")):
        layer = gltf_rig_layer(where)
        return read_usd_rig(where, Usd.Stage.Open(layer), layer)
    if p.suffix.lower() not in USD_SUFFIXES:
        raise InputError(where, f"not a rig file (expected one of {', '.join(RIG_SUFFIXES)})")
    try:
        stage = Usd.Stage.Open(where, Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise InputError(where, f"not a readable USD file ({usd_error_message(exc)})") from None
    if stage is None:
        raise InputError(where, "not a readable USD file")
    return read_usd_rig(where, stage, None)


def _transform(prim: Usd.Prim) -> np.ndarray:
    return _np(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())) \
        if prim.IsA(UsdGeom.Xformable) else np.eye(4)


def read_usd_rig(where: str, stage: Usd.Stage, layer: Sdf.Layer | None) -> Rig:
    roots = [p for p in stage.Traverse() if p.IsA(UsdSkel.Root)]
    if not roots:
        raise InputError(where, "no SkelRoot: not a skinned character (expected a SkelRoot holding a Skeleton "
                                "and its meshes)")
    cache = UsdSkel.Cache()
    best = None  # (meshes, order, skel_root prim, skeleton, skinning targets)
    for order, root in enumerate(roots):
        sroot = UsdSkel.Root(root)
        cache.Populate(sroot, Usd.PrimDefaultPredicate)
        for b in cache.ComputeSkelBindings(sroot, Usd.PrimDefaultPredicate):
            targets = list(b.GetSkinningTargets())
            if best is None or len(targets) > best[0]:
                best = (len(targets), order, root, b.GetSkeleton(), targets)
        if best is None:
            for p in Usd.PrimRange(root):
                if p.IsA(UsdSkel.Skeleton):
                    best = (0, order, root, UsdSkel.Skeleton(p), [])
                    break
    if best is None:
        raise InputError(where, f"the SkelRoot {roots[0].GetPath()} holds no Skeleton")
    _, _, root, skel, targets = best
    query = cache.GetSkelQuery(skel)
    if not query:
        raise InputError(where, f"the Skeleton {skel.GetPath()} is not valid UsdSkel (check its joints, "
                                f"bindTransforms and restTransforms)")
    joints = [str(j) for j in (skel.GetJointsAttr().Get() or [])]
    if not joints:
        raise InputError(where, f"the Skeleton {skel.GetPath()} has no joints")
    topo = query.GetTopology()
    ok, why = topo.Validate()
    if not ok:
        raise InputError(where, f"the Skeleton {skel.GetPath()} has a bad joint hierarchy ({why})")
    parents = np.array([topo.GetParent(i) for i in range(len(joints))], dtype=np.int64)
    if any(p >= i for i, p in enumerate(parents)):
        raise InputError(where, f"the Skeleton {skel.GetPath()} does not list parent joints before children")
    k = len(joints)
    rest = skel.GetRestTransformsAttr().Get()
    bind = skel.GetBindTransformsAttr().Get()
    bind = np.stack([_np(m) for m in bind]) if bind is not None and len(bind) == k else None
    rest = np.stack([_np(m) for m in rest]) if rest is not None and len(rest) == k else None
    if rest is None and bind is None:
        raise InputError(where, f"the Skeleton {skel.GetPath()} has neither restTransforms nor bindTransforms "
                                f"for its {k} joints")
    if rest is None:
        rest = np.stack([bind[j] if p < 0 else np.linalg.inv(bind[p]) @ bind[j] for j, p in enumerate(parents)])
    if not np.isfinite(rest).all():
        raise InputError(where, f"the Skeleton {skel.GetPath()} has non-finite rest transforms")
    names_attr = skel.GetJointNamesAttr().Get()
    names = [str(n) for n in names_attr] if names_attr is not None and len(names_attr) == k else \
        [j.split("/")[-1] for j in joints]
    rig = Rig(source=where, stage=stage, layer=layer, ref_prim=_reference_prim(stage, root), skel_root=root.GetPath(),
              skeleton=skel.GetPath(), joints=joints, names=names, parents=parents, rest_local=rest,
              bind_skel=np.zeros((k, 4, 4)), skel_to_ref=_transform(skel.GetPrim()),
              skel_to_skel_root=np.linalg.inv(_transform(root)) @ _transform(skel.GetPrim()),
              frame=StageFrame.of(stage), _keep=(cache, query))
    rig.bind_skel = bind if bind is not None else rig.rest_skel()
    for t in targets:
        prim = t.GetPrim()
        pts = UsdGeom.PointBased(prim).GetPointsAttr().Get() if prim.IsA(UsdGeom.PointBased) else None
        if pts is None or len(pts) == 0:
            continue
        rig.skinning.append(t)
        rig.mesh_points.append(Vt.Vec3fArray(pts))
    return rig


def _reference_prim(stage: Usd.Stage, root: Usd.Prim) -> Sdf.Path:
    default = stage.GetDefaultPrim()
    path = root.GetPath()
    if default and path.HasPrefix(default.GetPath()):
        return default.GetPath()
    return path.GetPrefixes()[0]


# --------------------------------------------------------------------------- glTF


def _trs(t, q_xyzw, s) -> np.ndarray:
    from scenic_usd.motion.gltf import _quat_xyzw_to_matrix

    m = np.eye(4)
    m[:3, :3] = _quat_xyzw_to_matrix(np.asarray(q_xyzw, np.float64)) * np.asarray(s, np.float64)[None, :]
    m[:3, 3] = t
    return m


def gltf_rig_layer(path: str | os.PathLike, skin: int = 0) -> Sdf.Layer:
    """The skinned character of a glTF file as an (anonymous) UsdSkel layer (module doc)."""
    from scenic_usd.motion.gltf import _skeleton_nodes, read_gltf

    where = os.fspath(path)
    f = read_gltf(where)
    g = f.gltf
    parents_all = f.node_parents()
    nodes = _skeleton_nodes(f, skin, parents_all)
    index = {n: k for k, n in enumerate(nodes)}
    parents = [index.get(parents_all[n], -1) for n in nodes]
    raw_names = [g.nodes[n].name or f"joint{n}" for n in nodes]
    paths: list[str] = []
    used: dict[int, set[str]] = {}
    for k, (n, p) in enumerate(zip(nodes, parents)):
        name = child_name(raw_names[k], f"joint{n}", used=used.setdefault(p, set()))
        paths.append(name if p < 0 else f"{paths[p]}/{name}")
    local = np.stack([_trs(*f.rest_trs(n)) for n in nodes])
    above = np.eye(4)
    a = parents_all[nodes[0]]
    while a >= 0:
        above = _trs(*f.rest_trs(a)) @ above
        a = parents_all[a]
    local[0] = above @ local[0]
    world = np.empty_like(local)
    for k, p in enumerate(parents):
        world[k] = local[k] if p < 0 else world[p] @ local[k]
    sk = g.skins[skin]
    skin_joints = list(sk.joints)
    bind = world.copy()
    if sk.inverseBindMatrices is not None:
        ibm = f.accessor(sk.inverseBindMatrices)
        if ibm.shape != (len(skin_joints), 16):
            raise InputError(where, f"skin {skin}: {ibm.shape[0]} inverse bind matrices for {len(skin_joints)} joints")
        for i, n in enumerate(skin_joints):
            m = ibm[i].reshape(4, 4).T  # column-major in the file
            try:
                bind[index[n]] = np.linalg.inv(m)
            except np.linalg.LinAlgError:
                raise InputError(where, f"skin {skin}: the inverse bind matrix of {g.nodes[n].name!r} is singular") \
                    from None
    mesh_nodes = [n for n in range(len(g.nodes)) if g.nodes[n].mesh is not None and g.nodes[n].skin == skin]
    if not mesh_nodes:
        raise InputError(where, f"no mesh is skinned by skin {skin}: not a skinned character")
    pts, nrm, idx, jnt, wgt, col = [], [], [], [], [], []
    base = 0
    remap = np.array([index[n] for n in skin_joints], dtype=np.int64)
    for n in mesh_nodes:
        mesh = g.meshes[g.nodes[n].mesh]
        for pi, prim in enumerate(mesh.primitives):
            what = f"mesh {mesh.name!r} primitive {pi}"
            if prim.mode not in (None, 4):
                raise InputError(where, f"{what}: only triangles are supported (mode {prim.mode})")
            at = prim.attributes
            if at.POSITION is None or at.JOINTS_0 is None or at.WEIGHTS_0 is None:
                raise InputError(where, f"{what}: needs POSITION, JOINTS_0 and WEIGHTS_0")
            p = f.accessor(at.POSITION)
            v = len(p)
            tri = f.accessor(prim.indices)[:, 0].astype(np.int64) if prim.indices is not None else np.arange(v)
            if len(tri) % 3 or (len(tri) and (tri.min() < 0 or tri.max() >= v)):
                raise InputError(where, f"{what}: bad triangle indices")
            js = [f.accessor(at.JOINTS_0)]
            ws = [f.accessor(at.WEIGHTS_0)]
            if getattr(at, "JOINTS_1", None) is not None and getattr(at, "WEIGHTS_1", None) is not None:
                js.append(f.accessor(at.JOINTS_1))
                ws.append(f.accessor(at.WEIGHTS_1))
            j = np.concatenate(js, axis=1).astype(np.int64)
            w = np.concatenate(ws, axis=1)
            if j.shape[0] != v or w.shape != j.shape or j.min() < 0 or j.max() >= len(skin_joints):
                raise InputError(where, f"{what}: joint indices do not match the skin's {len(skin_joints)} joints")
            pts.append(p)
            nrm.append(f.accessor(at.NORMAL) if at.NORMAL is not None else None)
            idx.append(tri + base)
            jnt.append(remap[j])
            wgt.append(w)
            color = (0.8, 0.8, 0.8)
            if prim.material is not None and 0 <= prim.material < len(g.materials):
                pbr = g.materials[prim.material].pbrMetallicRoughness
                if pbr is not None and pbr.baseColorFactor:
                    color = tuple(float(c) for c in pbr.baseColorFactor[:3])
            col.append(np.tile(color, (len(tri) // 3, 1)))
            base += v
    width = max(j.shape[1] for j in jnt)
    jnt = np.concatenate([np.pad(j, ((0, 0), (0, width - j.shape[1]))) for j in jnt])
    wgt = np.concatenate([np.pad(w, ((0, 0), (0, width - w.shape[1]))) for w in wgt])
    total = wgt.sum(axis=1, keepdims=True)
    if (total <= 0).any():
        raise InputError(where, f"{int((total <= 0).sum())} vertices have no joint weight")
    wgt = wgt / total
    points = np.concatenate(pts)
    faces = np.concatenate(idx)
    normals = np.concatenate(nrm) if all(x is not None for x in nrm) else None
    colors = np.concatenate(col)

    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    scene_root = next((g.nodes[n].name for n in g.scenes[g.scene or 0].nodes), None) if g.scenes else None
    root_name = child_name(scene_root or Path(where).name.split(".")[0], "Character")
    root_path = Sdf.Path("/" + root_name)
    root = UsdSkel.Root.Define(stage, root_path)
    stage.SetDefaultPrim(root.GetPrim())
    skel_path = root_path.AppendChild("Skeleton")
    skel = UsdSkel.Skeleton.Define(stage, skel_path)
    skel.CreateJointsAttr().Set(Vt.TokenArray(paths))
    skel.CreateJointNamesAttr().Set(Vt.TokenArray(raw_names))
    skel.CreateRestTransformsAttr().Set(Vt.Matrix4dArray([_gf(m) for m in local]))
    skel.CreateBindTransformsAttr().Set(Vt.Matrix4dArray([_gf(m) for m in bind]))
    UsdGeom.Imageable(skel).CreatePurposeAttr().Set(UsdGeom.Tokens.guide)
    UsdSkel.BindingAPI.Apply(root.GetPrim()).CreateSkeletonRel().SetTargets([skel_path])

    from scenic_usd.stage.prims import define_mesh

    mesh_name = child_name(g.nodes[mesh_nodes[0]].name or "Body", "Body", used={"Skeleton"})
    mesh = define_mesh(stage, root_path.AppendChild(mesh_name), points, np.full(len(faces) // 3, 3, np.int32),
                       faces, normals=normals)
    primvar = mesh.CreateDisplayColorPrimvar()
    uniq = np.unique(colors, axis=0)
    if len(uniq) == 1:
        primvar.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(uniq, np.float32)))
        primvar.SetInterpolation(UsdGeom.Tokens.constant)
    else:
        primvar.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(colors, np.float32)))
        primvar.SetInterpolation(UsdGeom.Tokens.uniform)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel_path])
    binding.CreateJointIndicesPrimvar(False, width).Set(Vt.IntArray.FromNumpy(np.ascontiguousarray(jnt.reshape(-1),
                                                                                                      np.int32)))
    binding.CreateJointWeightsPrimvar(False, width).Set(Vt.FloatArray.FromNumpy(np.ascontiguousarray(
        wgt.reshape(-1), np.float32)))
    binding.CreateGeomBindTransformAttr().Set(Gf.Matrix4d(1.0))
    lo, hi = points.min(0), points.max(0)
    root.CreateExtentAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
    layer.customLayerData = {"scenic_usd": {"convertedFrom": Path(where).name}}
    return layer
