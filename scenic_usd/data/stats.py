"""``dataset_stats``: minutes and windows per class, source and style (like SCENIC's Table 3).

Minutes come from the per-frame labels of the source clips (each 30 fps frame once, before
segmenting, terrain variants and mirroring): frames / 30 / 60, recorded per clip in
``meta.json``. ``windows`` counts training windows (mirrors and terrain variants included); a
window counts for the class most of its frames have. ``window_minutes`` (per split) counts what
the trainer sees instead: every frame of every window, from the shards' ``label_ids``.

Top-level keys (``dataset stats --json``): ``total_minutes`` (float), ``classes``, ``sources``
and ``styles`` (each name -> ``{"minutes", "windows"}``; clips without a style are left out of
``styles``), ``distinct_texts`` (the size of the text vocabulary), and ``splits`` with the
per-split detail.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from scenic_usd.errors import InputError

__all__ = ["dataset_stats", "format_stats"]


def dataset_stats(out_dir, read_shards: bool = True) -> dict:
    """The statistics of a built dataset (keys in the module doc)."""
    from scenic_usd.data.shards import FPS, shard_paths

    d = Path(out_dir)
    mp = d / "meta.json"
    if not mp.is_file():
        raise InputError(d, "not a dataset directory (no meta.json)")
    try:
        meta = json.loads(mp.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(mp, f"not valid JSON ({exc})") from None
    classes = list(meta["classes"])
    out = {"classes": classes, "splits": {}, "fps": meta.get("fps", FPS)}
    order = [k for k in ("train", "test") if k in meta["counts"]]
    order += [k for k in meta["counts"] if k not in order]
    for split in order:
        c = meta["counts"][split]
        row = {"minutes": {k: float(c["class_minutes"].get(k, 0.0)) for k in classes},
               "windows": int(c["windows"]), "clips": int(c["clips"]), "shards": int(c["shards"])}
        if read_shards:
            frames = np.zeros(len(classes), dtype=np.int64)
            n = 0
            for p in shard_paths(d, split):
                with np.load(p, allow_pickle=False) as z:
                    ids = z["label_ids"]
                    names = z["classes"].tolist()
                    n += len(ids)
                    cnt = np.bincount(ids.ravel(), minlength=len(names))
                    for i, nm in enumerate(names):
                        if nm in classes:
                            frames[classes.index(nm)] += cnt[i]
            row["window_minutes"] = {k: float(frames[i] / FPS / 60.0) for i, k in enumerate(classes)}
            row["windows_in_shards"] = n
        row["minutes_total"] = float(sum(row["minutes"].values()))
        out["splits"][split] = row
    out["split_total_minutes"] = {k: float(sum(s["minutes"][k] for s in out["splits"].values())) for k in classes}
    out.update(_groups(meta, classes))
    out["total_minutes"] = float(sum(out["split_total_minutes"].values()))
    out["distinct_texts"] = int(meta.get("distinct_texts", 0))
    return out


def _groups(meta: dict, classes: list[str]) -> dict:
    """classes / sources / styles -> {name: {"minutes", "windows"}} from the per-clip records."""
    from scenic_usd.data.shards import FPS

    groups = {"classes": {c: {"minutes": 0.0, "windows": 0} for c in classes}, "sources": {}, "styles": {}}
    for c in meta.get("clips", {}).values():
        if c.get("error") or not c.get("windows"):  # only motion that reaches the training windows
            continue
        for cls, n in (c.get("class_frames") or {}).items():
            groups["classes"].setdefault(cls, {"minutes": 0.0, "windows": 0})["minutes"] += n / FPS / 60.0
        for cls, n in (c.get("class_windows") or {}).items():
            groups["classes"].setdefault(cls, {"minutes": 0.0, "windows": 0})["windows"] += int(n)
        for key, name in (("sources", c.get("source") or c.get("dataset")), ("styles", c.get("style"))):
            if not name:
                continue
            g = groups[key].setdefault(name, {"minutes": 0.0, "windows": 0})
            g["minutes"] += c["frames"] / FPS / 60.0
            g["windows"] += int(c.get("windows") or 0)
    for g in groups.values():
        for v in g.values():
            v["minutes"] = round(v["minutes"], 4)
    return groups


def format_stats(stats: dict, all_classes: bool = False) -> str:
    """A markdown table: class | train min | test min | total min (+ window minutes)."""
    splits = list(stats["splits"])
    head = "| class | " + " | ".join(f"{s} min" for s in splits) + " | total min | " + \
        " | ".join(f"{s} window-min" for s in splits) + " |"
    lines = [head, "|" + "---|" * (2 + 2 * len(splits))]
    for c in stats["splits"][splits[0]]["minutes"] if splits else []:
        tot = stats["split_total_minutes"][c]
        if tot <= 0 and not all_classes:
            continue
        mins = " | ".join(f"{stats['splits'][s]['minutes'][c]:.2f}" for s in splits)
        wmins = " | ".join(f"{stats['splits'][s].get('window_minutes', {}).get(c, float('nan')):.2f}" for s in splits)
        lines.append(f"| {c} | {mins} | {tot:.2f} | {wmins} |")
    tot_row = " | ".join(f"{stats['splits'][s]['minutes_total']:.2f}" for s in splits)
    wins = " | ".join(f"{stats['splits'][s]['windows']} windows" for s in splits)
    lines.append(f"| **all** | {tot_row} | {stats['total_minutes']:.2f} | {wins} |")
    for key in ("sources", "styles"):
        if stats.get(key):
            lines += ["", f"| {key[:-1]} | minutes | windows |", "|---|---|---|"]
            lines += [f"| {k} | {v['minutes']:.2f} | {v['windows']} |" for k, v in sorted(stats[key].items())]
    lines += ["", f"distinct texts: {stats.get('distinct_texts', 0)}"]
    return "\n".join(lines)
