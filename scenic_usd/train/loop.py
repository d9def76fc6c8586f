"""Training the SCENIC denoiser (section 3.3).

Objective (per window, future frames 10..39 only; the seed frames are given and overwritten):

    loss = || x0_hat - x0 ||^2  (mean over the 139 normalised features)
         + fk_weight (4) * mean_j || FK(x0_hat)_j - FK(x0)_j ||^2  (joint positions, metres^2)
         + vel_weight * mean_j || dFK(x0_hat)_j - dFK(x0)_j ||^2  (joint velocities, metres^2 per frame^2)

where FK runs ``scenic_usd.body.kinematics.forward_kinematics`` on the denormalised root
translation and Gram-Schmidt-orthonormalised 6D rotations, in the canonical frame, and d is
the difference between consecutive frames (from the last seed frame on: MDM's velocity loss).
The velocity term (``vel_weight``, 0 by default, which is how the v2 navigation model was
trained) is there because the per-frame terms barely see jitter at low noise: an x0 predicted
from x_t near t = 0 keeps x_t's leftover noise (sqrt(1 - alphabar_0) = 0.025 in normalised
units, centimetres of root position) at almost no cost in those terms, and the model v2's raw
samples move their joints at 3-5 m/s on test windows whose ground truth moves 0.01-1.3 m/s
(the final-step smoothing hides most of it). Per step:
a random diffusion step t ~ U{0..99}, x_t = q_sample(x0, t); text per frame (ramped at text
changes, dropped to the learned null vector for 10% of windows, for classifier-free
guidance); scene tokens along the ground-truth root path perturbed by smooth noise of size
``scene_noise_* x sqrt(1 - alphabar_t)`` (see ``scenic_usd.model.scene``).

Optimiser AdamW (lr 3e-4, weight decay 0.01, grad-norm clip 1), linear warm-up then cosine
decay to 5%; EMA of the weights (decay 0.999 with the usual (1 + s) / (10 + s) warm-up), which
is what checkpoints ship and sampling uses. Fixed seed; data order from
``DistributedSampler(seed, epoch)`` and the step's draws (t, noise, text dropout, path noise)
from a generator seeded by (seed, step), so resuming replays the same batches.

Distributed: launched with ``torchrun`` (env RANK / WORLD_SIZE / LOCAL_RANK), every process
trains on its ``DistributedSampler`` share with ``batch_size`` windows per process under
``DistributedDataParallel`` (gloo on CPU, NCCL on CUDA), so the global batch is
``batch_size x world size``; rank 0 alone writes logs (the loss averaged over all ranks),
checkpoints and the exported model. P processes with batch B train like one with batch P x B:
the sampler gives rank r the windows at positions r, r + P, ... of the one-process batch, and
the step's draws are made for the whole global batch and sliced the same way
(``GlobalBatchRandom``). Only the transformer's dropout masks are drawn per process (from
the torch RNG seeded by seed and rank), so runs match to float rounding with ``dropout=0``
and in distribution otherwise (``tests/test_train_distributed.py``).

Run folder::

    <out>/run.json             the configs of this run
    <out>/text_cache.npz       raw 384-d embeddings of every dataset text (computed once)
    <out>/log.jsonl            one line per ``log_every`` steps
    <out>/checkpoints/step_*   see ``scenic_usd.train.checkpoint`` (newest ``keep_checkpoints``)
    <out>/model/               the final EMA model: model.safetensors + config.json
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data.distributed import DistributedSampler

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.rotations import rotation_6d_to_matrix
from scenic_usd.diffusion.schedule import NoiseSchedule
from scenic_usd.errors import InputError
from scenic_usd.model.bundle import ModelBundle, save_model
from scenic_usd.model.denoiser import Denoiser, DenoiserConfig, count_parameters
from scenic_usd.model.features import (
    Frame,
    Normalizer,
    goal_vector,
    heading_from_6d,
    pack_features,
    to_canonical,
    unpack_features,
    window_frame,
)
from scenic_usd.model.objects import basis_points, object_features
from scenic_usd.model.scene import HeightPatch, perturb_path, scene_features
from scenic_usd.model.text import TextEmbeddingCache, TextPCA, blend_text_sequence
from scenic_usd.train.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from scenic_usd.train.dataset import InteractionWindows, MotionWindows


@dataclass
class TrainConfig:
    steps: int = 20000
    batch_size: int = 64  # windows per process and step
    lr: float = 3e-4
    weight_decay: float = 0.01
    warmup_steps: int = 500
    min_lr_ratio: float = 0.05
    ema_decay: float = 0.999
    grad_clip: float = 1.0
    fk_weight: float = 4.0
    vel_weight: float = 0.0  # joint-velocity loss (see the module docstring); 0: off, as the v2 models trained
    text_dropout: float = 0.1
    cfg_scale: float = 1.0  # the exported model's default text guidance (chosen by measurement; set on export)
    blend_frames: int = 10
    scene_noise_m: float = 0.1  # root path noise at the noisiest step (metres)
    scene_noise_rad: float = 0.15  # heading noise at the noisiest step
    checkpoint_every: int = 1000
    keep_checkpoints: int = 3
    log_every: int = 50
    eval_windows: int = 256
    seed: int = 10
    device: str = "cpu"
    num_threads: int = 0  # 0: torch's default
    max_windows: int = 0  # 0: all windows of the split


def split_overrides(overrides: dict | None) -> tuple[dict, dict]:
    """Flat ``{name: value}`` -> (TrainConfig fields, DenoiserConfig fields); unknown names raise."""
    tnames = {f.name for f in fields(TrainConfig)}
    mnames = {f.name for f in fields(DenoiserConfig)}
    t, m = {}, {}
    for k, v in (overrides or {}).items():
        key = k.split(".", 1)[1] if k.startswith(("model.", "train.")) else k
        if k.startswith("model.") or (key in mnames and key not in tnames):
            if key not in mnames:
                raise InputError("config", f"unknown model option {k!r}")
            m[key] = v
        elif key in tnames:
            t[key] = v
        else:
            raise InputError("config", f"unknown option {k!r}; known: {sorted(tnames | mnames)}")
    return t, m


# --------------------------------------------------------------------------- batches


def canonical_batch(batch: dict, mcfg: DenoiserConfig) -> dict:
    """Raw dataset tensors -> canonical features (B, N, 139), frames, goal vector, height patch."""
    pos, rot, con = batch["root_pos"], batch["rot6d"], batch["contacts"]
    patch = HeightPatch(batch["patch"], batch["patch_cell"])
    n = pos.shape[1]
    if mcfg.is_interaction:  # the object's frame (InteractionWindows), as the rollout's interaction segments
        of = batch["object_frame"]
        frame = Frame(of[:, :3], of[:, 3])
        pos_c, rot_c = to_canonical(pos, rot, frame)
        k = mcfg.n_seed
        joints, _ = forward_kinematics(pos_c[:, k - 1], rotation_6d_to_matrix(rot_c[:, k - 1]))
        shape = {"bps": batch["object_bps"], "voxels": batch["object_voxels"], "occupied": batch["object_occupied"]}
        return {"x0": pack_features(rot_c, pos_c, con), "frame": frame, "goal": None, "patch": patch,
                "obj": object_features(shape, joints)}
    ground = patch.sample(pos[:, [0, n - 1], :2])  # (B, 2)
    goal = window_frame(pos, rot, ground[:, 1], n - 1)
    frame = goal if mcfg.canonicalization else window_frame(pos, rot, ground[:, 0], 0)
    pos_c, rot_c = to_canonical(pos, rot, frame)
    return {
        "x0": pack_features(rot_c, pos_c, con),
        "frame": frame,
        "goal": None if mcfg.canonicalization else goal_vector(goal, frame),
        "patch": patch,
        "obj": None,
    }


class GlobalBatchRandom:
    """Random draws for one process's rows of a global batch, made the same in any world size.

    Every process draws the numbers of the whole global batch (``world`` x its own rows) from
    the same generator and keeps rows ``rank, rank + world, ...``: the rows that
    ``DistributedSampler`` gives it (rank r holds positions r, r + world, ... of the global
    batch's windows). So each window gets the same diffusion step, noise, text dropout and path
    noise whether it is trained in one process with batch B x world or in ``world`` processes
    with batch B. Draws are on the CPU, then moved.
    """

    def __init__(self, generator: torch.Generator | None = None, rank: int = 0, world: int = 1):
        self.generator, self.rank, self.world = generator, rank, world

    def _mine(self, x: torch.Tensor, device) -> torch.Tensor:
        return (x[self.rank::self.world] if self.world > 1 else x).to(device)

    def randn(self, b: int, *shape: int, device="cpu") -> torch.Tensor:
        return self._mine(torch.randn(b * self.world, *shape, generator=self.generator), device)

    def rand(self, b: int, device="cpu") -> torch.Tensor:
        return self._mine(torch.rand(b * self.world, generator=self.generator), device)

    def randint(self, high: int, b: int, device="cpu") -> torch.Tensor:
        return self._mine(torch.randint(0, high, (b * self.world,), generator=self.generator), device)


def step_generator(seed: int, step: int) -> torch.Generator:
    """The generator of one training step's draws: a function of (seed, step) alone, so a resumed
    run and every rank of a distributed one draw the same numbers for the step."""
    state = int(np.random.SeedSequence([seed, step]).generate_state(1, np.uint64)[0] >> 1)
    return torch.Generator().manual_seed(state)


def window_loss(model, batch: dict, mcfg: DenoiserConfig, tcfg: TrainConfig, normalizer: Normalizer,
                schedule: NoiseSchedule, text_table: torch.Tensor, generator=None, t=None, train=True,
                shard: tuple[int, int] = (0, 1)) -> dict:
    """The training objective on one batch (see the module docstring). Returns loss terms.

    ``shard`` (rank, world): this batch is rank's rows of a global batch of world x B windows;
    the random draws are the global batch's (see :class:`GlobalBatchRandom`).
    """
    k = mcfg.n_seed
    dev = batch["root_pos"].device
    rng = GlobalBatchRandom(generator, *shard)
    with torch.no_grad():
        cb = canonical_batch(batch, mcfg)
        x0_raw = cb["x0"]
        x0 = normalizer.normalize(x0_raw)
        b = x0.shape[0]
        if t is None:
            t = rng.randint(schedule.num_steps, b, dev)
        noise = rng.randn(b, *x0.shape[1:], device=dev)
        x_t = schedule.q_sample(x0, t, noise)
        ids = batch["text_ids"]
        text, _ = blend_text_sequence(text_table[ids], ids, tcfg.blend_frames)
        drop = (rng.rand(b, dev) < tcfg.text_dropout) if train else None
        scene = None
        if mcfg.scene_embedding:
            rot_c, pos_c, _ = unpack_features(x0_raw)
            heading = heading_from_6d(rot_c[..., 0, :])
            if train:
                lvl = schedule.noise_level(t.cpu()).to(dev)
                pos_c, heading = perturb_path(pos_c, heading, tcfg.scene_noise_m * lvl, tcfg.scene_noise_rad * lvl, k,
                                              noise=rng.randn(b, pos_c.shape[1] + 4, 4))
            scene = scene_features(pos_c, heading, cb["frame"], cb["patch"])
        rot_gt, pos_gt, _ = unpack_features(x0_raw)
        joints_gt, _ = forward_kinematics(pos_gt[:, k - 1:], rotation_6d_to_matrix(rot_gt[:, k - 1:]))
    pred = model(x_t, t, x0[:, :k], text, scene, cb["goal"], text_drop=drop, alpha_bar=schedule.alphas_cumprod[t],
                 obj=cb["obj"])
    l_x0 = (pred[:, k:] - x0[:, k:]).pow(2).mean()
    rot_p, pos_p, _ = unpack_features(normalizer.denormalize(pred[:, k - 1:]))  # the seed's last frame: given
    joints_p, _ = forward_kinematics(pos_p, rotation_6d_to_matrix(rot_p))
    l_fk = (joints_p[:, 1:] - joints_gt[:, 1:]).pow(2).sum(-1).mean()
    loss = l_x0 + tcfg.fk_weight * l_fk
    if tcfg.vel_weight > 0:
        vel = lambda j: j[:, 1:] - j[:, :-1]  # noqa: E731
        loss = loss + tcfg.vel_weight * (vel(joints_p) - vel(joints_gt)).pow(2).sum(-1).mean()
    return {"loss": loss, "x0": l_x0, "fk": l_fk}


def fit_normalizer(data: MotionWindows, mcfg: DenoiserConfig, chunk: int = 512) -> Normalizer:
    """Feature mean/std over the training windows."""

    def chunks():
        for a in range(0, len(data), chunk):
            yield canonical_batch(data.batch(np.arange(a, min(a + chunk, len(data)))), mcfg)["x0"]

    return Normalizer.fit(chunks())


def data_standing_seed(data: MotionWindows, n_seed: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The rollout's first seed: the medoid standing window of the training data
    (``scenic_usd.model.seed.standing_seed``), the ground read from each window's patch.

    The seed ships inside the model as 10 frames of raw motion, so it is taken only from
    windows whose dataset allows commercial use and redistribution (``data.sources.DATASETS``:
    CMU, Quaternius); on data v2 the medoid over all stand windows was a SAMP clip, whose licence
    forbids redistributing anything derived from it. None when no such window exists (the
    rollout then starts from the arms-down rest pose)."""
    from scenic_usd.data.sources import DATASETS
    from scenic_usd.model.seed import standing_seed

    clips = data.meta.get("clips", {})
    free = np.array([DATASETS.get(clips.get(s, {}).get("dataset"), {}).get("commercial_use") is True
                     for s in data.sources])
    allowed = free[data.source_ids] if len(free) else np.zeros(len(data), bool)
    if not allowed.any():
        return None

    def ground(idx: np.ndarray) -> np.ndarray:
        b = data.batch(idx)
        return HeightPatch(b["patch"], b["patch_cell"]).sample(b["root_pos"][:, n_seed - 1, None, :2])[:, 0].numpy()

    stand = data.classes.index("stand") if "stand" in data.classes else None
    return standing_seed(data.root_pos, data.rot6d, ground, data.label_ids, stand, n_seed, allowed=allowed)


def travel_stats(data: MotionWindows, n_seed: int) -> tuple[float, np.ndarray]:
    """Sub-goal spacing for the rollout: the median horizontal distance from the last seed frame
    to the window's end, over all windows and per text (by the last frame's text; texts never
    last get the overall median)."""
    d = np.linalg.norm(data.root_pos[:, -1, :2] - data.root_pos[:, n_seed - 1, :2], axis=-1)
    overall = float(np.median(d))
    last = data.text_ids[:, -1]
    per = np.full(len(data.texts), overall, np.float32)
    for i in np.unique(last):
        per[i] = np.median(d[last == i])
    return overall, per


# --------------------------------------------------------------------------- helpers


def _dist_env() -> tuple[int, int, int]:
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0))


