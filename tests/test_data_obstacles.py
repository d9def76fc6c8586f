"""Obstacle boxes from stance feet (data.obstacles) and the LAFAN1 per-frame labeller, on hand-made clips."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.skeleton import SMPL22
from scenic_usd.data import obstacles as ob
from scenic_usd.data.fitting import sole_points
from scenic_usd.data.objects import points_in_box
from scenic_usd.data.synthetic import walking_clip
from scenic_usd.motion.clip import MotionClip

FPS = 30.0
LAFAN = Path(__file__).resolve().parents[2] / "shared" / "data" / "lafan1"
J = {n: i for i, n in enumerate(SMPL22.names)}


def _stand_height() -> float:
    """Pelvis height at which the rest pose's mean sole point is at z = 0."""
    rest = SMPL22.rest_positions()[None]
    return float(-sole_points(rest)[..., 2].mean())


def _clip_from_root(root: np.ndarray, rot: np.ndarray | None = None, name: str = "synthetic") -> MotionClip:
    t = len(root)
    rot = np.broadcast_to(np.eye(3), (t, 22, 3, 3)).copy() if rot is None else rot
    return MotionClip(root, rot, FPS, name=name)


def _path(keys: list[tuple[float, tuple[float, float, float]]]) -> np.ndarray:
    """Root positions (T, 3) through key (seconds, (x, y, z)) points, linear between them."""
    ts = np.array([k[0] for k in keys])
    ps = np.array([k[1] for k in keys], dtype=float)
    t = np.arange(int(round(ts[-1] * FPS)) + 1) / FPS
    return np.stack([np.interp(t, ts, ps[:, k]) for k in range(3)], axis=1)


def _box_clip(height: float = 0.5, x_box: float = 1.0, direct: bool = False, floor_stand_x: float | None = None):
    """A rest pose that stands on the floor, moves onto a box top at ``height`` and x_box, stands, and
    steps back down behind it. ``direct``: straight diagonal moves (the legs cut the box's margin);
    else up first, over, then down (no penetration). ``floor_stand_x``: then stand on the floor there."""
    z0 = _stand_height()
    zt = z0 + height
    if direct:
        keys = [(0, (0, 0, z0)), (1.5, (0, 0, z0)), (2.0, (x_box, 0, zt)), (4.5, (x_box, 0, zt)),
                (5.0, (2 * x_box, 0, z0)), (6.5, (2 * x_box, 0, z0))]
    else:
        keys = [(0, (0, 0, z0)), (1.5, (0, 0, z0)), (1.8, (0, 0, zt + 0.1)), (2.2, (x_box, 0, zt + 0.1)),
                (2.4, (x_box, 0, zt)), (4.5, (x_box, 0, zt)), (4.7, (x_box, 0, zt + 0.1)),
                (5.1, (2 * x_box, 0, zt + 0.1)), (5.4, (2 * x_box, 0, z0)), (6.5, (2 * x_box, 0, z0))]
    if floor_stand_x is not None:
        keys += [(6.8, (2 * x_box, 0, z0 + 0.05)), (7.5, (floor_stand_x, 0, z0 + 0.05)), (7.7, (floor_stand_x, 0, z0)),
                 (9.0, (floor_stand_x, 0, z0))]
    return _clip_from_root(_path(keys), name="box_clip")


# --------------------------------------------------------------------------- obstacles


def test_floor_height_of_a_standing_clip():
    clip = _box_clip()
    assert abs(ob.floor_height(clip)) < 0.01
    lifted = clip.copy()
    lifted.root_pos[:, 2] += 0.3
    assert abs(ob.floor_height(lifted) - 0.3) < 0.01
    shifted, floor = ob.on_floor(lifted)
    assert abs(floor - 0.3) < 0.01 and abs(ob.floor_height(shifted)) < 1e-9
    assert shifted.meta["floor_shift_m"] == pytest.approx(floor)


