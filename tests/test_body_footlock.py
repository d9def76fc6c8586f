"""Contact clean-up (scenic_usd.body.footlock): stable labels, feet held still by IK, no pops."""

from __future__ import annotations

import time

import numpy as np
import pytest

from scenic_usd.body.footlock import clean_contacts, cleanup_motion, pin_feet
from scenic_usd.body.ik import axis_angle_matrix, knee_flexion
from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.skeleton import SMPL22

EY = np.array([0.0, 1.0, 0.0])
EZ = np.array([0.0, 0.0, 1.0])
LEGS = {"left": (7, 10, 0, 2), "right": (8, 11, 1, 3)}  # ankle, toe joints; heel, toe contact columns


def _runs(col):
    """Run lengths of a (T,) 0/1 column."""
    edges = np.flatnonzero(np.diff(col) != 0) + 1
    return np.diff(np.r_[0, edges, len(col)])


def _walk(t=90, fps=30.0, period=1.1, skate=0.0):
    """A procedural walk along +X whose support point stands still (the ankle while the heel is down,
    the toe after heel-off), and its (T, 4) contacts; ``skate`` (metres) adds a root sway that slides
    every contact foot, as a generated walk's feet slide."""
    w = 2 * np.pi / period
    time_s = np.arange(t) / fps
    rot = np.broadcast_to(np.eye(3), (t, 22, 3, 3)).copy()
    heel, toe = np.zeros((t, 2), bool), np.zeros((t, 2), bool)
    for k, (hip, knee, ankle, phase) in enumerate(((1, 4, 7, 0.0), (2, 5, 8, np.pi))):
        phi = np.mod(w * time_s + phase, 2 * np.pi)  # heel strike at pi / 2, toe-off at 3 pi / 2 + 0.2
        th = 0.4 * np.sin(phi)  # hip flexion
        kn = 0.35 + 0.8 * np.clip(np.cos(phi), 0, None)  # bent in stance, more in swing
        lift = 0.6 * np.sin(np.pi * np.clip((phi - (1.5 * np.pi - 0.5)) / 1.6, 0, 1)) ** 2  # heel-off pitch
        rot[:, hip] = axis_angle_matrix(EY, -th)
        rot[:, knee] = axis_angle_matrix(EY, kn)
        rot[:, ankle] = axis_angle_matrix(EY, th - kn + lift)  # the foot's world pitch is ``lift``
        # and it yaws a little while down, as mocap feet do (the toe 0.5-1 cm a frame about the heel)
        rot[:, ankle] = axis_angle_matrix(EZ, 0.12 * np.sin(3.0 * phi)) @ rot[:, ankle]
        heel[:, k] = (phi >= 0.5 * np.pi) & (phi < 1.5 * np.pi - 0.5)
        toe[:, k] = (phi >= 0.5 * np.pi) & (phi < 1.5 * np.pi + 0.2)
    p, _ = forward_kinematics(np.zeros((t, 3)), rot)
    # the root moves so the support point (a heel-down ankle, else a toe-down toe) stays put; these
    # simple legs land a little lower than they left, so the walk goes down a gentle slope (~9 deg)
    anchor = np.where(heel[:, 0], 7, np.where(heel[:, 1], 8, np.where(toe[:, 0], 10, 11)))
    f = np.arange(t - 1)
    step = p[f + 1, anchor[:-1]] - p[f, anchor[:-1]]
    root = np.zeros((t, 3))
    root[1:, [0, 2]] = -np.cumsum(step[:, [0, 2]], axis=0)
    root[:, 2] += 0.9
    root[:, 0] += skate * np.sin(2 * w * time_s + 0.5)
    root[:, 1] += 0.5 * skate * np.sin(w * time_s)
    return root, rot, np.concatenate([heel, toe], axis=1).astype(float)


def _steps(points):
    """(T, 3) -> (T - 1,) distance moved between consecutive frames."""
    return np.linalg.norm(np.diff(points, axis=0), axis=-1)


