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
        # x_prev = sqrt(ab_prev) x0 + sqrt(1 - ab_prev - sigma^2) eps (+ sigma z), with eps = (x_t -
        # sqrt(ab) x0) / sqrt(1 - ab): per step two coefficients and sigma, as Python numbers made
        # in float64 from the schedule's values (the test holds them to the formula as written)
        ab = schedule.alphas_cumprod.detach().cpu().double()
        self._coef = []
        for i, t in enumerate(self.timesteps):
            a, a_prev = ab[t], (ab[self.timesteps[i + 1]] if i + 1 < n else ab.new_tensor(1.0))
            sigma = self.eta * ((1 - a_prev) / (1 - a) * (1 - a / a_prev)).clamp(min=0).sqrt()
            k = (1 - a_prev - sigma**2).clamp(min=0).sqrt() / (1 - a).sqrt()
            self._coef.append((float(a_prev.sqrt() - k * a.sqrt()), float(k), float(sigma)))

    def step(self, x0: torch.Tensor, i: int, x_t: torch.Tensor, generator: torch.Generator | None = None):
        c_x0, c_xt, sigma = self._coef[i]
        x = torch.add(x0 * c_x0, x_t, alpha=c_xt)
        if self.eta > 0 and i + 1 < len(self.timesteps):
            x.add_(randn_rows(x_t.shape, generator, x_t.device, x_t.dtype), alpha=sigma)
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