def _lr_at(step: int, c: TrainConfig) -> float:
    if step < c.warmup_steps:
        return c.lr * (step + 1) / max(c.warmup_steps, 1)
    p = (step - c.warmup_steps) / max(c.steps - c.warmup_steps, 1)
    return c.lr * (c.min_lr_ratio + (1 - c.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(p, 1.0))))


def _rng_states(world: int, device) -> dict[str, torch.Tensor]:
    """Every rank's torch RNG state (gathered on all ranks; only rank 0 writes them)."""
    mine = torch.get_rng_state()
    if world == 1:
        states = [mine]
    else:
        states = [torch.empty_like(mine) for _ in range(world)]
        if dist.get_backend() == "nccl":
            g = [s.to(device) for s in states]
            dist.all_gather(g, mine.to(device))
            states = [s.cpu() for s in g]
        else:
            dist.all_gather(states, mine)
    out = {f"torch.{r}": s for r, s in enumerate(states)}
    if torch.cuda.is_available() and str(device).startswith("cuda"):
        out[f"cuda.{_dist_env()[0]}"] = torch.cuda.get_rng_state(device)
    return out


def _text_tables(train_data, test_data, pca, cache) -> tuple[torch.Tensor, torch.Tensor | None]:
    tr = torch.from_numpy(pca.transform(cache.get(train_data.texts)))
    te = torch.from_numpy(pca.transform(cache.get(test_data.texts))) if test_data is not None else None
    return tr, te


