"""``scenic-usd retarget``: the stairs sample's generated shot on other characters.

Two rigs with other proportions and rest poses than SMPL's: a Mixamo-named A-pose rig built in
code (Y up, centimetres, 20 % longer legs; ``fixtures_rigs``) and the Rigify mannequin of
``../shared/data/quaternius_ual`` loaded from its glTF (T-pose, 1.83 m, longer feet; skipped
when the data folder is missing). Everything is measured on the written stage through UsdSkel:
the rig's joints where the composed SkelAnimation puts them, SMPL's where its own does.
"""

import json
import shutil

import numpy as np
import pytest
import torch
from pxr import Usd, UsdGeom, UsdSkel

from conftest import SAMPLES, SHARED_DATA
from fixtures_rigs import legless_rig, mixamo_rig, renamed
from scenic_usd.errors import InputError
from scenic_usd.stage.summary import MOTION_VARIANT_SET
from scenic_usd.stage.validate import ERROR, validate_stage

QUATERNIUS = SHARED_DATA / "quaternius_ual" / "human-base-animations.glb.gz"
CONTACT_CM = 2.0  # the bars
SINK_CM = 2.0


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    """The stairs sample with 100 frames of climbing from the shipped model (about 8 s)."""
    from scenic_usd.generate import GenerateOptions, generate

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("stairs")
    stage = root / "stairs.usda"
    shutil.copy(SAMPLES / "stairs.usda", stage)
    out = root / "shot.usda"
    generate(stage, GenerateOptions(sampler="ddim", steps=4, max_segments=3, seed=0), output=out)
    return out


@pytest.fixture(scope="module")
def mixamo(tmp_path_factory):
    return mixamo_rig(tmp_path_factory.mktemp("rigs") / "mixamo_apose.usda")


def _rig(kind, mixamo):
    if kind == "mixamo":
        return mixamo
    if not QUATERNIUS.exists():
        pytest.skip(f"{QUATERNIUS} is not here (the shared data folder is not part of every clone)")
    return QUATERNIUS


