"""Generation speed of the SCENIC rollout on this machine's CPU.

Rows: generated frames per second with DDPM over all the schedule's steps and with DDIM (20
steps), both with the final-step physics guidance; each rate as a ratio of the bound the
denoiser alone allows (its forwards per 30 new frames, timed in the same run; issues 14 and 22
ask >= 0.7 and 0.8 for DDPM, 22 >= 0.6 for DDIM); eight samples generated as one batch (``ScenicPipeline.rollouts``, what ``--samples 8``
and the eval's repeats do) against the one-sample rate; the shares of the final-step guidance and of the contact clean-up in the DDPM run;
one denoiser forward (batch 1); and the peak resident memory. The model is the shipped one (``SCENIC_BENCH_MODEL`` names another model
folder); without either, an untrained default-size denoiser (speed does not depend on the
weights). Texts come from a
stand-in encoder so the sentence encoder's one-off load is not timed. The denoiser runs as the
pipeline runs it (``SCENIC_RUNTIME``, default auto: onnxruntime where installed), and the
forward row gives eager beside it.

    python benchmarks/run.py generate

Threads: 1 by default (``SCENIC_BENCH_THREADS``). Batch-1 sampling is latency-bound (2
threads were only ~15% faster on an idle 2-core machine), and with more torch threads than
free cores OpenMP's spin-waiting made one forward ~100x slower (385 ms instead of 4 ms while a
training run held the other core).
"""

from __future__ import annotations

import os
import resource
import sys
import time

import numpy as np
import torch

REPEATS = 3  # rollouts per sampler; the ratios' median is reported


def _pipeline():
    from scenic_usd.model import ModelBundle, ScenicPipeline, load_model
    from scenic_usd.model.denoiser import Denoiser, DenoiserConfig
    from scenic_usd.model.features import Normalizer
    from scenic_usd.model.text import RAW_DIM, TextEmbeddingCache, TextPCA

    def encoder(texts):
        return np.stack([np.random.default_rng(len(t)).normal(size=RAW_DIM) for t in texts]).astype(np.float32)

    from scenic_usd.generate import DEFAULT_MODEL

    path = os.environ.get("SCENIC_BENCH_MODEL") or (str(DEFAULT_MODEL) if (DEFAULT_MODEL / "model.safetensors").exists()
                                                    else None)
    if path:
        model, bundle = load_model(path)
        note = f"model {path}"
    else:
        torch.manual_seed(0)
        bundle = ModelBundle(DenoiserConfig(), Normalizer.identity(), TextPCA.fit(encoder([f"t{i}" for i in range(80)])))
        model = Denoiser(bundle.config)
        note = "untrained default-size model"
    pipe = ScenicPipeline(model, bundle, bundle.conditioner(TextEmbeddingCache(encoder)))
    return pipe, f"{note}, runtime {pipe.model_fn.kind}"


class _Timers:
    """Wall time inside the denoiser, the final-step guidance and the contact clean-up."""

    def __init__(self, pipe):
        self.pipe, self.seconds, self.calls = pipe, {}, 0
        self._orig = {"forward": pipe.model_fn, "guide": pipe.guide, "cleanup": pipe.cleanup}
        pipe.model_fn = self._wrap(self._orig["forward"], "denoiser", count=True)
        pipe.guide = self._wrap(self._orig["guide"], "guidance")
        pipe.cleanup = self._wrap(self._orig["cleanup"], "cleanup")
        self.reset()

    def _wrap(self, fn, key, count=False):
        def timed(*a, **k):
            t = time.perf_counter()
            out = fn(*a, **k)
            self.seconds[key] += time.perf_counter() - t
            self.calls += int(count)
            return out
        return timed

    def reset(self):
        self.seconds, self.calls = {"denoiser": 0.0, "guidance": 0.0, "cleanup": 0.0}, 0

    def remove(self):
        self.pipe.model_fn = self._orig["forward"]
        del self.pipe.guide, self.pipe.cleanup  # the instance attributes; the methods show again