@torch.no_grad()
def evaluate(model, data: MotionWindows, mcfg, tcfg, normalizer, schedule, text_table, device, max_windows=256,
             batch_size=64) -> dict:
    """Mean loss terms over up to ``max_windows`` windows at steps 10, 50 and 90 (fixed noise)."""
    model.eval()
    g = torch.Generator().manual_seed(1234)
    n = min(len(data), max_windows)
    sums, count = {"loss": 0.0, "x0": 0.0, "fk": 0.0}, 0
    for a in range(0, n, batch_size):
        idx = np.arange(a, min(a + batch_size, n))
        batch = data.batch(idx, device)
        for step in (10, 50, 90):
            t = torch.full((len(idx),), min(step, schedule.num_steps - 1), device=device)
            out = window_loss(model, batch, mcfg, tcfg, normalizer, schedule, text_table, g, t=t, train=False)
            for k_ in sums:
                sums[k_] += float(out[k_]) * len(idx)
            count += len(idx)
    return {k_: v / max(count, 1) for k_, v in sums.items()}


# --------------------------------------------------------------------------- train


def train(
    data_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    config_overrides: dict | None = None,
    *,
    resume: bool = True,
    text_encoder=None,
    progress: bool = True,
) -> dict:
    """Train (or resume) a run; returns the final metrics (see the module docstring).

    config_overrides: flat ``{name: value}`` of ``TrainConfig`` and ``DenoiserConfig`` fields
    (``model.``/``train.`` prefixes optional). On resume the saved configs are used, with the
    overrides' training fields (e.g. more ``steps``) applied on top; model fields are ignored.
    text_encoder: callable ``list[str] -> (n, 384)`` replacing all-MiniLM-L6-v2 (tests).
    """
    rank, world, local_rank = _dist_env()
    own_group = world > 1 and not dist.is_initialized()
    if own_group:
        want_cuda = str((config_overrides or {}).get("device", "cpu")).startswith("cuda")
        dist.init_process_group(backend="nccl" if want_cuda else "gloo")
    try:
        return _train(data_dir, out_dir, config_overrides, resume, text_encoder, progress, rank, world, local_rank)
    finally:
        if own_group:
            dist.destroy_process_group()


