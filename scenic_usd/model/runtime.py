"""How the denoiser runs at inference: torch eager, ``torch.compile`` or onnxruntime.

``make_runtime(model, kind)`` returns a callable with ``Denoiser.forward``'s inference
signature (x_t, t, seed, text, scene=None, goal=None, text_drop=None, alpha_bar=None, obj=None ->
(B, 40, 139)) and the attributes ``kind`` (what it really runs: a failed "onnx" reports
"eager") and ``model``:

* ``"eager"``: the model itself under ``torch.inference_mode`` (the output is cloned out of
  inference mode, so guidance can use it in autograd as it can the model's).
* ``"compile"``: ``torch.compile(model)`` (inductor, C++ kernels; needs a C++ compiler). It is
  compiled and checked against eager at ``make_runtime``; a later batch size compiles once more.
* ``"onnx"``: the model exported with ``torch.onnx.export(dynamo=True)`` (the torch.export
  exporter, opset 18, one graph with a dynamic batch axis and fixed input names per input
  signature; the signature follows the config: ``scene`` only with ``scene_embedding``,
  ``goal`` only without ``canonicalization``, ``alpha_bar`` only with ``skip_connection``,
  ``text_drop`` always, None being all False) and run by onnxruntime's CPUExecutionProvider,
  full graph optimisation, ``intra_op_num_threads = torch.get_num_threads()`` (read again on
  each call: a change rebuilds the session). onnx, onnxscript (the exporter's translator) and
  onnxruntime are runtime dependencies; where they are missing "onnx" warns and runs eager.
  The TorchScript exporter (``dynamo=False``) gives the same graph speed and exports in 2 s
  instead of 14-22 s, but it is deprecated since torch 2.9, so it is not used.
* ``"auto"`` (the default on CPU): "onnx" when it is installed and passes its check, else
  "eager". A model on another device always runs eager.

The ONNX file is cached in ``default_cache_dir()`` (``$SCENIC_USD_CACHE/onnx``, else
``$XDG_CACHE_HOME/scenic-usd/onnx``, else ``~/.cache/scenic-usd/onnx``; ``cache_dir=``
overrides), named by a hash of the weights, the config, the input signature and the torch,
onnx, onnxscript and onnxruntime versions, written atomically with the user's umask, so only
the first run of a model pays the export. Every load, cached or fresh, is checked against eager
on a fixed random input (batch 1 and 3, half the windows text-dropped): a max abs difference
above ``TOLERANCE`` (1e-4) or an unreadable file is exported again once, and if that fails too
the runtime is eager with a one-line ``RuntimeWarning``. The exported graph is a snapshot of
the weights at ``make_runtime``.

Measured with ``benchmarks/bench_runtime.py`` (2026-12-17) on this project's 2-core AMD EPYC,
beside two training runs, 1 torch thread, torch 2.13.0+cpu, onnxruntime 1.32.0, onnxscript
0.7.2, the shipped model (2.44 M parameters); ms per forward, min of 5 interleaved rounds, last
run (the range of the ratio over 5 runs):

    =======  ============================  ============================  ==========  ===================
    runtime  batch 1 (/ eager)             batch 8 (/ eager)             max |diff|  one-off cost
    =======  ============================  ============================  ==========  ===================
    eager    9.4                           29.2                          0           none
    compile  8.4 (0.90x, 0.90-1.06x)       28.4 (0.97x, 0.78-1.00x)      1.0e-6      58 s cold (batch 1
                                                                                     and 8), 9 s warm
    onnx     5.7 (0.60x, 0.54-0.60x)       27.4 (0.94x, 0.84-0.94x)      1.9e-6      export 14-22 s once;
                                                                                     cached load 0.14 s
    =======  ============================  ============================  ==========  ===================

(batch 2, classifier-free guidance's batch: onnx 0.76x.) Swapped into the pipeline, onnx took
DDPM generation from 22.6 to 33.2 generated frames/s (1.47x) in the same process. So "auto" is
onnx: 1.7-1.8x at batch 1, the pipeline's batch, and within 2e-6 of eager. torch.compile gains
at most 10 % and not reliably, for a first compile that costs about a minute of generation (and
another per new batch size), so "auto" never picks it. With 2 threads on the shared machine
eager fell to 54 ms a forward (OpenMP spin waits, see ``benchmarks/bench_generate.py``), onnx
to 9-10 ms.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from scenic_usd.io.atomic import write_bytes_atomic
from scenic_usd.model.denoiser import Denoiser

KINDS = ("auto", "eager", "compile", "onnx")
TOLERANCE = 1e-4  # max abs difference to eager a runtime must keep on the check input
OPSET = 18
FORMAT = "scenic-usd-onnx-1"  # part of the cache key: bump when the exported wrapper changes


# ----------------------------------------------------------------------------- text guidance
def text_guided(model_fn, scale, seed: torch.Tensor, text: torch.Tensor, **fixed):
    """A denoiser call ``call(x_t, t, **per_step) -> x0`` for one segment (or batch), with
    classifier-free text guidance: the conditional and the unconditional (text dropped) pass
    in one batch of 2 B, x0 = x0_u + scale (x0_c - x0_u) on the frames after the seed (the seed
    frames are ``seed``). ``scale``: a number or one per row (B,); where every scale is 1 the
    call is a plain one. ``fixed``: the inputs that stay the same over the denoising steps
    (the goal, the object), doubled here once rather than at every step."""
    b, k = seed.shape[:2]
    scales = torch.as_tensor(scale, dtype=seed.dtype, device=seed.device).reshape(-1)
    if bool((scales == 1.0).all()):
        return lambda x_t, t, **step: model_fn(x_t, t, seed, text, **fixed, **step)
    both = lambda v: None if v is None else torch.cat([v, v])  # noqa: E731
    seed2, text2, fixed2 = both(seed), both(text), {name: both(v) for name, v in fixed.items()}
    drop = torch.tensor([False] * b + [True] * b, device=seed.device)
    w = scales.expand(b)[:, None, None]

    def call(x_t, t, **step):
        x0c, x0u = model_fn(both(x_t), both(t), seed2, text2, **fixed2, **{n: both(v) for n, v in step.items()},
                            text_drop=drop).chunk(2)
        return torch.cat([seed, (x0u + w * (x0c - x0u))[:, k:]], 1)

    return call


# ----------------------------------------------------------------------------- the runtimes
class EagerRuntime:
    """The model itself under ``torch.inference_mode``."""

    kind = "eager"

    def __init__(self, model: Denoiser):
        self.model = model

    def __call__(self, x_t, t, seed, text, scene=None, goal=None, text_drop=None, alpha_bar=None, obj=None) -> torch.Tensor:
        with torch.inference_mode():
            out = self.model(x_t, t, seed, text, scene, goal, text_drop, alpha_bar, obj)
        return out.clone()  # an ordinary tensor: inference tensors cannot enter autograd later

    def __repr__(self) -> str:
        return f"{type(self).__name__}(kind={self.kind!r})"


class CompiledRuntime(EagerRuntime):
    """``torch.compile(model)`` under ``torch.inference_mode``."""

    kind = "compile"

    def __init__(self, model: Denoiser):
        super().__init__(model)
        self._compiled = torch.compile(model)

    def __call__(self, x_t, t, seed, text, scene=None, goal=None, text_drop=None, alpha_bar=None, obj=None) -> torch.Tensor:
        with torch.inference_mode():
            out = self._compiled(x_t, t, seed, text, scene, goal, text_drop, alpha_bar, obj)
        return out.clone()


class OnnxRuntime(EagerRuntime):
    """The exported graph in an onnxruntime session (see the module docstring)."""

    kind = "onnx"

    def __init__(self, model: Denoiser, onnx_bytes: bytes, names: tuple[str, ...], path: Path | None = None):
        super().__init__(model)
        self.names, self.path, self._bytes = names, path, onnx_bytes
        self._threads = -1
        self._session = None
        self._session_for_threads()

    def _session_for_threads(self):
        threads = torch.get_num_threads()
        if threads != self._threads:
            import onnxruntime as ort

            so = ort.SessionOptions()
            so.intra_op_num_threads = threads
            so.inter_op_num_threads = 1
            so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
            so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            so.log_severity_level = 3  # errors only
            self._session = ort.InferenceSession(self._bytes, so, providers=["CPUExecutionProvider"])
            self._threads = threads
        return self._session

    def __call__(self, x_t, t, seed, text, scene=None, goal=None, text_drop=None, alpha_bar=None, obj=None) -> torch.Tensor:
        c = self.model.config
        given = {"scene": scene, "goal": goal, "alpha_bar": alpha_bar, "obj": obj}
        if (any(given[n] is None for n in self.names if n in given) or x_t.ndim != 3
                or tuple(x_t.shape[1:]) != (c.n_frames, c.feature_dim) or seed.ndim != 3 or seed.shape[1] != c.n_seed):
            # the model's own error for a missing input or a wrong shape
            return super().__call__(x_t, t, seed, text, scene, goal, text_drop, alpha_bar, obj)
        b = x_t.shape[0]
        per_window = lambda v, dtype: torch.as_tensor(v).reshape(-1).expand(b).to(dtype)  # noqa: E731
        values = {
            "x_t": x_t, "t": per_window(t, torch.int64), "seed": seed, "text": text, "scene": scene, "goal": goal,
            "text_drop": torch.zeros(b, dtype=torch.bool) if text_drop is None else per_window(text_drop, torch.bool),
            "alpha_bar": None if alpha_bar is None else per_window(alpha_bar, torch.float32), "obj": obj,
        }
        feeds = {}
        for n in self.names:
            v = values[n].detach().cpu()
            feeds[n] = np.ascontiguousarray(v.numpy() if v.dtype in (torch.bool, torch.int64) else v.float().numpy())
        (out,) = self._session_for_threads().run(None, feeds)
        return torch.from_numpy(out)


# ----------------------------------------------------------------------------- export and cache
def input_names(model: Denoiser) -> tuple[str, ...]:
    """The exported graph's inputs for this model's config (its input signature)."""
    c = model.config
    return tuple(n for n, used in (
        ("x_t", True), ("t", True), ("seed", True), ("text", True), ("scene", c.scene_embedding),
        ("goal", not c.canonicalization), ("text_drop", True), ("alpha_bar", c.skip_connection),
        ("obj", c.object_dim > 0),
    ) if used)


class _Signature(nn.Module):
    """``Denoiser.forward`` with the inputs of ``names`` as positional arguments."""

    def __init__(self, model: Denoiser, names: tuple[str, ...]):
        super().__init__()
        self.model, self.names = model, names

    def forward(self, *inputs):
        kw = dict(zip(self.names, inputs))
        return self.model(kw["x_t"], kw["t"], kw["seed"], kw["text"], kw.get("scene"), kw.get("goal"),
                          kw["text_drop"], kw.get("alpha_bar"), kw.get("obj"))


def check_inputs(model: Denoiser, batch: int, seed: int = 0) -> dict:
    """A fixed random input for ``model`` at ``batch``: every input its config uses, and
    text_drop on the odd windows."""
    c = model.config
    g = torch.Generator().manual_seed(seed)
    x_t = torch.randn(batch, c.n_frames, c.feature_dim, generator=g)
    kw = {"x_t": x_t, "t": torch.randint(0, c.diffusion_steps, (batch,), generator=g),
          "seed": torch.randn(batch, c.n_seed, c.feature_dim, generator=g),
          "text": torch.randn(batch, c.n_frames, c.text_dim, generator=g),
          "text_drop": torch.arange(batch) % 2 == 1}
    if c.scene_embedding:
        kw["scene"] = torch.randn(batch, c.n_frames, c.scene_dim, generator=g)
    if not c.canonicalization:
        kw["goal"] = torch.randn(batch, 5, generator=g)
    if c.skip_connection:
        kw["alpha_bar"] = torch.rand(batch, generator=g) * 0.98 + 0.01
    if c.object_dim > 0:
        kw["obj"] = torch.rand(batch, c.object_dim, generator=g)
    return kw


def max_difference(runtime, model: Denoiser, batches=(1, 3)) -> float:
    """Max abs difference of ``runtime`` to eager on ``check_inputs`` (nan when not finite)."""
    worst = 0.0
    with torch.inference_mode():
        for b in batches:
            kw = check_inputs(model, b)
            ref = model(**kw)
            got = runtime(**kw)
            if tuple(got.shape) != tuple(ref.shape) or not torch.isfinite(got).all():
                return float("nan")
            worst = max(worst, (got.float() - ref).abs().max().item())
    return worst


def default_cache_dir() -> Path:
    root = os.environ.get("SCENIC_USD_CACHE")
    if root:
        return Path(root).expanduser() / "onnx"
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "scenic-usd" / "onnx"


_ONNX_PACKAGES = ("onnx", "onnxscript", "onnxruntime")


def _versions() -> dict:
    """From the installed metadata: importing onnx and onnxscript costs 1-3 s, which a cached
    export does not need."""
    from importlib import metadata

    return {"torch": torch.__version__, **{n: metadata.version(n) for n in _ONNX_PACKAGES}}


def cache_key(model: Denoiser) -> str:
    """sha256 of the weights, the config, the input signature and the exporter and runtime
    versions."""
    h = hashlib.sha256()
    meta = {"format": FORMAT, "opset": OPSET, "config": model.config.to_dict(), "inputs": input_names(model),
            "versions": _versions()}
    h.update(json.dumps(meta, sort_keys=True).encode())
    for name, v in sorted(model.state_dict().items()):
        v = v.detach().cpu().contiguous()
        h.update(f"{name}:{v.dtype}:{tuple(v.shape)}".encode())
        h.update(v.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


@contextlib.contextmanager
def _quiet_export():
    """The exporter's warnings and log lines (torchvision ops skipped, deprecations) are not
    the user's concern."""
    loggers = [logging.getLogger(n) for n in ("torch.onnx", "torch.export", "torch._dynamo", "onnxscript")]
    levels = [lg.level for lg in loggers]
    try:
        for lg in loggers:
            lg.setLevel(logging.ERROR)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def export_onnx(model: Denoiser) -> bytes:
    """The serialised ONNX model of ``model``'s inference call (eval mode, dynamic batch)."""
    names = input_names(model)
    example = check_inputs(model, 2)
    batch = torch.export.Dim("batch", min=1, max=4096)
    with _quiet_export(), torch.no_grad():
        program = torch.onnx.export(
            _Signature(model, names).eval(), tuple(example[n] for n in names), input_names=list(names),
            output_names=["x0"], dynamic_shapes=(tuple({0: batch} for _ in names),), dynamo=True,
            opset_version=OPSET, external_data=False, optimize=True, verbose=False,
        )
    return program.model_proto.SerializeToString()


