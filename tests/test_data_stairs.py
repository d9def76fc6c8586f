"""Stairs from warped walks (scenic_usd.data.stairs): geometry, warp quality on a synthetic and a real walk."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from scenic_usd.body.ik import solve_leg_ik
from scenic_usd.body.skeleton import SMPL22
from scenic_usd.data.fitting import canonical_frame, sole_points, to_frame
from scenic_usd.data.objects import rasterize
from scenic_usd.data.stairs import (STAIR_LABEL, STAIR_TEXTS, detect_stances, make_stairs, plan_flight,
                                    random_stair_warp, stair_contact_check, stair_edges, stair_height_fn,
                                    step_length, warp_onto_stairs)
from scenic_usd.motion.clip import MotionClip

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
REAL_WALK = SHARED_DATA / "terrainrlsim" / "mocap_raw" / "walk" / "0018_Walking001.bvh"  # straight in frames 102-186
BANDAI = SHARED_DATA / "bandai" / "dataset"
BANDAI_WALKS = {  # the build's stair sources (data.sources._stairs): a long stride and a short one
    "active": BANDAI / "Bandai-Namco-Research-Motiondataset-1" / "data" / "dataset-1_walk_active_001.bvh.gz",  # 0.78 m
    "not-confident": (BANDAI / "Bandai-Namco-Research-Motiondataset-1" / "data"
                      / "dataset-1_walk_not-confident_001.bvh.gz"),  # 0.34 m
}
SEEDS = (0, 1, 2)


def _rot_y(a):
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 2], out[..., 1, 1], out[..., 2, 0], out[..., 2, 2] = c, s, 1.0, -s, c
    return out


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _smooth(w):
    w = np.clip(w, 0.0, 1.0)
    return w * w * (3 - 2 * w)


def synthetic_walk(num_frames: int = 84, fps: float = 30.0, speed: float = 1.2, step: float = 0.6,
                   stance: float = 0.6, pelvis_z: float = 0.86, lift: float = 0.07, heel_off: float = 0.45,
                   t0: float = 0.1) -> MotionClip:
    """A procedural SMPL22 walk along +X, floor at z = 0: each foot flat and still through its stance
    (the heel rolling up about the ball in the last part of it), an arcing swing, the pelvis bobbing;
    the legs are put on those foot paths by two-bone IK."""
    t = np.arange(num_frames) / fps + t0
    period = 2 * step / speed  # one stride
    rest = SMPL22.rest_positions()
    root = np.column_stack([speed * t, np.zeros_like(t), pelvis_z + 0.015 * np.cos(4 * np.pi * (t / period - 0.3))])
    rot = np.broadcast_to(np.eye(3), (num_frames, 22, 3, 3)).copy()
    rot[:, 16] = _rot_x(-1.25)  # arms down
    rot[:, 17] = _rot_x(1.25)
    clip = MotionClip(root, rot, fps, name="synthetic_walk")
    targets, pitches = {}, {}
    for side, off in (("left", 0.0), ("right", 0.5)):
        ja, jf = (7, 10) if side == "left" else (8, 11)
        ankle_rel = rest[ja]  # ankle rel. pelvis at rest
        ball_from_ankle = rest[jf] - rest[ja]
        u = t / period + off
        cyc, ph = np.floor(u), u - np.floor(u)
        tf = (cyc + 0.5 * stance) * period - off * period  # time of mid-stance of this cycle
        x_flat = speed * tf + ankle_rel[0]  # ankle x while the foot is flat, under the pelvis at mid-stance
        ankle = np.zeros((num_frames, 3))
        pitch = np.zeros(num_frames)
        ankle[:, 1] = ankle_rel[1]
        for i in range(num_frames):
            p = ph[i]
            if p < stance:  # stance: flat, then the heel rolls up about the ball
                th = heel_off * _smooth((p - 0.65 * stance) / (0.35 * stance))
                x0 = x_flat[i]
            else:  # swing from the toe-off pose to the next footfall
                s = (p - stance) / (1 - stance)
                th = heel_off * (1 - _smooth(s / 0.6))
                x0 = x_flat[i] + 2 * step * _smooth(s)
            ball = np.array([x0 + ball_from_ankle[0], 0.0, 0.0145])
            rel = _rot_y(th) @ (-ball_from_ankle)
            ankle[i, [0, 2]] = (ball + rel)[[0, 2]]
            if p >= stance:
                ankle[i, 2] += lift * np.sin(np.pi * min(1.0, s / 0.9))
            pitch[i] = th
        targets[side], pitches[side] = ankle, pitch
    for side in ("left", "right"):
        clip, _ = solve_leg_ik(clip, side, targets[side], keep_foot=False)
    g = clip.global_rotations()
    for side, (jk, ja) in (("left", (4, 7)), ("right", (5, 8))):
        clip.local_rot[:, ja] = np.swapaxes(g[:, jk], -1, -2) @ _rot_y(pitches[side])
        clip.local_rot[:, ja + 3] = _rot_y(-pitches[side])  # the toes stay flat while the heel rolls up
    return clip


def _walk_segment(clip: MotionClip, a: int, b: int) -> MotionClip:
    """Frames a..b of a walk turned to +X, centred, with its floor (contact sole height) at z = 0."""
    seg = clip.slice(a, b)
    centre, yaw = canonical_frame(seg)
    soles = sole_points(seg)
    z0 = float(np.percentile(soles[..., 2].min(axis=1), 5.0))
    return to_frame(seg, centre, yaw, z0)


def _bandai_walk(path: Path) -> MotionClip:
    """A Bandai walk prepared as ``data.sources._load_stairs`` does: retargeted at 30 fps, its longest
    stretch without standing (at most 150 frames, around its middle), turned to walk along +X, floor at 0."""
    from scenic_usd.data.obstacles import floor_height
    from scenic_usd.motion.bvh import load_bvh
    from scenic_usd.motion.labels import label_segments, stand_frames
    from scenic_usd.motion.retarget import retarget

    walk, _ = retarget(load_bvh(path), fps=30.0)
    moving = ~stand_frames(walk.root_pos, walk.fps)
    a, b = max(((a, b) for a, b, m in label_segments(moving.astype(str)) if m == "True"), key=lambda r: r[1] - r[0])
    mid = (a + b) // 2
    walk = walk.slice(max(a, mid - 75), min(b, mid + 75))
    d = walk.root_pos[-1, :2] - walk.root_pos[0, :2]
    return to_frame(walk, walk.root_pos[0, :2], float(np.arctan2(d[1], d[0])), floor_height(walk))


@pytest.fixture(scope="module", params=sorted(BANDAI_WALKS))
def bandai_walk(request):
    path = BANDAI_WALKS[request.param]
    if not path.is_file():
        pytest.skip("shared/data Bandai Namco walks not available")
    return _bandai_walk(path)


@pytest.fixture(scope="module")
def synth():
    return synthetic_walk()


@pytest.fixture(scope="module")
def real_walk():
    if not REAL_WALK.is_file():
        pytest.skip("shared/data TerrainRLSim walk not available")
    from scenic_usd.motion.io import load_motion

    clip = load_motion(REAL_WALK, labels=False, texts=False, contacts=False)
    return _walk_segment(clip, 102, 186)


# --------------------------------------------------------------------------- geometry


@pytest.mark.parametrize("direction", [1, -1])
def test_make_stairs_profile(direction):
    n, rise, tread = 4, 0.15, 0.3
    boxes = make_stairs(0.5, n, rise, tread, width=1.0, direction=direction, landing=0.8)
    assert len(boxes) == n and all(b.kind == "step" for b in boxes)
    h = stair_height_fn(boxes)
    edges = stair_edges(0.5, n, tread)
    mids = np.concatenate([[edges[0] - 0.1], (edges[:-1] + edges[1:]) / 2, [edges[-1] + 0.1]])
    z = h(np.column_stack([mids, np.zeros_like(mids)]))
    levels = rise * np.arange(n + 1)
    np.testing.assert_allclose(z, levels if direction == 1 else levels[::-1], atol=1e-9)
    assert h(np.array([[1.0, 0.7]]))[0] == 0.0  # off the side of the flight: floor
    patch = rasterize(boxes, 128, 5.4 / 128)
    assert np.isclose(patch.max(), n * rise) and patch.min() == 0.0


def test_make_stairs_rejects_bad_input():
    with pytest.raises(ValueError):
        make_stairs(0.0, 0, 0.15, 0.3)
    with pytest.raises(ValueError):
        make_stairs(0.0, 3, 0.15, 0.3, direction=0)
    with pytest.raises(ValueError):
        make_stairs(0.0, 17, 0.15, 0.3)


def test_synthetic_walk_is_clean(synth):
    st = detect_stances(synth)
    assert all(len(st[s]) >= 2 for s in ("left", "right"))
    assert 0.55 < step_length(synth, st) < 0.65
    flat = stair_contact_check(synth, [])
    # 0.74 cm: SMPL's right foot joint sits 0.8 cm lower than the left, so with the mean sole
    # heights (fitting.SOLE_HEIGHTS) its heel reads 0.74 cm low on a flat foot
    assert flat["max_abs_cm"] < 1.0 and flat["knee_min_deg"] > 0 and flat["extension_max"] < 1.0
    assert flat["penetration_cm"] < 0.5


# --------------------------------------------------------------------------- the warp


def _check_warp(clip, seed, direction, max_cm=2.0):
    warped, boxes, info = random_stair_warp(clip, np.random.default_rng(seed), direction)
    chk = stair_contact_check(warped, boxes)
    assert info["unresolved"] == 0, info["stance_rows"]
    assert chk["max_abs_cm"] <= max_cm, chk
    assert chk["penetration_cm"] <= max_cm, chk
    assert chk["knee_min_deg"] >= 0.0 and chk["extension_max"] < 1.0, chk
    assert info["max_target_miss"] < 1e-3
    assert set(warped.labels) == {STAIR_LABEL} and warped.texts[0] in STAIR_TEXTS[direction]
    # the walk starts on one level and ends with both feet on the other: the pelvis moves by the flight
    rise_total = info["n_steps"] * info["rise"]
    assert abs(info["pelvis_rise"] - direction * rise_total) < 0.03, (info["pelvis_rise"], rise_total)
    dz = (warped.root_pos[-1, 2] - warped.root_pos[0, 2]) - (clip.root_pos[-1, 2] - clip.root_pos[0, 2])
    assert abs(dz - direction * rise_total) < 0.03
    return warped, boxes, info, chk


@pytest.mark.parametrize("direction", [1, -1])
@pytest.mark.parametrize("seed", SEEDS)
def test_warp_synthetic(synth, seed, direction):
    warped, boxes, info, chk = _check_warp(synth, seed, direction)
    assert info["n_steps"] >= 3
    # the stances stand on the steps, not only on the floor and the landing
    heights = {round(r["height"], 6) for rows in info["stance_rows"].values() for r in rows}
    assert len(heights) >= 4
    assert chk["contact_frames"]["left"] > 10 and chk["contact_frames"]["right"] > 10


@pytest.mark.parametrize("direction", [1, -1])
@pytest.mark.parametrize("seed", SEEDS)
def test_warp_real_walk(real_walk, seed, direction):
    _check_warp(real_walk, seed, direction)


def test_pelvis_rises_over_a_full_flight(synth):
    n, rise = 4, 0.15
    st = detect_stances(synth)
    tread = step_length(synth, st) / 2
    plan = plan_flight(synth, tread, 1, n_steps=n, stances=st)
    boxes = make_stairs(plan["start_x"], n, rise, tread, landing=3.0)
    warped, info = warp_onto_stairs(synth, boxes, stances=st)
    assert info["direction"] == 1 and info["unresolved"] == 0
    # both feet end on the landing: the pelvis is n * rise higher than at the start
    assert abs(info["pelvis_offset"][-1] - info["pelvis_offset"][0] - n * rise) < 0.04
    assert stair_contact_check(warped, boxes)["ok"]


def test_warp_on_flat_ground_changes_little(synth):
    warped, info = warp_onto_stairs(synth, [])
    assert np.abs(warped.root_pos - synth.root_pos).max() < 0.01
    a, b = synth.global_positions(), warped.global_positions()
    assert np.abs(a - b).max() < 0.02


def test_warp_is_deterministic(synth):
    a = random_stair_warp(synth, np.random.default_rng(5), 1)
    b = random_stair_warp(synth, np.random.default_rng(5), 1)
    np.testing.assert_array_equal(a[0].local_rot, b[0].local_rot)
    assert a[0].texts[0] == b[0].texts[0] and a[1] == b[1]


# --------------------------------------------------------------------------- real Bandai walks


@pytest.mark.parametrize("direction", [1, -1])
def test_warp_bandai_walk(bandai_walk, direction):
    """The build's walks (retargeted with twisted thigh and ankle frames) climb plausibly: one tread per
    footfall, knees within a stair climb's range, feet on the steps and clear of them in swing."""
    for seed in SEEDS:
        warped, boxes, info = random_stair_warp(bandai_walk, np.random.default_rng(seed), direction)
        chk = stair_contact_check(warped, boxes)
        assert chk["max_abs_cm"] <= 2.0, (seed, chk["max_abs_cm"])
        assert chk["penetration_cm"] <= 2.0, (seed, chk["penetration_cm"])
        assert 0.0 <= chk["knee_min_deg"] and chk["knee_max_deg"] <= 150.0, (seed, chk["knee_min_deg"],
                                                                              chk["knee_max_deg"])
        assert chk["knee_max_deg"] <= 130.0, (seed, chk["knee_max_deg"])  # measured stair climbing: 90-110
        assert info["unresolved"] == 0 and info["max_target_miss"] < 1e-3
        assert sum(info["ik_clamped_frames"].values()) == 0
        assert 0.26 <= info["tread"] <= 0.34 and info["treads_per_step"] == 1
        # each footfall advances one tread: the stances stand on consecutive treads, not every other one
        heights = sorted({round(r["height"], 6) for rows in info["stance_rows"].values() for r in rows})
        assert np.allclose(np.diff(heights), info["rise"], atol=1e-6), heights
        assert len(heights) >= 4
        # the pelvis rises / sinks with the flight: by all of it, or one riser less where the walk
        # starts (down) with a foot already on the first step below the landing
        full = info["n_steps"] * info["rise"]
        assert full - info["rise"] - 0.03 < direction * info["pelvis_rise"] < full + 0.03, (info["pelvis_rise"], full)
        # and steadily: the offset added to the pelvis never goes back against the flight by over 1 cm
        along = direction * info["pelvis_offset"]
        assert (np.maximum.accumulate(along) - along).max() < 0.01


