"""glTF skeletal animation import: accessors, rest-pose convention, FK against the node transforms, real file."""

from __future__ import annotations

import base64
import gzip
import json
import warnings
from pathlib import Path

import numpy as np
import pygltflib
import pytest
from scipy.spatial.transform import Rotation, Slerp

from scenic_usd.errors import InputError
from scenic_usd.motion.bvh import Y_UP_TO_Z_UP
from scenic_usd.motion.gltf import (RIGIFY_MAP, _FastGLTF2, gltf_clips, in_place_root_motion, load_gltf_animations,
                                    pick_animation, read_gltf, source_to_clip)

REPO = Path(__file__).resolve().parents[1]
_CANDIDATES = [Path("/work/shared/data/quaternius_ual"), REPO.parent / "shared" / "data" / "quaternius_ual"]
UAL = next((p / "human-base-animations.glb.gz" for p in _CANDIDATES if (p / "human-base-animations.glb.gz").is_file()),
           None)
FPS = 24.0
RNG = np.random.default_rng(3)

# --------------------------------------------------------------------------- a hand-made glTF

ARM_Q = Rotation.from_euler("x", -90, degrees=True).as_quat()  # (x, y, z, w), Blender's armature turn
ARM_T = np.array([0.1, 0.0, -0.2])
NAMES = ["Armature", "root", "hip", "knee", "ankle", "toe"]
PARENT = {1: 0, 2: 1, 3: 2, 4: 3, 5: 4}
# rest TRS in the node's parent frame (below the armature: Z up, -Y forward)
REST_T = {0: ARM_T, 1: np.zeros(3), 2: np.array([0.0, 0.05, 0.9]), 3: np.array([0.0, 0.45, 0.0]),
          4: np.array([0.0, 0.42, 0.0]), 5: np.array([0.0, 0.15, 0.02])}
REST_Q = {0: ARM_Q, 1: np.array([0, 0, 0, 1.0])}
for _k in (2, 3, 4, 5):
    REST_Q[_k] = Rotation.from_rotvec(RNG.normal(size=3) * 0.8).as_quat()
KEY_T = np.arange(7) / FPS
HIP_Q = np.stack([REST_Q[2]] + [(Rotation.from_quat(REST_Q[2]) * Rotation.from_rotvec(RNG.normal(size=3) * 0.3))
                                .as_quat() for _ in range(6)])
HIP_T = REST_T[2] + np.array([[0.0, -0.1 * k, 0.02 * np.sin(k)] for k in range(7)])  # walks along -Y (forward)
KNEE_KT = np.array([0.0, 3.0, 6.0]) / FPS  # sparse keys: the 24 fps grid interpolates between them
KNEE_Q = np.stack([REST_Q[3]] + [(Rotation.from_quat(REST_Q[3]) * Rotation.from_rotvec(v)).as_quat()
                                 for v in ([0.9, 0, 0], [0.2, 0.5, -0.3])])
ANKLE_KT = np.array([0.0, 4.0]) / FPS
ANKLE_Q = np.stack([REST_Q[4], (Rotation.from_quat(REST_Q[4]) * Rotation.from_rotvec([0, 0, 0.6])).as_quat()])


