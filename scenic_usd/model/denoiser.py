"""The SCENIC denoiser: a transformer over the 40 frames of a window that predicts clean x0.

Token layout (``DenoiserConfig`` width ``d``)::

    [ t ]  [ goal | object ]?  [ frame 0 ] ... [ frame 9 ]  [ frame 10 ] ... [ frame 39 ]
     diffusion        seed frames (clean)          future frames (noised x_t)
     step             ``goal`` only when canonicalization=False (the first-frame ablation)

* ``t``: sinusoidal embedding of the integer diffusion step -> MLP -> one token (as MDM).
* ``goal`` (ablation): Linear(5 -> d) of the goal's (x, y, z, cos, sin) in the first frame.
* ``object`` (the interaction model, ``object_dim`` > 0): MLP(2048 -> d -> d) of the target
  object's features (``scenic_usd.model.objects``), in the object's frame. The interaction model
  has no height tokens (``scene_embedding=False``): the object takes the place of the goal and
  the terrain, as in SCENIC's second model.
* frame token n = Linear(139 -> d)(motion_n) + Linear(64 -> d)(text_n) + SceneMLP(145 -> d)(scene_n)
  + position_n + role (seed / future). Adding per-part projections is the same as
  concatenating the parts and projecting once, but lets ``scene_embedding=False`` simply drop
  the scene term. ``motion_n`` is the clean seed for n < 10 and x_t for n >= 10.
* Text dropout for classifier-free guidance: ``text_drop`` (B,) bool replaces every frame's
  text vector of those windows with one learned null vector.

A pre-norm ``nn.TransformerEncoder`` (GELU) mixes all tokens; a final LayerNorm and
Linear(d -> 139) read the output F off the frame tokens. With ``skip_connection`` (default)
x0 = sqrt(abar_t) x_t + sqrt(1 - abar_t) F, the variance-preserving form of the EDM
preconditioning (Karras et al. 2022) for unit-variance data, so at low noise the network only
corrects x_t instead of reproducing it (the caller passes alphabar_t; the schedule stays
outside the model); ``skip_connection=False`` is plain x0 prediction, x0 = F, as MDM. In short
CPU runs on the synthetic data, plain x0 (400 steps) gave smooth samples that jumped between
the seed and the first generated frame (its low-noise predictions did not reproduce x_t),
the skip form (200 steps) less low-noise bias but grainier samples; configs written before
the option existed load as plain x0.
The seed frames of the output are overwritten with the clean seed, so the model only ever
has to predict the future.

Default size (width 256, 4 layers, 4 heads, feed-forward 512; 2.44 M parameters, 9.9 MB in
float32): one forward at batch 1 takes 3-4 ms on 2 CPU cores, so a 30-frame segment with 100
DDPM steps (plus scene re-sampling and guidance) takes about 0.7 s: about 40 generated frames/s
(``benchmarks/bench_generate.py``). Training runs at about 1.8 steps/s (115 windows/s) with 64
windows per step on the same 2 cores, i.e. about 6,500 steps in an hour.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import torch
from torch import nn

from scenic_usd.model.features import FEATURE_DIM, GOAL_DIM, N_FRAMES, N_SEED
from scenic_usd.model.scene import SCENE_DIM
from scenic_usd.model.text import TEXT_DIM


@dataclass
class DenoiserConfig:
    width: int = 256
    layers: int = 4
    heads: int = 4
    ff_mult: int = 2
    dropout: float = 0.1
    canonicalization: bool = True  # goal-centric frames (False: first frame + goal token)
    scene_embedding: bool = True  # False: no scene tokens at all
    n_frames: int = N_FRAMES
    n_seed: int = N_SEED
    feature_dim: int = FEATURE_DIM
    text_dim: int = TEXT_DIM
    scene_dim: int = SCENE_DIM
    diffusion_steps: int = 100
    skip_connection: bool = True  # x0 = sqrt(abar) x_t + sqrt(1 - abar) F (needs alpha_bar); False: x0 = F
    object_dim: int = 0  # > 0: the interaction model, conditioned on object features of this size

    @property
    def is_interaction(self) -> bool:
        return self.object_dim > 0

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "DenoiserConfig":
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown denoiser config keys {sorted(unknown)}")
        d = {"skip_connection": False, **d}  # configs written before the option existed
        return cls(**d)


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """(B,) integer steps -> (B, dim) sinusoidal features."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], -1)