def test_stepping_onto_a_box_gives_one_box_of_the_right_height_and_footprint():
    clip = _box_clip(height=0.5)
    rep: dict = {}
    tracks = ob.fit_obstacles(clip, report=rep)
    boxes = ob.unique_boxes(tracks)
    assert len(boxes) == 1
    box = boxes[0]
    assert box.kind == "obstacle"
    assert box.top == pytest.approx(0.5, abs=0.01)
    assert box.centre[2] - box.half[2] == pytest.approx(0.0, abs=1e-9)  # bottom on the floor
    # footprint: every sole point of the frames on top is inside, and it is the feet plus the margin
    on_top = np.arange(int(2.5 * FPS), int(4.4 * FPS))
    soles = sole_points(clip)[on_top].reshape(-1, 3)
    assert points_in_box(np.c_[soles[:, :2], np.full(len(soles), 0.25)], box).all()
    ext = np.ptp(soles[:, :2], axis=0)
    assert abs(box.yaw) < math.radians(2)  # facing +X (SMPL is 7 mm asymmetric)
    np.testing.assert_allclose(2 * np.asarray(box.half[:2]), ext + 0.3, atol=0.02)
    assert abs(box.centre[0] - soles[:, 0].mean()) < 0.05 and abs(box.centre[1]) < 0.02
    # nothing passes through it; stance soles on it match its top
    assert rep["penetration_frames"] == 0
    assert rep["sole_top_err_cm"] < 1.0 and rep["unexplained"] == 0
    # one visit: its stance frames +- 1 s
    assert len(tracks) == 1
    assert tracks[0].start == pytest.approx(2.4 * FPS - FPS, abs=3)
    assert tracks[0].end == pytest.approx(4.5 * FPS + FPS, abs=3)
    # the climb frames cover the time on top and not the standing on the floor before
    climb = ob.obstacle_frames(clip, tracks)
    assert climb[on_top].all()
    assert not climb[: int(1.0 * FPS)].any() and not climb[-int(0.8 * FPS):].any()


def test_floor_next_to_the_box_shrinks_it_and_legs_through_the_margin_cut_it():
    # standing on the floor 0.25 m beyond the box's feet (inside the 0.15 m margin of the +X face)
    x_box = 1.0
    clip = _box_clip(height=0.4, x_box=x_box, floor_stand_x=x_box + 0.25)
    box = ob.unique_boxes(ob.fit_obstacles(clip))[0]
    plain = ob.unique_boxes(ob.fit_obstacles(_box_clip(height=0.4, x_box=x_box)))[0]
    floor_soles = sole_points(clip)[-10:].reshape(-1, 3)
    q = np.c_[floor_soles[:, :2], np.full(len(floor_soles), 0.2)]
    assert not points_in_box(q, box).any()  # the floor stance is outside the box
    assert box.centre[0] + box.half[0] < plain.centre[0] + plain.half[0] - 0.05  # +X face moved in
    assert box.top == pytest.approx(0.4, abs=0.01)
    # straight diagonal moves: the legs sweep through the margin; the box is cut but keeps the feet
    rep: dict = {}
    direct = ob.unique_boxes(ob.fit_obstacles(_box_clip(height=0.4, direct=True), report=rep))[0]
    assert 2 * direct.half[0] < 2 * plain.half[0] - 0.05
    on_top = sole_points(_box_clip(height=0.4, direct=True))[int(2.2 * FPS):int(4.3 * FPS)].reshape(-1, 3)
    assert points_in_box(np.c_[on_top[:, :2], np.full(len(on_top), 0.2)], direct).all()
    # what is left is the slide into place itself: the feet inside the core (the stance extent +
    # 5 cm) within a frame or two of arriving and leaving, a few cm deep
    assert rep["boxes"][0]["pen_frames"] <= 4 and rep["boxes"][0]["pen_depth_cm"] < 6.0


def test_a_flat_walk_has_no_obstacles():
    clip = walking_clip(frames=150)
    rep: dict = {}
    assert ob.fit_obstacles(clip, report=rep) == []
    assert rep["high_samples"] == 0
    assert not ob.obstacle_frames(clip, []).any()