def _chain_model(animations=True, skin=True, joint_root=True) -> pygltflib.GLTF2:
    """Armature (not a joint) -> root -> hip -> knee -> ankle -> toe, one 7-frame animation at 24 fps.

    Channels: hip rotation + translation (LINEAR, every frame; translation stored with a
    byteStride of 16), knee rotation (LINEAR, 3 keys, normalized int16), ankle rotation (STEP),
    toe rotation (CUBICSPLINE, value = rest). A second animation holds the rest pose, a third a
    constant non-rest pose.
    """
    blob = bytearray()
    views, accs = [], []

    def add(arr: np.ndarray, ctype: int, kind: str, stride: int | None = None, normalized: bool = False) -> int:
        arr = np.ascontiguousarray(arr)
        while len(blob) % 4:
            blob.append(0)
        raw = arr.tobytes()
        if stride:
            row = arr.reshape(len(arr), -1)[0].nbytes
            raw = b"".join(r.tobytes() + b"\0" * (stride - row) for r in arr.reshape(len(arr), -1))
        views.append(pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(raw), byteStride=stride))
        blob.extend(raw)
        a = pygltflib.Accessor(bufferView=len(views) - 1, componentType=ctype, count=len(arr), type=kind,
                               normalized=normalized)
        if kind == "SCALAR":
            a.min, a.max = [float(arr.min())], [float(arr.max())]
        accs.append(a)
        return len(accs) - 1

    f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
    nodes = []
    for k, nm in enumerate(NAMES):
        nodes.append(pygltflib.Node(name=nm, children=[c for c, p in PARENT.items() if p == k],
                                    translation=[float(v) for v in REST_T[k]],
                                    rotation=[float(v) for v in REST_Q[k]]))
    nodes.append(pygltflib.Node(name="Scene_root", children=[0]))  # a plain parent, as in Blender exports
    joints = [4, 2, 5, 3] + ([1] if joint_root else [])  # not parents-first on purpose
    g = pygltflib.GLTF2(scene=0, scenes=[pygltflib.Scene(nodes=[6])], nodes=nodes,
                        skins=[pygltflib.Skin(name="Rig", joints=joints)] if skin else [])
    if animations:
        t_all = add(f32(KEY_T), pygltflib.FLOAT, "SCALAR")
        t_knee = add(f32(KNEE_KT), pygltflib.FLOAT, "SCALAR")
        t_ankle = add(f32(ANKLE_KT), pygltflib.FLOAT, "SCALAR")
        t_two = add(f32([0.0, 6 / FPS]), pygltflib.FLOAT, "SCALAR")
        knee_i16 = np.round(KNEE_Q * 32767).astype(np.int16)
        s = [
            pygltflib.AnimationSampler(input=t_all, output=add(f32(HIP_Q), pygltflib.FLOAT, "VEC4")),
            pygltflib.AnimationSampler(input=t_all, output=add(f32(HIP_T), pygltflib.FLOAT, "VEC3", stride=16)),
            pygltflib.AnimationSampler(input=t_knee, output=add(knee_i16, pygltflib.SHORT, "VEC4", normalized=True)),
            pygltflib.AnimationSampler(input=t_ankle, output=add(f32(ANKLE_Q), pygltflib.FLOAT, "VEC4"),
                                       interpolation="STEP"),
            pygltflib.AnimationSampler(input=t_two, output=add(f32([np.zeros(4), REST_Q[5], np.zeros(4)] * 2),
                                                               pygltflib.FLOAT, "VEC4"), interpolation="CUBICSPLINE"),
        ]
        ch = [pygltflib.AnimationChannel(sampler=i, target=pygltflib.AnimationChannelTarget(node=n, path=pth))
              for i, (n, pth) in enumerate([(2, "rotation"), (2, "translation"), (3, "rotation"), (4, "rotation"),
                                            (5, "rotation")])]
        hold = pygltflib.AnimationSampler(input=t_two, output=add(f32([REST_Q[3]] * 2), pygltflib.FLOAT, "VEC4"),
                                          interpolation="STEP")
        bent = pygltflib.AnimationSampler(input=t_two, output=add(f32([KNEE_Q[1]] * 2), pygltflib.FLOAT, "VEC4"))
        knee_ch = pygltflib.AnimationChannel(sampler=0,
                                             target=pygltflib.AnimationChannelTarget(node=3, path="rotation"))
        g.animations = [pygltflib.Animation(name="Stride", channels=ch, samplers=s),
                        pygltflib.Animation(name="Hold", channels=[knee_ch], samplers=[hold]),
                        pygltflib.Animation(name="Bent", channels=[knee_ch], samplers=[bent])]
    else:
        add(f32([0.0]), pygltflib.FLOAT, "SCALAR")
    g.accessors, g.bufferViews = accs, views
    g.buffers = [pygltflib.Buffer(byteLength=len(blob))]
    g.set_binary_blob(bytes(blob))
    return g


def _glb_bytes(g: pygltflib.GLTF2) -> bytes:
    return b"".join(g.save_to_bytes())


def _write(tmp_path: Path, name: str = "chain.glb", **kw) -> Path:
    p = tmp_path / name
    p.write_bytes(_glb_bytes(_chain_model(**kw)))
    return p