@dataclass(eq=False)
class _Run:
    """One training process's state: configs, data, bundle, model, optimiser and progress."""

    out: Path
    tcfg: TrainConfig
    mcfg: DenoiserConfig
    device: torch.device
    rank: int
    world: int
    train_data: MotionWindows
    test_data: MotionWindows | None
    schedule: NoiseSchedule
    normalizer: Normalizer
    bundle: ModelBundle
    text_train: torch.Tensor
    text_test: torch.Tensor | None
    model: Denoiser
    net: torch.nn.Module  # the model, or its DistributedDataParallel wrapper
    ema: dict[str, torch.Tensor]
    opt: torch.optim.Optimizer
    step: int = 0
    loss_avg: float | None = None


def _train(data_dir, out_dir, config_overrides, resume, text_encoder, progress, rank, world, local_rank) -> dict:
    """``train`` in one process: set up (or resume), step to ``tcfg.steps`` with logging and
    checkpoints, then export and evaluate the EMA model (rank 0)."""
    from tqdm import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = _set_up(data_dir, out, config_overrides, resume, text_encoder, rank, world, local_rank)
    tcfg, bsz = run.tcfg, run.tcfg.batch_size
    order = _BatchOrder(run.train_data, bsz, tcfg.seed, rank, world)
    if rank == 0:
        _write_run_json(run, data_dir)
    log = open(out / "log.jsonl", "a") if rank == 0 else None
    bar = tqdm(total=tcfg.steps, initial=run.step, disable=not progress or rank != 0, unit="it", dynamic_ncols=True,
               desc="train")
    t0 = time.perf_counter()
    start_step = run.step
    last = {}
    try:
        while run.step < tcfg.steps:
            epoch, idx = order.at(run.step)
            lr, last = _train_step(run, idx)
            elapsed = time.perf_counter() - t0
            wps = (run.step - start_step) * bsz * world / max(elapsed, 1e-9)
            bar.update(1)
            bar.set_postfix(loss=f"{run.loss_avg:.4f}", lr=f"{lr:.1e}", win_s=f"{wps:.0f}", refresh=False)
            if log is not None and (run.step % tcfg.log_every == 0 or run.step == tcfg.steps):
                _log_step(log, run, epoch, lr, last, elapsed, wps)
            if run.step % tcfg.checkpoint_every == 0 or run.step == tcfg.steps:
                _checkpoint(run, epoch)
    finally:
        bar.close()
        if log is not None:
            log.close()
    elapsed = time.perf_counter() - t0
    done = run.step - start_step
    metrics = {
        "steps": run.step, "steps_this_run": done, "seconds": elapsed,
        "it_per_s": done / elapsed if elapsed > 0 else 0.0,
        "windows_per_s": done * bsz * world / elapsed if elapsed > 0 else 0.0,
        "train_loss": run.loss_avg, "last": last, "parameters": count_parameters(run.model), "world_size": world,
    }
    if rank == 0:
        metrics.update(_export(run))
    if world > 1:
        dist.barrier()
    return metrics


