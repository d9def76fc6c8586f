"""Labels: PFNN gait files, clip-name classes, coverage table, texts."""

import gzip
from pathlib import Path

import numpy as np
import pytest

from scenic_usd.errors import InputError
from scenic_usd.motion.labels import (
    CLASSES,
    COVERAGE,
    LABELS,
    OTHER,
    MISSING_CLASSES,
    PHRASES,
    clip_label,
    clip_labels,
    find_pfnn_gait,
    frame_texts,
    label_segments,
    pfnn_frame_labels,
    read_pfnn_gait,
    text_for,
)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def gait_rows():
    rows = np.zeros((6, 8))
    rows[0:2, 0] = 1  # stand
    rows[2, [0, 1]] = (0.4, 0.6)  # blend -> walk
    rows[3, 2] = 1  # jog -> run
    rows[4, 6] = 1  # crawl
    rows[5, 5] = 1  # jump
    rows[5, 7] = 1  # the independent flag
    return rows


def test_read_plain_and_gz(tmp_path):
    rows = gait_rows()
    text = "\n".join(" ".join(f"{v:g}" for v in r) for r in rows) + "\n"
    (tmp_path / "Clip_000.gait").write_text(text)
    (tmp_path / "Other_000.gait.gz").write_bytes(gzip.compress(text.encode()))
    for name in ("Clip_000.gait", "Other_000.gait.gz"):
        np.testing.assert_array_equal(read_pfnn_gait(tmp_path / name), rows)
    labels = pfnn_frame_labels(rows)
    assert list(labels) == ["stand", "stand", "walk", "run", "crawl", "jump"]
    # found next to a BVH or in ../labels
    (tmp_path / "bvh").mkdir()
    (tmp_path / "labels").mkdir()
    (tmp_path / "labels" / "Other_000.gait.gz").write_bytes(gzip.compress(text.encode()))
    assert find_pfnn_gait(tmp_path / "bvh" / "Other_000.bvh") == tmp_path / "labels" / "Other_000.gait.gz"
    assert find_pfnn_gait(tmp_path / "bvh" / "Missing.bvh") is None


def test_beam_clip_walks_become_balance():
    rows = np.zeros((3, 8))
    rows[:, 1] = 1
    assert set(pfnn_frame_labels(rows, "WalkingUpSteps06_000_mirror.gait")) == {"balance"}
    assert set(pfnn_frame_labels(rows, "WalkingUpSteps06_000", beam_as_balance=False)) == {"walk"}


@pytest.mark.parametrize("content, message", [(b"1 2 3\n", "8 columns"), (b"1 a 0 0 0 0 0 0\n", "non-numeric"),
                                              (b"\x1f\x8bbroken", "corrupt or truncated gzip")])
def test_bad_gait_files(tmp_path, content, message):
    p = tmp_path / "x.gait"
    p.write_bytes(content)
    with pytest.raises(InputError, match=message):
        read_pfnn_gait(p)


@pytest.mark.parametrize(
    "name, label",
    [
        ("humanoid3d_zombie_walk_wrap.txt", "zombie"),
        ("humanoid3d_balance_beam_mirror.txt", "balance"),
        ("humanoid3d_walk_wrap.txt", "walk"),
        ("humanoid3d_run_left_turn.txt", "run"),
        ("humanoid3d_jog_mirror.txt", "run"),
        ("humanoid3d_crawl_wrap.txt", "crawl"),
        ("humanoid3d_jump.txt", "jump"),
        ("humanoid3d_backflip_wrap.txt", None),
        ("humanoid3d_spinkick_wrap.txt", None),
        ("humanoid3d_stand_wrap.txt", "stand"),
        ("13_11.bvh", "jump"),
        ("16_02.bvh", "jump"),
        ("03_04.bvh", "walk"),
        ("131_01.bvh", "walk"),
        ("131_03.bvh", "hop"),
        ("scaled_131_03.bvh", "hop"),
        ("rest.bvh", None),
        ("0005_Jogging001.bvh", "run"),
        ("Male1_C11_RunTurnLeft90.bvh", "run"),
        ("0007_Walking001_motion_00001_retargeted.txt", "walk"),
        ("LocomotionFlat04_000.bvh", None),
    ],
)
def test_clip_labels(name, label):
    assert clip_label(name) == label


def test_texts_are_deterministic_and_cover_every_class():
    assert set(PHRASES) == set(CLASSES) and all(len(v) >= 3 for v in PHRASES.values())
    assert text_for("walk", 3) == text_for("walk", 3)
    assert len({text_for("zombie", s) for s in range(40)}) >= 3
    assert text_for("", 0) == ""
    with pytest.raises(ValueError):
        text_for("dance", 0)
    labels = np.array(["stand"] * 3 + ["walk"] * 4 + ["stand"] * 2)
    assert label_segments(labels) == [(0, 3, "stand"), (3, 7, "walk"), (7, 9, "stand")]
    texts = frame_texts(labels, 11)
    assert len(set(texts[:3])) == 1 and texts[3] in PHRASES["walk"] and len(set(texts[3:7])) == 1
    assert list(frame_texts(labels, 11)) == list(texts)
    g = np.random.default_rng(1)
    assert text_for("run", g) in PHRASES["run"]