def _reference_world(frame: int) -> dict[int, np.ndarray]:
    """World 4x4 of every node at key frame ``frame`` of "Stride", straight from the TRS (scipy quats)."""
    t = frame / FPS
    q = dict(REST_Q)
    tr = dict(REST_T)
    q[2], tr[2] = HIP_Q[frame], HIP_T[frame]
    q[3] = Slerp(KNEE_KT, Rotation.from_quat(np.round(KNEE_Q * 32767) / 32767))(t).as_quat()
    q[4] = ANKLE_Q[int(t >= ANKLE_KT[1] - 1e-9)]
    out: dict[int, np.ndarray] = {}
    for k in range(len(NAMES)):
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat(q[k]).as_matrix()
        m[:3, 3] = tr[k]
        out[k] = m if k not in PARENT else out[PARENT[k]] @ m
    return out


def test_fast_json_matches_pygltflib():
    text = _chain_model().to_json()
    fast, ref = _FastGLTF2.from_json(text), pygltflib.GLTF2.from_json(text, infer_missing=True)
    for key in ("accessors", "bufferViews", "nodes", "skins", "animations", "scenes", "buffers"):
        assert getattr(fast, key) == getattr(ref, key), key
    assert isinstance(fast.animations[0].channels[0].target, pygltflib.AnimationChannelTarget)


def test_accessors_stride_and_normalized(tmp_path):
    f = read_gltf(_write(tmp_path))
    g = f.gltf
    hip_t = f.accessor(g.animations[0].samplers[1].output)
    np.testing.assert_allclose(hip_t, HIP_T, atol=1e-6)  # byteStride 16 on a 12-byte VEC3
    knee = f.accessor(g.animations[0].samplers[2].output)
    np.testing.assert_allclose(knee, KNEE_Q, atol=1e-4)  # normalized int16
    assert f.accessor(g.animations[0].samplers[4].output).shape == (6, 4)


def test_fk_matches_node_transforms(tmp_path):
    (src, hold, bent) = load_gltf_animations(_write(tmp_path))
    assert src.names == ("root", "hip", "knee", "ankle", "toe") and src.parents == (-1, 0, 1, 2, 3)
    assert src.fps == FPS and src.num_frames == 7 and src.name == "Stride"
    assert src.meta["root_pos_from"] == "hip" and src.meta["time_range"] == pytest.approx([0, 6 / FPS])
    pos = src.positions()
    for frame in range(7):
        w = _reference_world(frame)
        want = np.stack([Y_UP_TO_Z_UP @ w[k][:3, 3] for k in (2, 3, 4, 5)])
        np.testing.assert_allclose(pos[frame, 1:], want, atol=2e-5, err_msg=f"frame {frame}")
    # frame 0 holds every node's rest TRS: zero rotations = the glTF rest pose
    np.testing.assert_allclose(src.local_rot[0], np.broadcast_to(np.eye(3), (5, 3, 3)), atol=1e-4)  # int16 knee
    rest_world = _reference_world(0)
    rest = src.rest_positions() + np.asarray(src.meta["rest_root_pos"])
    np.testing.assert_allclose(rest[1:], [Y_UP_TO_Z_UP @ rest_world[k][:3, 3] for k in (2, 3, 4, 5)], atol=1e-5)
    # the armature's -90 deg about X and the axis change: armature (0, 0.05, 0.9) + ARM_T is internal
    # (-0.25, 0.1, 0.9) (glTF (0.1, 0.9, -0.25)), and the hip's -Y steps go along +X (forward)
    np.testing.assert_allclose(rest[1], [-0.25, 0.1, 0.9], atol=1e-6)
    assert pos[-1, 1, 0] - pos[0, 1, 0] == pytest.approx(0.6, abs=1e-5)
    # static clips
    assert not src.meta["static"]
    assert hold.meta["static"] and hold.meta["rest_pose_only"]
    assert bent.meta["static"] and not bent.meta["rest_pose_only"]


def test_gltf_with_external_buffer_and_gzip_read_the_same(tmp_path):
    g = _chain_model()
    p = tmp_path / "chain.gltf"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "binary blob ... saved to a .bin file": what we want
        g.save(str(p))  # writes chain.bin next to it
    assert (tmp_path / "chain.bin").is_file()
    a = load_gltf_animations(p)[0]
    gz = tmp_path / "renamed.bin"  # gzip detected by magic bytes, not by name
    gz.write_bytes(gzip.compress(_glb_bytes(g)))
    b = load_gltf_animations(gz)[0]
    np.testing.assert_allclose(a.positions(), b.positions(), atol=1e-9)


