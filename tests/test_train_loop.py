import json
import pickle
import shutil

import numpy as np
import pytest
import torch

from scenic_usd.model.denoiser import Denoiser
from scenic_usd.train import load_model, train
from scenic_usd.train.checkpoint import latest_checkpoint, load_checkpoint
from scenic_usd.train.dataset import MotionWindows
from scenic_usd.train.loop import TrainConfig, evaluate, split_overrides
from scenic_usd.train.synthetic import make_synthetic_dataset
from test_model_text import FakeEncoder

torch.set_num_threads(1)

SMALL = {"width": 64, "layers": 2, "heads": 4, "batch_size": 8, "warmup_steps": 5, "lr": 2e-3,
         "checkpoint_every": 10, "log_every": 5, "eval_windows": 16, "num_threads": 1}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_synthetic_dataset(tmp_path_factory.mktemp("data"), n_train=48, n_test=16, shard_size=24)


@pytest.fixture
def no_pickle(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("pickle-based loading used")

    monkeypatch.setattr(torch, "load", refuse)
    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)


def test_train_decreases_loss_checkpoints_loads_and_resumes(data, tmp_path, no_pickle):
    run = tmp_path / "run"
    enc = FakeEncoder()
    m = train(data, run, {**SMALL, "steps": 30}, text_encoder=enc, progress=False)
    assert m["steps"] == 30 and m["steps_this_run"] == 30 and np.isfinite(m["train_loss"])
    assert len(enc.seen) == 1, "dataset texts are embedded once"
    files = {p.suffix for p in run.rglob("*") if p.is_file()}
    assert files <= {".safetensors", ".json", ".jsonl", ".npz"}
    ck = latest_checkpoint(run)
    assert ck.name == "step_00000030" and len(list((run / "checkpoints").glob("step_*"))) == 3
    assert (run / "model" / "model.safetensors").stat().st_size < 30e6

    # the loss went down: the trained EMA model vs a fresh one on the training windows
    model, bundle = load_model(run)
    assert bundle.info["step"] == 30 and bundle.classes == ("stand", "walk", "run", "turn")
    windows = MotionWindows(data, "train")
    table = torch.from_numpy(bundle.conditioner().embed(windows.texts))
    tcfg = TrainConfig(**split_overrides(SMALL)[0])
    sched = bundle.make_schedule()
    after = evaluate(model, windows, bundle.config, tcfg, bundle.normalizer, sched, table, "cpu", 48)
    torch.manual_seed(0)
    before = evaluate(Denoiser(bundle.config), windows, bundle.config, tcfg, bundle.normalizer, sched, table, "cpu", 48)
    assert after["loss"] < 0.8 * before["loss"], (before, after)
    # a checkpoint folder loads like a model folder
    m2, b2 = load_model(ck)
    assert all(torch.equal(a, b) for a, b in zip(m2.state_dict().values(), model.state_dict().values()))

    # resume: continues from step 30 with the text cache and no re-embedding
    again = train(data, run, {**SMALL, "steps": 35}, text_encoder=enc, progress=False)
    assert again["steps"] == 35 and again["steps_this_run"] == 5
    assert len(enc.seen) == 1
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log][-2:] == [30, 35]


def test_resume_replays_the_same_training(data, tmp_path):
    over = {**SMALL, "steps": 20}
    a = tmp_path / "a"
    train(data, a, over, text_encoder=FakeEncoder(), progress=False)
    b = tmp_path / "b"
    (b / "checkpoints").mkdir(parents=True)
    shutil.copytree(a / "checkpoints" / "step_00000010", b / "checkpoints" / "step_00000010")
    shutil.copy(a / "text_cache.npz", b / "text_cache.npz")
    m = train(data, b, over, progress=False, text_encoder=lambda t: pytest.fail("encoder called"))
    assert m["steps_this_run"] == 10
    ra, rb = load_checkpoint(latest_checkpoint(a)), load_checkpoint(latest_checkpoint(b))
    for k in ra["raw"]:
        assert torch.allclose(ra["raw"][k], rb["raw"][k], atol=1e-6), k
    assert ra["state"]["step"] == rb["state"]["step"] == 20


def test_ablation_runs_and_bad_options(data, tmp_path):
    m = train(data, tmp_path / "abl", {**SMALL, "steps": 3, "canonicalization": False, "scene_embedding": False,
                                                "skip_connection": False},
              text_encoder=FakeEncoder(), progress=False)
    model, bundle = load_model(tmp_path / "abl" / "model" / "model.safetensors")
    assert bundle.config.canonicalization is False and bundle.config.scene_embedding is False
    assert bundle.config.skip_connection is False
    assert model.goal_in is not None and model.scene_in is None and m["steps"] == 3
    with pytest.raises(ValueError):
        train(data, tmp_path / "bad", {"no_such_option": 1}, text_encoder=FakeEncoder(), progress=False)
    with pytest.raises(ValueError):
        load_model(tmp_path / "nothing-here")


def test_interaction_model_trains_on_the_windows_with_an_object(data, tmp_path):
    """``--model interaction``: only windows with a seat or lie box train; the model has the object
    token and no height tokens, and ships its basis points."""
    from scenic_usd.data.objects import Box, pack_boxes
    from scenic_usd.errors import InputError
    from scenic_usd.model.objects import OBJECT_DIM, basis_points
    from scenic_usd.train.dataset import InteractionWindows

    root = tmp_path / "sit"
    shutil.copytree(data, root)
    for path in sorted(root.glob("*/shard_*.npz")):
        with np.load(path) as z:
            arrays = dict(z)
        w = len(arrays["root_pos"])
        boxes = np.zeros((w, 16, 8), np.float32)
        for i in range(0, w, 2):  # every other window sits on a chair at its end
            x, y = arrays["root_pos"][i, -1, :2]
            boxes[i] = pack_boxes([Box((float(x), float(y), 0.22), (0.22, 0.22, 0.22), 0.3 * i, "seat")])
        arrays["boxes"] = boxes
        np.savez(path, **arrays)
    windows = InteractionWindows.of(MotionWindows(root, "train"))
    assert len(windows) == 24 and windows.object_bps.shape[1:] == (512,)
    np.testing.assert_allclose(windows.object_frame[:3, 3], [0.0, 0.6, 1.2], atol=1e-6)  # the seat's facing
    m = train(root, tmp_path / "run", {**SMALL, "steps": 3, "object_dim": OBJECT_DIM, "scene_embedding": False},
              text_encoder=FakeEncoder(), progress=False)
    assert m["steps"] == 3 and np.isfinite(m["test"]["loss"])
    model, bundle = load_model(tmp_path / "run")
    assert model.object_in is not None and model.scene_in is None and bundle.stand_seed is None
    np.testing.assert_array_equal(bundle.object_basis, basis_points())
    with pytest.raises(InputError, match="no windows with an interaction object"):
        train(data, tmp_path / "none", {**SMALL, "steps": 1, "object_dim": OBJECT_DIM, "scene_embedding": False},
              text_encoder=FakeEncoder(), progress=False)
