import torch

from scenic_usd.diffusion.samplers import DDIMSampler, DDPMSampler, make_sampler, sample
from scenic_usd.diffusion.schedule import NoiseSchedule

torch.set_num_threads(1)


def _shrink_model(x_t, t, i):
    return 0.5 * x_t  # a stand-in x0 predictor


def test_ddpm_and_ddim_give_finite_samples_of_the_right_shape():
    s = NoiseSchedule()
    for sampler in (DDPMSampler(s), DDIMSampler(s, 10), DDIMSampler(s, 20, eta=1.0)):
        g = torch.Generator().manual_seed(0)
        calls = []
        x = sample(_shrink_model, sampler, (2, 40, 139), g, callback=lambda i, n, x0: calls.append((i, n)))
        assert x.shape == (2, 40, 139) and torch.isfinite(x).all()
        assert len(calls) == len(sampler.timesteps)


def test_samplers_recover_a_known_x0_and_are_deterministic():
    s = NoiseSchedule()
    target = torch.randn(1, 40, 139)
    for name in ("ddpm", "ddim"):
        sampler = make_sampler(s, name)
        a = sample(lambda x, t, i: target, sampler, target.shape, torch.Generator().manual_seed(3))
        assert torch.allclose(a, target)
    # the DDIM (eta=0) trajectory ends at the oracle's x0 and x_t follows the schedule
    sampler = DDIMSampler(s, 10)
    x = torch.randn(1, 40, 139, generator=torch.Generator().manual_seed(1))
    for i in range(len(sampler.timesteps) - 1):
        x = sampler.step(target, i, x)
    ab = s.alphas_cumprod[sampler.timesteps[-1]]
    assert (x - ab.sqrt() * target).std() < (1 - ab).sqrt() * 1.5
    f = lambda seed: sample(_shrink_model, DDPMSampler(s), (1, 4, 3), torch.Generator().manual_seed(seed))  # noqa: E731
    assert torch.equal(f(5), f(5)) and not torch.equal(f(5), f(6))


def test_final_fn_is_applied():
    s = NoiseSchedule()
    out = sample(_shrink_model, DDIMSampler(s, 5), (1, 2, 3), torch.Generator().manual_seed(0), final_fn=lambda x: x * 0)
    assert torch.equal(out, torch.zeros(1, 2, 3))


def _ddim_reference(sampler: DDIMSampler, x0, i, x_t, noise=None):
    """The DDIM update as Song et al. (2021) write it: eps from x_t and x0, then x_prev."""
    s = sampler.schedule
    ab = s.alphas_cumprod[sampler.timesteps[i]].double()
    last = i + 1 == len(sampler.timesteps)
    ab_prev = torch.tensor(1.0, dtype=torch.float64) if last else s.alphas_cumprod[sampler.timesteps[i + 1]].double()
    eps = (x_t - ab.sqrt() * x0) / (1 - ab).sqrt()
    sigma = sampler.eta * ((1 - ab_prev) / (1 - ab) * (1 - ab / ab_prev)).clamp(min=0).sqrt()
    x = ab_prev.sqrt() * x0 + (1 - ab_prev - sigma**2).clamp(min=0).sqrt() * eps
    return x if noise is None or last else x + sigma * noise


def test_the_ddim_step_is_the_papers_update():
    s = NoiseSchedule()
    g = torch.Generator().manual_seed(0)
    for eta in (0.0, 0.5, 1.0):
        sampler = DDIMSampler(s, 20, eta=eta)
        for i in range(len(sampler.timesteps)):
            x0, x_t = torch.randn(2, 40, 139, generator=g), torch.randn(2, 40, 139, generator=g)
            got = sampler.step(x0, i, x_t, torch.Generator().manual_seed(i))
            noise = torch.randn(2, 40, 139, generator=torch.Generator().manual_seed(i))
            want = _ddim_reference(sampler, x0.double(), i, x_t.double(), noise.double())
            assert torch.allclose(got.double(), want, atol=2e-6), (eta, i, float((got - want).abs().max()))