def test_walking_up_a_step_stops_the_box_at_the_step():
    x_step, rise = 0.3, 0.2
    clip = walking_clip(frames=150, step=(x_step, rise))
    rep: dict = {}
    boxes = ob.unique_boxes(ob.fit_obstacles(clip, report=rep))
    assert len(boxes) == 1
    b = boxes[0]
    assert b.top == pytest.approx(rise, abs=0.01)
    # the floor footsteps before the step are hard limits: the box starts after the last of them
    soles, contacts = ob.stance_samples(clip)
    floor_x = soles[..., 0][contacts & (soles[..., 2] < 0.05)].max()
    assert b.centre[0] - b.half[0] > floor_x
    assert rep["sole_top_err_cm"] < 1.0


def test_obstacle_report_summarises_clips():
    clips = [_box_clip(height=0.5), walking_clip(frames=90)]
    clips[0].name, clips[1].name = "box", "walk"
    rep = ob.obstacle_report(clips)
    assert rep["box"]["obstacles"] == 1 and rep["box"]["heights_m"] == [pytest.approx(0.5, abs=0.01)]
    assert rep["box"]["climb_min"] > 2.0 / 60 and rep["box"]["penetration_frames"] == 0
    assert rep["walk"]["obstacles"] == 0 and rep["walk"]["climb_min"] == 0.0


# --------------------------------------------------------------------------- labeller


def _ry(deg: float) -> np.ndarray:
    return Rotation.from_euler("y", deg, degrees=True).as_matrix()


def _rx(deg: float) -> np.ndarray:
    return Rotation.from_euler("x", deg, degrees=True).as_matrix()


def _rz(deg: float) -> np.ndarray:
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def _pose(globals_: dict[str, np.ndarray]) -> np.ndarray:
    """(22, 3, 3) local rotations from global ones (joints not named keep their parent's)."""
    g = np.zeros((22, 3, 3))
    for j, name in enumerate(SMPL22.names):
        p = SMPL22.parents[j]
        g[j] = globals_.get(name, g[p] if p >= 0 else np.eye(3))
    local = g.copy()
    for j in range(1, 22):
        local[j] = g[SMPL22.parents[j]].T @ g[j]
    return local


POSES = {
    "stand": _pose({}),
    # lying face down along +X: the whole body pitched forward by 90 degrees
    "lie": _pose({"pelvis": _ry(90)}),
    # on all fours facing +X: torso horizontal, thighs down, shins back, arms down
    "fours": _pose({"pelvis": _ry(90), "left_hip": np.eye(3), "right_hip": np.eye(3), "left_knee": _ry(90),
                    "right_knee": _ry(90), "left_shoulder": _rx(-90), "right_shoulder": _rx(90)}),
    # squatting: thighs forward, shins down, torso upright
    "squat": _pose({"left_hip": _ry(-90), "right_hip": _ry(-90), "left_knee": np.eye(3), "right_knee": np.eye(3)}),
    # standing with both arms straight forward at shoulder height
    "push": _pose({"left_shoulder": _rz(-90), "right_shoulder": _rz(90)}),
}


def _pelvis_for(local: np.ndarray, lowest: float = 0.0, joints=("left_wrist", "right_wrist", "left_knee", "right_knee",
                                                                   "left_ankle", "right_ankle")) -> float:
    """Pelvis height that puts the lowest of ``joints`` (wrist / knee centres) at ``lowest`` + 5 cm."""
    pos = forward_kinematics(np.zeros((1, 3)), local[None])[0][0]
    lo = min(pos[J[n], 2] for n in joints)
    return lowest + 0.05 - lo


