"""UsdSkel layers: what USD evaluates equals our forward kinematics; validation is clean."""

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdSkel

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.proxy import BodyProxy
from scenic_usd.body.rotations import axis_angle_to_matrix
from scenic_usd.body.skeleton import SMPL22
from scenic_usd.stage.skel_writer import MotionProvenance, SkelMotion, joint_paths, write_motion_layer
from scenic_usd.stage.validate import ERROR, validate_stage


@pytest.fixture(scope="module")
def body():
    return BodyProxy.build()


def random_motion(t=24, seed=0):
    rng = np.random.default_rng(seed)
    rot = axis_angle_to_matrix(rng.normal(scale=0.4, size=(t, 22, 3)))
    root = np.stack([np.linspace(0, 1.2, t), np.linspace(0, -0.4, t), 0.93 + 0.02 * np.sin(np.arange(t))], 1)
    contacts = (rng.random((t, 4)) > 0.5).astype(np.float32)
    return SkelMotion(root, rot, contacts, [("walk forward", 0, 11), ("hop", 12, t - 1)])


def test_usdskel_joint_positions_equal_our_fk(tmp_path, body):
    motion = random_motion()
    path = write_motion_layer(tmp_path / "m.usdc", motion, body, MotionProvenance(model_id="test", seed=3))
    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Character/Motion")), Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Character/Motion/Skeleton")))
    expected, _ = forward_kinematics(motion.root_pos, motion.local_rot)
    for frame in (0, 5, 13, 23):
        xf = query.ComputeJointSkelTransforms(frame)
        got = np.array([[m[3][0], m[3][1], m[3][2]] for m in xf])
        assert np.abs(got - expected[frame]).max() < 1e-4


def test_skinned_body_follows_the_joints(tmp_path, body):
    motion = random_motion(t=6)
    path = write_motion_layer(tmp_path / "m.usda", motion, body, MotionProvenance())
    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/Character/Motion"))
    cache.Populate(root, Usd.TraverseInstanceProxies())
    binding = cache.ComputeSkelBindings(root, Usd.TraverseInstanceProxies())[0]
    skinning = binding.GetSkinningTargets()[0]
    query = binding.GetSkeleton()
    skel_query = cache.GetSkelQuery(query)
    pos, rot = forward_kinematics(motion.root_pos, motion.local_rot)
    expected = body.pose(rot, pos)
    for frame in (0, 5):
        points = np.array(UsdGeom.Mesh(skinning.GetPrim()).GetPointsAttr().Get(), dtype=np.float64)
        xforms = skel_query.ComputeSkinningTransforms(frame)
        from pxr import Vt

        pts = Vt.Vec3fArray.FromNumpy(points.astype(np.float32))
        assert skinning.ComputeSkinnedPoints(xforms, pts, frame)
        assert np.abs(np.array(pts) - expected[frame]).max() < 1e-4


def test_layer_contents_and_validation(tmp_path, body):
    motion = random_motion(t=10)
    path = write_motion_layer(tmp_path / "m.usda", motion, body, MotionProvenance(model_id="m", steps=100))
    stage = Usd.Stage.Open(str(path))
    assert [f for f in validate_stage(stage) if f.severity == ERROR] == []
    assert stage.GetDefaultPrim().GetPath() == "/Character"
    assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == 9
    assert stage.GetTimeCodesPerSecond() == 30
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Character/Motion/Skeleton"))
    joints = list(skel.GetJointsAttr().Get())
    assert joints == joint_paths(SMPL22) and len(joints) == 22
    assert UsdGeom.Imageable(skel).GetPurposeAttr().Get() == "guide"
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Character/Motion/Animation"))
    for attr in (anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr()):
        assert attr.GetTimeSamples() == list(range(10))
    root = stage.GetPrimAtPath("/Character/Motion")
    assert root.HasAPI("ScenicMotionAPI") and root.GetAttribute("scenic:motion:steps").Get() == 100
    assert list(root.GetAttribute("scenic:motion:footContacts").Get(3)) == list(motion.contacts[3])
    assert list(root.GetAttribute("scenic:text:texts").Get()) == ["walk forward", "hop"]
    character = stage.GetPrimAtPath("/Character")
    assert Usd.ModelAPI(character).GetKind() == "component"
    assert UsdGeom.ModelAPI(character).GetExtentsHint(Usd.TimeCode.Default())


def test_same_motion_same_bytes(tmp_path, body):
    a = write_motion_layer(tmp_path / "a.usdc", random_motion(), body, MotionProvenance(seed=1))
    b = write_motion_layer(tmp_path / "b.usdc", random_motion(), body, MotionProvenance(seed=1))
    assert a.read_bytes() == b.read_bytes()


def _skinned_points(stage, frame):
    """The body's points as UsdSkel skins them at ``frame`` (what a viewer draws)."""
    from pxr import Vt

    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/Character/Motion"))
    cache.Populate(root, Usd.TraverseInstanceProxies())
    binding = cache.ComputeSkelBindings(root, Usd.TraverseInstanceProxies())[0]
    skinning = binding.GetSkinningTargets()[0]
    xforms = cache.GetSkelQuery(binding.GetSkeleton()).ComputeSkinningTransforms(frame)
    pts = Vt.Vec3fArray(UsdGeom.Mesh(skinning.GetPrim()).GetPointsAttr().Get())
    assert skinning.ComputeSkinnedPoints(xforms, pts, frame)
    return np.array(pts, dtype=np.float64)


def _walking_motion(t=30):
    """A body moving 3 m: a whole-shot extent would be several times the body."""
    motion = random_motion(t)
    motion.root_pos[:, 0] = np.linspace(0.0, 3.0, t)
    return motion