def test_bandai_knee_hinge_and_feet_are_measured(bandai_walk):
    """Retargeting now turns the Bandai thighs, shins and ankles about their bones so the knees bend
    about SMPL's own axis (its thigh +Y): the measured hinge and the rest hinge read the same, the
    walk's knees bend forward only, and the foot points lie flat."""
    from scenic_usd.body.ik import knee_flexion, knee_hinge
    from scenic_usd.body.kinematics import forward_kinematics
    from scenic_usd.data.stairs import foot_points

    pos, grot = forward_kinematics(bandai_walk.root_pos, bandai_walk.local_rot)
    for side in ("left", "right"):
        flex = knee_flexion(pos, grot, side)
        assert flex.min() > -1.0 and 50.0 < flex.max() < 100.0  # a walk's knee: ~0 at stance, 60-80 in swing
        rest = knee_flexion(pos, grot, side, hinge="rest")
        assert np.abs(rest - flex).max() < 2.0  # before the retarget's hinge-twist step: off by > 20 deg
        h = knee_hinge(pos, grot, side)
        assert np.isclose(np.linalg.norm(h), 1.0)
    st = detect_stances(bandai_walk, pos)
    pts = foot_points(pos, grot)
    for side in ("left", "right"):
        mid = np.concatenate([pts[side][a + (b - a) // 3: b - (b - a) // 3] for a, b in st[side] if b - a > 8])
        assert np.abs(np.median(mid[..., 2], axis=0)).max() < 0.015  # back of heel, heel, ball, tip on the floor


def test_shorten_steps_keeps_the_walk(bandai_walk):
    from scenic_usd.data.stairs import shorten_steps

    st = detect_stances(bandai_walk)
    short, info = shorten_steps(bandai_walk, 0.3, st)
    assert abs(step_length(short, st) - 0.3) < 0.01
    flat = stair_contact_check(short, [])
    base = stair_contact_check(bandai_walk, [])
    assert flat["max_abs_cm"] <= max(2.0, base["max_abs_cm"] + 0.5)
    assert 0.0 <= flat["knee_min_deg"] and flat["knee_max_deg"] <= base["knee_max_deg"] + 15.0
    # stance feet stay still: per stance the ankle moves no more than in the original
    pos0, pos1 = bandai_walk.global_positions(), short.global_positions()
    for side, j in (("left", 7), ("right", 8)):
        for a, b in st[side]:
            assert np.ptp(pos1[a:b, j, 0]) <= np.ptp(pos0[a:b, j, 0]) + 1e-6


def test_gate_rejects_an_implausible_warp(synth):
    with pytest.raises(ValueError, match="no plausible stair warp"):
        random_stair_warp(synth, np.random.default_rng(0), 1, max_knee=30.0)
    with pytest.raises(ValueError, match="too short"):
        random_stair_warp(synth, np.random.default_rng(0), 1, treads_per_step=3)
