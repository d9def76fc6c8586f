"""The 2026-12-17 BVH sources: gzip, Bandai Namco (pass-through root, 6 channels everywhere),
LAFAN1 (CRLF, Z Y X), cmu_more, their joint maps, and Bandai content x style texts."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

from conftest import SHARED_DATA
from scenic_usd.body.skeleton import SMPL22_NAMES
from scenic_usd.errors import InputError
from scenic_usd.motion.bvh import load_bvh, parse_bvh, unit_scale_for
from scenic_usd.motion.retarget import detect_joint_map, retarget
from scenic_usd.motion.style_texts import bandai_fields, style_texts

BANDAI = SHARED_DATA / "bandai" / "dataset"
LAFAN = SHARED_DATA / "lafan1"

# joint_Root (6 ch) -> Hips (6 ch, carries the trajectory) -> Spine (6 ch = its OFFSET) -> End Site
BANDAI_LIKE = """HIERARCHY
ROOT joint_Root
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Hips
\t{
\t\tOFFSET 5 91 -400
\t\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\t\tJOINT Spine
\t\t{
\t\t\tOFFSET 15 0 0
\t\t\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 10 0 0
\t\t\t}
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 0 0 0 0 0 10 90 20 0 0 90 15 0 0 0 0 0
0 0 30 0 0 0 10 90 20 0 0 90 15 0 0 0 0 0
0 0 60 0 90 0 10 90 20 0 0 90 15 0 0 0 30 0
"""


def test_gzip_bvh_reads_like_the_plain_file(tmp_path):
    (tmp_path / "a.bvh").write_text(BANDAI_LIKE)
    (tmp_path / "a.bvh.gz").write_bytes(gzip.compress(BANDAI_LIKE.encode()))
    plain, gz = parse_bvh(tmp_path / "a.bvh"), parse_bvh(tmp_path / "a.bvh.gz")
    assert plain.names == gz.names and np.array_equal(plain.motion, gz.motion)
    assert load_bvh(tmp_path / "a.bvh.gz", scale=0.01).name == "a"


def test_crlf_line_ends(tmp_path):
    (tmp_path / "c.bvh").write_bytes(BANDAI_LIKE.replace("\n", " \r\n").encode())
    assert parse_bvh(tmp_path / "c.bvh").motion.shape == (3, 18)


@pytest.mark.parametrize("mutate, message", [
    (lambda b: gzip.compress(b)[:-12], "corrupt or truncated gzip"),
    (lambda b: b.replace(b"0 0 60 0 90 0", b"0 0 60 0 90"), "frame 2 has 17 values, the hierarchy declares 18"),
    (lambda b: b.replace(b"Frames: 3", b"Frames: 5"), "declares 5 frames"),
])
def test_bad_files_name_the_file_and_problem(tmp_path, mutate, message):
    p = tmp_path / "bad.bvh.gz"
    p.write_bytes(mutate(BANDAI_LIKE.encode()))
    with pytest.raises(InputError, match=message) as e:
        load_bvh(p, scale=0.01)
    assert "bad.bvh.gz" in str(e.value)


def test_pass_through_root_is_folded_without_moving_anything(tmp_path):
    p = tmp_path / "b.bvh"
    p.write_text(BANDAI_LIKE)
    src = load_bvh(p, scale=0.01)
    assert src.names == ("Hips", "Spine") and src.meta["folded_root"] == "joint_Root"
    assert not src.meta["warnings"]  # Spine's position channels equal its OFFSET
    # Hips' position channels replace its OFFSET (not added to it), plus joint_Root's ramp.
    # file (x, y, z) -> internal (z, x, y), centimetres -> metres
    np.testing.assert_allclose(src.root_pos[:2, 2], 0.90)
    np.testing.assert_allclose(src.root_pos[:2, 0], [0.20, 0.50])
    # frame 2: joint_Root turned 90 deg about file X (internal Y): Spine and the site turn with it
    pos = src.positions()
    spine_dir = pos[2, 1] - pos[2, 0]
    np.testing.assert_allclose(np.linalg.norm(spine_dir), 0.15, atol=1e-9)
    # unfolded FK by hand: R_root = Rx(90) in file axes, Hips' own rotation Ry(90), Spine offset (15, 0, 0) cm
    rx = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    ry = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)
    hips_file = np.array([0, 0, 60]) + rx @ np.array([10, 90, 20])
    spine_file = hips_file + rx @ ry @ np.array([15, 0, 0])
    to_int = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], float)
    np.testing.assert_allclose(pos[2, 0], to_int @ hips_file * 0.01, atol=1e-9)
    np.testing.assert_allclose(pos[2, 1], to_int @ spine_file * 0.01, atol=1e-9)


def test_documented_units_cover_the_new_folders():
    assert unit_scale_for("x/bandai/dataset/D-1/data/dataset-1_walk_normal_001.bvh.gz") == 0.01
    assert unit_scale_for("x/lafan1/walk4_subject1.bvh.gz") == 0.01
    assert unit_scale_for("x/cmu_more/01_02.bvh.gz") == pytest.approx(0.056444)
    assert unit_scale_for("x/cmu_more/13_10.bvh.gz") == 0.01


def test_bandai_names_and_texts(tmp_path):
    f = bandai_fields("dataset-2_walk-turn-left_elderly_007.bvh.gz")
    assert f == {"dataset": 2, "content": "walk-turn-left", "style": "elderly", "take": 7, "class": "turn"}
    assert bandai_fields("dataset-1_walk_old_001.bvh")["style"] == "elderly"  # synonyms share a style
    assert "a person walks backwards proudly" in style_texts("walk-back", "proud")
    assert "an exhausted person runs forward" in style_texts("run", "exhausted")
    assert all("normal" not in t for t in style_texts("walk", "normal"))
    for bad in ("walk_normal_001.bvh", "dataset-1_fly_normal_001.bvh", "dataset-1_walk_sleepy_001.bvh"):
        with pytest.raises(InputError):
            bandai_fields(bad)
    # a label file that disagrees with the name
    d = tmp_path / "D" / "data"
    d.mkdir(parents=True)
    (tmp_path / "D" / "cfg").mkdir()
    (tmp_path / "D" / "cfg" / "content_label.txt").write_text("dataset-1_walk\ndataset-1_run\n")
    (tmp_path / "D" / "cfg" / "style_label.txt").write_text("dataset-1_normal\n")
    (d / "dataset-1_walk_normal_001.bvh.gz").write_bytes(b"")
    (d / "dataset-1_walk_normal_001.json").write_text(json.dumps({"content": 1, "style": 0}))
    with pytest.raises(InputError, match="content 'run' disagrees"):
        bandai_fields(d / "dataset-1_walk_normal_001.bvh.gz")
    (d / "dataset-1_walk_normal_001.json").write_text(json.dumps({"content": 0, "style": 0}))
    assert bandai_fields(d / "dataset-1_walk_normal_001.bvh.gz")["content"] == "walk"


@pytest.mark.skipif(not BANDAI.is_dir(), reason="shared/data/bandai not available")
def test_real_bandai_file():
    p = BANDAI / "Bandai-Namco-Research-Motiondataset-1" / "data" / "dataset-1_walk_normal_002.bvh.gz"
    b = parse_bvh(p)
    assert len(b.names) == 22 and b.names[:2] == ("joint_Root", "Hips") and b.motion.shape[1] == 132
    assert b.frame_time == pytest.approx(1 / 30, rel=1e-4)
    src = load_bvh(p)
    assert src.num_joints == 21 and src.fps == 30.0
    # joint_Root's Zposition ramps to 157.634 cm here (README) while Hips stays in place:
    # the folded root travels with it
    travel = src.root_pos[-1] - src.root_pos[0]
    assert np.linalg.norm(travel[:2]) == pytest.approx(1.57634, abs=0.05)
    assert detect_joint_map(src) == "bandai"
    clip, rep = retarget(src)
    pos = clip.global_positions()
    assert rep.pose_error_m < 0.03
    assert np.all(pos[:, 15, 2] > pos[:, 0, 2] + 0.4)  # head above the pelvis
    assert 0.85 < np.median(pos[:, 0, 2]) < 1.0
    _knees_bend_about_smpls_axis(clip)


def _knees_bend_about_smpls_axis(clip):
    """The zero pose of Bandai and LAFAN1 is not a T-pose; without the hinge-twist step the thighs
    came out turned 90-180 deg about themselves (a knee bending sideways on the mesh)."""
    from scenic_usd.body.ik import knee_flexion

    pos, grot = clip.global_positions(), clip.global_rotations()
    for side in ("left", "right"):
        flex = knee_flexion(pos, grot, side, hinge="rest")  # about SMPL's own thigh axis
        assert np.percentile(flex, 1) > -5.0 and np.percentile(flex, 99) < 110.0
    assert all(abs(v) > 45 for k, v in clip.meta["hinge_twist_correction_deg"].items() if "hip" in k)
    # the toes (a leaf: no bend plane) lie along the ankle in their usual pose, not turned over
    for side in ("left", "right"):
        j, a = SMPL22_NAMES.index(f"{side}_foot"), SMPL22_NAMES.index(f"{side}_ankle")
        rel = np.median(np.swapaxes(grot[:, j], -1, -2) @ grot[:, a], axis=0)
        assert np.degrees(np.arccos(np.clip((np.trace(rel) - 1) / 2, -1, 1))) < 15.0


@pytest.mark.skipif(not LAFAN.is_dir(), reason="shared/data/lafan1 not available")
def test_real_lafan1_file():
    p = LAFAN / "push1_subject2.bvh.gz"
    raw = gzip.open(p, "rb").read(4000)
    assert b"\r\n" in raw  # stored CRLF
    b = parse_bvh(p)
    assert len(b.names) == 22 and b.motion.shape == (3066, 69)
    assert b.channels[1] == ("Zrotation", "Yrotation", "Xrotation")
    src = load_bvh(p)
    assert detect_joint_map(src) == "lafan1"
    clip, rep = retarget(src.slice(0, 300))
    assert rep.pose_error_m < 0.03
    pos = clip.global_positions()
    assert np.all(pos[:, 15, 2] > pos[:, 0, 2] + 0.3)
    _knees_bend_about_smpls_axis(clip)


@pytest.mark.skipif(not (SHARED_DATA / "cmu_more").is_dir(), reason="shared/data/cmu_more not available")
@pytest.mark.parametrize("name, joints, family, scale", [("01_02.bvh.gz", 31, "cmu_mb", 0.056444),
                                                          ("14_07.bvh.gz", 43, "daz", 0.01)])
def test_real_cmu_more_variants(name, joints, family, scale):
    src = load_bvh(SHARED_DATA / "cmu_more" / name)
    assert src.num_joints == joints and src.fps == 120.0 and src.meta["scale"] == pytest.approx(scale)
    assert detect_joint_map(src) == family