def test_resample_to_30_and_without_root_joint(tmp_path):
    src = load_gltf_animations(_write(tmp_path, joint_root=False))[0]
    assert src.names[0] == "hip" and "root_pos_from" not in src.meta  # the hip is the root: its own translation
    rs = src.resample(30.0)
    assert rs.num_frames == 8  # 6 / 24 s at 30 fps: floor(7.5) + 1
    np.testing.assert_allclose(rs.positions()[5], src.positions()[4], atol=1e-6)  # 5 / 30 s = 4 / 24 s
    w = _reference_world(6)
    np.testing.assert_allclose(src.positions()[6, 3], Y_UP_TO_Z_UP @ w[5][:3, 3], atol=2e-5)  # the toe


def test_load_motion_dispatch(tmp_path):
    from scenic_usd.motion.io import load_motion

    p = tmp_path / "chain.glb"
    p.write_bytes(_glb_bytes(_chain_model()))
    assert pick_animation(p).name == "Stride"
    assert pick_animation(p, 2).name == "Bent" and pick_animation(p, "Hold").name == "Hold"
    with pytest.raises(InputError, match="no animation named"):
        pick_animation(p, "Nope")
    mapping = {"pelvis": "hip", "left_hip": "hip", "left_knee": "knee", "left_ankle": "ankle", "left_foot": "toe"}
    clip = load_motion(p, joint_map=mapping, labels=False, texts=False)
    assert clip.num_frames == 8 and clip.fps == 30.0 and clip.source.endswith("#Stride")


# --------------------------------------------------------------------------- bad input