class Denoiser(nn.Module):
    """x0-predicting transformer; see the module docstring for the token layout."""

    def __init__(self, config: DenoiserConfig | None = None):
        super().__init__()
        self.config = c = config or DenoiserConfig()
        d = c.width
        self.motion_in = nn.Linear(c.feature_dim, d)
        self.text_in = nn.Linear(c.text_dim, d)
        self.null_text = nn.Parameter(torch.zeros(c.text_dim))
        self.scene_in = (
            nn.Sequential(nn.Linear(c.scene_dim, d), nn.GELU(), nn.Linear(d, d)) if c.scene_embedding else None
        )
        self.goal_in = None if c.canonicalization else nn.Linear(GOAL_DIM, d)
        self.object_in = (
            nn.Sequential(nn.Linear(c.object_dim, d), nn.GELU(), nn.Linear(d, d)) if c.object_dim > 0 else None
        )
        self.time_in = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.pos = nn.Parameter(torch.randn(c.n_frames, d) * 0.02)
        self.role = nn.Parameter(torch.randn(2, d) * 0.02)  # 0: seed, 1: future
        self.extra_pos = nn.Parameter(torch.randn(2, d) * 0.02)  # t token, goal (or object) token
        layer = nn.TransformerEncoderLayer(
            d, c.heads, dim_feedforward=c.ff_mult * d, dropout=c.dropout, activation="gelu",
            batch_first=True, norm_first=True,
        )
        self.encoder = nn.TransformerEncoder(layer, c.layers, enable_nested_tensor=False)
        self.out_norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, c.feature_dim)

    @property
    def num_special(self) -> int:
        return 1 if self.goal_in is None and self.object_in is None else 2

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        seed: torch.Tensor,
        text: torch.Tensor,
        scene: torch.Tensor | None = None,
        goal: torch.Tensor | None = None,
        text_drop: torch.Tensor | None = None,
        alpha_bar: torch.Tensor | None = None,
        obj: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Predict normalised x0 (B, N, 139).

        x_t (B, N, 139) noised normalised features (its first k frames are ignored); t (B,)
        integer steps; seed (B, k, 139) clean normalised seed; text (B, N, 64); scene
        (B, N, 145) (required when ``scene_embedding``); goal (B, 5) (required when not
        ``canonicalization``); text_drop (B,) bool; alpha_bar (B,) the schedule's alphabar_t
        of x_t (required when ``skip_connection``); obj (B, object_dim) the object features
        (required by the interaction model).
        """
        c = self.config
        b, n, _ = x_t.shape
        k = seed.shape[1]
        if n != c.n_frames or k != c.n_seed:
            raise ValueError(f"expected {c.n_frames} frames with {c.n_seed} seed frames, got {n} and {k}")
        x = torch.cat([seed, x_t[:, k:]], 1)
        if text_drop is not None:
            text = torch.where(text_drop[:, None, None], self.null_text.to(text).expand_as(text), text)
        h = self.motion_in(x) + self.text_in(text) + self.pos[None]
        role = torch.cat([self.role[0].expand(k, -1), self.role[1].expand(n - k, -1)], 0)
        h = h + role[None]
        if self.scene_in is not None:
            if scene is None:
                raise ValueError("this model needs scene features")
            h = h + self.scene_in(scene)
        t = torch.as_tensor(t, device=x.device).reshape(-1).expand(b)
        special = [self.time_in(timestep_embedding(t, c.width)) + self.extra_pos[0]]
        if self.goal_in is not None:
            if goal is None:
                raise ValueError("a model without canonicalisation needs the goal vector")
            special.append(self.goal_in(goal) + self.extra_pos[1])
        if self.object_in is not None:
            if obj is None:
                raise ValueError("the interaction model needs the object features")
            special.append(self.object_in(obj.reshape(b, -1)) + self.extra_pos[1])
        tokens = torch.cat([torch.stack(special, 1), h], 1)
        y = self.encoder(tokens)[:, self.num_special:]
        x0 = self.out(self.out_norm(y))
        if c.skip_connection:
            if alpha_bar is None:
                raise ValueError("a model with skip_connection needs alpha_bar (the noise level of x_t)")
            ab = torch.as_tensor(alpha_bar, dtype=x0.dtype, device=x0.device).reshape(-1, 1, 1).expand(b, 1, 1)
            x0 = ab.sqrt() * x_t + (1 - ab).sqrt() * x0
        return torch.cat([seed, x0[:, k:]], 1)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