def _onnx_runtime(model: Denoiser, cache_dir) -> OnnxRuntime:
    """Load the cached export (or export and cache it) and check it; raises on failure."""
    names = input_names(model)
    path = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = path / f"denoiser-{cache_key(model)[:32]}.onnx"
    problems = []
    for fresh in ((False, True) if path.exists() else (True,)):
        try:
            if fresh:
                data = export_onnx(model)
                try:
                    write_bytes_atomic(path, data)
                except OSError as e:
                    warnings.warn(f"cannot cache the ONNX export in {path.parent} ({e}); it is redone each run",
                                  RuntimeWarning, stacklevel=3)
            else:
                data = path.read_bytes()
            rt = OnnxRuntime(model, data, names, path)
            diff = max_difference(rt, model)
            if diff <= TOLERANCE:
                return rt
            problem = f"differs from eager by {diff:.2g} (> {TOLERANCE:g})"
        except Exception as e:  # an unreadable file, a failed export or session
            problem = _one_line(e)
        problems.append(f"{'export' if fresh else 'cached file'}: {problem}")
        if not fresh:
            path.unlink(missing_ok=True)  # a bad cache file: export again
    raise RuntimeError("; ".join(problems))


def _one_line(e: BaseException) -> str:
    text = str(e).strip()
    return f"{type(e).__name__}: {text.splitlines()[0]}" if text else type(e).__name__


