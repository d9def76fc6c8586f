"""Two-process DistributedDataParallel training on CPU (gloo), launched with torchrun, and its
equivalence to one process with the same global batch."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from scenic_usd.model.text import TextEmbeddingCache
from scenic_usd.train import train
from scenic_usd.train.checkpoint import load_checkpoint
from scenic_usd.train.dataset import MotionWindows
from scenic_usd.train.synthetic import make_synthetic_dataset
from test_model_text import FakeEncoder


# dropout 0: the transformer's dropout masks are the one draw made per process (see loop.py)
SETTINGS = {"width": 32, "layers": 1, "checkpoint_every": 2, "warmup_steps": 1, "num_threads": 1, "log_every": 1,
            "dropout": 0}


def log_of(run):
    return [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_torchrun_two_processes_gloo(tmp_path):
    """Two processes of batch 4 train like one of batch 8: same logged losses and weights."""
    data = make_synthetic_dataset(tmp_path / "data", n_train=32, n_test=8, shard_size=16)
    run = tmp_path / "run"
    run.mkdir()
    # pre-fill the run's text cache so no process loads the sentence encoder
    texts = MotionWindows(data, "train").texts + MotionWindows(data, "test").texts
    TextEmbeddingCache(FakeEncoder(), run / "text_cache.npz").get(texts)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m", "scenic_usd.cli.main",
           "train", "--data", str(data), "--out", str(run), "--steps", "6", "--batch-size", "4", "--no-progress"]
    cmd += [arg for k, v in SETTINGS.items() for arg in ("--set", f"{k}={v}")]
    # own session: the launcher signals its process group when workers exit, never pytest
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240, start_new_session=True)
    assert out.returncode == 0, out.stderr[-3000:]
    metrics = json.loads(out.stdout[out.stdout.index("{"):out.stdout.rindex("}") + 1])
    assert metrics["world_size"] == 2 and metrics["steps"] == 6
    assert (run / "model" / "model.safetensors").is_file()
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [f"step_0000000{s}" for s in (2, 4, 6)]
    state = json.loads((run / "checkpoints" / "step_00000006" / "train_state.json").read_text())
    assert state["step"] == 6

    # the same 6 steps in one process with batch 8 (the windows cross an epoch boundary at step 4)
    torch.set_num_threads(1)
    one = tmp_path / "one"
    train(data, one, {**SETTINGS, "steps": 6, "batch_size": 8}, text_encoder=FakeEncoder(), progress=False)
    two_log, one_log = log_of(run), log_of(one)
    assert [r["step"] for r in two_log] == [r["step"] for r in one_log] == [1, 2, 3, 4, 5, 6]
    for key in ("loss", "x0", "fk"):
        np.testing.assert_allclose([r[key] for r in two_log], [r[key] for r in one_log], rtol=1e-3, err_msg=key)
    a, b = (load_checkpoint(r / "checkpoints" / "step_00000006") for r in (run, one))
    width, lr = SETTINGS["width"], a["state"]["train"]["lr"]
    for part in ("raw", "ema"):
        for name, value in a[part].items():
            other = b[part][name]
            if name.endswith("self_attn.in_proj_bias"):
                # The key bias has no true gradient (softmax ignores a shift), so Adam turns the
                # float rounding of its ~1e-10 gradient into steps of up to lr: compare it loosely.
                keys = slice(width, 2 * width)
                torch.testing.assert_close(value[keys], other[keys], rtol=0, atol=6 * lr)
                value, other = value.clone(), other.clone()
                value[keys] = other[keys] = 0
            torch.testing.assert_close(value, other, rtol=1e-4, atol=1e-6, msg=f"{part} {name}")