def _held(con, col):
    """(T - 1,) frame pairs with the label on at both ends."""
    return (con[1:, col] > 0.5) & (con[:-1, col] > 0.5)


# --------------------------------------------------------------------------- labels


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_flickering_labels_get_no_short_runs_and_keep_the_long_ones(seed):
    rng = np.random.default_rng(seed)
    t = 200
    truth = np.zeros((t, 4))
    for k in range(4):  # alternating runs of 8-30 frames
        edges = np.cumsum(rng.integers(8, 30, size=20))
        truth[:, k] = np.searchsorted(edges, np.arange(t), side="right") % 2
    prob = np.clip(0.15 + 0.7 * truth + rng.normal(0.0, 0.12, truth.shape), 0.0, 1.0)
    flip = rng.random(truth.shape) < 0.05  # and single-frame flips, as the model's channel does
    prob[flip] = 1.0 - prob[flip]
    raw = (prob > 0.5).astype(float)
    assert min(_runs(raw[:, k]).min() for k in range(4)) < 3  # the input does flicker
    out = clean_contacts(prob)
    assert out.shape == (t, 4) and set(np.unique(out)) <= {0.0, 1.0}
    for k in range(4):
        assert _runs(out[:, k]).min() >= 3  # first and last runs included
        # every long run of the truth survives: mostly matched by the labels
        edges = np.r_[0, np.cumsum(_runs(truth[:, k]))]
        for a, b in zip(edges[:-1], edges[1:]):
            if b - a >= 8:
                assert np.mean(out[a:b, k] == truth[a, k]) >= 0.5
    assert np.mean(out == truth) > max(0.95, np.mean(raw == truth))


def test_foot_heights_match_the_contact_module():
    from scenic_usd.body.footlock import FOOT_HEIGHTS
    from scenic_usd.motion.contacts import SMPL_FOOT_HEIGHTS

    assert FOOT_HEIGHTS == SMPL_FOOT_HEIGHTS


def test_hysteresis_holds_the_state_between_the_thresholds():
    p = np.array([0.7, 0.55, 0.45, 0.5, 0.42, 0.39, 0.45, 0.55, 0.59, 0.6, 0.5, 0.41, 0.45, 0.5, 0.45])
    out = clean_contacts(np.tile(p[:, None], (1, 4)), min_run=1)
    expect = [1, 1, 1, 1, 1, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1]
    np.testing.assert_array_equal(out[:, 0], expect)
    np.testing.assert_array_equal(clean_contacts(np.tile(p[:, None], (1, 4)), min_run=1, on=0.5, off=0.5)[:, 0],
                                  p >= 0.5)


def test_label_edge_cases():
    alternating = np.tile((np.arange(20) % 2)[:, None], (1, 4)).astype(float)
    out = clean_contacts(alternating)
    assert all(_runs(out[:, k]).min() >= 3 for k in range(4))
    edge = np.zeros((12, 4))
    edge[:2] = 1.0  # a 2-frame run at the start, a 1-frame run at the end
    edge[-1] = 1.0
    out = clean_contacts(edge)
    assert all(_runs(out[:, k]).min() >= 3 for k in range(4))
    short = clean_contacts(np.array([[1.0, 0, 1, 0], [0.0, 1, 1, 0]]))  # T < min_run: one run per column
    assert all(len(_runs(short[:, k])) == 1 for k in range(4))
    assert clean_contacts(np.zeros((0, 4))).shape == (0, 4)
    with pytest.raises(ValueError):
        clean_contacts(np.zeros((5, 3)))
    with pytest.raises(ValueError):
        clean_contacts(np.zeros((5, 4)), on=0.3, off=0.6)


