"""Read a motion dataset folder (the shard contract, see ``scenic_usd.train.synthetic``).

``MotionWindows(root, split)`` loads every ``<root>/<split>/shard_*.npz`` into memory (with
``allow_pickle=False``), remaps each shard's ``text_ids``/``label_ids``/``source_ids`` onto
one table of texts, classes and sources for the whole split, and hands out batches as torch
tensors. Patches are kept as float16 in memory (32 KB a window instead of 64 KB; heights
within +-60 m keep better than 3 cm precision, well under the 5 cm pixel).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch

from scenic_usd.errors import InputError

REQUIRED = ("root_pos", "rot6d", "contacts", "text_ids", "texts", "label_ids", "classes", "patch", "patch_cell")


def read_meta(root: str | os.PathLike) -> dict:
    p = Path(root) / "meta.json"
    if not p.is_file():
        return {}
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise InputError(p, f"invalid JSON: {e}") from None


class MotionWindows:
    """All windows of one split, in memory."""

    def __init__(self, root: str | os.PathLike, split: str = "train", max_windows: int | None = None):
        self.root = Path(root)
        self.split = split
        self.meta = read_meta(self.root)
        shards = sorted((self.root / split).glob("shard_*.npz"))
        if not shards:
            raise InputError(self.root / split, "no shard_*.npz files")
        texts: dict[str, int] = {}
        classes: dict[str, int] = {c: i for i, c in enumerate(self.meta.get("classes", []))}
        sources: dict[str, int] = {}
        parts: dict[str, list] = {k: [] for k in ("root_pos", "rot6d", "contacts", "text_ids", "label_ids", "patch",
                                                  "patch_cell", "source_ids", "boxes")}
        total = 0
        for path in shards:
            if max_windows is not None and total >= max_windows:
                break
            try:
                z = np.load(path, allow_pickle=False)
            except (OSError, ValueError) as e:
                raise InputError(path, f"cannot read shard: {e}") from None
            with z:
                missing = [k for k in REQUIRED if k not in z.files]
                if missing:
                    raise InputError(path, f"missing arrays {missing}")
                w = len(z["root_pos"])
                take = w if max_windows is None else min(w, max_windows - total)
                n = self.meta.get("window", z["root_pos"].shape[1])
                shapes = {"root_pos": (w, n, 3), "rot6d": (w, n, 22, 6), "contacts": (w, n, 4), "text_ids": (w, n),
                          "label_ids": (w, n)}
                for k, s in shapes.items():
                    if z[k].shape != s:
                        raise InputError(path, f"{k} has shape {z[k].shape}, expected {s}")
                if z["patch"].ndim != 3 or len(z["patch"]) != w:
                    raise InputError(path, f"patch has shape {z['patch'].shape}, expected ({w}, H, W)")
                tmap = np.array([texts.setdefault(str(t), len(texts)) for t in z["texts"].tolist()], np.int64)
                cmap = np.array([classes.setdefault(str(c), len(classes)) for c in z["classes"].tolist()], np.int64)
                src = z["sources"].tolist() if "sources" in z.files else ["unknown"]
                smap = np.array([sources.setdefault(str(s), len(sources)) for s in src], np.int64)
                sl = slice(0, take)
                parts["root_pos"].append(z["root_pos"][sl].astype(np.float32))
                parts["rot6d"].append(z["rot6d"][sl].astype(np.float32))
                parts["contacts"].append(z["contacts"][sl].astype(np.float32))
                parts["text_ids"].append(tmap[z["text_ids"][sl]].astype(np.int32))
                parts["label_ids"].append(cmap[z["label_ids"][sl]].astype(np.int32))
                parts["patch"].append(np.nan_to_num(z["patch"][sl]).astype(np.float16))
                parts["patch_cell"].append(np.full(take, float(z["patch_cell"]), np.float32))
                sid = z["source_ids"][sl] if "source_ids" in z.files else np.zeros(take, np.int64)
                parts["source_ids"].append(smap[sid].astype(np.int32))
                # fitted boxes (seats, obstacles, steps): shards written before data v2 have none
                parts["boxes"].append(z["boxes"][sl].astype(np.float32) if "boxes" in z.files
                                      else np.zeros((take, 0, 8), np.float32))
                total += take
        width = max(b.shape[1] for b in parts["boxes"])  # pad a mix of old and new shards to one width
        parts["boxes"] = [np.pad(b, ((0, 0), (0, width - b.shape[1]), (0, 0))) for b in parts["boxes"]]
        for k, v in parts.items():
            setattr(self, k, np.concatenate(v))
        self.texts = list(texts)
        self.classes = list(classes)
        self.sources = list(sources)
        if not np.isfinite(self.root_pos).all() or not np.isfinite(self.rot6d).all():
            raise InputError(self.root / split, "root_pos or rot6d contain NaN/inf")

    def __len__(self) -> int:
        return len(self.root_pos)

    @property
    def window(self) -> int:
        return self.root_pos.shape[1]

    ARRAYS = ("root_pos", "rot6d", "contacts", "text_ids", "label_ids", "patch", "patch_cell", "source_ids", "boxes")

    def subset(self, idx) -> "MotionWindows":
        """These windows only (a copy of their arrays; the text, class and source tables are shared)."""
        out = object.__new__(type(self))
        out.__dict__.update(self.__dict__)
        idx = np.asarray(idx, dtype=np.int64)
        for k in self.ARRAYS:
            setattr(out, k, getattr(self, k)[idx])
        return out

    def batch(self, idx, device="cpu") -> dict[str, torch.Tensor]:
        idx = np.asarray(idx, dtype=np.int64)
        t = lambda a, dt=None: torch.from_numpy(np.ascontiguousarray(a[idx])).to(device, dt)  # noqa: E731
        return {
            "root_pos": t(self.root_pos),
            "rot6d": t(self.rot6d),
            "contacts": t(self.contacts),
            "text_ids": t(self.text_ids, torch.long),
            "label_ids": t(self.label_ids, torch.long),
            "patch": t(self.patch, torch.float32),
            "patch_cell": t(self.patch_cell),
        }


class InteractionWindows(MotionWindows):
    """The windows of a split that use an interaction object (a seat or a surface to lie on),
    each with its object frame and object shape (``scenic_usd.model.objects``): the training
    data of the interaction model.

    The frame comes from the window's fitted boxes (``data.objects.interaction_frame``) with its
    origin on the patch's ground; the shape from the boxes' triangles in that frame, computed
    once per distinct object (windows of one sitting share it). ``batch`` adds ``object_frame``
    (B, 4: x, y, ground z, yaw) and ``object_bps`` / ``object_voxels`` / ``object_occupied``.
    """

    @classmethod
    def of(cls, data: MotionWindows, max_windows: int | None = None) -> "InteractionWindows":
        from scenic_usd.data.objects import BOX_KINDS, INTERACTION_KINDS, box_triangles, interaction_frame, \
            transform_boxes, unpack_boxes
        from scenic_usd.model.objects import object_shape
        from scenic_usd.model.scene import HeightPatch

        kinds = [BOX_KINDS.index(k) for k in sorted(INTERACTION_KINDS)]
        # only these windows have an object: unpacking every window's boxes would dominate the load
        candidates = np.flatnonzero(np.isin(np.round(data.boxes[..., 7]), kinds).any(1)) if data.boxes.size else []
        keep, frames, shape_ids, shapes, index = [], [], [], [], {}
        for w in candidates:
            boxes = [b for b in unpack_boxes(data.boxes[w]) if b.kind in INTERACTION_KINDS]
            f = interaction_frame(boxes, data.root_pos[w, :, :2])
            if f is None:
                continue
            patch = HeightPatch(torch.from_numpy(data.patch[w:w + 1].astype(np.float32)),
                                torch.from_numpy(data.patch_cell[w:w + 1]))
            ground = float(patch.sample(torch.tensor([[[f[0], f[1]]]], dtype=torch.float32))[0, 0])
            local = transform_boxes(boxes, f[:2], f[2], ground)
            key = np.round(np.stack([b.row() for b in local]), 3).tobytes()
            if key not in index:
                index[key] = len(shapes)
                shapes.append(object_shape(box_triangles(local)))
            keep.append(w)
            frames.append((f[0], f[1], ground, f[2]))
            shape_ids.append(index[key])
            if max_windows is not None and len(keep) >= max_windows:
                break
        if not keep:
            raise InputError(data.root / data.split, "no windows with an interaction object (seat or lie boxes)")
        out = data.subset(keep)
        out.__class__ = cls
        out.object_frame = np.asarray(frames, np.float32)
        out.shape_ids = np.asarray(shape_ids, np.int64)
        out.object_bps = np.stack([s.bps for s in shapes])
        out.object_voxels = np.stack([s.voxel_centres for s in shapes])
        out.object_occupied = np.stack([s.occupied for s in shapes]).astype(np.float32)
        return out

    def subset(self, idx) -> "InteractionWindows":
        out = super().subset(idx)
        idx = np.asarray(idx, dtype=np.int64)
        out.object_frame, out.shape_ids = self.object_frame[idx], self.shape_ids[idx]
        return out

    def batch(self, idx, device="cpu") -> dict[str, torch.Tensor]:
        out = super().batch(idx, device)
        idx = np.asarray(idx, dtype=np.int64)
        sid = self.shape_ids[idx]
        out["object_frame"] = torch.from_numpy(self.object_frame[idx]).to(device)
        out["object_bps"] = torch.from_numpy(self.object_bps[sid]).to(device)
        out["object_voxels"] = torch.from_numpy(self.object_voxels[sid]).to(device)
        out["object_occupied"] = torch.from_numpy(self.object_occupied[sid]).to(device)
        return out
