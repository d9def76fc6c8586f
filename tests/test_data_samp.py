"""SAMP sit / lie clips: segmentation, the import check, seat / lie boxes, bad input.

Hand-made clips run everywhere; the real-file tests read ``shared/data/samp`` (SAMP may not be
redistributed, so nothing of it is in the repository) and skip without it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from scenic_usd.data.interaction import (
    PHASE_CLASS,
    PHASE_TEXTS,
    box_depth,
    fit_interaction_objects,
    load_samp,
    read_samp_labels,
    samp_object,
    samp_report,
    samp_segments,
    samp_segments_from_motion,
    seat_fit_report,
    verify_samp_joints,
)
from scenic_usd.errors import InputError
from scenic_usd.motion.clip import MotionClip
from scenic_usd.motion.smpl_params import SMPL_PELVIS_REST

SAMP = Path(__file__).resolve().parents[2] / "shared" / "data" / "samp"
ARMCHAIR = SAMP / "armchair002.npz"
needs_samp = pytest.mark.skipif(not ARMCHAIR.is_file(), reason="shared SAMP data not available")
NAMES = np.array(["Idle", "Walk", "Run", "Sit", "Liedown"])
FPS = 30.0
H_STAND, H_SEAT = 0.93, 0.55
# Hand-made sit: walk 0-44, stand 45-59, sit down 60-89, seated 90-149, stand up 150-179, stand 180-209.
WALK_END, DOWN0, DOWN1, UP0, UP1, T = 45, 60, 90, 150, 180, 210


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(np.shape(a) + (3, 3))


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _pose(progress, yaw=0.0, lean_back=0.0):
    """(T, 22, 3, 3) local rotations: hips flexed and knees bent by 90 deg x progress, torso upright
    (or leaning back by ``lean_back`` rad at the spine), the whole body turned by ``yaw``."""
    p = np.asarray(progress, dtype=np.float64)
    rot = np.tile(np.eye(3), p.shape + (22, 1, 1))
    flex = _ry(-np.pi / 2 * p)  # thigh (local -z) turned to point forward (+x)
    rot[:, 1] = rot[:, 2] = flex
    rot[:, 4] = rot[:, 5] = _ry(np.pi / 2 * p)  # shin back to vertical
    rot[:, 3] = _ry(-lean_back * p)  # torso tipped back (neck towards -x)
    rot[:, 0] = _rz(yaw) @ rot[:, 0]
    return rot


def _sit_clip(name="armchair_test"):
    """Walk up, stand, a cosine drop to the seat over 1 s, 2 s seated, rise over 1 s, stand."""
    t = np.arange(T)
    prog = np.zeros(T)
    down = (t >= DOWN0) & (t < DOWN1)
    prog[down] = (1 - np.cos(np.pi * (t[down] - DOWN0) / (DOWN1 - DOWN0))) / 2
    prog[(t >= DOWN1) & (t < UP0)] = 1
    up = (t >= UP0) & (t < UP1)
    prog[up] = (1 + np.cos(np.pi * (t[up] - UP0) / (UP1 - UP0))) / 2
    root = np.zeros((T, 3))
    root[:, 0] = np.minimum(t, WALK_END) / FPS - WALK_END / FPS  # 1 m/s until frame 45
    root[:, 2] = H_STAND - (H_STAND - H_SEAT) * prog
    clip = MotionClip(root, _pose(prog), FPS, name=name)
    # The authors' style: Sit ramps linearly over 2 s, starting and ending well outside the motion.
    sit = np.interp(t, [DOWN0 - 25, DOWN1 + 10, UP0 - 15, UP1 + 20], [0, 1, 1, 0])
    w = np.zeros((T, 5))
    w[:, 3] = sit
    w[:, 1] = np.where(t < WALK_END, 1 - sit, 0)
    w[:, 0] = np.where(t >= WALK_END, 1 - sit, 0)
    return clip, w


def _group(phases):
    return {n: (a, b) for a, b, n in phases if PHASE_CLASS[n] in ("sit", "lie")}


# --------------------------------------------------------------------------- segmentation


@pytest.mark.parametrize("with_labels", [True, False])
def test_segments_hand_made_sit(with_labels):
    clip, w = _sit_clip()
    if with_labels:
        labels, texts, phases = samp_segments(clip, NAMES, w)
    else:
        labels, texts, phases = samp_segments_from_motion(clip)
    g = _group(phases)
    assert list(g) == ["sit_down", "seated", "stand_up"]
    for (a, b), (ea, eb) in zip(g.values(), [(DOWN0, DOWN1), (DOWN1, UP0), (UP0, UP1)]):
        assert abs(a - ea) <= 2 and abs(b - eb) <= 2, (g, with_labels)
    # Phases tile the clip; labels are the classes; walk-up before, standing after.
    assert phases[0][0] == 0 and phases[-1][1] == T
    assert all(p[1] == q[0] for p, q in zip(phases, phases[1:]))
    assert set(labels[DOWN0 + 2:UP1 - 2]) == {"sit"}
    assert labels[10] == "walk" and labels[-5] == "stand"
    assert phases[0][2] == "walk_up"
    assert texts[75] in [x.format(o="armchair") for x in PHASE_TEXTS["sit_down"]]
    assert texts[120] in [x.format(o="armchair") for x in PHASE_TEXTS["seated"]]
    assert texts[10] in [x.format(o="armchair") for x in PHASE_TEXTS["walk_up"]]


def test_segments_labelled_and_motion_agree_and_texts_deterministic():
    clip, w = _sit_clip()
    _, t1, p1 = samp_segments(clip, NAMES, w)
    _, t2, p2 = samp_segments(clip, NAMES, None)  # no weights: the motion-only path
    assert _group(p1).keys() == _group(p2).keys()
    for k in _group(p1):
        assert np.abs(np.subtract(_group(p1)[k], _group(p2)[k])).max() <= 2
    _, t3, _ = samp_segments(clip, NAMES, w)
    assert (t1 == t3).all()
    other, _ = _sit_clip("sofa_other")
    _, t4, _ = samp_segments(other, NAMES, w)
    assert "sofa" in t4[120] and "armchair" not in " ".join(t4)


def test_samp_object_names():
    assert samp_object("armchair002") == "armchair"
    assert samp_object("chair_mo015.npz") == "chair"
    assert samp_object("highstool") == "high stool"
    assert samp_object("reebokstep016") == "low stool"
    assert samp_object("table019") == "chair at the table"
    assert samp_object("lie_down_9") == "sofa"
    assert samp_object("something") == "seat"


# --------------------------------------------------------------------------- hand-made seat


def _seated(h=0.6, yaw=math.radians(30), lean_back=0.0, n=40):
    root = np.tile([0.4, -0.2, h], (n, 1))
    return MotionClip(root, _pose(np.ones(n), yaw, lean_back), FPS, name="armchair_pose")


def test_seat_height_of_a_hand_made_pose():
    from scenic_usd.body import smpl_neutral as sn

    h, yaw = 0.6, math.radians(30)
    clip = _seated(h, yaw)
    tracks = fit_interaction_objects(clip, [(0, clip.num_frames, "seated")])
    assert [tr.box.kind for tr in tracks] == ["seat"]  # upright torso: no backrest
    box = tracks[0].box
    # Horizontal thighs: the lowest buttock point is the underside of the thigh capsule near the
    # hip, its radius below the hip joint (the capsule axis drops a few mm along the thigh).
    thigh = sn.GEOMS[1]
    expect = h + sn.OFFSETS[1][2] - thigh.radius
    assert abs(box.top - expect) < 0.01, (box.top, expect)
    assert abs(box.centre[2] - box.half[2]) < 1e-6  # bottom at the floor (z = 0)
    assert abs(math.remainder(box.yaw - yaw, 2 * math.pi)) < math.radians(2)
    # Under the pelvis, reaching forward under the thighs, and not into the body much.
    local = _rz(-box.yaw) @ (np.array([0.4, -0.2, 0.0]) - np.array(box.centre))
    assert abs(local[0]) < box.half[0] and abs(local[1]) < box.half[1]
    pen = seat_fit_report([(clip, tracks, [(0, clip.num_frames, "seated")])])["sit"]
    assert pen["frames"] == clip.num_frames and abs(pen["mean_cm"]) < 0.5 and pen["pen_p95_cm"] < 1.5


def test_backrest_when_leaning_back_not_on_a_stool():
    clip = _seated(lean_back=math.radians(25))
    phases = [(0, clip.num_frames, "seated")]
    tracks = fit_interaction_objects(clip, phases, kind="armchair")
    kinds = [tr.box.kind for tr in tracks]
    assert kinds == ["seat", "backrest"]
    seat, back = tracks[0].box, tracks[1].box
    front = _rz(-seat.yaw) @ (np.array(back.centre) - np.array([0.4, -0.2, 0.0]))
    assert front[0] < 0 and back.centre[2] - back.half[2] == pytest.approx(seat.top, abs=1e-6)
    assert [tr.box.kind for tr in fit_interaction_objects(clip, phases, kind="high stool")] == ["seat"]
    assert seat_fit_report([(clip, tracks, phases)])["backrest"]["pen_p95_cm"] < 1.0


def test_box_depth():
    from scenic_usd.data.objects import Box

    b = Box((1.0, 2.0, 0.25), (0.2, 0.3, 0.25), math.radians(90), "seat")
    pts = np.array([[1.0, 2.0, 0.45], [1.0, 2.15, 0.25], [1.25, 2.0, 0.25], [1.0, 2.25, 0.25], [1.0, 2.0, 0.6]])
    d = box_depth(pts, b)
    assert d == pytest.approx([0.05, 0.05, 0.05, 0.0, 0.0])  # yaw 90: the box's x runs along world y


# --------------------------------------------------------------------------- bad input


def test_bad_input_names_the_file(tmp_path):
    missing = tmp_path / "no_poses.npz"
    np.savez(missing, trans=np.zeros((5, 3)))
    with pytest.raises(InputError) as e:
        load_samp(missing)
    assert e.value.where == str(missing) and "poses" in e.value.problem
    bad = tmp_path / "bad_shape.npz"
    np.savez(bad, poses=np.zeros((5, 10)), trans=np.zeros((5, 3)), mocap_framerate=30.0)
    with pytest.raises(InputError) as e:
        load_samp(bad)
    assert e.value.where == str(bad) and "(T, 165)" in e.value.problem
    bad_trans = tmp_path / "bad_trans.npz"
    np.savez(bad_trans, poses=np.zeros((5, 165)), trans=np.zeros((4, 3)), mocap_framerate=30.0)
    with pytest.raises(InputError, match="bad_trans.npz: trans"):
        load_samp(bad_trans)
    bad_w = tmp_path / "bad_weights.npz"
    np.savez(bad_w, poses=np.zeros((5, 165)), trans=np.zeros((5, 3)), mocap_framerate=30.0, label_names=NAMES,
             label_weights=np.zeros((5, 3)))
    with pytest.raises(InputError, match="bad_weights.npz: label_weights"):
        load_samp(bad_w)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="junk.npz"):
        load_samp(junk)


def test_verify_catches_a_wrong_pelvis_convention(tmp_path):
    clip, _ = _sit_clip()
    from scenic_usd.body.kinematics import forward_kinematics

    pos = forward_kinematics(clip.root_pos, clip.local_rot)[0]
    f = tmp_path / "fake.npz"
    frames = np.arange(0, T, 10)
    np.savez(f, poses=np.zeros((T, 165)), trans=clip.root_pos - SMPL_PELVIS_REST, mocap_framerate=30.0,
             joints=pos[frames], joints_frames=frames)
    assert verify_samp_joints(f, clip)["pelvis_max_m"] < 1e-9
    wrong = clip.copy()
    wrong.root_pos = wrong.root_pos - SMPL_PELVIS_REST  # trans taken as the pelvis: j0 forgotten
    with pytest.raises(InputError, match="pelvis"):
        verify_samp_joints(f, wrong)


# --------------------------------------------------------------------------- real data


@needs_samp
def test_real_file_pelvis_convention_and_floor():
    clip = load_samp(ARMCHAIR)
    assert clip.num_frames == 847 and clip.fps == 30.0
    chk = verify_samp_joints(ARMCHAIR, clip)
    assert chk["pelvis_max_m"] < 1e-4  # measured 6e-8 m
    assert chk["mean_m"] < 0.06 and chk["max_m"] < 0.12  # neutral SMPL vs SAMP's male SMPL-X rig
    m = clip.meta["samp"]
    assert m["object"] == "armchair" and 0.0 < m["floor_z"] < 0.05 and m["floor_shift"] == -m["floor_z"]
    # After the shift the soles stand on z = 0 while walking.
    from scenic_usd.data.fitting import sole_points

    low = sole_points(clip)[..., 2].min(axis=1)
    walk = np.array([PHASE_CLASS[n] in ("walk", "stand") for n in _frame_phases(clip)])
    assert abs(np.median(low[walk])) < 0.005


def _frame_phases(clip):
    out = np.empty(clip.num_frames, dtype=object)
    for a, b, n in clip.meta["samp"]["phases"]:
        out[a:b] = n
    return out


@needs_samp
def test_real_file_segments_follow_the_authors_ramps():
    clip = load_samp(ARMCHAIR)
    names, w = read_samp_labels(ARMCHAIR)
    g = _group(clip.meta["samp"]["phases"])
    assert list(g) == ["sit_down", "seated", "stand_up"]
    sit = w[:, list(names).index("Sit")]
    ramp_up = np.flatnonzero((sit > 0) & (sit < 1))
    # Sitting down lies within the authors' ramp (+- 1 s), and the pelvis drops during it.
    assert g["sit_down"][0] >= ramp_up[0] - 30 and g["seated"][0] <= np.flatnonzero(sit >= 1)[0] + 30
    h = clip.root_pos[:, 2]
    a, b = g["sit_down"]
    assert h[a] - h[b] > 0.25 and np.ptp(h[g["seated"][0]:g["seated"][1]]) < 0.05
    # Same phases from the motion alone (to a few frames).
    _, _, motion = samp_segments_from_motion(clip)
    for k, v in _group(motion).items():
        assert np.abs(np.subtract(v, g[k])).max() <= 3
    assert (clip.labels == "sit").sum() / clip.fps > 8


@needs_samp
def test_real_file_seat_fit():
    fk: dict = {}
    from scenic_usd.data import interaction

    clip = interaction.load_samp(ARMCHAIR, _fk=fk)
    phases = clip.meta["samp"]["phases"]
    tracks = fit_interaction_objects(clip, phases)
    assert [tr.box.kind for tr in tracks] == ["seat"]  # armchair002 sits upright
    seat = tracks[0]
    g = _group(phases)
    walk_up = next(p for p in phases if p[2] == "walk_up")
    assert seat.start == walk_up[0] and seat.end == g["stand_up"][1]
    assert 0.3 < seat.box.top < 0.5
    rep = seat_fit_report([(clip, tracks)])["sit"]
    assert rep["frames"] == g["seated"][1] - g["seated"][0]
    assert abs(rep["mean_cm"]) < 1.0 and rep["p95_abs_cm"] < 3.0  # measured 0.0 / 0.6 cm
    assert rep["pen_p95_cm"] < 3.0
    # The box is under the pelvis on the seated frames, and faces where the hips face.
    a, b = g["seated"]
    pelvis = clip.root_pos[a:b]
    local = (pelvis - np.array(seat.box.centre)) @ _rz(seat.box.yaw)
    assert (np.abs(local[:, :2]) < np.array(seat.box.half[:2])).mean() > 0.95
    pos = fk["positions"][a:b]
    across = (pos[:, 1] - pos[:, 2]).mean(axis=0)
    facing = math.atan2(-across[0], across[1])  # across x up
    assert abs(math.remainder(seat.box.yaw - facing, 2 * math.pi)) < math.radians(15)


@pytest.mark.slow
@needs_samp
def test_samp_report_all_files():
    rep = samp_report(SAMP)
    assert rep["clips"] == 78 and rep["frames"] == 69069
    assert rep["pelvis_max_m"] < 1e-4
    assert 14 < rep["minutes_class"]["sit"] < 17 and 2.5 < rep["minutes_class"]["lie"] < 4
    assert abs(rep["fit"]["sit"]["mean_cm"]) < 1 and rep["fit"]["sit"]["p95_abs_cm"] < 4
    assert abs(rep["fit"]["lie"]["mean_cm"]) < 1 and rep["fit"]["lie"]["p95_abs_cm"] < 3
    assert not any(n.startswith(("highstool", "reebokstep")) for n in rep["backrests"])