def test_labels_are_cut_where_the_foot_glides():
    """A foot gliding 2 cm a frame for 60 frames under 'contact' cannot be held at one pin."""
    t = 60
    root = np.tile([0.0, 0.0, 0.9], (t, 1))
    root[:, 0] += 0.02 * np.arange(t)
    rot = np.broadcast_to(np.eye(3), (t, 22, 3, 3)).copy()
    rot[:, 4] = rot[:, 5] = axis_angle_matrix(EY, 0.4)
    rot[:, 1] = rot[:, 2] = axis_angle_matrix(EY, -0.2)
    feet = forward_kinematics(root, rot)[0][:, [7, 8, 10, 11]]
    out = clean_contacts(np.ones((t, 4)), feet=feet, max_slide=0.1)
    for k in range(4):
        assert _runs(out[:, k]).min() >= 3
    mid = 0.5 * (feet[:, 0, :2] + feet[:, 2, :2])
    edges = np.r_[0, np.cumsum(_runs(out[:, 0]))]
    pieces = [(a, b) for a, b in zip(edges[:-1], edges[1:]) if out[a, 0]]
    assert len(pieces) >= 4
    for a, b in pieces:  # each piece is one pin's worth of slide
        assert np.linalg.norm(mid[a:b] - mid[a], axis=-1).max() <= 0.1 + 1e-9
    np.testing.assert_array_equal(clean_contacts(np.ones((t, 4)), feet=feet, max_slide=None), 1.0)


