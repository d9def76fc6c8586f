"""Denoiser forward time per runtime (``scenic_usd.model.runtime``): eager, torch.compile, onnx.

Rows: ms per forward at batch 1 and batch 8 for each runtime and its ratio to eager measured
in the same run (the min over interleaved rounds: the machine is shared), the max abs
difference to eager on the check input, and the one-off costs: the ONNX export (into a fresh
temporary cache), loading a cached export, and torch.compile's first calls. The model is the
shipped one (``SCENIC_BENCH_MODEL`` names another model folder), else an untrained
default-size denoiser.

    python benchmarks/run.py runtime

Threads: 1 by default (``SCENIC_BENCH_THREADS``, see bench_generate). ``SCENIC_BENCH_RUNTIMES``
(comma-separated, default ``eager,compile,onnx``) drops runtimes: compile alone takes 10-50 s.
"""

from __future__ import annotations

import os
import tempfile
import time

import torch

ROUNDS = 5
CALLS = {1: 30, 8: 8}


def _model():
    from scenic_usd.generate import DEFAULT_MODEL
    from scenic_usd.model import load_model
    from scenic_usd.model.denoiser import Denoiser, DenoiserConfig

    path = os.environ.get("SCENIC_BENCH_MODEL") or (str(DEFAULT_MODEL) if (DEFAULT_MODEL / "model.safetensors").exists()
                                                    else None)
    if path:
        return load_model(path)[0], f"model {path}"
    torch.manual_seed(0)
    return Denoiser(DenoiserConfig()).eval(), "untrained default-size model"


def run() -> list[dict]:
    from scenic_usd.model.denoiser import count_parameters
    from scenic_usd.model.runtime import check_inputs, make_runtime, max_difference, onnx_available

    threads = int(os.environ.get("SCENIC_BENCH_THREADS", "1"))
    torch.set_num_threads(threads)
    wanted = os.environ.get("SCENIC_BENCH_RUNTIMES", "eager,compile,onnx").split(",")
    model, note = _model()
    note = f"{note}, {count_parameters(model) / 1e6:.2f} M parameters, {threads} threads"
    rows, runtimes = [], {"eager": make_runtime(model, "eager")}
    if "onnx" in wanted and onnx_available():
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            rt = make_runtime(model, "onnx", cache_dir=tmp)
            export_s = time.perf_counter() - t
            t = time.perf_counter()
            rt = make_runtime(model, "onnx", cache_dir=tmp)
            load_s = time.perf_counter() - t
        if rt.kind == "onnx":
            runtimes["onnx"] = rt
            rows.append({"name": "onnx: export, check and cache (first run)", "value": export_s, "unit": "s",
                         "note": note})
            rows.append({"name": "onnx: load and check the cached export", "value": load_s, "unit": "s", "note": ""})
    if "compile" in wanted:
        t = time.perf_counter()
        rt = make_runtime(model, "compile")  # compiles at batch 1 for its check
        if rt.kind == "compile":
            rt(**check_inputs(model, 8))  # and again at batch 8 (a new shape)
            runtimes["compile"] = rt
            rows.append({"name": "compile: first calls at batch 1 and 8", "value": time.perf_counter() - t, "unit": "s",
                         "note": "torch.compile (inductor)"})
    best = {}
    for b, n in CALLS.items():
        kw = check_inputs(model, b)
        for _ in range(ROUNDS):  # interleaved: a busy moment of the machine hits every runtime alike
            for name, rt in runtimes.items():
                for _ in range(3):
                    rt(**kw)
                t = time.perf_counter()
                for _ in range(n):
                    rt(**kw)
                ms = (time.perf_counter() - t) / n * 1e3
                best[name, b] = min(best.get((name, b), float("inf")), ms)
    for name, rt in runtimes.items():
        for b in CALLS:
            rows.append({"name": f"{name}: forward, batch {b}", "value": best[name, b], "unit": "ms",
                         "note": f"min of {ROUNDS} rounds of {CALLS[b]}" + (f", {note}" if name == "eager" else "")})
            if name != "eager":
                rows.append({"name": f"{name}: forward time / eager, batch {b}",
                             "value": best[name, b] / best["eager", b], "unit": "ratio", "note": "same run"})
        if name != "eager":
            rows.append({"name": f"{name}: max abs difference to eager", "value": max_difference(rt, model, (1, 3, 8)),
                         "unit": "", "note": "check input, batch 1, 3 and 8; must be <= 1e-4"})
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
