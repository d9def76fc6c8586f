"""The model scenic-usd ships: safe loading, and motion that goes where it is told.

Quality bars from the model issue: on flat ground the root gets closer to the goal; on stairs
the feet stay within a few centimetres of the steps. Prompts from the training texts keep the
sentence encoder unloaded, so this module runs in seconds.
"""

import json

import numpy as np
import pytest
import torch

from fixtures_scenes import set_goals
from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.generate import DEFAULT_MODEL, GenerateOptions, generate
from scenic_usd.goal import Goal
from scenic_usd.stage.character import CharacterStart
from scenic_usd.stage.contract import open_stage
from scenic_usd.stage.surface import surface_for_stage

FEET = [7, 8, 10, 11]  # ankles (heels) and feet (toes)
SOLE = np.array([0.070, 0.070, 0.0145, 0.0145])  # joint height above the sole in the rest pose


def test_weights_load_without_pickle(monkeypatch):
    from scenic_usd.model.bundle import load_model

    def refuse(*a, **k):
        raise AssertionError("torch.load must not be used for shipped weights")

    monkeypatch.setattr(torch, "load", refuse)
    model, bundle = load_model(DEFAULT_MODEL)
    assert sum(p.numel() for p in model.parameters()) > 100_000
    assert (DEFAULT_MODEL / "MODEL_CARD.md").exists()
    assert (DEFAULT_MODEL / "model.safetensors").stat().st_size < 30 * 2**20
    info = json.loads((DEFAULT_MODEL / "config.json").read_text())
    assert info  # config travels with the weights


def test_the_interaction_model_ships_beside_it_and_loads_without_pickle(monkeypatch):
    from scenic_usd.generate import DEFAULT_INTERACTION_MODEL
    from scenic_usd.model.bundle import load_model
    from scenic_usd.model.objects import OBJECT_DIM, basis_points

    monkeypatch.setattr(torch, "load", lambda *a, **k: pytest.fail("torch.load must not be used for shipped weights"))
    model, bundle = load_model(DEFAULT_INTERACTION_MODEL)
    assert bundle.config.object_dim == OBJECT_DIM and not bundle.config.scene_embedding
    np.testing.assert_array_equal(bundle.object_basis, basis_points())  # the basis ships with the weights
    assert (DEFAULT_INTERACTION_MODEL / "MODEL_CARD.md").exists()
    assert (DEFAULT_INTERACTION_MODEL / "model.safetensors").stat().st_size < 30 * 2**20


def _terrain_stage(cli, tmp_path, spec, start, goals):
    spec_path = tmp_path / "t.json"
    spec_path.write_text(json.dumps(spec))
    out = tmp_path / "t.usda"
    assert cli("convert", spec_path, "-o", out, "--start", start).exit_code == 0
    return set_goals(out, goals)


def test_flat_ground_root_moves_to_the_goal(cli, tmp_path):
    path = _terrain_stage(cli, tmp_path, {"terrain": "flat", "size": [10.0, 10.0]}, "-3,0,0,0",
                          [Goal((1.5, 0.0, 0.0), 0.0, "a person walks forward")])
    result = generate(path, GenerateOptions(sampler="ddim", steps=20, max_segments=8, seed=0), write=False)
    root = result.samples[0].root_pos
    start_d = np.linalg.norm(root[0, :2] - [1.5, 0.0])
    end_d = np.linalg.norm(root[-1, :2] - [1.5, 0.0])
    assert end_d < start_d - 2.0, (start_d, end_d)
    d = np.linalg.norm(root[:, :2] - [1.5, 0.0], axis=1)
    assert d[::30][-1] <= d[::30][0]  # closer second by second overall


def test_stairs_feet_follow_the_steps(cli, tmp_path):
    spec = {"terrain": "stairs", "rise": 0.15, "run": 0.3, "steps": 5, "width": 2.0, "landing": 1.2, "flat": 1.5}
    path = _terrain_stage(cli, tmp_path, spec, "-3,0,0,0", [Goal((0.0, 0.0, 0.75), 0.0, "a person walks forward")])
    result = generate(path, GenerateOptions(sampler="ddim", steps=20, max_segments=8, seed=1), write=False)
    s = result.samples[0]
    surface = surface_for_stage(open_stage(path))
    joints, _ = forward_kinematics(s.root_pos, s.local_rot)
    soles = joints[:, FEET].copy()
    soles[..., 2] -= SOLE
    ground = surface.height_below(soles + [0, 0, 0.3])
    gap = soles[..., 2] - ground
    contact = s.contacts > 0.5
    assert contact.any()
    # Feet on the treads where they touch down: measured median |gap| 1.7-2.1 cm over seeds
    # 0-2 with the final-step guidance (5.4-6.8 cm without it; the bar is 4.5 cm).
    assert np.nanmedian(np.abs(gap[contact])) < 0.03
    assert root_climbed(s.root_pos, 0.75 * 0.8)


def root_climbed(root, height):
    return root[:, 2].max() - root[0, 2] > height


def test_flat_sample_reaches_each_goal_in_order(tmp_path):
    import shutil

    from conftest import SAMPLES
    from scenic_usd.stage.goals import read_goals

    path = tmp_path / "flat.usda"
    shutil.copy(SAMPLES / "flat.usda", path)
    goals = read_goals(open_stage(path))
    result = generate(path, GenerateOptions(sampler="ddim", steps=20, max_segments=16, seed=2), write=False)
    s = result.samples[0]
    assert s.reached == [True] * len(goals), s.reached
    for i, g in enumerate(goals):  # within tolerance of each goal, goals in order
        frames = np.flatnonzero(s.goal_index == i)
        d = np.linalg.norm(s.root_pos[frames, :2] - np.array(g.position[:2]), axis=1)
        assert d.min() <= g.tolerance_m + 1e-6
    assert np.all(np.diff(s.goal_index) >= 0)