# --------------------------------------------------------------------------- train: set-up


def _set_up(data_dir, out: Path, config_overrides, resume, text_encoder, rank, world, local_rank) -> _Run:
    """Everything before the first step, in an order that fixes the RNG draws (the model's
    initial weights come after the seeding and the data set-up); on resume the newest
    checkpoint's configs, weights, optimiser, step and RNG state."""
    tcfg, mcfg, ckpt_path, ckpt = _run_configs(out, config_overrides, resume)
    device = _set_up_process(tcfg, rank, world, local_rank)
    train_data, test_data = _load_splits(data_dir, tcfg, mcfg)
    cache = _text_cache(out, train_data, test_data, text_encoder, rank, world)
    schedule = NoiseSchedule(mcfg.diffusion_steps).to(device)
    bundle, normalizer, text_train, text_test = _model_bundle(ckpt_path if ckpt is not None else None, train_data,
                                                              test_data, cache, tcfg, mcfg, schedule, device)
    model, ema, opt = _model_and_optimizer(mcfg, tcfg, device, ckpt)
    step, loss_avg = _restore_progress(ckpt, opt, tcfg, rank, device)
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    return _Run(out, tcfg, mcfg, device, rank, world, train_data, test_data, schedule, normalizer, bundle, text_train,
                text_test, model, net, ema, opt, step, loss_avg)