def _sequence(segments: list[tuple[str, float, float]], name: str = "labels_clip") -> MotionClip:
    """Clip through poses: (pose, seconds held, speed along +X in m/s); 1 s slerped transitions between them."""
    z_stand = _stand_height()
    height = {"stand": z_stand, "push": z_stand, "lie": 0.2, "fours": _pelvis_for(POSES["fours"]),
              "squat": _pelvis_for(POSES["squat"], 0.02, ("left_ankle", "right_ankle"))}
    keys_t, keys_rot, keys_root = [], [], []
    t, x = 0.0, 0.0
    for k, (pose, hold, speed) in enumerate(segments):
        if k:
            t += 1.0  # transition
        for dt in (0.0, hold):
            keys_t.append(t + dt)
            keys_rot.append(POSES[pose])
            keys_root.append((x + speed * dt, 0.0, height[pose]))
        t += hold
        x += speed * hold
    frames = np.arange(int(round(t * FPS)) + 1) / FPS
    kt = np.array(keys_t)
    kt = kt + np.arange(len(kt)) * 1e-6  # strictly increasing for Slerp
    root = np.stack([np.interp(frames, kt, np.array(keys_root)[:, c]) for c in range(3)], axis=1)
    rots = np.stack(keys_rot)  # (K, 22, 3, 3)
    local = np.empty((len(frames), 22, 3, 3))
    for j in range(22):
        s = Slerp(kt, Rotation.from_matrix(rots[:, j]))
        local[:, j] = s(np.clip(frames, kt[0], kt[-1])).as_matrix()
    return MotionClip(root, local, FPS, name=name)


def _at(labels: np.ndarray, seconds: float) -> str:
    return str(labels[int(round(seconds * FPS))])


def test_labeller_stand_lie_and_the_transitions():
    clip = _sequence([("stand", 2.0, 0.0), ("lie", 3.0, 0.0), ("stand", 2.0, 0.0)])
    labels, texts, kinds = ob.lafan_frame_labels(clip, "fallAndGetUp", return_kinds=True)
    assert _at(labels, 1.0) == "stand" and _at(labels, 4.5) == "lie" and _at(labels, 8.5) == "stand"
    assert _at(labels, 2.5) == "other" and _at(kinds, 2.5) == "fall"  # a fall family: descents are falls
    ground = ob.lafan_frame_labels(clip, "ground", return_kinds=True)
    assert _at(ground[0], 2.5) == "other" and _at(ground[2], 2.5) == "down"  # elsewhere a slow one gets down
    assert _at(labels, 6.5) == "other" and _at(kinds, 6.5) == "up"
    assert _at(texts, 6.5) in ob.LAFAN_PHRASES[("other", "up")]
    assert _at(texts, 4.5) in ob.LAFAN_PHRASES[("lie", "")]
    assert set(labels.tolist()) <= set(ob.LAFAN_CLASSES)


def test_labeller_crawl_and_crouch():
    clip = _sequence([("stand", 1.5, 0.0), ("fours", 4.0, 0.4), ("fours", 2.0, 0.0), ("stand", 1.0, 0.0)])
    labels, _, kinds = ob.lafan_frame_labels(clip, "ground", return_kinds=True)
    assert _at(labels, 4.5) == "crawl" and _at(kinds, 4.5) == "fours"
    assert _at(labels, 8.5) == "crouch" and _at(kinds, 8.5) == "fours"  # still on all fours
    squat = _sequence([("stand", 1.5, 0.0), ("squat", 3.0, 0.3), ("stand", 1.5, 0.0)])
    labels, _, kinds = ob.lafan_frame_labels(squat, "ground", return_kinds=True)
    assert _at(labels, 0.5) == "stand" and _at(labels, 4.0) == "crouch" and _at(kinds, 4.0) == "squat"


def test_labeller_walk_push_and_texts_are_deterministic():
    walk = walking_clip(frames=120)
    labels, texts = ob.lafan_frame_labels(walk, "walk")
    assert (labels == "walk").mean() > 0.9
    push = _sequence([("stand", 1.5, 0.0), ("push", 1.5, 0.0), ("stand", 1.5, 0.0)], name="push1_subject9")
    labels, texts = ob.lafan_frame_labels(push, "push")
    assert _at(labels, 3.2) == "push" and _at(labels, 0.5) == "stand" and _at(labels, 6.0) == "stand"
    assert _at(texts, 3.2) in ob.LAFAN_PHRASES[("push", "")]
    assert "push" not in ob.lafan_frame_labels(push, "walk")[0]  # only push families push
    again = ob.lafan_frame_labels(push, "push")[1]
    np.testing.assert_array_equal(texts, again)
    seeds = {tuple(ob.lafan_frame_labels(push, "push", seed=f"s{k}")[1][[15, 95]]) for k in range(8)}
    assert len(seeds) > 1  # the seed picks among the phrasings
    assert ob.lafan_family("obstacles1_subject5.bvh.gz") == "obstacles"
    assert ob.lafan_family("pushAndFall1_subject4") == "pushAndFall"