def test_a_noisy_channel_is_averaged_before_it_is_labelled():
    """A generated contact channel jumps between ~0 and ~1 from frame to frame around a real
    stance: thresholded as it is it toggles; averaged over 5 frames it gives the stance."""
    rng = np.random.default_rng(0)
    t = 90
    truth = (np.arange(t) // 30) % 2 == 0  # stance, swing, stance: 30 frames each
    p = np.clip(np.where(truth, 0.75, 0.2)[:, None] + rng.normal(0.0, 0.45, (t, 4)), -0.5, 1.5)
    raw = clean_contacts(p, min_run=6)
    smooth = clean_contacts(p, min_run=6, smooth_frames=5)
    assert (smooth == truth[:, None]).mean() > 0.9
    assert (smooth == truth[:, None]).mean() > (raw == truth[:, None]).mean() + 0.03
    np.testing.assert_array_equal(clean_contacts(p, smooth_frames=1), clean_contacts(p))


# --------------------------------------------------------------------------- pins


def test_pinned_feet_hold_still_on_a_skating_walk():
    root, rot, con = _walk(skate=0.04)
    p0, _ = forward_kinematics(root, rot)
    root2, rot2 = pin_feet(root, rot, con)
    p1, g1 = forward_kinematics(root2, rot2)
    assert root2 is root  # the root is never touched
    for side, (ja, jt, ch, ct) in LEGS.items():
        heel, toe = _held(con, ch), _held(con, ct)
        assert _steps(p0[:, ja])[heel].max() > 0.015 and _steps(p0[:, jt])[toe].max() > 0.015  # it skated
        assert _steps(p1[:, ja])[heel].max() < 0.01  # the ankle while the heel is down
        assert _steps(p1[:, jt])[toe].max() < 0.01  # the toe while the toe is down (flat and heel-off)
        assert _steps(p1[:, ja])[heel].mean() < 1e-3
    # toe-only frames exist, and there the heel rolls up about the held toe
    roll = _held(con, 2) & ~_held(con, 0)
    assert roll.sum() >= 4 and _steps(p1[:, 7])[roll].mean() > 0.01
    # only the legs' hip, knee and ankle rotations change; bones stay rigid
    changed = [j for j in range(22) if not np.array_equal(rot2[:, j], rot[:, j])]
    assert set(changed) <= {1, 2, 4, 5, 7, 8} and {1, 4, 7} <= set(changed)
    np.testing.assert_allclose(np.swapaxes(rot2, -1, -2) @ rot2, np.broadcast_to(np.eye(3), rot2.shape), atol=1e-9)
    bones = np.linalg.norm(p1[:, 1:] - p1[:, list(SMPL22.parents[1:])], axis=-1)
    np.testing.assert_allclose(bones, np.broadcast_to(np.linalg.norm(SMPL22.offsets[1:], axis=-1), bones.shape),
                               atol=1e-9)


def _blend_excess(root, rot, con, blend_frames):
    """Per leg: (the most the output ankle's per-frame step exceeds the input's on the frames into,
    out of and between contact runs, the largest pin offset d there)."""
    p0, _ = forward_kinematics(root, rot)
    p1, _ = forward_kinematics(*pin_feet(root, rot, con, blend_frames=blend_frames))
    out = []
    for ja, _, ch, ct in LEGS.values():
        contact = (con[:, ch] > 0.5) | (con[:, ct] > 0.5)
        d = np.linalg.norm(p1[:, ja] - p0[:, ja], axis=-1)[contact].max()
        free = ~contact[1:] | ~contact[:-1]
        out.append(((_steps(p1[:, ja]) - _steps(p0[:, ja]))[free].max(), d))
    return out


def test_a_pin_out_of_reach_is_released_not_dragged():
    """The body walks off while the labels hold a foot: once the leg is straight the pin is
    released (the foot would slide after the hip at full extension otherwise)."""
    t = 40
    root = np.tile([0.0, 0.0, 0.88], (t, 1))
    root[20:, 0] += 0.03 * np.arange(1, t - 19)  # 60 cm away by the end
    rot = np.broadcast_to(np.eye(3), (t, 22, 3, 3)).copy()
    rot[:, 4] = rot[:, 5] = axis_angle_matrix(EY, 0.3)  # knees a little bent: the pin is in reach at first
    rot[:, 1] = rot[:, 2] = axis_angle_matrix(EY, -0.15)
    labels = np.ones((t, 4))
    pos, out, clean = cleanup_motion(root, rot, labels, evidence=False, min_run=3, blend_frames=3)
    feet = forward_kinematics(pos, out)[0][:, [7, 8, 10, 11]]
    held = (clean[1:] > 0.5) & (clean[:-1] > 0.5)
    assert held[:20].all() and not held[-5:].any()  # held while in reach, released after
    assert _steps(feet[:, 0])[held[:, 0]].max() < 0.005
    for k in range(4):
        assert _runs(clean[:, k]).min() >= 3


def test_blend_adds_no_jump():
    root, rot, con = _walk(skate=0.04)
    margin = lambda d: 1.5 * d / (4 + 1) + 2e-3  # noqa: E731  (the smoothstep's steepest slope, + 2 mm)
    for excess, d in _blend_excess(root, rot, con, blend_frames=4):
        assert d > 0.02  # the pins did move the feet
        assert excess <= margin(d) and excess < 0.01  # under 1 cm a frame on top of the foot's own motion
    # without a blend the same offsets do pop: the check above can fail
    assert any(excess > margin(d) for excess, d in _blend_excess(root, rot, con, blend_frames=0))


def test_out_of_reach_pins_are_clamped_without_nans():
    """Feet labelled down all along while the root walks away 1.5 m: the IK clamps at the leg's reach."""
    t = 40
    root = np.tile([0.0, 0.0, 0.9], (t, 1))
    root[:, 0] += np.linspace(0.0, 1.5, t)
    rot = np.broadcast_to(np.eye(3), (t, 22, 3, 3)).copy()
    rot[:, 4] = rot[:, 5] = axis_angle_matrix(EY, 0.3)
    con = np.ones((t, 4))
    p0, _ = forward_kinematics(root, rot)
    root2, rot2 = pin_feet(root, rot, con)
    assert np.isfinite(rot2).all()
    np.testing.assert_array_equal(root2, root)
    p1, g1 = forward_kinematics(root2, rot2)
    assert np.isfinite(p1).all()
    assert (knee_flexion(p1, g1, "left") > 2.0).all()  # stopped short of straight, never snapped through
    assert _steps(p1[:, 7]).sum() < _steps(p0[:, 7]).sum()  # held back as far as the leg allows


def _standing(t=40, hover=0.0):
    """A standing pose, knees bent, root swaying 3 cm (the feet slide), feet ``hover`` m above their
    standing height over z = 0; labelled down on frames 10-29 only."""
    rot = np.broadcast_to(np.eye(3), (t, 22, 3, 3)).copy()
    rot[:, 1] = rot[:, 2] = axis_angle_matrix(EY, np.full(t, -0.3))
    rot[:, 4] = rot[:, 5] = axis_angle_matrix(EY, np.full(t, 0.6))
    rot[:, 7] = rot[:, 8] = axis_angle_matrix(EY, np.full(t, -0.3))  # feet flat
    root = np.zeros((t, 3))
    root[:, 0] = 0.03 * np.sin(np.arange(t) / 4.0)
    ankle_z = forward_kinematics(root, rot)[0][0, 7, 2]
    root[:, 2] = 0.070 + hover - ankle_z
    con = np.zeros((t, 4))
    con[10:30] = 1.0
    return root, rot, con


def test_ground_sets_the_pin_height():
    root, rot, con = _standing(hover=0.02)
    p0, _ = forward_kinematics(root, rot)
    ground = lambda pts: np.full(len(pts), -0.01)  # noqa: E731  (3 cm below the hovering feet)
    _, rot2 = pin_feet(root, rot, con, height_fn=ground)
    p1, _ = forward_kinematics(root, rot2)
    down = con[:, 0] > 0.5
    np.testing.assert_allclose(p1[down][:, [7, 8], 2], -0.01 + 0.070, atol=1e-6)  # heels at standing height
    np.testing.assert_allclose(p1[down][:, [10, 11], 2], -0.01 + 0.0142, atol=2e-3)  # and the flat toes with them
    # a free foot is never pushed down towards a lower pin: it drops onto it at the first contact frame
    free = ~down
    assert (p1[free][:, [7, 8, 10, 11], 2] >= p0[free][:, [7, 8, 10, 11], 2] - 1e-9).all()
    assert not np.allclose(p1[free][:, 7, :2], p0[free][:, 7, :2])  # (while the blend moves it across)
    # without a ground the clip's own height is kept, at the mean over the run
    _, rot3 = pin_feet(root, rot, con)
    np.testing.assert_allclose(forward_kinematics(root, rot3)[0][down][:, 7, 2], p0[down][:, 7, 2].mean(), atol=1e-6)


def test_pin_edge_cases():
    root, rot, con = _standing()
    _, same = pin_feet(root, rot, np.zeros_like(con))  # no contacts: nothing changes
    np.testing.assert_array_equal(same, rot)
    _, q1 = pin_feet(root[:1], rot[:1], np.ones((1, 4)))
    assert np.isfinite(q1).all() and q1.shape == (1, 22, 3, 3)
    assert pin_feet(root[:0], rot[:0], con[:0])[1].shape == (0, 22, 3, 3)
    r3, q3, c3 = cleanup_motion(root[:0], rot[:0], con[:0])
    assert q3.shape == (0, 22, 3, 3) and c3.shape == (0, 4)
    with pytest.raises(ValueError):
        pin_feet(root, rot, con[:-1])
    with pytest.raises(ValueError):
        pin_feet(root, rot, con, anchor="median")


def test_cleanup_motion_end_to_end_is_fast():
    root, rot, con = _walk(t=300, skate=0.04)
    rot32 = rot.astype(np.float32)  # what the pipeline holds
    noisy = np.clip(con + np.random.default_rng(0).normal(0.0, 0.3, con.shape), 0.0, 1.0)
    cleanup_motion(root, rot32, noisy)  # warm
    start = time.perf_counter()
    root2, rot2, clean = cleanup_motion(root, rot32, noisy)
    elapsed = time.perf_counter() - start
    assert elapsed < 0.25  # ~10 ms here; a loop over frames would be far slower
    assert root2 is root and rot2.dtype == np.float32 and clean.shape == (300, 4)
    assert all(_runs(clean[:, k]).min() >= 3 for k in range(4))
    p1, _ = forward_kinematics(root2, rot2.astype(np.float64))
    for ja, jt, ch, ct in LEGS.values():
        assert np.percentile(_steps(p1[:, ja])[_held(clean, ch)], 95) < 0.01
        assert np.percentile(_steps(p1[:, jt])[_held(clean, ct)], 95) < 0.01