def _override_mesh(body):
    """A linear-blend mesh (two joints per vertex) in place of the rigid proxy."""
    rng = np.random.default_rng(5)
    verts = body.vertices_rest[::7]
    faces = np.array([[i, i + 1, i + 2] for i in range(0, len(verts) - 2, 3)])
    idx = np.stack([body.vertex_joint[::7], rng.integers(0, 22, len(verts))], 1)
    w = rng.random((len(verts), 2)).astype(np.float32)
    return verts, faces, idx, w / w.sum(1, keepdims=True)


@pytest.mark.parametrize("override", [False, True], ids=["proxy", "lbs_mesh"])
def test_body_extent_follows_the_pose_per_frame(tmp_path, body, override):
    motion = _walking_motion()
    mesh = _override_mesh(body) if override else None
    path = write_motion_layer(tmp_path / "m.usda", motion, body, MotionProvenance(), mesh_override=mesh)
    stage = Usd.Stage.Open(str(path))
    extent_attr = UsdGeom.Mesh(stage.GetPrimAtPath("/Character/Motion/Body")).GetExtentAttr()
    assert extent_attr.GetTimeSamples() == list(range(30))
    for frame in (0, 14, 29):
        pts = _skinned_points(stage, frame)
        lo, hi = np.array(extent_attr.Get(frame), dtype=np.float64)
        assert np.abs(lo - pts.min(0)).max() < 1e-4 and np.abs(hi - pts.max(0)).max() < 1e-4
        root_extent = np.array(UsdGeom.Boundable(stage.GetPrimAtPath("/Character/Motion")).GetExtentAttr().Get(frame))
        assert np.abs(root_extent - [lo, hi]).max() < 1e-6
    # the whole shot's bound lives on the model, /Character, and covers every frame
    hint = np.array(UsdGeom.ModelAPI(stage.GetPrimAtPath("/Character")).GetExtentsHint(Usd.TimeCode.Default()))
    for frame in range(0, 30, 3):
        pts = _skinned_points(stage, frame)
        assert (pts >= hint[0] - 1e-4).all() and (pts <= hint[1] + 1e-4).all()
    span = hint[1][0] - hint[0][0]
    assert span > 3.0 and (hi - lo)[0] < span - 1.0  # the hint spans the walk; a frame's extent, a body


def test_rotations_stay_on_one_hemisphere_over_time(tmp_path, body):
    """A heading turning through 180 degrees: w crosses 0, and forcing w >= 0 per frame flips
    the quaternion's sign, which component-wise interpolation shows as a spin."""
    from scenic_usd.body.rotations import axis_angle_to_matrix

    t = 40
    motion = random_motion(t)
    yaw = np.radians(np.linspace(150.0, 260.0, t))
    motion.local_rot[:, 0] = axis_angle_to_matrix(np.stack([0 * yaw, 0 * yaw, yaw], 1))
    path = write_motion_layer(tmp_path / "m.usdc", motion, body, MotionProvenance())
    stage = Usd.Stage.Open(str(path))
    rotations = UsdSkel.Animation(stage.GetPrimAtPath("/Character/Motion/Animation")).GetRotationsAttr()
    q = np.array([[[r.GetReal(), *r.GetImaginary()] for r in rotations.Get(f)] for f in range(t)])  # (T, J, 4)
    dots = np.einsum("tjc,tjc->tj", q[1:], q[:-1])
    assert (dots > 0).all(), np.argwhere(dots <= 0)[:5]
    # still the same rotations (q and -q): USD's joints equal our FK
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Character/Motion")), Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Character/Motion/Skeleton")))
    expected, _ = forward_kinematics(motion.root_pos, motion.local_rot)
    for frame in (0, 19, 20, 39):
        got = np.array([[m[3][0], m[3][1], m[3][2]] for m in query.ComputeJointSkelTransforms(frame)])
        assert np.abs(got - expected[frame]).max() < 1e-4
    # half way between two frames, the root's interpolated heading lies between theirs
    mid = rotations.Get(19.5)[0]
    heading = np.degrees(2 * np.arctan2(mid.GetImaginary()[2], mid.GetReal())) % 360
    assert np.degrees(yaw[19]) < heading < np.degrees(yaw[20])


def test_shorter_sample_holds_its_last_pose_to_the_shot_end(tmp_path, body):
    motion = random_motion(t=24)
    path = write_motion_layer(tmp_path / "m.usda", motion, body, MotionProvenance(), hold_until=40)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == 40
    character = stage.GetPrimAtPath("/Character")
    assert character.GetCustomDataByKey("scenic_usd:motionEndTimeCode") == 23
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Character/Motion/Animation"))
    root = stage.GetPrimAtPath("/Character/Motion")
    body_extent = UsdGeom.Mesh(stage.GetPrimAtPath("/Character/Motion/Body")).GetExtentAttr()
    held = (anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr(), body_extent,
            root.GetAttribute("scenic:motion:footContacts"))
    for attr in held:
        assert attr.GetTimeSamples() == list(range(24)) + [40], attr.GetName()
        for t in (30.0, 40.0):
            assert np.allclose(np.array(attr.Get(t), dtype=np.float64), np.array(attr.Get(23), dtype=np.float64),
                               atol=1e-6), (attr.GetName(), t)
    assert [str(f) for f in validate_stage(stage) if f.severity == ERROR] == []
    # without a hold the layer ends with the motion
    plain = Usd.Stage.Open(str(write_motion_layer(tmp_path / "p.usda", motion, body, MotionProvenance())))
    assert plain.GetEndTimeCode() == 23
    assert UsdSkel.Animation(plain.GetPrimAtPath("/Character/Motion/Animation")).GetRotationsAttr() \
        .GetTimeSamples() == list(range(24))
