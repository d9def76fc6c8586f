"""SMPL22 topology, the committed constants, and the MuJoCo importer."""

import ast
import re
from pathlib import Path

import numpy as np
import pytest

from scenic_usd.body import smpl_neutral
from scenic_usd.body.geoms import Box, Capsule, Sphere
from scenic_usd.body.skeleton import (
    MUJOCO_TO_SMPL,
    SMPL22,
    SMPL22_NAMES,
    SMPL22_PARENTS,
    Skeleton,
    parse_mujoco_smpl,
)
from scenic_usd.errors import InputError

DATA = Path("/work/shared/data/smpl")
YUP, ZUP = DATA / "smpl_humanoid_neutral_yup.xml", DATA / "smpl_humanoid_neutral_zup.xml"
needs_data = pytest.mark.skipif(not YUP.exists() or not ZUP.exists(), reason="raw SMPL MuJoCo XML not available")


def test_topology():
    assert SMPL22.num_joints == 22 and SMPL22.names == SMPL22_NAMES
    assert SMPL22.parents == (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
    assert all(0 <= p < j for j, p in enumerate(SMPL22.parents) if j)  # parents first
    assert list(MUJOCO_TO_SMPL.values()) == list(SMPL22_NAMES)


def test_mirror_map():
    m = SMPL22.mirror
    assert all(m[m[j]] == j for j in range(22))
    assert SMPL22.names[m[SMPL22.index("left_wrist")]] == "right_wrist"
    assert m[SMPL22.index("head")] == SMPL22.index("head")
    # Rest pose is near-symmetric: mirroring the joints and negating Y nearly maps it onto itself.
    rest = SMPL22.rest_positions()
    mirrored = rest[list(m)] * [1, -1, 1]
    assert np.abs(mirrored - rest).max() < 0.015


def test_axis_convention_of_rest_pose():
    rest = SMPL22.rest_positions()
    at = lambda n: rest[SMPL22.index(n)]  # noqa: E731
    assert np.allclose(SMPL22.offsets[0], 0)
    assert at("head")[2] - at("pelvis")[2] > 0.5  # Z up
    assert at("left_wrist")[1] - at("right_wrist")[1] > 1.2  # left is +Y (T-pose arms)
    assert at("left_foot")[0] - at("left_ankle")[0] > 0.1  # facing +X


def test_height_and_leg_length():
    assert SMPL22.height() == pytest.approx(0.576 + 0.9204, abs=1e-9)  # head joint to left foot joint
    assert 0.7 < SMPL22.leg_length() < 0.85


def test_skeleton_validates():
    with pytest.raises(ValueError):
        Skeleton(("a", "b"), (-1, 1), np.zeros((2, 3)), (0, 1))  # child before parent
    with pytest.raises(ValueError):
        Skeleton(("a", "b"), (-1, 0), np.zeros((3, 3)), (0, 1))
    assert not SMPL22.offsets.flags.writeable


def test_no_usd_or_cli_imports():
    for path in Path(smpl_neutral.__file__).parent.glob("*.py"):
        tree = ast.parse(path.read_text())
        names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert not {m.split(".")[0] for m in names} & {"pxr", "click", "pyvista"}, path


def test_geoms_reference_valid_joints():
    joints = {g.joint for g in smpl_neutral.GEOMS}
    assert joints <= set(range(22))
    # Every SMPL22 joint carries at least one geom.
    assert joints == set(range(22))
    wrists = [g for g in smpl_neutral.GEOMS if g.joint == SMPL22.index("left_wrist")]
    assert {type(g) for g in wrists} == {Capsule, Box}  # forearm end plus the folded hand


@needs_data
def test_committed_constants_match_parser():
    parsed = parse_mujoco_smpl(YUP)
    np.testing.assert_array_equal(np.asarray(smpl_neutral.OFFSETS), parsed.offsets)
    assert parsed.geoms == smpl_neutral.GEOMS
    assert parsed.dropped == ("L_Hand", "R_Hand")


@needs_data
def test_axis_detection_on_both_files():
    yup, zup = parse_mujoco_smpl(YUP), parse_mujoco_smpl(ZUP)
    # The "yup" file is SMPL's frame (X left, Y up, Z forward): internal = (z, x, y).
    np.testing.assert_array_equal(yup.file_to_internal, [[0, 0, 1], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(zup.file_to_internal, np.eye(3))
    np.testing.assert_array_equal(yup.offsets, zup.offsets)
    # Same geoms except the hands: boxes in the yup file, spheres in the zup one.
    hands = lambda gs: [g for g in gs if g.joint in (20, 21) and not isinstance(g, Capsule)]  # noqa: E731
    assert [g for g in yup.geoms if g not in hands(yup.geoms)] == [g for g in zup.geoms if g not in hands(zup.geoms)]
    assert all(isinstance(g, Box) for g in hands(yup.geoms)) and all(isinstance(g, Sphere) for g in hands(zup.geoms))


@needs_data
def test_parser_rejects_a_mirrored_file(tmp_path):
    text = YUP.read_text()
    # Flip the sign of every X (the file's left axis): a mirror image, toes would point back.
    def flip(m):
        vals = m.group(2).split()
        for i in range(0, len(vals), 3):
            vals[i] = str(-float(vals[i]))
        return f'{m.group(1)}="{" ".join(vals)}"'

    bad = tmp_path / "mirrored.xml"
    bad.write_text(re.sub(r'\b(pos|fromto)="([^"]*)"', flip, text))
    with pytest.raises(InputError, match="mirrored"):
        parse_mujoco_smpl(bad)


def test_parser_rejects_other_files(tmp_path):
    bad = tmp_path / "x.xml"
    bad.write_text('<mujoco><worldbody><body name="Robot"/></worldbody></mujoco>')
    with pytest.raises(InputError, match="not the SMPL humanoid"):
        parse_mujoco_smpl(bad)
    with pytest.raises(InputError):
        parse_mujoco_smpl(tmp_path / "missing.xml")


def test_foot_joints_have_one_owner():
    from scenic_usd.body.skeleton import FOOT_JOINT_NAMES, FOOT_JOINTS
    from scenic_usd.eval import metrics
    from scenic_usd.model import features
    from scenic_usd.motion import clip
    from scenic_usd.preview import scene

    assert FOOT_JOINTS == (7, 8, 10, 11)  # left heel, right heel, left toe, right toe
    assert tuple(SMPL22.names[j] for j in FOOT_JOINTS) == FOOT_JOINT_NAMES
    assert features.CONTACT_JOINTS is clip.CONTACT_JOINTS is metrics.FOOT_JOINTS is FOOT_JOINTS
    assert scene.CONTACT_JOINTS is FOOT_JOINT_NAMES