def _run_configs(out: Path, config_overrides, resume: bool):
    """(TrainConfig, DenoiserConfig, checkpoint path, checkpoint): a resumed run keeps its saved
    configs (model fields fixed by the weights) with the overrides' training fields on top."""
    t_over, m_over = split_overrides(config_overrides)
    ckpt_path = latest_checkpoint(out) if resume else None
    ckpt = load_checkpoint(ckpt_path) if ckpt_path is not None else None
    if ckpt is not None:
        return TrainConfig(**{**ckpt["state"]["train"], **t_over}), DenoiserConfig.from_dict(ckpt["state"]["model"]), \
            ckpt_path, ckpt
    return TrainConfig(**t_over), DenoiserConfig(**m_over), ckpt_path, None


def _set_up_process(tcfg: TrainConfig, rank: int, world: int, local_rank: int) -> torch.device:
    """This process's device, thread count and seeds (torch per rank, so dropout masks differ
    between ranks; numpy the same everywhere)."""
    if tcfg.device.startswith("cuda"):
        device = torch.device(f"cuda:{local_rank}" if world > 1 else tcfg.device)
        torch.cuda.set_device(device)
    else:
        device = torch.device("cpu")
    if tcfg.num_threads > 0:
        torch.set_num_threads(tcfg.num_threads)
    torch.manual_seed(tcfg.seed * 1000 + rank)
    np.random.seed(tcfg.seed)
    return device


def _load_splits(data_dir, tcfg: TrainConfig, mcfg: DenoiserConfig) -> tuple[MotionWindows, MotionWindows | None]:
    """The train split and the test split (None when the data set has none), checked against
    the model's window length."""
    test_dir = Path(data_dir) / "test"
    has_test = any(test_dir.glob("shard_*.npz"))
    if mcfg.is_interaction:  # the windows that use an object, from the whole split
        train_data = InteractionWindows.of(MotionWindows(data_dir, "train"), tcfg.max_windows or None)
        test_data = InteractionWindows.of(MotionWindows(data_dir, "test"), tcfg.eval_windows or None) if has_test else None
    else:
        train_data = MotionWindows(data_dir, "train", tcfg.max_windows or None)
        test_data = MotionWindows(data_dir, "test", tcfg.eval_windows or None) if has_test else None
    if len(train_data) == 0:
        raise InputError(data_dir, "the train split has no windows")
    if train_data.window != mcfg.n_frames:
        raise InputError(data_dir, f"windows have {train_data.window} frames, the model expects {mcfg.n_frames}")
    return train_data, test_data


def _text_cache(out: Path, train_data, test_data, text_encoder, rank: int, world: int) -> TextEmbeddingCache:
    """Raw embeddings of every dataset text, computed once by rank 0 into the run folder (the
    other ranks wait, then read it), so a resumed run never calls the encoder again."""
    cache_path = out / "text_cache.npz"
    all_texts = train_data.texts + (test_data.texts if test_data is not None else [])
    if rank == 0:
        TextEmbeddingCache(text_encoder, cache_path).get(all_texts)
    if world > 1:
        dist.barrier()
    return TextEmbeddingCache(text_encoder, cache_path)


