"""What generated motion promises (issue 14), on the shipped samples with the shipped model: every
arrival frame on its goal, no T-pose frame, clean contact labels and feet that hold while in contact."""

import numpy as np
import pytest
import torch

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.generate import GenerateOptions, generate
from scenic_usd.model.features import heading_from_matrix

from conftest import SAMPLES


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.mark.parametrize("stage", ["flat.usda", "stairs.usda"])
def test_every_arrival_frame_is_on_its_goal(stage):
    for seed in (0, 1, 2):
        r = generate(SAMPLES / stage, GenerateOptions(seed=seed, sampler="ddim", steps=10), write=False)
        s = r.samples[0]
        assert all(s.reached), (stage, seed, s.reached)
        for gi, g in enumerate(r.goals):
            arrival = np.flatnonzero(s.goal_index == gi)[-1]
            err = np.linalg.norm(s.root_pos[arrival, :2] - np.asarray(g.position[:2]))
            assert err < 0.03, (stage, seed, g.name, err)
        h = heading_from_matrix(s.local_rot[-1, 0])
        dh = abs((h - np.radians(r.goals[-1].heading_deg) + np.pi) % (2 * np.pi) - np.pi)
        assert dh < 0.05, (stage, seed, dh)
        assert not np.all(np.abs(s.local_rot - np.eye(3)) < 1e-6, axis=(1, 2, 3)).any(), "an all-identity frame"


def test_contact_labels_hold_for_three_frames_and_pinned_feet_stay():
    r = generate(SAMPLES / "stairs.usda", GenerateOptions(seed=4, sampler="ddim", steps=10), write=False)
    s = r.samples[0]
    assert set(np.unique(s.contacts)) <= {0.0, 1.0}
    for col in s.contacts.T:
        bounds = np.concatenate([[0], np.flatnonzero(np.diff(col)) + 1, [len(col)]])
        assert np.diff(bounds).min() >= 3, "a contact state lasting under 3 frames"
    joints, _ = forward_kinematics(s.root_pos, s.local_rot)
    feet = joints[:, [7, 8, 10, 11]]
    held = (s.contacts[1:] > 0) & (s.contacts[:-1] > 0)
    move = np.linalg.norm(np.diff(feet, axis=0), axis=-1)
    assert held.sum() > 50 and move[held].max() < 0.01, move[held].max()
