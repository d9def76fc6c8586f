"""The action recogniser whose features FID, diversity, multimodality and text-control accuracy
are measured on: a small ST-GCN (Yan et al. 2018) over the SMPL22 skeleton.

Input: 40-frame windows of joint positions in the window's own frame (pelvis of the first frame
at the origin, facing +X, heights relative to that pelvis) and their per-frame velocities, so
the class is read off the body's motion, not where the window sits in the world. Three blocks
of (graph convolution over the skeleton's normalised adjacency, temporal convolution), pooled
over joints and time into a 64-d feature; a linear layer maps it to the dataset's classes.

Trained by ``scenic-usd train-recogniser`` on the train split's windows with the majority label
of their 30 future frames; classes are weighted by inverse frequency so the rare ones (hop,
zombie) are not ignored. Saved like the motion model: ``recogniser.safetensors`` + JSON,
loaded without pickle.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.rotations import rotation_6d_to_matrix
from scenic_usd.body.skeleton import SMPL22
from scenic_usd.errors import InputError
from scenic_usd.io.atomic import atomic_path, write_text_atomic

WINDOW = 40
FUTURE_FROM = 10  # the label of a window is the majority over frames 10..39 (the generated part)
WEIGHTS_FILE = "recogniser.safetensors"
CONFIG_FILE = "recogniser.json"


# --------------------------------------------------------------------------- input features


def canonical_joints(joints: np.ndarray | torch.Tensor) -> torch.Tensor:
    """(B, T, 22, 3) world joints -> (B, T, 22, 6): positions in the first frame's pelvis frame
    (facing +X) and their velocities (m/frame, zero at frame 0)."""
    j = torch.as_tensor(np.asarray(joints), dtype=torch.float32)
    root0 = j[:, :1, :1, :]  # (B, 1, 1, 3)
    across = j[:, 0, 1] - j[:, 0, 2]  # left hip - right hip: +Y of a body facing +X
    heading = torch.atan2(-across[:, 0], across[:, 1])
    c, s = torch.cos(-heading), torch.sin(-heading)
    rel = j - root0
    x = c[:, None, None] * rel[..., 0] - s[:, None, None] * rel[..., 1]
    y = s[:, None, None] * rel[..., 0] + c[:, None, None] * rel[..., 1]
    pos = torch.stack([x, y, rel[..., 2]], -1)
    vel = torch.cat([torch.zeros_like(pos[:, :1]), pos[:, 1:] - pos[:, :-1]], 1)
    return torch.cat([pos, vel * 10.0], -1)  # velocities scaled to the positions' range


def window_joints(root_pos: np.ndarray, rot6d: np.ndarray) -> np.ndarray:
    """Dataset windows (B, T, 3), (B, T, 22, 6) -> world joints (B, T, 22, 3)."""
    mats = rotation_6d_to_matrix(torch.as_tensor(rot6d, dtype=torch.float32))
    joints, _ = forward_kinematics(torch.as_tensor(root_pos, dtype=torch.float32), mats)
    return joints.numpy()


def fixed_length(joints: np.ndarray, n: int = WINDOW) -> np.ndarray:
    """The last ``n`` frames of a (T, 22, 3) motion; shorter motions repeat their first frame."""
    if len(joints) >= n:
        return joints[-n:]
    return np.concatenate([np.repeat(joints[:1], n - len(joints), 0), joints])


def window_labels(label_ids: np.ndarray, n_classes: int) -> np.ndarray:
    """(B, T) per-frame class ids -> (B,) majority class of the future frames."""
    fut = np.asarray(label_ids)[:, FUTURE_FROM:]
    return np.array([np.bincount(r, minlength=n_classes).argmax() for r in fut], np.int64)


# --------------------------------------------------------------------------- network


def skeleton_adjacency() -> torch.Tensor:
    """Symmetrically normalised adjacency with self-loops, D^-1/2 (A + I) D^-1/2, (22, 22)."""
    n = SMPL22.num_joints
    a = torch.eye(n)
    for j, p in enumerate(SMPL22.parents):
        if p >= 0:
            a[j, p] = a[p, j] = 1.0
    d = a.sum(1).rsqrt()
    return d[:, None] * a * d[None, :]


class _Block(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.spatial = nn.Conv2d(cin, cout, 1)
        self.temporal = nn.Sequential(nn.BatchNorm2d(cout), nn.ReLU(),
                                      nn.Conv2d(cout, cout, (9, 1), (stride, 1), (4, 0)), nn.BatchNorm2d(cout))
        self.skip = nn.Conv2d(cin, cout, 1, (stride, 1)) if (cin != cout or stride != 1) else nn.Identity()

    def forward(self, x, adj):  # x (B, C, T, J)
        y = torch.einsum("bctj,jk->bctk", self.spatial(x), adj)
        return torch.relu(self.temporal(y) + self.skip(x))


@dataclass
class RecogniserConfig:
    classes: tuple[str, ...]
    channels: tuple[int, ...] = (32, 64, 64)
    in_dim: int = 6

    @property
    def feature_dim(self) -> int:
        return self.channels[-1]


class ActionRecogniser(nn.Module):
    def __init__(self, cfg: RecogniserConfig):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("adj", skeleton_adjacency())
        self.norm = nn.BatchNorm1d(cfg.in_dim * SMPL22.num_joints)
        chans = (cfg.in_dim,) + tuple(cfg.channels)
        self.blocks = nn.ModuleList(_Block(a, b, 1 if i == 0 else 2) for i, (a, b) in enumerate(zip(chans, chans[1:])))
        self.head = nn.Linear(cfg.feature_dim, len(cfg.classes))

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, 22, 6) -> (B, 64) pooled features."""
        b, t, j, c = x.shape
        x = self.norm(x.permute(0, 2, 3, 1).reshape(b, j * c, t)).reshape(b, j, c, t).permute(0, 2, 3, 1)
        for blk in self.blocks:
            x = blk(x, self.adj)
        return x.mean(dim=(2, 3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))

    @torch.no_grad()
    def embed(self, joints: np.ndarray, batch: int = 256) -> tuple[np.ndarray, np.ndarray]:
        """(B, 40, 22, 3) world joints -> (features (B, 64), predicted class ids (B,))."""
        self.eval()
        feats, preds = [], []
        for s in range(0, len(joints), batch):
            f = self.features(canonical_joints(joints[s:s + batch]))
            feats.append(f.numpy())
            preds.append(self.head(f).argmax(-1).numpy())
        return np.concatenate(feats).astype(np.float64), np.concatenate(preds)