def _model_bundle(ckpt_path, train_data, test_data, cache, tcfg: TrainConfig, mcfg: DenoiserConfig,
                  schedule: NoiseSchedule, device):
    """(bundle, normalizer, train text table, test text table), the last three on ``device``.

    A resumed run reuses its checkpoint's normaliser and text PCA (refitting would change the
    features under the trained weights); a new run fits them on the train split. The export's
    guidance scale and standing seed are set afresh either way."""
    if ckpt_path is not None:
        from scenic_usd.model.bundle import load_model

        _, bundle = load_model(ckpt_path)
        normalizer, pca = bundle.normalizer, bundle.text_pca
    else:
        normalizer = fit_normalizer(train_data, mcfg)
        reach, text_reach = travel_stats(train_data, mcfg.n_seed)
        pca = TextPCA.fit(cache.get(train_data.texts), mcfg.text_dim)
        bundle = None
    text_train, text_test = _text_tables(train_data, test_data, pca, cache)
    if bundle is None:
        bundle = ModelBundle(
            config=mcfg, normalizer=normalizer, text_pca=pca, classes=tuple(train_data.meta.get("classes", train_data.classes)),
            known_texts=tuple(train_data.texts), known_text_emb=text_train.numpy(), known_text_reach=text_reach,
            fps=int(train_data.meta.get("fps", 30)), reach_m=reach, schedule=schedule.to_dict(),
        )
    bundle.cfg_scale = float(tcfg.cfg_scale)
    # recomputed: the rule may be newer than the run; the interaction model starts from the navigation's frames
    bundle.stand_seed = None if mcfg.is_interaction else data_standing_seed(train_data, mcfg.n_seed)
    bundle.object_basis = basis_points() if mcfg.is_interaction else None
    normalizer = normalizer.to(device)
    return bundle, normalizer, text_train.to(device), (text_test.to(device) if text_test is not None else None)


def _model_and_optimizer(mcfg: DenoiserConfig, tcfg: TrainConfig, device, ckpt: dict | None):
    """(model, EMA weights, AdamW): fresh, or the checkpoint's raw and EMA weights. Biases,
    norms and the learned position/role tables get no weight decay."""
    model = Denoiser(mcfg).to(device)
    if ckpt is not None:
        model.load_state_dict(ckpt["raw"])
        ema = {k: v.to(device) for k, v in ckpt["ema"].items()}
    else:
        ema = {k: v.detach().clone() for k, v in model.state_dict().items()}
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        (no_decay if p.dim() < 2 or name in ("pos", "role", "extra_pos") else decay).append(p)
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": tcfg.weight_decay},
                             {"params": no_decay, "weight_decay": 0.0}], lr=tcfg.lr)
    return model, ema, opt


def _restore_progress(ckpt: dict | None, opt, tcfg: TrainConfig, rank: int, device) -> tuple[int, float | None]:
    """(step, loss average) to start from; on resume also the optimiser and this rank's RNG
    state, so the resumed steps draw what the uninterrupted run would have (a checkpoint from
    a smaller world has no state for this rank: it gets a seed derived from the step)."""
    if ckpt is None:
        return 0, None
    opt.load_state_dict(ckpt["optimizer"])
    step = int(ckpt["state"]["step"])
    rs = ckpt["rng"].get(f"torch.{rank}")
    if rs is not None:
        torch.set_rng_state(rs)
    else:
        torch.manual_seed(tcfg.seed * 1000 + rank + 7919 * step)
    cs = ckpt["rng"].get(f"cuda.{rank}")
    if cs is not None and device.type == "cuda":
        torch.cuda.set_rng_state(cs, device)
    return step, ckpt["state"].get("loss_avg")


def _write_run_json(run: _Run, data_dir) -> None:
    """``<out>/run.json``: this run's configs and size (rewritten on every start)."""
    info = {"train": asdict(run.tcfg), "model": run.mcfg.to_dict(), "data": str(data_dir), "world_size": run.world,
            "train_windows": len(run.train_data), "parameters": count_parameters(run.model)}
    (run.out / "run.json").write_text(json.dumps(info, indent=2) + "\n")