def onnx_available() -> bool:
    """onnx, onnxscript and onnxruntime are installed (found, not imported)."""
    from importlib import metadata
    from importlib.util import find_spec

    try:
        return all(find_spec(n) is not None and metadata.version(n) for n in _ONNX_PACKAGES)
    except (ImportError, ValueError, metadata.PackageNotFoundError):
        return False


def make_runtime(model: Denoiser, kind: str = "auto", cache_dir=None):
    """A callable like ``model`` at inference (module docstring), running as ``kind``.

    ``model`` is put in eval mode. "onnx" and "compile" fall back to eager with a one-line
    ``RuntimeWarning`` when they cannot run or do not match eager within ``TOLERANCE``;
    "auto" falls back silently when onnxruntime is not installed.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown runtime {kind!r}; choose from {', '.join(KINDS)}")
    model = model.eval()
    on_cpu = all(p.device.type == "cpu" for p in model.parameters())
    if kind == "eager" or (kind == "auto" and not (on_cpu and onnx_available())):
        return EagerRuntime(model)
    if not on_cpu:
        warnings.warn(f"runtime {kind!r} runs CPU models only; using eager", RuntimeWarning, stacklevel=2)
        return EagerRuntime(model)
    try:
        if kind == "compile":
            rt = CompiledRuntime(model)
            diff = max_difference(rt, model, batches=(1,))
            if not diff <= TOLERANCE:
                raise RuntimeError(f"differs from eager by {diff:.2g} (> {TOLERANCE:g})")
            return rt
        if not onnx_available():
            raise RuntimeError("onnx, onnxscript or onnxruntime is not installed")
        return _onnx_runtime(model, cache_dir)
    except Exception as e:
        msg = str(e).strip().splitlines()[0] if isinstance(e, RuntimeError) and str(e).strip() else _one_line(e)
        warnings.warn(f"runtime {'onnx' if kind == 'auto' else kind!r} unavailable ({msg}); using eager",
                      RuntimeWarning, stacklevel=2)
        return EagerRuntime(model)