# --------------------------------------------------------------------------- training


@dataclass
class RecogniserTrainConfig:
    steps: int = 1500
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-3
    seed: int = 0


def train_recogniser(train: dict, test: dict, classes: list[str], cfg: RecogniserTrainConfig | None = None,
                     progress: bool = False) -> tuple[ActionRecogniser, dict]:
    """Fit on ``train`` = {"joints": (N, 40, 22, 3), "labels": (N,)}; report accuracy on ``test``.

    Returns the model (eval mode) and metrics: overall and per-class test accuracy, class counts.
    """
    cfg = cfg or RecogniserTrainConfig()
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model = ActionRecogniser(RecogniserConfig(tuple(classes)))
    x = canonical_joints(train["joints"])
    y = torch.as_tensor(train["labels"], dtype=torch.long)
    counts = np.bincount(train["labels"], minlength=len(classes)).astype(np.float64)
    w = np.where(counts > 0, counts.sum() / np.maximum(counts, 1) / max((counts > 0).sum(), 1), 0.0)
    loss_fn = nn.CrossEntropyLoss(weight=torch.tensor(w, dtype=torch.float32))
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=cfg.steps)
    steps = range(cfg.steps)
    if progress:
        from tqdm import tqdm

        steps = tqdm(steps, desc="recogniser", unit="step")
    model.train()
    for _ in steps:
        idx = torch.from_numpy(rng.integers(0, len(x), cfg.batch_size))
        xb = x[idx]
        # a random mirror about the X axis (left/right swap is not needed: features are symmetric
        # in class) and small speed jitter keep it from memorising clips
        flip = torch.from_numpy(rng.random(len(idx)) < 0.5)
        xb = torch.where(flip[:, None, None, None], xb * torch.tensor([1, -1, 1, 1, -1, 1.0]), xb)
        loss = loss_fn(model(xb), y[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if progress:
            steps.set_postfix(loss=f"{loss.item():.3f}")
    model.eval()
    metrics = {"train_windows": int(len(x)), "test_windows": int(len(test["labels"])),
               "train_accuracy": accuracy(model, train), **test_report(model, test, classes)}
    return model, metrics


def accuracy(model: ActionRecogniser, data: dict) -> float:
    _, pred = model.embed(data["joints"])
    return float(np.mean(pred == data["labels"]))


def test_report(model: ActionRecogniser, data: dict, classes: list[str]) -> dict:
    _, pred = model.embed(data["joints"])
    labels = np.asarray(data["labels"])
    per_class = {classes[c]: {"windows": int((labels == c).sum()), "accuracy": float(np.mean(pred[labels == c] == c))}
                 for c in np.unique(labels)}
    return {"test_accuracy": float(np.mean(pred == labels)), "test_per_class": per_class}


# --------------------------------------------------------------------------- files


def save_recogniser(model: ActionRecogniser, folder: str | os.PathLike, metrics: dict | None = None) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    with atomic_path(folder / WEIGHTS_FILE) as tmp:
        save_file(tensors, str(tmp))
    meta = {"format": "scenic-usd-recogniser", "version": 1, "config": asdict(model.cfg), "metrics": metrics or {}}
    write_text_atomic(folder / CONFIG_FILE, json.dumps(meta, indent=2) + "\n")
    return folder


def load_recogniser(folder: str | os.PathLike) -> tuple[ActionRecogniser, dict]:
    """Load a saved recogniser (safetensors + JSON only: nothing in the files can run code)."""
    folder = Path(folder)
    wf, cf = folder / WEIGHTS_FILE, folder / CONFIG_FILE
    if not wf.is_file() or not cf.is_file():
        raise InputError(folder, f"no recogniser here (expected {WEIGHTS_FILE} and {CONFIG_FILE})")
    try:
        meta = json.loads(cf.read_text())
        c = meta["config"]
        cfg = RecogniserConfig(tuple(c["classes"]), tuple(c["channels"]), int(c["in_dim"]))
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise InputError(cf, f"not a recogniser config ({e})") from None
    model = ActionRecogniser(cfg)
    try:
        model.load_state_dict(load_file(str(wf)))
    except (RuntimeError, OSError) as e:
        raise InputError(wf, f"weights do not fit the config ({str(e).splitlines()[0]})") from None
    return model.eval(), meta.get("metrics", {})


def dataset_split(data, n_classes: int) -> dict:
    """A ``MotionWindows`` split -> {"joints", "labels"} for training or testing the recogniser."""
    return {"joints": window_joints(data.root_pos, data.rot6d), "labels": window_labels(data.label_ids, n_classes)}


__all__ = ["ActionRecogniser", "RecogniserConfig", "RecogniserTrainConfig", "canonical_joints", "dataset_split",
           "fixed_length", "load_recogniser", "save_recogniser", "train_recogniser", "window_joints",
           "window_labels"]
