"""The metrics on hand-made cases with known answers."""

import numpy as np
import pytest

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.proxy import default_proxy
from scenic_usd.eval.metrics import (contact_distance_cm, foot_skate_cm, goal_offsets, jerk, penetration_cm, soles)
from scenic_usd.scene.surface import SurfaceField

T = 30


def flat_floor(z=0.0):
    v = np.array([[-5, -5, z], [5, -5, z], [5, 5, z], [-5, 5, z]], float)
    return SurfaceField.from_triangles(v, np.array([[0, 1, 2], [0, 2, 3]]), cell=0.05)


def standing(sink=0.0, t=T):
    body = default_proxy()
    root = np.tile(body.joints_rest[0], (t, 1)) - [0, 0, sink]
    rot = np.tile(np.eye(3), (t, 22, 1, 1))
    joints, grot = forward_kinematics(root, rot)
    return joints, body.pose_points(grot, joints)


def test_a_body_sunk_5_cm_penetrates_5_cm_at_its_lowest_points():
    floor = flat_floor()
    _, pts = standing(0.0)
    assert penetration_cm(pts, floor) == pytest.approx(0.0, abs=0.05)
    _, pts = standing(0.05)
    depth = floor.penetration_depth(pts)
    assert depth.max() == pytest.approx(0.05, abs=0.002)  # the soles are 5 cm under
    assert penetration_cm(pts, floor) == pytest.approx(5.0, abs=0.2)


def test_contact_distance_of_feet_on_and_above_the_floor():
    joints, _ = standing(0.0)
    on = contact_distance_cm(joints, np.ones((T, 4)), flat_floor())
    assert on == pytest.approx(0.0, abs=0.6)  # the proxy's soles are on the floor
    lifted = contact_distance_cm(joints, np.ones((T, 4)), flat_floor(-0.02))
    assert lifted == pytest.approx(on + 2.0, abs=0.3)
    assert np.isnan(contact_distance_cm(joints, np.zeros((T, 4)), flat_floor()))


def test_sliding_foot_skate_is_its_displacement_on_the_ground():
    joints, _ = standing(0.0)
    joints = joints.copy()
    soles_z = soles(joints)[0, 2:, 2]
    joints[:, [10, 11], 2] -= soles_z  # toes exactly on the ground
    joints[:, [10, 11], 0] += np.arange(T)[:, None] * 0.01  # sliding 1 cm per frame
    assert foot_skate_cm(joints) == pytest.approx(1.0, abs=1e-6)
    joints[:, [10, 11], 2] += 0.05  # 5 cm up: above the 3 cm threshold, no skate
    assert foot_skate_cm(joints) == pytest.approx(0.0)


def test_goal_offsets_and_jerk():
    root = np.zeros((T, 3))
    root[-1, :2] = [1.0, 0.03]
    pos, rot = goal_offsets(root, np.full(T, 0.1), (1.0, 0.0), -0.1)
    assert pos == pytest.approx(3.0) and rot == pytest.approx(0.2)
    t = np.arange(T)[:, None, None] / 30.0
    joints = np.broadcast_to(t**2, (T, 22, 3)).astype(float)  # constant acceleration: zero jerk
    assert jerk(joints) == pytest.approx(0.0, abs=1e-6)
    assert jerk(np.broadcast_to(t**3, (T, 22, 3))) == pytest.approx(6 * np.sqrt(3), rel=1e-6)
