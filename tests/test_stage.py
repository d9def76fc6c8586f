"""The stage contract: create, author, save, reopen; goals; unit and axis conversion."""

import json
import subprocess
import sys

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from scenic_usd.errors import InputError
from scenic_usd.goal import Goal
from scenic_usd.stage import goals as stage_goals
from scenic_usd.stage.character import read_character
from scenic_usd.stage.contract import StageFrame, create_stage, open_stage, save_stage


def test_new_stage_carries_the_root_metadata(tmp_path):
    path = save_stage(create_stage(tmp_path / "a.usda"), tmp_path / "a.usda")
    stage = Usd.Stage.Open(str(path))
    root = stage.GetRootLayer()
    assert UsdGeom.GetStageUpAxis(stage) == "Z"
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert root.timeCodesPerSecond == 30 and root.framesPerSecond == 30
    assert stage.GetDefaultPrim().GetPath() == "/World"
    assert Usd.ModelAPI(stage.GetDefaultPrim()).GetKind() == "assembly"
    assert root.customLayerData["scenic_usd"]["version"]


def test_goal_round_trip(simple_stage):
    stage = open_stage(simple_stage)
    stage_goals.add_goal(stage, Goal((3.0, 0.5, 0.2), -45.0, "hop like a bunny", action="sit", tolerance_m=0.5))
    save_stage(stage)
    found = stage_goals.read_goals(open_stage(simple_stage))
    assert [g.text for g in found] == ["walk to the door", "hop like a bunny"]
    assert found[1].position == pytest.approx((3.0, 0.5, 0.2))
    assert found[1].heading_deg == -45.0 and found[1].action == "sit" and found[1].tolerance_m == 0.5


def test_insert_move_remove_keep_order(simple_stage):
    stage = open_stage(simple_stage)
    stage_goals.add_goal(stage, Goal((5.0, 0, 0), 0, "last"))
    stage_goals.add_goal(stage, Goal((0.5, 0, 0), 0, "first"), order=0)
    assert [g.text for g in stage_goals.read_goals(stage)] == ["first", "walk to the door", "last"]
    second = stage_goals.read_goals(stage)[1].name
    stage_goals.move_goal(stage, second, Goal((2.0, 2.0, 0), 10, "moved"))
    assert stage_goals.read_goals(stage)[1].position == pytest.approx((2.0, 2.0, 0.0))
    stage_goals.remove_goal(stage, second)
    found = stage_goals.read_goals(stage)
    assert [g.text for g in found] == ["first", "last"]
    orders = [p.GetAttribute(stage_goals.A_ORDER).Get() for p in stage_goals.goal_prims(stage)]
    assert orders == [0, 1]
    assert stage_goals.clear_goals(stage) == 2 and stage_goals.read_goals(stage) == []


def test_goal_target_must_exist(simple_stage):
    stage = open_stage(simple_stage)
    with pytest.raises(InputError, match="does not exist"):
        stage_goals.add_goal(stage, Goal((1, 1, 0), 0, "sit", action="sit", target="/World/Scene/sofa"))
    assert len(stage_goals.read_goals(stage)) == 1  # nothing half written


def test_malformed_goal_names_the_prim(simple_stage):
    stage = open_stage(simple_stage)
    stage.GetPrimAtPath("/World/Goals/Goal_000").GetAttribute(stage_goals.A_TEXT).Set("")
    with pytest.raises(InputError) as info:
        stage_goals.read_goals(stage)
    assert info.value.where == "/World/Goals/Goal_000"


def test_stage_in_centimetres_y_up_is_converted(tmp_path):
    path = tmp_path / "cm_yup.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    frame = StageFrame.of(stage)
    stage_goals.add_goal(stage, Goal((1.0, 2.0, 0.5), 30.0, "walk"))
    prim = stage_goals.goal_prims(stage)[0]
    t = prim.GetAttribute("xformOp:translate").Get()
    # internal (x=1, y=2, z=0.5 up) in a Y-up centimetre stage: (100, 50, -200)
    assert tuple(t) == pytest.approx((100.0, 50.0, -200.0))
    assert stage_goals.read_goals(stage)[0].position == pytest.approx((1.0, 2.0, 0.5))
    p = np.array([[1.0, 2.0, 3.0]])
    assert frame.to_internal(frame.from_internal(p)) == pytest.approx(p)


def test_values_survive_without_the_plugin(simple_stage):
    """A host without scenic-usd (plain pxr, no plugin) still sees transforms and values."""
    code = f"""
import json
from pxr import Usd, UsdGeom
stage = Usd.Stage.Open({str(simple_stage)!r})
prim = stage.GetPrimAtPath('/World/Goals/Goal_000')
m = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
print(json.dumps({{
    'registered': bool(Usd.SchemaRegistry().FindAppliedAPIPrimDefinition('ScenicGoalAPI')),
    'translation': list(m.ExtractTranslation()),
    'heading': prim.GetAttribute('scenic:goal:headingDeg').Get(),
    'text': prim.GetAttribute('scenic:goal:text').Get(),
    'action': prim.GetAttribute('scenic:goal:action').Get(),
    'tolerance': prim.GetAttribute('scenic:goal:tolerance').Get(),
    'order': prim.GetAttribute('scenic:goal:order').Get(),
    'start': list(stage.GetPrimAtPath('/World/Character').GetAttribute('scenic:character:startPosition').Get()),
}}))
"""
    env = {k: v for k, v in __import__("os").environ.items() if k != "PXR_PLUGINPATH_NAME"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env,
                         cwd="/")
    data = json.loads(out.stdout)
    assert data["registered"] is False  # really without the plugin
    assert data["translation"] == pytest.approx([1.0, 2.0, 0.0])
    assert data["heading"] == 90.0 and data["text"] == "walk to the door" and data["action"] == "walk"
    assert data["tolerance"] == pytest.approx(0.3) and data["order"] == 0
    assert data["start"] == [0.0, 0.0, 0.0]


