"""Generation speed of the SCENIC rollout on this machine's CPU.

Rows: generated frames per second with DDPM over all the schedule's steps and with DDIM (20
steps), both with the final-step physics guidance; each rate as a ratio of the bound the
denoiser alone allows (its forwards per 30 new frames, timed in the same run; issues 14 and 22
ask >= 0.7 and 0.8 for DDPM, 22 >= 0.6 for DDIM); the shares of the final-step guidance and
of the contact clean-up in the DDPM run; eight samples generated as one batch
(``ScenicPipeline.rollouts``, what ``--samples 8`` and the eval's repeats do) against the same
eight one after another, beside the ceiling the denoiser sets on that ratio (a batch-8 forward's
gain per sample, its FLOP rate against this core's matmul rate);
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

import math
import os
import resource
import sys
import time

import numpy as np
import torch

from scenic_usd.model.runtime import check_inputs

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
    rows += _batched_samples(pipe, goals, ddpm_ratio=rows[1]["value"])
    m, kind = pipe.model, pipe.model_fn.kind
    kw = check_inputs(m, 1)
    ms = _best_ms({"eager": lambda: m(**kw), kind: lambda: pipe.model_fn(**kw)})
    rows.append({"name": f"denoiser forward, batch 1 ({kind})", "value": ms[kind],
                 "unit": "ms", "note": f"{count_parameters(m) / 1e6:.2f} M parameters; eager {ms['eager']:.2f} ms "
                                       f"(min of 5 interleaved rounds)"})
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    rss_mb = rss / 1024 if sys.platform != "darwin" else rss / 2**20
    rows.append({"name": "peak RSS of the benchmark process", "value": rss_mb, "unit": "MB", "note": "ru_maxrss"})
    return rows


SAMPLES = 8


def _batched_samples(pipe, goals, ddpm_ratio: float) -> list[dict]:
    """``--samples 8`` as one batch against the same 8 samples one after another (DDPM, one
    segment each), in REPEATS interleaved pairs so the machine's drift cancels; and why the
    ratio stops where it does: the batch-8 forward's gain per sample over batch 1, and its FLOP
    rate beside this core's matrix-multiply rate on the same shapes."""
    seeds = list(range(SAMPLES))
    ratios = []
    for _ in range(REPEATS):
        t = time.perf_counter()
        frames = sum(pipe(goals, max_segments=1, include_seed=False, seed=s).num_frames for s in seeds)
        one_by_one = frames / (time.perf_counter() - t)
        t = time.perf_counter()
        frames = sum(r.num_frames for r in pipe.rollouts(goals, max_segments=1, include_seed=False, seeds=seeds))
        ratios.append(frames / (time.perf_counter() - t) / one_by_one)
    inputs = {b: check_inputs(pipe.model, b) for b in (1, SAMPLES)}
    fwd = _best_ms({b: (lambda kw=kw: pipe.model_fn(**kw)) for b, kw in inputs.items()})
    gain = fwd[1] * SAMPLES / fwd[SAMPLES]
    gflop = _forward_flops(pipe.model) / 1e9
    rate = gflop * SAMPLES / (fwd[SAMPLES] / 1e3)
    tokens, width = pipe.model.num_special + pipe.model.config.n_frames, pipe.model.config.width
    peak = _matmul_gflops(SAMPLES * tokens, width)
    return [
        {"name": f"{SAMPLES} samples in one batch / one after another, DDPM", "value": sorted(ratios)[len(ratios) // 2],
         "unit": "ratio", "note": f"median of {REPEATS} interleaved pairs ({min(ratios):.2f}-{max(ratios):.2f}); "
                                  f"ceiling with no work outside the denoiser: {gain:.2f} / {ddpm_ratio:.3f} "
                                  f"(the DDPM ratio above) = {gain / ddpm_ratio:.2f}"},
        {"name": f"denoiser forward per sample, batch 1 / batch {SAMPLES}", "value": gain, "unit": "ratio",
         "note": f"{fwd[1]:.2f} vs {fwd[SAMPLES] / SAMPLES:.2f} ms a sample ({pipe.model_fn.kind}, min of 5)"},
        {"name": f"denoiser FLOP rate at batch {SAMPLES} / this core's matmul rate", "value": rate / peak,
         "unit": "ratio", "note": f"{rate:.0f} vs {peak:.0f} GFLOP/s ({gflop * 1e3:.0f} MFLOP a forward; "
                                  f"matmul {SAMPLES * tokens} x {width} x {3 * width}, torch)"},
    ]


def _best_ms(calls: dict, rounds: int = 5, repeat: int = 10) -> dict:
    """{label: ms a call}: each callable's best round of ``repeat`` calls, the labels' rounds
    interleaved (the machine's speed drifts), under inference mode after a warm-up call."""
    best = {label: math.inf for label in calls}
    with torch.inference_mode():
        for fn in calls.values():
            fn()
        for _ in range(rounds):
            for label, fn in calls.items():
                t = time.perf_counter()
                for _ in range(repeat):
                    fn()
                best[label] = min(best[label], (time.perf_counter() - t) / repeat * 1e3)
    return best


def _forward_flops(model) -> float:
    """Floating-point operations of one batch-1 forward, by torch's FLOP counter (in training
    mode: the fused encoder path taken in eval mode is not counted; dropout adds none)."""
    from torch.utils.flop_counter import FlopCounterMode

    was = model.training
    try:
        model.train()
        with FlopCounterMode(display=False) as counter, torch.no_grad():
            model(**check_inputs(model, 1))
    finally:
        model.train(was)
    return float(counter.get_total_flops())


def _matmul_gflops(m: int, width: int) -> float:
    """This core's float32 matmul rate on the denoiser's widest projection (m tokens x width ->
    3 width, the attention's q, k, v): the most its layers can run at."""
    a, b = torch.randn(m, width), torch.randn(width, 3 * width)
    ms = _best_ms({"matmul": lambda: a @ b}, repeat=50)["matmul"]
    return 2 * m * width * 3 * width / (ms / 1e3) / 1e9


if __name__ == "__main__":
    for row in run():
        print(row)