def _joints(stage, skel_path, frames):
    """(T, J, 3) world joint positions of a skeleton, through UsdSkel and the prim's transform."""
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(skel_path))
    query = UsdSkel.Cache().GetSkelQuery(skel)
    world = np.array(UsdGeom.Xformable(skel).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    out = []
    for f in frames:
        xf = np.array(query.ComputeJointSkelTransforms(float(f)))
        out.append(xf[:, 3, :3] @ world[:3, :3] + world[3, :3])
    return np.array(out)


@pytest.mark.parametrize("kind", ["mixamo", "rigify"])
def test_retarget_stairs_shot_onto_rig(kind, shot, mixamo, tmp_path):
    from scenic_usd.retarget import plan_retarget, retarget
    from scenic_usd.rig.solve import _below_surface, _sole_points, contact_targets, prepare, smpl_sole_heights

    rig = _rig(kind, mixamo)
    out = tmp_path / f"shot_{kind}.usda"
    events = []
    result = retarget(shot, rig, out, progress=events.append)
    assert result.family == kind and len(result.joint_map) == 22
    assert events and sum(e.frames for e in events) == events[0].total

    stage = Usd.Stage.Open(str(out))
    errors = [str(f) for f in validate_stage(stage) if f.severity == ERROR]
    assert errors == []
    # the samples stay variants, the SMPL proxy is hidden, not deleted
    char = stage.GetPrimAtPath("/World/Character")
    shot_stage = Usd.Stage.Open(str(shot))
    assert char.GetVariantSets().GetVariantSet(MOTION_VARIANT_SET).GetVariantNames() == \
        shot_stage.GetPrimAtPath("/World/Character").GetVariantSets().GetVariantSet(MOTION_VARIANT_SET).GetVariantNames()
    proxy = stage.GetPrimAtPath("/World/Character/Motion")
    assert proxy and UsdGeom.Imageable(proxy).ComputeVisibility() == UsdGeom.Tokens.invisible
    assert out.read_text().count("subLayers") == 1 and shot.name in out.read_text()
    assert stage.GetEndTimeCode() == shot_stage.GetEndTimeCode()

    # the rig skins without errors, driven by the new animation
    plan = plan_retarget(shot, rig)
    setup = prepare(plan.rig, plan.jmap)
    from scenic_usd.rig.layers import RIG_PRIM, model_name

    base = RIG_PRIM.AppendChild(model_name(plan.rig))
    skel_path = base.AppendPath(plan.rig.skeleton.MakeRelativePath(plan.rig.ref_prim))
    root_path = base.AppendPath(plan.rig.skel_root.MakeRelativePath(plan.rig.ref_prim))
    cache = UsdSkel.Cache()
    skel_root = UsdSkel.Root(stage.GetPrimAtPath(root_path))
    assert cache.Populate(skel_root, Usd.PrimDefaultPredicate)
    (binding,) = cache.ComputeSkelBindings(skel_root, Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(binding.GetSkeleton())
    assert query.GetAnimQuery().GetPrim().GetPath() == RIG_PRIM.AppendChild("Animation")
    end = int(stage.GetEndTimeCode())
    for target in binding.GetSkinningTargets():
        points = UsdGeom.Mesh(target.GetPrim()).GetPointsAttr().Get()
        for f in (0, end // 2, end):
            pts = type(points)(points)
            assert target.ComputeSkinnedPoints(query.ComputeSkinningTransforms(f), pts, f)
            assert np.isfinite(np.asarray(pts)).all()

    # feet on SMPL's contact points (scaled to the rig's feet: its joint heights above the sole,
    # its foot length; moved onto the stairs where SMPL's own foot is in a step), and on the stairs
    frames = range(end + 1)
    smpl = _joints(stage, "/World/Character/Motion/Skeleton", frames)
    rig_pos = _joints(stage, skel_path, frames)
    attr = stage.GetPrimAtPath("/World/Character/Motion").GetAttribute("scenic:motion:footContacts")
    contacts = np.array([list(attr.Get(f)) for f in frames]) > 0.5
    surface = plan.shot.surface()
    targets = contact_targets(setup, smpl, smpl_sole_heights(), surface)
    jm = setup.jmap.pos
    err = {}
    for k, (kind_pt, side, smpl_joint) in enumerate((("heel", 0, 7), ("heel", 1, 8), ("toe", 0, 10), ("toe", 1, 11))):
        on = contacts[:, k]
        assert on.any()
        d = np.linalg.norm(rig_pos[on, jm[smpl_joint]] - targets[kind_pt][on, side], axis=-1)
        err[(kind_pt, side)] = 100 * d.max()
    worst = max(err.values())
    rot = np.array([np.array(query.ComputeJointSkelTransforms(float(f)))[:, :3, :3] for f in frames])
    world = np.array(UsdGeom.Xformable(stage.GetPrimAtPath(skel_path)).ComputeLocalToWorldTransform(0))
    from scenic_usd.rig.rig import polar

    w = polar(np.swapaxes(rot @ world[:3, :3], -1, -2))  # world rotations, column vectors
    sink = 0.0
    for side in (0, 1):
        ja, jt = jm[7 + side], jm[10 + side]
        soles = _sole_points(setup, rig_pos[:, ja], w, ja, jt)
        sink = max(sink, 100 * _below_surface(surface, soles).max())
    shift = result.reports["sample_000"].target_shift_cm  # SMPL's own feet in the steps, moved out
    print(f"{kind}: contact error max {worst:.2f} cm {err}, sink {sink:.2f} cm, targets moved <= {shift:.2f} cm")

    # the previewer shows the rig (the hidden proxy skipped) and follows its hips
    from scenic_usd.preview.scene import load_preview

    track = load_preview(out).motion
    assert len(track.joint_names) == plan.rig.num_joints
    assert "hips" in track.joint_names[track.pelvis_index].lower()
    assert np.allclose(track.pelvis, rig_pos[:, jm[0]], atol=1e-3)
    assert worst < CONTACT_CM, err
    assert sink < SINK_CM


def test_rig_without_legs_is_refused_before_writing(cli, shot, tmp_path):
    rig = legless_rig(tmp_path / "legless.usda")
    out = tmp_path / "out.usda"
    r = cli("retarget", shot, "--rig", rig, "-o", out)
    assert r.exit_code == 2, r.output
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    assert "left_hip" in lines[0] and "right_ankle" in lines[0] and "Traceback" not in r.output
    assert not out.exists() and not (tmp_path / "out.motion").exists()
    with pytest.raises(InputError, match="no usable joint map"):
        from scenic_usd.retarget import retarget

        retarget(shot, rig, out)
    assert not out.exists() and not (tmp_path / "out.motion").exists()


def test_user_json_map_and_structural_fallback(cli, shot, mixamo, tmp_path):
    """Joints named bone_0, bone_1, ...: found by structure alone, or as a JSON map says."""
    from scenic_usd.retarget import plan_retarget
    from fixtures_rigs import MIXAMO_OF

    names = {}

    def anon(name):
        return names.setdefault(name, f"bone_{len(names)}")

    rig = renamed(mixamo, tmp_path / "anon.usda", anon)
    want = {smpl: names[f"mixamorig_{m}"] for smpl, m in MIXAMO_OF.items()}
    plan = plan_retarget(shot, rig)
    assert plan.jmap.family == "structure"
    assert plan.jmap.names(plan.rig.names) == want

    # a JSON map (rig -> SMPL here; either direction works) that says otherwise for the head
    mapping = {v: k for k, v in want.items() if k != "head"}
    mapping[want["neck"]] = "head"  # the neck joint plays SMPL's head; SMPL's neck stays unmapped
    mapping = {k: v for k, v in mapping.items() if v != "neck"}
    map_file = tmp_path / "map.json"
    map_file.write_text(json.dumps(mapping))
    out = tmp_path / "anon_shot.usda"
    r = cli("retarget", shot, "--rig", rig, "--map", map_file, "-o", out, "--json")
    assert r.exit_code == 0, r.output
    info = json.loads(r.output[r.output.index("{"):])
    assert info["family"].startswith("custom")
    assert info["joint_map"]["head"] == want["neck"]
    assert info["joint_map"].get("neck") != want["neck"]
    assert out.exists() and [str(f) for f in validate_stage(Usd.Stage.Open(str(out))) if f.severity == ERROR] == []

    map_file.write_text(json.dumps({"left_knee": "no_such_joint"}))
    bad = cli("retarget", shot, "--rig", rig, "--map", map_file, "-o", tmp_path / "bad.usda")
    assert bad.exit_code == 2 and "no_such_joint" in bad.output and not (tmp_path / "bad.usda").exists()


@pytest.mark.parametrize("family, spell", [
    ("mixamo", lambda n: n), ("mixamo", lambda n: n.replace("mixamorig:", "mixamorig1:")),
    ("mixamo", lambda n: n.replace(":", "_")),  # as USD prim names spell it
    ("ue5_manny", lambda n: n), ("ue4_mannequin", lambda n: n), ("rigify", lambda n: n.replace("-", "_").replace(".", "_")),
    ("bandai", lambda n: n), ("cmu_mb", lambda n: n),
])
def test_rig_families_are_found_by_name(family, spell):
    from scenic_usd.motion.retarget import JOINT_MAPS
    from scenic_usd.rig.joint_map import best_family

    names = []
    for entry in JOINT_MAPS[family].values():
        for n in (entry,) if isinstance(entry, str) else entry:
            if spell(n) not in names:
                names.append(spell(n))
    if family == "ue5_manny":
        names += ["spine_02", "spine_04", "neck_02"]
    found, hits = best_family(names + ["some_prop", "IK_target"])
    assert found == family and len(hits) == len(JOINT_MAPS[family])
