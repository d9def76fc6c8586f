"""The motion-matching baseline on the synthetic dataset: reaches goals, follows terrain,
blends its jumps, is deterministic, and maps prompts to database tags."""

import numpy as np
import pytest
import torch

from scenic_usd.eval.motion_matching import MotionMatcher, MotionMatchingConfig
from scenic_usd.eval.protocol import patch_surface
from scenic_usd.goal import Goal
from scenic_usd.model.pipeline import body_constants
from scenic_usd.train.dataset import MotionWindows
from scenic_usd.train.synthetic import make_synthetic_dataset

torch.set_num_threads(1)


def walk_text(train):
    return next(t for t in train.texts if "walk" in t)


@pytest.fixture(scope="module")
def train(tmp_path_factory):
    root = make_synthetic_dataset(tmp_path_factory.mktemp("mm"), n_train=96, n_test=8, shard_size=64)
    return MotionWindows(root, "train")


def flat(z=0.0):
    return patch_surface(np.full((128, 128), z, np.float32), 0.05)


def test_walks_to_a_goal_on_flat_ground_and_keeps_the_pelvis_up(train):
    mm = MotionMatcher.from_windows(train)
    goal = Goal((2.0, 0.0, 0.0), 0.0, walk_text(train), tolerance_m=0.3)
    res = mm([goal], surface=flat(), start=(0.0, 0.0, 0.0), start_heading_deg=0.0, max_segments=10)
    assert res.reached == [True]
    assert np.linalg.norm(res.root_pos[-1, :2] - [2.0, 0.0]) <= 0.3
    assert res.local_rot.shape == (len(res.root_pos), 22, 3, 3) and res.contacts.shape == (len(res.root_pos), 4)
    pelvis = body_constants()["pelvis_height"]
    assert np.abs(res.root_pos[:, 2] - pelvis).max() < 0.15


def test_follows_raised_ground_and_is_deterministic(train):
    mm = MotionMatcher.from_windows(train)
    goal = Goal((1.5, 0.5, 0.5), 0.0, walk_text(train))
    a = mm([goal], surface=flat(0.5), start=(0.0, 0.0, 0.5), max_segments=4)
    b = mm([goal], surface=flat(0.5), start=(0.0, 0.0, 0.5), max_segments=4, seed=99)
    np.testing.assert_array_equal(a.root_pos, b.root_pos)
    assert np.abs(a.root_pos[10:, 2] - 0.5 - body_constants()["pelvis_height"]).max() < 0.15


def test_blending_smooths_the_jumps_between_database_entries(train):
    goal = Goal((3.0, 1.0, 0.0), 90.0, walk_text(train))

    def worst_step(blend):
        mm = MotionMatcher.from_windows(train, MotionMatchingConfig(blend_frames=blend))
        r = mm([goal], surface=flat(), max_segments=4).local_rot
        rel = np.einsum("tjab,tjcb->tjac", r[1:], r[:-1])  # R_t R_{t-1}^T
        angle = np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1))
        return angle[10:].max()

    assert worst_step(8) < worst_step(1)


def test_prompts_map_to_database_tags(train):
    mm = MotionMatcher.from_windows(train, text_to_class=lambda t: "run" if "fast" in t else None)
    t = train.texts[0]
    assert mm.class_of(t) == mm.text_class[t]
    assert mm.class_of("go fast") == "run"
    assert mm.class_of("something unknown") is None  # the rollout then falls back to walking


def test_unseen_prompts_take_the_class_of_the_nearest_phrasing():
    from scenic_usd.eval.motion_matching import nearest_phrase_class

    def bag_of_words(texts):  # a stand-in text space: word counts over a tiny vocabulary
        vocab = ["zombie", "run", "jump", "walk", "hop"]
        return np.array([[t.lower().count(w) for w in vocab] for t in texts], float)

    classify = nearest_phrase_class(bag_of_words)
    assert classify("walk upstairs like a zombie") == "zombie"
    assert classify("jump jump") == "jump"