class _BatchOrder:
    """This rank's window indices per step: epoch ``step // steps_per_epoch`` of a
    ``DistributedSampler(seed, epoch)`` cut into batches, so the order is a function of the
    step alone and a resumed run replays the same batches. One epoch's order is cached."""

    def __init__(self, data: MotionWindows, batch_size: int, seed: int, rank: int, world: int):
        self.sampler = DistributedSampler(data, num_replicas=world, rank=rank, shuffle=True, seed=seed, drop_last=True)
        self.bsz = batch_size
        self.steps_per_epoch = max(1, len(self.sampler) // batch_size)
        self._epoch: tuple[int, list[np.ndarray]] | None = None

    def batches_of(self, epoch: int) -> list[np.ndarray]:
        self.sampler.set_epoch(epoch)
        order = np.asarray(list(self.sampler), dtype=np.int64)
        if len(order) < self.bsz:  # fewer windows than one batch: repeat them
            order = np.resize(order, self.bsz)
        return [order[i * self.bsz:(i + 1) * self.bsz] for i in range(self.steps_per_epoch)]

    def at(self, step: int) -> tuple[int, np.ndarray]:
        """(epoch, window indices) of a step."""
        epoch, j = divmod(step, self.steps_per_epoch)
        if self._epoch is None or self._epoch[0] != epoch:
            self._epoch = (epoch, self.batches_of(epoch))
        return epoch, self._epoch[1][j]


# --------------------------------------------------------------------------- train: steps


def _train_step(run: _Run, idx: np.ndarray) -> tuple[float, dict]:
    """One optimiser step on windows ``idx`` (advances ``run.step``, the EMA and the loss
    average). Returns (learning rate, the step's loss terms over the global batch and grad norm)."""
    tcfg = run.tcfg
    run.net.train()
    batch = run.train_data.batch(idx, run.device)
    lr = _lr_at(run.step, tcfg)
    for gr in run.opt.param_groups:
        gr["lr"] = lr
    terms = window_loss(run.net, batch, run.mcfg, tcfg, run.normalizer, run.schedule, run.text_train,
                        generator=step_generator(tcfg.seed, run.step), shard=(run.rank, run.world))
    run.opt.zero_grad(set_to_none=True)
    terms["loss"].backward()
    gnorm = torch.nn.utils.clip_grad_norm_(run.model.parameters(), tcfg.grad_clip)
    run.opt.step()
    run.step += 1
    _update_ema(run.ema, run.model, run.step, tcfg.ema_decay)
    lv, lx0, lfk = _global_loss_terms(terms, run.world)
    run.loss_avg = lv if run.loss_avg is None else 0.98 * run.loss_avg + 0.02 * lv
    return lr, {"loss": lv, "x0": lx0, "fk": lfk, "grad_norm": float(gnorm)}


@torch.no_grad()
def _update_ema(ema: dict[str, torch.Tensor], model, step: int, decay: float) -> None:
    """EMA of the weights after ``step`` steps, with the (1 + s) / (10 + s) warm-up so the early
    average is not dominated by the random initialisation; buffers that are not floats are copied."""
    d = min(decay, (1 + step) / (10 + step))
    for name, v in model.state_dict().items():
        if v.dtype.is_floating_point:
            ema[name].mul_(d).add_(v.detach(), alpha=1 - d)
        else:
            ema[name].copy_(v)


def _global_loss_terms(terms: dict, world: int) -> list[float]:
    """[loss, x0, fk] of the global batch: the ranks' means over equal shares, averaged."""
    logged = torch.stack([terms["loss"].detach(), terms["x0"].detach(), terms["fk"].detach()])
    if world > 1:
        dist.all_reduce(logged)
        logged /= world
    return logged.tolist()


def _log_step(log, run: _Run, epoch: int, lr: float, last: dict, elapsed: float, wps: float) -> None:
    """One ``log.jsonl`` line (rank 0)."""
    log.write(json.dumps({"step": run.step, "epoch": epoch, "lr": lr, "loss_avg": run.loss_avg, **last,
                          "elapsed_s": round(elapsed, 2), "windows_per_s": round(wps, 1)}) + "\n")
    log.flush()


def _checkpoint(run: _Run, epoch: int) -> None:
    """Save a checkpoint (rank 0) with every rank's RNG state; all ranks take part in the gather."""
    rng = _rng_states(run.world, run.device)
    if run.rank == 0:
        run.bundle.info = {"step": run.step, "loss_avg": run.loss_avg, "train_windows": len(run.train_data)}
        save_checkpoint(run.out, run.step, run.model, run.ema, run.opt, run.bundle,
                        {"train": asdict(run.tcfg), "model": run.mcfg.to_dict(), "epoch": epoch,
                         "loss_avg": run.loss_avg},
                        rng, keep=run.tcfg.keep_checkpoints)
    if run.world > 1:
        dist.barrier()


def _export(run: _Run) -> dict:
    """Write ``<out>/model/`` from the EMA weights (what sampling uses) and evaluate it on the
    test split. Returns the metrics it adds (model folder and size, test loss terms)."""
    ema_model = Denoiser(run.mcfg).to(run.device)
    ema_model.load_state_dict(run.ema)
    run.bundle.info = {"step": run.step, "loss_avg": run.loss_avg, "train_windows": len(run.train_data)}
    folder = save_model(run.out / "model", ema_model, run.bundle)
    metrics = {"model_dir": str(folder), "model_bytes": (folder / "model.safetensors").stat().st_size}
    if run.test_data is not None and len(run.test_data):
        metrics["test"] = evaluate(ema_model, run.test_data, run.mcfg, run.tcfg, run.normalizer, run.schedule,
                                   run.text_test, run.device, run.tcfg.eval_windows)
    return metrics
