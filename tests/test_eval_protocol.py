"""The evaluation protocol end to end on hand-made cases with known answers."""

import numpy as np
import pytest
import torch

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.proxy import default_proxy
from scenic_usd.eval.metrics import soles
from scenic_usd.eval import protocol as P
from scenic_usd.goal import Goal
from scenic_usd.train.dataset import MotionWindows
from scenic_usd.train.synthetic import make_synthetic_dataset

torch.set_num_threads(1)
T = 40


def standing_case(sink=0.0, slide=0.0):
    """A body standing (or sliding ``slide`` m/frame along +X), sunk ``sink`` into flat ground."""
    root = np.tile(default_proxy().joints_rest[0], (T, 1)).astype(np.float32)
    root[:, 2] -= sink
    root[:, 0] += np.arange(T) * slide
    motion = {"root_pos": root, "local_rot": np.tile(np.eye(3, dtype=np.float32), (T, 22, 1, 1)),
              "contacts": np.ones((T, 4), np.float32)}
    goal = Goal((float(root[-1, 0]), 0.0, 0.0), 0.0, "stand")
    surface = P.patch_surface(np.zeros((128, 128), np.float32), 0.05)
    return P.Case("standing", [goal], surface, seed_motion=None, label=0, truth=motion)


def test_patch_surface_reads_the_patch_at_pixel_centres():
    patch = np.random.default_rng(0).uniform(0, 1, (128, 128)).astype(np.float32)
    cell = 0.05
    s = P.patch_surface(patch, cell)
    i, j = 17, 90
    x, y = (j - 63.5) * cell, (i - 63.5) * cell
    assert s.height_below(np.array([[x, y, 5.0]]))[0] == pytest.approx(patch[i, j], abs=1e-6)


def test_select_windows_is_stratified_and_sorted():
    labels = np.array([0] * 90 + [1] * 8 + [2] * 2)
    pick = P.select_windows(labels, 20, seed=1)
    assert len(pick) == 20 and (np.diff(pick) > 0).all()
    assert set(labels[pick]) == {0, 1, 2}
    assert P.select_windows(labels, 500).tolist() == list(range(100))


def test_a_body_sunk_5_cm_scores_5_cm_penetration_through_the_protocol():
    gt = P.ground_truth_method()
    on, sunk = standing_case(0.0), standing_case(0.05)
    a = P.score_motion(gt.run(on, 0), on)
    b = P.score_motion(gt.run(sunk, 0), sunk)
    assert a["penetration_cm"] == pytest.approx(0.0, abs=0.1)
    assert b["penetration_cm"] == pytest.approx(5.0, abs=0.2)
    assert a["goal_pos_cm"] == pytest.approx(0.0, abs=1e-3) and a["goals_reached"] == 1.0


def test_a_body_sliding_1_cm_per_frame_skates_1_cm():
    rest = standing_case().truth
    joints, _ = forward_kinematics(torch.as_tensor(rest["root_pos"]), torch.as_tensor(rest["local_rot"]))
    toe_gap = float(soles(joints.numpy())[0, 2:, 2].mean())  # put the toe soles on the ground
    case = standing_case(sink=toe_gap, slide=0.01)
    s = P.score_motion(P.ground_truth_method().run(case, 0), case)
    assert s["skate_cm"] == pytest.approx(1.0, abs=0.05)
    assert P.score_motion(P.ground_truth_method().run(standing_case(), 0), standing_case())["skate_cm"] == 0.0


def test_evaluate_summarises_repeats_with_intervals_and_formats_a_table():
    cases = [standing_case(0.0), standing_case(0.02)]

    def noisy(case, seed):  # a "method" whose sinking depends on the seed
        m = dict(P.ground_truth_method().run(case, 0))
        m["root_pos"] = m["root_pos"] - [0, 0, 0.01 * (seed // 1000)]
        return m

    res = P.evaluate([P.ground_truth_method(), P.Method("noisy", noisy)], cases, repeats=3)
    gt, nz = res
    assert len(gt.repeats) == 1 and len(nz.repeats) == 3
    assert gt.summary["penetration_cm"][0] == pytest.approx(1.0, abs=0.2)  # mean of 0 and 2 cm
    mean, ci = nz.summary["penetration_cm"]
    assert mean == pytest.approx(2.0, abs=0.3) and ci > 0  # repeats sink 0, 1, 2 cm more
    table = P.format_table(res, title="t")
    assert "| noisy" in table and "±" in table and "Penetr. cm" in table


def test_window_cases_take_seed_goal_and_text_from_the_window(tmp_path):
    root = make_synthetic_dataset(tmp_path / "d", n_train=8, n_test=8, shard_size=8)
    test = MotionWindows(root, "test")
    case = P.window_cases(test, [3])[0]
    np.testing.assert_allclose(case.seed_motion["root_pos"], test.root_pos[3, :10], atol=1e-6)
    assert case.goals[0].position[:2] == pytest.approx(tuple(test.root_pos[3, -1, :2]), abs=1e-5)
    assert case.goals[0].text == test.texts[test.text_ids[3, -1]]
    s = P.score_motion(P.ground_truth_method().run(case, 0), case)
    assert s["goal_pos_cm"] == pytest.approx(0.0, abs=1e-3) and s["goal_rot_rad"] == pytest.approx(0.0, abs=1e-4)


def test_a_window_ending_past_its_patch_gets_its_own_sole_as_ground(tmp_path):
    root = make_synthetic_dataset(tmp_path / "d", n_train=8, n_test=8, shard_size=8)
    test = MotionWindows(root, "test")
    test.root_pos[3, -1, 0] += 50.0  # far past the patch: no surface below the goal
    case = P.window_cases(test, [3])[0]
    joints, _ = forward_kinematics(torch.as_tensor(case.truth["root_pos"][-1:]),
                                   torch.as_tensor(case.truth["local_rot"][-1:]))
    assert case.goals[0].position[2] == pytest.approx(float(soles(joints.numpy())[0, :, 2].min()), abs=1e-5)


def test_parallel_workers_give_the_same_numbers():
    cases = [standing_case(0.0), standing_case(0.03), standing_case(slide=0.01)]
    one = P.evaluate([P.ground_truth_method()], cases, workers=1)[0]
    two = P.evaluate([P.ground_truth_method()], cases, workers=2)[0]
    assert one.summary == two.summary


def test_text_accuracy_is_the_share_of_motions_recognised_as_their_class():
    class Stub:  # "recognises" a motion by how deep it is sunk: 0 cm -> class 0, else class 1
        def embed(self, joints):
            sunk = joints[:, -1, 0, 2] < default_proxy().joints_rest[0, 2] - 0.01
            return np.stack([sunk.astype(float), np.zeros(len(joints))], 1), sunk.astype(int)

    cases = [standing_case(0.0), standing_case(0.03), standing_case(0.0)]  # labels are all 0
    res = P.evaluate([P.ground_truth_method()], cases, recogniser=Stub(), reference_features=np.zeros((4, 2)))[0]
    assert res.summary["text_accuracy"][0] == pytest.approx(2 / 3)