def test_bad_files(tmp_path):
    good = _glb_bytes(_chain_model())
    cases = {
        "cut.glb.gz": gzip.compress(good)[:300],
        "text.glb": b"this is not a model\n",
        "cut.glb": good[: len(good) // 2],
        "empty.gltf": b"",
        "list.gltf": b"[1, 2]",
    }
    for name, data in cases.items():
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(InputError) as e:
            load_gltf_animations(p)
        assert name in str(e.value), str(e.value)
    no_anim = _write(tmp_path, "still.glb", animations=False)
    with pytest.raises(InputError, match="no animations") as e:
        load_gltf_animations(no_anim)
    assert "still.glb" in str(e.value)
    with pytest.raises(InputError, match="no skin"):
        load_gltf_animations(_write(tmp_path, "noskin.glb", skin=False))
    g = _gltf_json()
    g["bufferViews"][3]["byteOffset"] = g["buffers"][0]["byteLength"] - 4  # runs past the end of the buffer
    p = tmp_path / "range.gltf"
    p.write_text(json.dumps(g))
    with pytest.raises(InputError, match="out of range") as e:
        load_gltf_animations(p)
    assert "range.gltf" in str(e.value)
    g = _gltf_json()
    g["accessors"][0]["count"] = 100  # more keys than the view holds
    p = tmp_path / "count.gltf"
    p.write_text(json.dumps(g))
    with pytest.raises(InputError, match="out of range") as e:
        load_gltf_animations(p)
    assert "count.gltf" in str(e.value)


def _gltf_json() -> dict:
    """The chain model as glTF JSON with its buffer in a data URI."""
    model = _chain_model()
    g = json.loads(model.to_json())
    g["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(model.binary_blob()).decode()
    return g


# --------------------------------------------------------------------------- the Quaternius library

needs_ual = pytest.mark.skipif(UAL is None, reason="shared/data/quaternius_ual not available")


@pytest.fixture(scope="module")
def ual():
    return {a.name: a for a in load_gltf_animations(UAL)}


@needs_ual
def test_ual_skeleton_and_flags(ual):
    assert len(ual) == 50
    walk = ual["Walk_Loop"]
    assert walk.num_joints == 53 and walk.fps == 24.0 and walk.num_frames == 33
    assert set(n for v in RIGIFY_MAP.values() for n in [v]) <= set(walk.names)
    rest = walk.rest_positions()
    idx = walk.index
    assert rest[idx("DEF-thigh.L"), 1] > 0.05 and rest[idx("DEF-thigh.R"), 1] < -0.05  # left on +Y
    assert rest[idx("DEF-toe.L"), 0] > rest[idx("DEF-foot.L"), 0] + 0.1  # toes ahead (+X)
    assert rest[idx("DEF-head"), 2] > 1.5 and abs(rest[idx("DEF-toe.L"), 2]) < 0.05  # up, on the floor
    arm = rest[idx("DEF-hand.L")] - rest[idx("DEF-upper_arm.L")]
    assert abs(arm[2]) < 0.01 and arm[1] > 0.5  # T-pose: arms horizontal, left arm along +Y
    static = {n for n, a in ual.items() if a.meta["static"]}
    assert static == {"A_TPose", "Idle", "Sit", "T-Pose", "Walk", "Pistol_Aim_Down", "Pistol_Aim_Neutral",
                      "Pistol_Aim_Up"}
    assert {n for n, a in ual.items() if a.meta["rest_pose_only"]} == {"A_TPose", "Idle", "Sit", "T-Pose", "Walk"}
    assert all(a.meta["loop"] for n, a in ual.items() if n.endswith("_Loop"))
    assert not ual["Death01"].meta["loop"] and not ual["Sitting_Enter"].meta["loop"]
    assert max(a.meta["max_fk_error_m"] for a in ual.values()) < 1e-4


@needs_ual
def test_ual_walk_retargets_upright_and_forward(ual):
    from scenic_usd.body.skeleton import SMPL22_NAMES

    clip, rep = source_to_clip(ual["Walk_Loop"], fps=30.0, min_seconds=4.0)
    assert clip.fps == 30.0 and clip.duration >= 4.0 and clip.meta["loop"]
    g = clip.place_on_ground()
    pos = g.global_positions()
    head, pelvis = pos[:, SMPL22_NAMES.index("head")], pos[:, 0]
    assert np.all(head[:, 2] > pelvis[:, 2] + 0.4)
    assert np.all(pos[:, [7, 8, 10, 11], 2].min(1) < 0.05)  # always a foot on the floor
    facing = g.global_rotations()[:, 0, :2, 0].mean(0)
    disp = g.root_pos[-1, :2] - g.root_pos[0, :2]
    speed = np.linalg.norm(disp) / clip.duration
    assert 0.8 < speed < 1.4  # ~1.05 m/s from the support foot (the clip is authored in place)
    assert disp @ facing / (np.linalg.norm(disp) * np.linalg.norm(facing)) > 0.98
    # measured: joint 5.1 cm (rest 6.6 cm, proportions), pose 1.7 cm, skate src 0.10 / smpl 0.20 cm per frame
    assert rep.pose_error_m < 0.03 and rep.joint_error_m < 0.08 and rep.rest_error_m < 0.1
    assert rep.skate_smpl_cm < 0.5 and 0.9 < rep.leg_ratio < 1.0


@needs_ual
def test_ual_crouch_knees_bend_forward(ual):
    from scenic_usd.body.skeleton import SMPL22_NAMES

    clip, rep = source_to_clip(ual["Crouch_Fwd_Loop"], fps=30.0, min_seconds=0.0)
    pos = clip.place_on_ground().global_positions()
    facing = clip.global_rotations()[:, 0, :, 0]
    assert pos[:, 0, 2].max() < 0.6  # crouched pelvis (0.48-0.54 m measured)
    for side in ("left", "right"):
        hip, knee, ankle = (pos[:, SMPL22_NAMES.index(f"{side}_{j}")] for j in ("hip", "knee", "ankle"))
        ahead = ((knee - 0.5 * (hip + ankle)) * facing).sum(-1)
        assert np.median(ahead) > 0.1, side
    assert rep.pose_error_m < 0.03


@needs_ual
def test_ual_root_motion_only_for_locomotion(ual):
    moved = {n for n, a in ual.items() if not a.meta["static"] and "root_motion" in in_place_root_motion(a).meta}
    assert moved == {"Crouch_Fwd_Loop", "Jog_Fwd_Loop", "Push_Loop", "Sprint_Loop", "Walk_Formal_Loop", "Walk_Loop",
                     "Sword_Attack"}


@needs_ual
@pytest.mark.slow
def test_ual_all_clips():
    clips = gltf_clips(UAL)
    assert len(clips) == 42 and [c.name for c in clips] == sorted(c.name for c in clips)
    assert all(c.source.startswith("human-base-animations.glb#") for c in clips)
    assert all(c.duration >= 4.0 for c in clips if c.meta["loop"])
    assert max(c.meta["report"]["pose_error_m"] for c in clips) < 0.04
