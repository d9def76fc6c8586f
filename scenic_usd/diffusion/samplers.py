"""Samplers for an x0-predicting model (diffusers-style: ``timesteps`` + ``step``).

``DDPMSampler``: ancestral sampling over all T steps: x_{t-1} ~ q(x_{t-1} | x_t, x0_hat), no
noise added at the last step (its mean is x0_hat itself).
``DDIMSampler``: deterministic (eta = 0) or stochastic DDIM over ``num_steps`` of the T
steps, "trailing" spacing so the first step is the noisiest (t = T - 1) and the last
(t = T / n - 1) jumps straight to x0: t_i = round(T - i T / n) - 1.

``sample(model_fn, sampler, shape, ...)`` runs the loop: ``model_fn(x_t, t, i)`` returns x0
for integer step t (the i-th of the sampler's steps); ``final_fn(x0)`` optionally refines the
last x0 (test-time guidance); ``callback(i, n, x0)`` reports progress. Noise comes from the
given ``torch.Generator`` only, so a seed fixes the result; a list of generators (one per row
of the batch) gives each row its own stream, so a row's noise is what it would be alone
(``randn_rows``).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from scenic_usd.diffusion.schedule import NoiseSchedule


def randn_rows(shape, generator=None, device=None, dtype=None) -> torch.Tensor:
    """Standard normal noise of ``shape`` (B, ...): from one generator, or row b from
    ``generator[b]`` when it is a list (the same numbers as drawing that row alone)."""
    if isinstance(generator, (list, tuple)):
        if len(generator) != shape[0]:
            raise ValueError(f"{len(generator)} generators for a batch of {shape[0]}")
        if len(generator) == 1:
            return torch.randn(tuple(shape), generator=generator[0], device=device, dtype=dtype)
        return torch.stack([torch.randn(tuple(shape[1:]), generator=g, device=device, dtype=dtype) for g in generator])
    return torch.randn(tuple(shape), generator=generator, device=device, dtype=dtype)


class DDPMSampler:
    def __init__(self, schedule: NoiseSchedule):
        self.schedule = schedule
        self.timesteps = list(range(schedule.num_steps - 1, -1, -1))
        # the posterior's coefficients per step as Python numbers (the schedule's float32
        # values): a step is then three tensor ops, not a dozen gathers and reshapes
        cpu = lambda a: a.detach().cpu().float()  # noqa: E731
        std = (0.5 * cpu(schedule.posterior_log_variance)).exp()
        self._coef = [(float(a), float(b), float(c)) for a, b, c in
                      zip(cpu(schedule.posterior_coef_x0), cpu(schedule.posterior_coef_xt), std)]

    def step(self, x0: torch.Tensor, i: int, x_t: torch.Tensor, generator: torch.Generator | None = None):
        t = self.timesteps[i]
        c_x0, c_xt, std = self._coef[t]
        mean = torch.add(x0 * c_x0, x_t, alpha=c_xt)
        if t == 0:
            return mean
        return mean.add_(randn_rows(x_t.shape, generator, x_t.device, x_t.dtype), alpha=std)


class DDIMSampler:
    def __init__(self, schedule: NoiseSchedule, num_steps: int = 20, eta: float = 0.0):
        self.schedule = schedule
        T = schedule.num_steps
        n = max(1, min(int(num_steps), T))
        self.timesteps = [int(v) for v in np.round(T - np.arange(n) * T / n).astype(np.int64) - 1]
        self.eta = float(eta)

    def step(self, x0: torch.Tensor, i: int, x_t: torch.Tensor, generator: torch.Generator | None = None):
        s = self.schedule
        t = self.timesteps[i]
        ab = s.alphas_cumprod[t].to(x_t)
        ab_prev = s.alphas_cumprod[self.timesteps[i + 1]].to(x_t) if i + 1 < len(self.timesteps) else x_t.new_tensor(1.0)
        eps = (x_t - ab.sqrt() * x0) / (1 - ab).sqrt()
        sigma = self.eta * ((1 - ab_prev) / (1 - ab) * (1 - ab / ab_prev)).clamp(min=0).sqrt()
        x = ab_prev.sqrt() * x0 + (1 - ab_prev - sigma**2).clamp(min=0).sqrt() * eps
        if self.eta > 0 and i + 1 < len(self.timesteps):
            x = x + sigma * randn_rows(x_t.shape, generator, x_t.device, x_t.dtype)
        return x


def make_sampler(schedule: NoiseSchedule, name: str = "ddpm", steps: int | None = None, eta: float = 0.0):
    """"ddpm" (all schedule steps) or "ddim" (``steps``, default 20)."""
    name = name.lower()
    if name == "ddpm":
        return DDPMSampler(schedule)
    if name == "ddim":
        return DDIMSampler(schedule, steps or 20, eta)
    raise ValueError(f"unknown sampler {name!r} (ddpm or ddim)")


def sample(
    model_fn: Callable[[torch.Tensor, int, int], torch.Tensor],
    sampler,
    shape: tuple[int, ...],
    generator: torch.Generator | None = None,
    x_T: torch.Tensor | None = None,
    final_fn: Callable[[torch.Tensor], torch.Tensor] | None = None,
    callback: Callable[[int, int, torch.Tensor], None] | None = None,
    device=None,
) -> torch.Tensor:
    """Run the reverse process and return the final x0 (see the module docstring)."""
    x = x_T if x_T is not None else randn_rows(shape, generator, device)
    n = len(sampler.timesteps)
    x0 = x
    for i, t in enumerate(sampler.timesteps):
        x0 = model_fn(x, t, i)
        if i + 1 < n:
            x = sampler.step(x0, i, x, generator)
        if callback is not None:
            callback(i, n, x0)
    if final_fn is not None:
        x0 = final_fn(x0)
    return x0