def test_labeller_marks_climb_frames_from_tracks():
    clip = _box_clip(height=0.5)
    tracks = ob.fit_obstacles(clip)
    labels, texts = ob.lafan_frame_labels(clip, "obstacles", tracks)
    assert _at(labels, 3.5) == "climb" and _at(labels, 0.5) == "stand"
    assert _at(texts, 3.5) in ob.LAFAN_PHRASES[("climb", "")]


# --------------------------------------------------------------------------- real data


def _lafan_slice(name: str, a: int, b: int) -> MotionClip:
    """Frames a..b-1 of a LAFAN1 clip, retargeted (only those frames are parsed)."""
    from scenic_usd.motion.bvh import bvh_to_source, parse_bvh
    from scenic_usd.motion.retarget import retarget

    path = LAFAN / f"{name}.bvh.gz"
    lines = gzip.open(path, "rt").read().splitlines()
    m = next(i for i, ln in enumerate(lines) if ln.strip() == "MOTION")
    head = lines[: m + 1] + [f"Frames: {b - a}", lines[m + 2]]
    text = "\n".join(head + lines[m + 3 + a: m + 3 + b]) + "\n"
    src = bvh_to_source(parse_bvh(path, text=text), scale=0.01)
    clip, _ = retarget(src, joint_map="lafan1")
    clip.name = name
    return clip


@pytest.mark.skipif(not (LAFAN / "obstacles1_subject1.bvh.gz").is_file(), reason="shared/data lafan1 not available")
def test_real_obstacle_clip_slice_stance_soles_on_box_tops():
    # 14 s of obstacles1_subject1: up a stair of boxes (15 cm rises) to a 0.94 m platform and down
    clip, _ = ob.on_floor(_lafan_slice("obstacles1_subject1", 150, 570))
    rep: dict = {}
    tracks = ob.fit_obstacles(clip, report=rep)
    boxes = ob.unique_boxes(tracks)
    tops = sorted(b.top for b in boxes)
    assert len(boxes) >= 4 and 0.8 < tops[-1] < 1.0
    assert rep["sole_top_err_cm"] < 3.0
    assert all(b["sole_err_cm"] < 3.0 for b in rep["boxes"])
    assert rep["unexplained"] <= 0.05 * rep["high_samples"]
    climb = ob.obstacle_frames(clip, tracks)
    assert 0.3 < climb.mean() < 1.0
    assert math.isfinite(rep["floor"]) and abs(rep["floor"]) < 1e-6


@pytest.mark.slow
@pytest.mark.skipif(not (LAFAN / "obstacles3_subject4.bvh.gz").is_file(), reason="shared/data lafan1 not available")
def test_real_obstacle_clip_whole():
    from scenic_usd.motion.bvh import load_bvh
    from scenic_usd.motion.retarget import retarget

    clip, _ = retarget(load_bvh(LAFAN / "obstacles3_subject4.bvh.gz", scale=0.01), joint_map="lafan1")
    clip.name = "obstacles3_subject4"
    clip, _ = ob.on_floor(clip)
    rep = ob.obstacle_report([clip])["obstacles3_subject4"]
    assert rep["obstacles"] >= 10 and max(rep["heights_m"]) > 0.8
    assert rep["sole_top_err_cm"] < 2.0
    assert rep["penetration_frames"] < 0.03 * clip.num_frames
    assert 0.5 < rep["climb_min"] < 1.8