def run() -> list[dict]:
    from scenic_usd.goal import Goal
    from scenic_usd.model.denoiser import count_parameters

    threads = int(os.environ.get("SCENIC_BENCH_THREADS", "1"))
    torch.set_num_threads(threads)
    pipe, note = _pipeline()
    goals = [Goal((40.0, 0.0, 0.0), 0.0, "a person walks forward")]  # far away: never reached
    pipe(goals, sampler="ddim", steps=5, max_segments=1)  # warm-up
    rows = []
    timers = _Timers(pipe)
    nsteps = pipe.denoising_steps("ddpm")
    for name, kw, segs in ((f"DDPM {nsteps} steps", {"sampler": "ddpm"}, 3), ("DDIM 20 steps", {"sampler": "ddim", "steps": 20}, 8)):
        # REPEATS rollouts, each rate and ratio measured within its own rollout, the median reported:
        # the machine's speed drifts between and within runs (the denoiser's forward took 3.3-5.5 ms)
        runs = []
        for _ in range(REPEATS):
            timers.reset()
            t = time.perf_counter()
            r = pipe(goals, max_segments=segs, include_seed=False, **kw)
            dt = time.perf_counter() - t
            runs.append({"rate": r.num_frames / dt, "bound": r.num_frames / timers.seconds["denoiser"],
                         "calls": timers.calls, "seconds": dict(timers.seconds), "dt": dt})
        for run_ in runs:
            run_["ratio"] = run_["rate"] / run_["bound"]
        med = sorted(runs, key=lambda run_: run_["ratio"])[len(runs) // 2]
        span = lambda key, fmt: "-".join(fmt.format(f(run_[key] for run_ in runs)) for f in (min, max))  # noqa: E731
        rows.append({"name": f"generated frames/s, {name} + guidance", "value": med["rate"], "unit": "frames/s",
                     "note": f"{segs} segments x 30 frames, {threads} threads, {note}; median of {REPEATS} "
                             f"({span('rate', '{:.1f}')})"})
        rows.append({"name": f"{name.split()[0]} rate / denoiser-only bound", "value": med["ratio"], "unit": "ratio",
                     "note": f"median of {REPEATS} rollouts, each against its own bound ({span('ratio', '{:.3f}')}); "
                             f"bound {med['bound']:.1f} frames/s ({med['calls']} forwards in "
                             f"{med['seconds']['denoiser']:.2f} s)"})
        if kw["sampler"] == "ddpm":
            for part in ("guidance", "cleanup"):
                rows.append({"name": f"share of generation time: {part}", "value": med["seconds"][part] / med["dt"],
                             "unit": "fraction", "note": f"{med['seconds'][part] * 1e3 / segs:.0f} ms per segment"})
    timers.remove()
    # --samples N: the samples as one batch (issue 22) against one after another, same run
    single = rows[0]["value"]
    t = time.perf_counter()
    runs = pipe.rollouts(goals, max_segments=2, include_seed=False, seeds=list(range(8)))
    batch_rate = sum(r.num_frames for r in runs) / (time.perf_counter() - t)
    rows.append({"name": "generated frames/s, 8 samples in one batch, DDPM + guidance", "value": batch_rate,
                 "unit": "frames/s", "note": f"{batch_rate / single:.2f}x the one-sample rate above"})
    m = pipe.model
    x = torch.randn(1, 40, 139)
    scene = torch.randn(1, 40, 145) if m.config.scene_embedding else None
    args = (x, torch.tensor([5]), x[:, :10], torch.randn(1, 40, 64), scene)
    kw = {"alpha_bar": torch.tensor([0.9])}
    if not m.config.canonicalization:
        kw["goal"] = torch.zeros(1, 5)
    ms = {}
    for label, fn in (("eager", m), (pipe.model_fn.kind, pipe.model_fn)):
        with torch.inference_mode():
            for _ in range(5):
                fn(*args, **kw)
            t = time.perf_counter()
            for _ in range(50):
                fn(*args, **kw)
            ms[label] = (time.perf_counter() - t) / 50 * 1e3
    rows.append({"name": f"denoiser forward, batch 1 ({pipe.model_fn.kind})", "value": ms[pipe.model_fn.kind],
                 "unit": "ms", "note": f"{count_parameters(m) / 1e6:.2f} M parameters; eager {ms['eager']:.2f} ms"})
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    rss_mb = rss / 1024 if sys.platform != "darwin" else rss / 2**20
    rows.append({"name": "peak RSS of the benchmark process", "value": rss_mb, "unit": "MB", "note": "ru_maxrss"})
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