def test_coverage_table():
    provided = {c for row in COVERAGE.values() for c in row}
    assert provided | set(MISSING_CLASSES) == set(CLASSES)
    assert not provided & set(MISSING_CLASSES)


@pytest.mark.skipif(not (DATA / "pfnn" / "labels").is_dir(), reason="shared data missing")
def test_real_pfnn_gait():
    g = read_pfnn_gait(DATA / "pfnn" / "labels" / "LocomotionFlat04_000.gait")
    assert g.shape == (2428, 8)
    np.testing.assert_allclose(g[:, :7].sum(1), 1.0, atol=1e-4)
    labels = pfnn_frame_labels(g)
    assert {"stand", "walk", "run"} >= set(labels) and (labels == "walk").mean() > 0.2
    gz = read_pfnn_gait(DATA / "pfnn" / "labels" / "LocomotionFlat11_000.gait.gz")
    assert gz.shape[1] == 8 and "crouch" in set(pfnn_frame_labels(gz))


class _Clip:
    def __init__(self, root_pos, fps=30.0):
        self.root_pos, self.fps = np.asarray(root_pos, dtype=float), fps

    @property
    def num_frames(self):
        return len(self.root_pos)


def _walk_stop(t_stand=30, t_walk=60, speed=1.2, fps=30.0):
    x = np.concatenate([np.zeros(t_stand), np.arange(1, t_walk + 1) * speed / fps])
    x = np.concatenate([x, np.full(t_stand, x[-1])])
    return np.stack([x, np.zeros_like(x), np.full_like(x, 0.9)], axis=1)


def test_label_vocabulary_is_scenics_ten_and_the_new_classes_plus_other():
    assert CLASSES[:10] == ("stand", "walk", "run", "crouch", "climb", "jump", "hop", "balance", "zombie", "push")
    assert {"sit", "lie", "crawl"} <= set(CLASSES[10:])
    assert LABELS == CLASSES + (OTHER,) and OTHER == "other" and len(set(LABELS)) == len(LABELS)


def test_clip_labels_descriptions_other_and_stand():
    clip = _Clip(_walk_stop())
    labels, texts = clip_labels("terrainrlsim/mocap_raw/x/Male1_C11_RunTurnLeft90.bvh", clip)
    assert set(labels) <= set(LABELS) and labels[0] == labels[-1] == "stand" and labels[60] == "run"
    assert texts[60] == "a person runs and turns left" and texts[0] in PHRASES["stand"]
    # flips etc. are "other" and keep their description
    labels, texts = clip_labels("terrainrlsim/motions/humanoid3d_backflip.txt", _Clip(np.zeros((20, 3))))
    assert set(labels) == {"other"} and set(texts) == {"a person does a backflip"}
    labels, texts = clip_labels("terrainrlsim/motions/humanoid3d_crawl_wrap.txt", _Clip(np.zeros((20, 3))))
    assert set(labels) == {"crawl"} and set(texts) == {"a person crawls on all fours"}
    labels, _ = clip_labels("cmu/yuki-koyama_bvh11/131_03.bvh", _Clip(np.zeros((20, 3))))
    assert set(labels) == {"hop"}
    # no description: class phrasings, deterministic per clip path, varied across clips
    moving = _Clip(np.stack([np.arange(90) * 0.04, np.zeros(90), np.zeros(90)], axis=1))
    a = clip_labels("terrainrlsim/motions/humanoid3d_walk.txt", moving)
    assert set(a[0]) == {"walk"} and a[1][0] in PHRASES["walk"]
    assert list(clip_labels("terrainrlsim/motions/humanoid3d_walk.txt", moving)[1]) == list(a[1])
    seen = {clip_labels(f"terrainrlsim/motions/walk_{i}.txt", moving)[1][0] for i in range(40)}
    assert len(seen) >= 3


def test_clip_labels_from_pfnn_gait(tmp_path):
    rows = np.zeros((120, 8))
    rows[:60, 2] = 1  # jog -> run
    rows[60:, 6] = 1  # crawl
    g = tmp_path / "Clip_000.gait"
    g.write_text("\n".join(" ".join(f"{v:g}" for v in r) for r in rows) + "\n")
    labels, texts = clip_labels("pfnn/bvh/Clip_000.bvh", _Clip(np.zeros((30, 3))), g, 120.0)
    assert list(labels) == ["run"] * 15 + ["crawl"] * 15
    assert texts[0] in PHRASES["run"] and texts[-1] in PHRASES["crawl"]
