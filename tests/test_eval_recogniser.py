"""The ST-GCN action recogniser: invariances, learning a separable task, safe save and load."""

import numpy as np
import pytest
import torch

from scenic_usd.errors import InputError
from scenic_usd.eval.recogniser import (ActionRecogniser, RecogniserConfig, RecogniserTrainConfig, canonical_joints,
                                        dataset_split, fixed_length, load_recogniser, save_recogniser,
                                        skeleton_adjacency, train_recogniser, window_labels)
from scenic_usd.train.dataset import MotionWindows
from scenic_usd.train.synthetic import make_synthetic_dataset

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = make_synthetic_dataset(tmp_path_factory.mktemp("rec"), n_train=96, n_test=32, shard_size=64)
    train, test = MotionWindows(root, "train"), MotionWindows(root, "test")
    return train, dataset_split(train, len(train.classes)), dataset_split(test, len(test.classes))


def test_input_is_invariant_to_where_the_window_is_in_the_world(data):
    _, tr, _ = data
    j = tr["joints"][:4]
    a = 0.7
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    moved = j @ rz.T + [3.0, -2.0, 1.5]
    assert torch.allclose(canonical_joints(j), canonical_joints(moved), atol=1e-4)


def test_the_first_frame_faces_plus_x_with_the_left_hip_on_plus_y():
    from scenic_usd.body.proxy import default_proxy

    rest = default_proxy().joints_rest
    a = 2.0  # the body turned 2 rad and moved
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    x = canonical_joints(np.tile(rest @ rz.T + [1.0, 2.0, 0.0], (1, 3, 1, 1)))[0, 0].numpy()
    assert x[1, 1] > 0.05 and x[2, 1] < -0.05  # left hip +Y, right hip -Y
    assert x[10, 0] > 0.03 and x[11, 0] > 0.03  # toes point forward (+X)


def test_adjacency_is_symmetric_normalised_with_self_loops():
    a = skeleton_adjacency()
    assert torch.allclose(a, a.T)
    assert (a.diagonal() > 0).all()
    assert torch.linalg.eigvalsh(a).max() == pytest.approx(1.0, abs=1e-5)  # D^-1/2 (A+I) D^-1/2


def test_window_labels_take_the_majority_of_the_future_frames():
    lab = np.zeros((1, 40), np.int64)
    lab[0, :10] = 2  # seed frames do not count
    lab[0, 10:30] = 1
    assert window_labels(lab, 3).tolist() == [1]
    assert fixed_length(np.zeros((25, 22, 3))).shape == (40, 22, 3)


def test_trains_to_separate_the_synthetic_classes_and_round_trips(data, tmp_path):
    train, tr, te = data
    model, metrics = train_recogniser(tr, te, train.classes, RecogniserTrainConfig(steps=120, batch_size=32))
    assert metrics["train_accuracy"] > 0.8
    assert metrics["test_accuracy"] > 0.6
    save_recogniser(model, tmp_path / "rec", metrics)
    again, meta = load_recogniser(tmp_path / "rec")
    f1, p1 = model.embed(te["joints"])
    f2, p2 = again.embed(te["joints"])
    np.testing.assert_allclose(f1, f2, atol=1e-5)
    assert meta["test_accuracy"] == metrics["test_accuracy"]
    assert f1.shape == (len(te["joints"]), model.cfg.feature_dim)


def test_load_refuses_missing_and_mismatched_files(tmp_path):
    with pytest.raises(InputError, match="no recogniser"):
        load_recogniser(tmp_path)
    save_recogniser(ActionRecogniser(RecogniserConfig(("a", "b"))), tmp_path / "r")
    cfg = (tmp_path / "r" / "recogniser.json")
    cfg.write_text(cfg.read_text().replace('"b"', '"b", "c"'))
    with pytest.raises(InputError, match="do not fit"):
        load_recogniser(tmp_path / "r")
