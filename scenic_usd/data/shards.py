"""The shard contract (what the trainer reads) and its writer and readers.

``out_dir/train/shard_*.npz`` and ``out_dir/test/shard_*.npz``, written with ``np.savez``
(uncompressed; readable with ``allow_pickle=False``; strings are numpy unicode arrays). W windows
of ``WINDOW`` (40) frames at 30 fps each:

================  ==================  ======================================================
key               shape / dtype       meaning
================  ==================  ======================================================
``root_pos``      (W, 40, 3) f4       pelvis position, metres, Z up, in the patch frame
``rot6d``         (W, 40, 22, 6) f4   SMPL22 local rotations, 6D = first two rows of each matrix
``contacts``      (W, 40, 4) f4       heel L, heel R, toe L, toe R in {0, 1} (against ``patch``)
``text_ids``      (W, 40) i4          per-frame index into ``texts``
``texts``         (K,) str            text vocabulary (the same in every shard of a build)
``label_ids``     (W, 40) i4          per-frame index into ``classes``
``classes``       (C,) str            class vocabulary (``motion.labels.LABELS``: ten classes + "other")
``patch``         (W, 128, 128) f4    terrain heights, metres, the motion standing on it
``patch_cell``    () f4               metres per pixel (5.4 / 128)
``source_ids``    (W,) i4             index into ``sources``
``sources``       (S,) str            source clip (path relative to the data root)
``boxes``         (W, 16, 8) f4       boxes the window uses (``data.objects``: seat, backrest,
                                      lie, obstacle, step), patch frame; zero rows unused
================  ==================  ======================================================

``boxes`` is new in format 2; readers fill it with zeros for shards of older builds
(``OPTIONAL_KEYS``), so a format-1 dataset still trains.

Patch pixel (i, j) has its centre at x = (j - 63.5) * cell, y = (i - 63.5) * cell (the patch is
centred on the xy origin; rows run along +Y, columns along +X).

Shards are written to a temporary name and moved into place with ``os.replace``
(``scenic_usd.io.atomic``), so a reader never sees half a shard. ``load_split`` memory-maps the
numeric arrays (the members are stored uncompressed), concatenating only when a split has
several shards.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from scenic_usd.errors import InputError
from scenic_usd.io.atomic import savez_atomic

__all__ = ["WINDOW", "SEED_FRAMES", "FPS", "SHARD_KEYS", "OPTIONAL_KEYS", "write_shard", "read_shard", "load_split",
           "shard_paths", "check_shard"]

WINDOW = 40
SEED_FRAMES = 10
FPS = 30
SHARD_KEYS: dict[str, tuple[str, str]] = {
    "root_pos": ("float32", "W,40,3"),
    "rot6d": ("float32", "W,40,22,6"),
    "contacts": ("float32", "W,40,4"),
    "text_ids": ("int32", "W,40"),
    "texts": ("str", "K"),
    "label_ids": ("int32", "W,40"),
    "classes": ("str", "C"),
    "patch": ("float32", "W,128,128"),
    "patch_cell": ("float32", ""),
    "source_ids": ("int32", "W"),
    "sources": ("str", "S"),
    "boxes": ("float32", "W,16,8"),
}
OPTIONAL_KEYS = ("boxes",)  # absent from format-1 shards; read as zeros
_VOCAB = ("texts", "classes", "sources", "patch_cell")


def check_shard(arrays: dict, where: str = "shard") -> int:
    """Raise ValueError unless ``arrays`` follows the contract exactly; returns W."""
    missing = set(SHARD_KEYS) - set(arrays)
    extra = set(arrays) - set(SHARD_KEYS)
    if missing or extra:
        raise ValueError(f"{where}: keys differ from the contract (missing {sorted(missing)}, extra {sorted(extra)})")
    w = int(np.shape(arrays["root_pos"])[0])
    sizes = {"W": w, "K": len(arrays["texts"]), "C": len(arrays["classes"]), "S": len(arrays["sources"])}
    for k, (dt, shape) in SHARD_KEYS.items():
        a = np.asarray(arrays[k])
        want = tuple(sizes[s] if s in sizes else int(s) for s in shape.split(",")) if shape else ()
        if a.shape != want:
            raise ValueError(f"{where}: {k} has shape {a.shape}, expected {want}")
        if dt == "str":
            if a.dtype.kind != "U":
                raise ValueError(f"{where}: {k} must be a unicode string array, got {a.dtype}")
        elif a.dtype != np.dtype(dt):
            raise ValueError(f"{where}: {k} has dtype {a.dtype}, expected {dt}")
    for ids, vocab in (("text_ids", "texts"), ("label_ids", "classes"), ("source_ids", "sources")):
        a = np.asarray(arrays[ids])
        if a.size and (a.min() < 0 or a.max() >= len(arrays[vocab])):
            raise ValueError(f"{where}: {ids} out of range of {vocab}")
    return w


def write_shard(path: str | os.PathLike, arrays: dict) -> Path:
    """Check the contract and write ``path`` atomically (``scenic_usd.io.atomic.savez_atomic``)."""
    p = Path(path)
    check_shard(arrays, str(p))
    return savez_atomic(p, **{k: np.asarray(arrays[k]) for k in SHARD_KEYS})


def read_shard(path: str | os.PathLike, mmap: bool = True) -> dict[str, np.ndarray]:
    """One shard as a dict; numeric arrays memory-mapped when ``mmap``."""
    from scenic_usd.data.patches import npz_memmap

    p = Path(path)
    out: dict[str, np.ndarray] = {}
    with np.load(p, allow_pickle=False) as z:
        names = list(z.files)
        for k in names:
            if not mmap or k in _VOCAB:
                out[k] = z[k]
    if mmap:
        for k in names:
            if k in _VOCAB:
                continue
            m = npz_memmap(p, k)
            if m is None:
                with np.load(p, allow_pickle=False) as z:
                    m = z[k]
            out[k] = m
    if "boxes" not in out and "root_pos" in out:
        from scenic_usd.data.objects import MAX_BOXES

        out["boxes"] = np.zeros((len(out["root_pos"]), MAX_BOXES, 8), np.float32)
    return out


def shard_paths(out_dir: str | os.PathLike, split: str) -> list[Path]:
    return sorted((Path(out_dir) / split).glob("shard_*.npz"))


def load_split(out_dir: str | os.PathLike, split: str, mmap: bool = True) -> dict[str, np.ndarray]:
    """All windows of a split as one dict of arrays (the shard keys).

    With one shard the numeric arrays are memory-maps; with several they are concatenated
    (vocabularies are shared by every shard of a build, so ids stay valid).
    """
    paths = shard_paths(out_dir, split)
    if not paths:
        raise InputError(Path(out_dir) / split, "no shard_*.npz files")
    shards = [read_shard(p, mmap=mmap) for p in paths]
    if len(shards) == 1:
        return shards[0]
    out = {k: shards[0][k] for k in _VOCAB}
    for k in SHARD_KEYS:
        if k in _VOCAB:
            continue
        out[k] = np.concatenate([np.asarray(s[k]) for s in shards])
    for s in shards[1:]:
        for k in ("texts", "classes", "sources"):
            if not np.array_equal(s[k], out[k]):
                raise InputError(Path(out_dir) / split, f"shards disagree on {k}; rebuild the dataset")
    return out
