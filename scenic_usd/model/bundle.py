"""A trained model in one folder: ``model.safetensors`` + ``config.json``.

``model.safetensors`` holds the (EMA) denoiser weights under ``model.*`` and every array that
``generate`` needs under ``bundle.*``: the feature normaliser (``bundle.norm.mean/std``), the
text PCA (``bundle.pca.mean/components/scale``) and the PCA'd embeddings of the training texts
(``bundle.known_text_emb``, rows in the order of ``config.json``'s ``known_texts``) with the
typical distance each travels in 30 frames (``bundle.known_text_reach``, for sub-goal spacing)
and the standing seed of a rollout (``bundle.stand_seed.root_pos/rot6d``, see
``scenic_usd.model.seed``; absent in models exported before it existed). An interaction model
(``DenoiserConfig.object_dim`` > 0) also ships its object basis points
(``bundle.object_basis``, see ``scenic_usd.model.objects``).
``config.json`` holds the denoiser config, the noise schedule, the class list, fps, the
sub-goal reach and training info. Loading uses ``safetensors.torch.load_file`` and ``json``
only: no pickle, nothing in the files can run code.

``load_model(path)`` accepts that folder (or its ``model.safetensors``), a training run folder
(its exported ``model/`` folder, else its latest checkpoint) or a checkpoint folder (each
checkpoint is such a folder plus the training state).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from scenic_usd.diffusion.schedule import NoiseSchedule
from scenic_usd.errors import InputError
from scenic_usd.model.denoiser import Denoiser, DenoiserConfig
from scenic_usd.model.features import Normalizer
from scenic_usd.model.text import TEXT_DIM, TextConditioner, TextEmbeddingCache, TextPCA

FORMAT = "scenic-usd-model"
FORMAT_VERSION = 1
MODEL_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
DEFAULT_REACH_M = 1.5


@dataclass
class ModelBundle:
    """Everything besides the weights that sampling needs."""

    config: DenoiserConfig
    normalizer: Normalizer
    text_pca: TextPCA
    classes: tuple[str, ...] = ()
    known_texts: tuple[str, ...] = ()
    known_text_emb: np.ndarray | None = None  # (K, 64)
    known_text_reach: np.ndarray | None = None  # (K,) typical distance travelled in 30 frames per text
    fps: int = 30
    reach_m: float = DEFAULT_REACH_M  # sub-goal spacing of the rollout (metres), all texts
    schedule: dict = field(default_factory=lambda: {"num_steps": 100, "kind": "cosine"})
    info: dict = field(default_factory=dict)
    stand_seed: tuple[np.ndarray, np.ndarray] | None = None  # (k, 3) root, (k, 22, 6) in the seed frame
    cfg_scale: float = 1.0  # the classifier-free text guidance generation uses unless told otherwise
    object_basis: np.ndarray | None = None  # (512, 3) the interaction model's basis points

    def make_schedule(self) -> NoiseSchedule:
        return NoiseSchedule(**self.schedule)

    def conditioner(self, cache: TextEmbeddingCache | None = None) -> TextConditioner:
        known = {}
        if self.known_text_emb is not None:
            known = dict(zip(self.known_texts, np.asarray(self.known_text_emb, np.float32)))
        return TextConditioner(self.text_pca, cache, known)

    # -- (de)serialisation
    def tensors(self) -> dict[str, torch.Tensor]:
        out = {f"bundle.norm.{k}": v for k, v in self.normalizer.to_arrays().items()}
        out.update({f"bundle.pca.{k}": v for k, v in self.text_pca.to_arrays().items()})
        emb = self.known_text_emb if self.known_text_emb is not None else np.zeros((0, TEXT_DIM), np.float32)
        out["bundle.known_text_emb"] = torch.from_numpy(np.ascontiguousarray(emb, dtype=np.float32))
        reach = self.known_text_reach if self.known_text_reach is not None else np.full(len(emb), self.reach_m)
        out["bundle.known_text_reach"] = torch.from_numpy(np.ascontiguousarray(reach, dtype=np.float32))
        if self.stand_seed is not None:
            for name, a in zip(("root_pos", "rot6d"), self.stand_seed):
                out[f"bundle.stand_seed.{name}"] = torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))
        if self.object_basis is not None:
            out["bundle.object_basis"] = torch.from_numpy(np.ascontiguousarray(self.object_basis, dtype=np.float32))
        return out

    def reach_for(self, embedding: np.ndarray) -> float:
        """Sub-goal spacing for a prompt: the typical 30-frame travel of the nearest known text
        (Euclidean in the 64-d space), else ``reach_m``; clipped to [0.3, 3] m."""
        r = self.reach_m
        if self.known_text_emb is not None and len(self.known_text_emb) and self.known_text_reach is not None:
            d = np.linalg.norm(np.asarray(self.known_text_emb) - np.asarray(embedding).reshape(1, -1), axis=1)
            r = float(self.known_text_reach[int(np.argmin(d))])
        return float(np.clip(r, 0.3, 3.0))

    def config_dict(self) -> dict:
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "denoiser": self.config.to_dict(),
            "schedule": dict(self.schedule),
            "classes": list(self.classes),
            "known_texts": list(self.known_texts),
            "fps": int(self.fps),
            "reach_m": float(self.reach_m),
            "cfg_scale": float(self.cfg_scale),
            "info": self.info,
        }

    @classmethod
    def from_parts(cls, cfg: dict, tensors: dict[str, torch.Tensor]) -> "ModelBundle":
        sub = lambda p: {k[len(p):]: v for k, v in tensors.items() if k.startswith(p)}  # noqa: E731
        emb = tensors.get("bundle.known_text_emb")
        reach = tensors.get("bundle.known_text_reach")
        seed = [tensors.get(f"bundle.stand_seed.{name}") for name in ("root_pos", "rot6d")]
        basis = tensors.get("bundle.object_basis")
        return cls(
            config=DenoiserConfig.from_dict(cfg["denoiser"]),
            normalizer=Normalizer.from_arrays(sub("bundle.norm.")),
            text_pca=TextPCA.from_arrays(sub("bundle.pca.")),
            classes=tuple(cfg.get("classes", ())),
            known_texts=tuple(cfg.get("known_texts", ())),
            known_text_emb=None if emb is None else emb.numpy(),
            known_text_reach=None if reach is None else reach.numpy(),
            fps=int(cfg.get("fps", 30)),
            reach_m=float(cfg.get("reach_m", DEFAULT_REACH_M)),
            cfg_scale=float(cfg.get("cfg_scale", 1.0)),
            schedule=dict(cfg.get("schedule", {"num_steps": 100, "kind": "cosine"})),
            info=dict(cfg.get("info", {})),
            stand_seed=None if seed[0] is None else (seed[0].numpy(), seed[1].numpy()),
            object_basis=None if basis is None else basis.numpy(),
        )


def save_model(folder: str | os.PathLike, model: Denoiser, bundle: ModelBundle,
               state_dict: dict[str, torch.Tensor] | None = None) -> Path:
    """Write ``folder/model.safetensors`` and ``folder/config.json`` (atomically, each file).

    ``state_dict``: weights to store instead of ``model``'s own (e.g. the EMA weights).
    """
    from scenic_usd.io.atomic import atomic_path, write_text_atomic

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sd = state_dict if state_dict is not None else model.state_dict()
    tensors = {f"model.{k}": v.detach().to("cpu", torch.float32).contiguous().clone() for k, v in sd.items()}
    tensors.update(bundle.tensors())
    with atomic_path(folder / MODEL_FILE) as tmp:
        save_file(tensors, str(tmp), metadata={"format": FORMAT, "version": str(FORMAT_VERSION)})
    write_text_atomic(folder / CONFIG_FILE, json.dumps(bundle.config_dict(), indent=2) + "\n")
    return folder


def resolve_model_folder(path: str | os.PathLike) -> Path:
    """The folder holding model.safetensors + config.json for a model, run or checkpoint path."""
    p = Path(path)
    if p.is_file() and p.name == MODEL_FILE:
        p = p.parent
    if not p.exists():
        raise InputError(p, "no such model, run or checkpoint folder")
    if (p / MODEL_FILE).is_file() and (p / CONFIG_FILE).is_file():
        return p
    if (p / "model" / MODEL_FILE).is_file():
        return p / "model"
    ckpts = sorted((p / "checkpoints").glob("step_*")) if (p / "checkpoints").is_dir() else []
    ckpts = [c for c in ckpts if (c / MODEL_FILE).is_file() and (c / CONFIG_FILE).is_file()]
    if ckpts:
        return ckpts[-1]
    raise InputError(p, f"not a model folder: expected {MODEL_FILE} and {CONFIG_FILE}, a model/ folder or checkpoints/")


def load_model(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[Denoiser, ModelBundle]:
    """(denoiser in eval mode on ``device``, bundle) from a model, run or checkpoint path."""
    folder = resolve_model_folder(path)
    try:
        cfg = json.loads((folder / CONFIG_FILE).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(folder / CONFIG_FILE, f"cannot read model config: {e}") from None
    if cfg.get("format") != FORMAT:
        raise InputError(folder / CONFIG_FILE, f"not a {FORMAT} config (format={cfg.get('format')!r})")
    if int(cfg.get("version", 0)) > FORMAT_VERSION:
        raise InputError(folder / CONFIG_FILE, f"model format version {cfg['version']} is newer than this code")
    tensors = load_file(str(folder / MODEL_FILE), device="cpu")  # safetensors: no code on load
    bundle = ModelBundle.from_parts(cfg, tensors)
    model = Denoiser(bundle.config)
    weights = {k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")}
    missing, unexpected = model.load_state_dict(weights, strict=False)
    if missing or unexpected:
        raise InputError(folder / MODEL_FILE, f"weights do not match the config: missing {missing[:5]}, unexpected {unexpected[:5]}")
    return model.to(device).eval(), bundle