def test_character_round_trip(simple_stage):
    start = read_character(open_stage(simple_stage))
    assert start.position == (0.0, 0.0, 0.0) and start.body_model == "proxy"


def test_open_rejects_missing_and_non_usd(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        open_stage(tmp_path / "nope.usda")
    bad = tmp_path / "bad.usda"
    bad.write_text("this is not usd")
    with pytest.raises(InputError, match="not a readable USD file"):
        open_stage(bad)
    txt = tmp_path / "notes.txt"
    txt.write_text("x")
    with pytest.raises(InputError, match="not a USD file name"):
        open_stage(txt)


def test_composed_character_is_a_model_bounded_with_payloads_unloaded(simple_stage):
    """/World/Character: kind component and an extentsHint in the root layer covering every
    sample's motion, so a stage opened without loading payloads still has its bound; samples
    shorter than the shot hold their last pose, and each variant says where its motion ends."""
    from pxr import UsdSkel

    from scenic_usd.body.proxy import default_proxy
    from scenic_usd.stage.motion_layers import compose_samples
    from scenic_usd.stage.skel_writer import MotionProvenance
    from scenic_usd.stage.validate import ERROR, validate_stage
    from test_skel_writer import random_motion, write_motion_layer

    folder = simple_stage.parent / "simple.motion" / "run"
    folder.mkdir(parents=True)
    short, long_ = random_motion(t=24, seed=1), random_motion(t=31, seed=2)
    short.root_pos[:, 0] -= 2.0  # the samples walk apart: the hint must cover both
    layers = [write_motion_layer(folder / "sample_000.usdc", short, default_proxy(), MotionProvenance(), hold_until=30),
              write_motion_layer(folder / "sample_001.usdc", long_, default_proxy(), MotionProvenance())]
    compose_samples(simple_stage, layers, 31)

    unloaded = Usd.Stage.Open(str(simple_stage), Usd.Stage.LoadNone)
    character = unloaded.GetPrimAtPath("/World/Character")
    assert Usd.ModelAPI(character).GetKind() == "component" and character.IsModel()
    assert not unloaded.GetPrimAtPath("/World/Character/Motion")  # really unloaded
    hinted = UsdGeom.BBoxCache(Usd.TimeCode.Default(), [UsdGeom.Tokens.default_], useExtentsHint=True)
    bound = hinted.ComputeWorldBound(character).ComputeAlignedRange()
    assert not bound.IsEmpty()

    loaded = Usd.Stage.Open(str(simple_stage))
    vset = loaded.GetPrimAtPath("/World/Character").GetVariantSets().GetVariantSet("motionSample")
    for name, end in (("sample_000", 23), ("sample_001", 30)):
        vset.SetVariantSelection(name)
        assert loaded.GetPrimAtPath("/World/Character").GetCustomDataByKey("scenic_usd:motionEndTimeCode") == end
        for frame in range(0, 31, 5):
            exact = UsdGeom.BBoxCache(frame, [UsdGeom.Tokens.default_], useExtentsHint=False)
            r = exact.ComputeWorldBound(loaded.GetPrimAtPath("/World/Character")).ComputeAlignedRange()
            assert all(bound.GetMin()[i] <= r.GetMin()[i] + 1e-4 and r.GetMax()[i] <= bound.GetMax()[i] + 1e-4
                       for i in range(3)), (name, frame)
    # the short sample shows its last pose from its end to the shot's end
    vset.SetVariantSelection("sample_000")
    anim = UsdSkel.Animation(loaded.GetPrimAtPath("/World/Character/Motion/Animation"))
    assert anim.GetTranslationsAttr().GetTimeSamples()[-1] == 30
    assert loaded.GetEndTimeCode() == 30
    assert [str(f) for f in validate_stage(loaded) if f.severity == ERROR] == []
    # re-composing with only the long sample replaces the hint with that sample's bound
    compose_samples(simple_stage, layers[1:], 31)
    again = Usd.Stage.Open(str(simple_stage), Usd.Stage.LoadNone)
    narrower = UsdGeom.BBoxCache(Usd.TimeCode.Default(), [UsdGeom.Tokens.default_], useExtentsHint=True) \
        .ComputeWorldBound(again.GetPrimAtPath("/World/Character")).ComputeAlignedRange()
    assert narrower.GetMin()[0] > bound.GetMin()[0] + 1.0
