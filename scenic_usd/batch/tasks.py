"""One manifest row's work, the same under every engine.

``run_row(kind, row)`` never raises: it returns the row's result (status done, skipped or
failed with a one-line error), so a bad row costs that row only. Each task is idempotent:

* convert calls ``scenic_usd.convert.convert``, which skips a stage recording the hash of the
  same input and options (``scenic:scene:contentHash``);
* generate hashes the input stage and every file it composes, the options, the model's
  weights and the tool version, and skips the row when ``<output stem>.batch.json`` beside the
  output records that hash and every layer it lists is still there. The JSON is written after
  ``generate`` has renamed its layers into place, so a run stopped in between only redoes the row.

Both write through temporary files renamed into place, so a killed worker leaves no half file.
``init_worker`` runs once per worker process and loads the models the rows name, so rows
share one loaded model per process instead of reading the weights each.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import time
from pathlib import Path

from scenic_usd.batch.manifest import Row
from scenic_usd.errors import InputError
from scenic_usd.io.hashing import file_sha256

_MODELS: dict = {}  # model folder ("" = the shipped model) -> generate.LoadedModel, per process


def init_worker(kind: str, models: list[str | None] = ()) -> None:
    """Per-process set-up for generate: one torch thread (``SCENIC_THREADS`` overrides; the
    batch-1 denoiser loses to thread pools fighting over shared cores), each of ``models`` loaded.

    Never raises: a model that fails to load here is reported by the rows that use it.
    """
    if kind == "generate":
        import torch

        torch.set_num_threads(int(os.environ.get("SCENIC_THREADS", "1")))
        os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")  # no weight-loading bars from workers
        for model in models:
            try:
                _model(model)
            except Exception:
                pass


def models_of(rows: list[Row]) -> list[str | None]:
    """The distinct models generate rows use (None: the shipped model)."""
    return sorted({r.options.get("model") for r in rows}, key=lambda m: m or "")


def run_row(kind: str, row: Row) -> dict:
    """The row's result: {row, id, input, output, status, error, detail, seconds, worker}."""
    t0 = time.perf_counter()
    try:
        status, detail = TASKS[kind](row)
        error = None
    except Exception as exc:
        status, detail, error = "failed", None, one_line(exc)
    return result(row, status, error, detail, time.perf_counter() - t0)


def result(row: Row, status: str, error: str | None = None, detail: str | None = None, seconds: float = 0.0) -> dict:
    return {"row": row.index, "id": row.id, "input": row.input, "output": row.output, "status": status,
            "error": error, "detail": detail, "seconds": round(seconds, 3),
            "worker": f"{socket.gethostname()}:{os.getpid()}"}


def one_line(exc: BaseException) -> str:
    """An exception as one line: ``where: problem`` for bad input, ``Type: message`` otherwise."""
    text = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
    text = " ".join(text.split())
    return text if len(text) <= 500 else text[:497] + "..."


# --------------------------------------------------------------------------- convert


def convert_row(row: Row) -> tuple[str, str]:
    from scenic_usd.convert import collect_goals, convert, parse_start
    from scenic_usd.stage.scene_writer import DEFAULT_CELL_M

    o = row.options
    res = convert(row.input, row.output, fmt=o.get("format"), goals=collect_goals(o.get("goals"), o.get("goal", ())),
                  start=parse_start(o["start"]) if "start" in o else None, cell=o.get("cell", DEFAULT_CELL_M),
                  options=o.get("option", ()), trust_pickle=o.get("trust_pickle", False))
    return ("skipped" if res.skipped else "done"), res.format


# --------------------------------------------------------------------------- generate


def generate_row(row: Row) -> tuple[str, str]:
    from scenic_usd.generate import GenerateOptions, generate
    from scenic_usd.io.atomic import write_text_atomic

    if not Path(row.input).is_file():
        raise InputError(row.input, "no such stage")
    options = GenerateOptions(**row.options)
    loaded = _model(options.model)
    key = generate_key(row.input, options, loaded.model_hash)
    record = record_path(row.output)
    if _generated(record, key):
        return "skipped", "up to date"
    res = generate(row.input, options, output=row.output, loaded=loaded)
    layers = [str(res.written)] + [str(p) for p in res.sample_layers]
    write_text_atomic(record, json.dumps({"key": key, "input": row.input, "layers": layers}, indent=2) + "\n")
    frames = max(len(s.root_pos) for s in res.samples)
    reached = min(sum(s.reached) for s in res.samples)
    n = len(res.samples)
    return "done", f"{n} sample{'s' * (n != 1)}, {frames} frames, {reached}/{len(res.goals)} goals reached"


def record_path(output: str | os.PathLike) -> Path:
    """Where a generate row records the hash of what made its output."""
    return Path(output).with_suffix(".batch.json")


def generate_key(stage: str, options, model_hash: str) -> str:
    """Hash of everything a generate row's output depends on (see the module docstring)."""
    import dataclasses

    from pxr import UsdUtils

    import scenic_usd

    settings = {k: v for k, v in dataclasses.asdict(options).items() if k not in ("model", "body_model")}
    h = hashlib.sha256(json.dumps({"tool": scenic_usd.__version__, "model": model_hash, "options": settings},
                                  sort_keys=True).encode())
    layers, assets, _ = UsdUtils.ComputeAllDependencies(stage)
    files = sorted({layer.realPath for layer in layers if layer.realPath} | set(assets))
    if options.body_model:
        files.append(str(options.body_model))
    for f in files:
        h.update(os.fsencode(os.path.basename(f)))
        h.update(file_sha256(f).encode())
    return h.hexdigest()


def _generated(record: Path, key: str) -> bool:
    try:
        data = json.loads(record.read_text())
    except (OSError, ValueError):
        return False
    if not isinstance(data, dict) or data.get("key") != key or not data.get("layers"):
        return False
    return all(Path(p).is_file() for p in data["layers"])


def _model(model: str | None):
    """The process's loaded copy of ``model`` (None: the shipped model), loaded on first use."""
    from scenic_usd.generate import load_generator

    name = os.path.abspath(model) if model else ""
    if name not in _MODELS:
        _MODELS[name] = load_generator(model)
    return _MODELS[name]


TASKS = {"convert": convert_row, "generate": generate_row}
