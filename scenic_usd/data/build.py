"""``build_dataset``: clips -> 60-frame segments -> fitted terrain -> 40-frame training windows -> shards.

Pipeline (per clip, in a pool of ``workers`` processes, ``scenic_usd.parallel``, default 2):

1. ``sources.load_clip``: import, retarget to SMPL22 at 30 fps, per-frame labels and texts.
2. Segments of ``SEGMENT`` = 60 frames every ``segment_stride`` = 30 frames, plus one segment
   ending on the last frame when the stride leaves more than 10 frames uncovered. A clip shorter
   than 60 frames gives none.
3. ``fitting.fit_segment`` against the whole patch database; the ``variants`` (default 3) best
   patches each give one terrain (PFNN keeps its 10 best the same way).
4. Windows of 40 frames at ``window_starts`` (default (0, 20): the first and the last 40 frames
   of the segment), in the segment's patch frame, with contacts recomputed against the fitted
   patch (``fitting.terrain_contacts``: 3 cm height tolerance, 0.45 m/s).
5. ``mirror``: each window again as ``MotionClip.mirror()`` (y -> -y, left/right joints,
   contacts and words swapped) with the patch flipped across the sagittal (XZ) plane,
   ``patch[::-1, :]`` (row i <-> 127 - i is y <-> -y).

The windows of one clip go to ``out_dir/parts/<clip>.npz`` with a done marker
``parts/<clip>.json`` (options hash, per-class frames, fit errors); a rerun with the same options
skips every clip that has its marker (resumable). When all clips are done the parts are
assembled into ``out_dir/{train,test}/shard_NNNNN.npz`` (``shards.write_shard``: contract
checked, atomic) and ``out_dir/meta.json``.

Split: by source clip, never by window: a clip is in test when the first 8 bytes of
sha1("<seed>:<relative path>") / 2**64 < ``test_fraction`` (10 %); if that leaves the test split
empty (few clips), the clip with the smallest hash goes to test (and with an empty train split,
the largest to train). A class that at least 3 clips hold (60 frames or more each) but no test
clip does gets its smallest-hash clip moved to test. Mirrors and terrain variants of a clip stay
with it, and a derived clip (a walk warped onto stairs) with the clip it came from.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenic_usd.motion import labels as L
from scenic_usd.data.fitting import FitConfig, canonical_frame, fit_segment, terrain_contacts, to_frame
from scenic_usd.data.objects import (MAX_BOXES, TERRAIN_KINDS, ObjectTrack, mirror_boxes, pack_boxes, rasterize,
                                     transform_boxes)
from scenic_usd.data.patches import PATCH_CELL, PATCH_SIZE, PatchDB, build_patch_db
from scenic_usd.data.shards import FPS, SEED_FRAMES, WINDOW, write_shard
from scenic_usd.data.sources import DATASETS, ClipSpec, clip_key, discover_clips, load_clip
from scenic_usd.errors import InputError
from scenic_usd.io.atomic import savez_atomic, write_text_atomic

__all__ = ["BuildOptions", "build_dataset", "segment_starts", "assign_split", "process_clip", "clip_windows",
           "FORMAT_VERSION", "SEGMENT"]

FORMAT_VERSION = 2  # 2: boxes per window, floor segments, sources and styles
SEGMENT = 60


@dataclass
class BuildOptions:
    workers: int = 2
    n_patches: int = 20000
    limit_clips: int | None = None
    seed: int = 0
    test_fraction: float = 0.1
    segment_stride: int = 30
    window_starts: tuple[int, ...] = (0, 20)
    variants: int = 1  # best terrains per fitted segment (PFNN keeps 10 for its 1 h; 3.5 h need fewer)
    mirror: bool = True
    shard_size: int = 2048
    resume: bool = True
    progress: bool = True
    include_mirror_files: bool = False
    patch_db: str | None = None  # an existing PatchDB .npz to use instead of building one
    skip_sources: tuple[str, ...] = ()  # sources.SOURCES names to leave out
    fit: FitConfig = field(default_factory=FitConfig)

    def fingerprint(self, patch_meta: dict) -> str:
        d = {
            "v": FORMAT_VERSION, "stride": self.segment_stride, "starts": list(self.window_starts),
            "variants": self.variants, "mirror": self.mirror, "fit": self.fit.to_dict(),
            "patches": {k: patch_meta.get(k) for k in ("n_patches", "seed", "cell", "max_slope_deg", "map_share")},
        }
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "fit"}
        d["window_starts"] = list(self.window_starts)
        d["skip_sources"] = list(self.skip_sources)
        d["fit"] = self.fit.to_dict()
        return d


def segment_starts(num_frames: int, length: int = SEGMENT, stride: int = 30, min_tail: int = 10) -> list[int]:
    """Start frames of the segments of a clip (see the module doc)."""
    if num_frames < length:
        return []
    starts = list(range(0, num_frames - length + 1, stride))
    if num_frames - (starts[-1] + length) > min_tail:
        starts.append(num_frames - length)
    return starts


def _hash01(seed: int, rel: str) -> float:
    return int.from_bytes(hashlib.sha1(f"{seed}:{rel}".encode()).digest()[:8], "big") / 2.0**64


def assign_split(rels: list[str], seed: int = 0, test_fraction: float = 0.1,
                 classes: dict[str, set[str]] | None = None, min_clips: int = 3) -> dict[str, str]:
    """Clip -> "train" / "test" (deterministic, by clip; see the module doc).

    ``classes``: the classes each clip holds; a class held by at least ``min_clips`` clips
    and by none of the test split gets the one of them with the smallest hash moved to test,
    so every class with data can be evaluated.
    """
    h = {r: _hash01(seed, r) for r in rels}
    out = {r: ("test" if h[r] < test_fraction else "train") for r in rels}
    if len(rels) >= 2 and test_fraction > 0 and "test" not in out.values():
        out[min(rels, key=lambda r: h[r])] = "test"
    if len(rels) >= 2 and "train" not in out.values():
        out[max(rels, key=lambda r: h[r])] = "train"
    if classes and test_fraction > 0:
        for c in sorted({c for cs in classes.values() for c in cs}):
            holders = [r for r in rels if c in classes.get(r, ())]
            if len(holders) >= min_clips and all(out[r] == "train" for r in holders):
                out[min(holders, key=lambda r: h[r])] = "test"
    return out


# --------------------------------------------------------------------------- per clip


def _segment_grounds(clip, seg, s0: int, tracks, opts: BuildOptions, heights, sources, cell: float):
    """The segment in its patch frame and its ground variants [(patch, boxes, source name)].

    A "floor" clip, or a segment that uses a terrain box (an obstacle, a step), stands on the
    flat floor (z = 0 of the clip) with those boxes rasterised into the patch; any other
    segment gets the ``opts.variants`` best patches of the terrain fit. Either way the boxes of
    the segment's object tracks are moved into the patch frame.
    """
    near = [t for t in tracks if t.start < s0 + SEGMENT and t.end > s0]
    boxes = [t.box for t in near]
    if clip.meta.get("terrain") == "floor" or any(b.kind in TERRAIN_KINDS for b in boxes):
        centre, yaw = canonical_frame(seg)
        local = transform_boxes(boxes, centre, yaw, 0.0)
        patch = rasterize(local, PATCH_SIZE, cell)
        return to_frame(seg, centre, yaw, 0.0), [(patch, near, local, "floor")], None
    fit = fit_segment(seg, heights, opts.fit, cell, sources)
    local = transform_boxes(boxes, fit.centre, fit.yaw, fit.z0)
    return fit.clip, [(tf.patch, near, local, tf.source) for tf in fit.fits[: opts.variants]], fit


def clip_windows(clip, heights, sources, opts: BuildOptions, cell: float = PATCH_CELL):
    """All windows of one clip: (dict of per-window arrays with local text ids, text list, stats)."""
    from scenic_usd.body.rotations import matrix_to_rotation_6d

    cls_index = {c: i for i, c in enumerate(L.LABELS)}
    texts: list[str] = []
    tindex: dict[str, int] = {}

    def tid(arr):
        out = np.empty(len(arr), dtype=np.int32)
        for k, s in enumerate(arr):
            if s not in tindex:
                tindex[s] = len(texts)
                texts.append(str(s))
            out[k] = tindex[s]
        return out

    tracks = [ObjectTrack.from_dict(d) for d in clip.meta.get("objects", [])]
    cols = {k: [] for k in ("root_pos", "rot6d", "contacts", "text_ids", "label_ids", "patch", "boxes")}
    stats = {"segments": 0, "floor_segments": 0, "err_before_cm": [], "err_after_cm": [], "coverage": [],
             "patch_sources": {}, "energy": [], "class_windows": {}}
    for s0 in segment_starts(clip.num_frames, SEGMENT, opts.segment_stride):
        seg = clip.slice(s0, s0 + SEGMENT)
        seg_c, grounds, fit = _segment_grounds(clip, seg, s0, tracks, opts, heights, sources, cell)
        stats["segments"] += 1
        if fit is None:
            stats["floor_segments"] += 1
        else:
            stats["coverage"].append(fit.coverage)
            best = fit.fits[0]
            stats["err_before_cm"].append(best.err_before_cm)
            stats["err_after_cm"].append(best.err_after_cm)
            stats["energy"].append(best.energy)
        for patch, near, local, src_name in grounds:
            stats["patch_sources"][src_name] = stats["patch_sources"].get(src_name, 0) + 1
            seg_v = seg_c.copy()
            seg_v.contacts = terrain_contacts(seg_v, patch, cell)
            for w0 in opts.window_starts:
                if w0 + WINDOW > SEGMENT:
                    continue
                win = seg_v.slice(w0, w0 + WINDOW)
                a, b = s0 + w0, s0 + w0 + WINDOW
                wboxes = [bx for t, bx in zip(near, local) if t.start < b and t.end > a]
                variants = [(win, patch, wboxes)]
                if opts.mirror:
                    variants.append((win.mirror(), np.ascontiguousarray(patch[::-1, :]), mirror_boxes(wboxes)))
                for wc, pv, bv in variants:
                    lab = np.array([cls_index[c] for c in wc.labels], dtype=np.int32)
                    cols["root_pos"].append(wc.root_pos.astype(np.float32))
                    cols["rot6d"].append(np.asarray(matrix_to_rotation_6d(wc.local_rot), dtype=np.float32))
                    cols["contacts"].append(wc.contacts.astype(np.float32))
                    cols["text_ids"].append(tid(wc.texts))
                    cols["label_ids"].append(lab)
                    cols["patch"].append(pv.astype(np.float32))
                    cols["boxes"].append(pack_boxes(bv))
                    major = L.LABELS[int(np.bincount(lab).argmax())]
                    stats["class_windows"][major] = stats["class_windows"].get(major, 0) + 1
    shapes = {"root_pos": (0, WINDOW, 3), "rot6d": (0, WINDOW, 22, 6), "contacts": (0, WINDOW, 4),
              "text_ids": (0, WINDOW), "label_ids": (0, WINDOW), "patch": (0, PATCH_SIZE, PATCH_SIZE),
              "boxes": (0, MAX_BOXES, 8)}
    arrays = {k: (np.stack(v) if v else np.zeros(shapes[k], dtype=np.int32 if "ids" in k else np.float32))
              for k, v in cols.items()}
    return arrays, texts, stats


_WORKER: dict = {}


def _init_worker(db_path: str, opts_dict: dict) -> None:
    db = PatchDB.load(db_path, mmap=True)
    _WORKER["db"] = db
    _WORKER["opts"] = opts_dict


def _mean(v):
    v = [x for x in v if x == x]
    return float(np.mean(v)) if v else float("nan")


def process_clip(spec: ClipSpec, parts_dir: str, fingerprint: str, opts: BuildOptions,
                 db: PatchDB | None = None) -> dict:
    """Load, fit and window one clip; write its part and done marker. Returns the marker."""
    db = db if db is not None else _WORKER["db"]
    key = clip_key(spec.rel)
    t0 = time.perf_counter()
    marker = {"rel": spec.rel, "key": key, "dataset": spec.dataset, "source": spec.source, "style": spec.style,
              "fingerprint": fingerprint, "windows": 0}
    try:
        clip, info = load_clip(spec, fps=FPS, min_frames=SEGMENT)
        arrays, texts, st = clip_windows(clip, db.heights, db.source, opts, db.cell)
        labels, counts = np.unique(clip.labels, return_counts=True)
        marker.update({
            "frames": clip.num_frames,
            "class_frames": {str(k): int(v) for k, v in zip(labels, counts)},
            "windows": int(len(arrays["root_pos"])),
            "class_windows": st["class_windows"],
            "segments": st["segments"],
            "floor_segments": st["floor_segments"],
            "objects": len(clip.meta.get("objects", [])),
            "fit_err_before_cm": _mean(st["err_before_cm"]),
            "fit_err_after_cm": _mean(st["err_after_cm"]),
            "fit_err_after_max_cm": float(np.nanmax(st["err_after_cm"])) if st["err_after_cm"] else float("nan"),
            "coverage": _mean(st["coverage"]),
            "patch_sources": st["patch_sources"],
            "info": info,
        })
        if marker["segments"] == 0:
            marker["skipped"] = f"shorter than one {SEGMENT}-frame segment ({clip.num_frames} frames at {FPS} fps)"
        savez_atomic(Path(parts_dir) / f"{key}.npz", texts=np.array(texts, dtype=str), **arrays)
    except (InputError, ValueError) as exc:
        marker["error"] = str(exc)
    marker["seconds"] = round(time.perf_counter() - t0, 3)
    write_text_atomic(Path(parts_dir) / f"{key}.json", json.dumps(marker, indent=1, sort_keys=True))
    return marker


def _process_star(args) -> dict:
    spec, parts_dir, fingerprint, opts = args
    return process_clip(spec, parts_dir, fingerprint, opts)


# --------------------------------------------------------------------------- the build


def _select(specs: list[ClipSpec], limit: int | None, seed: int) -> list[ClipSpec]:
    if limit is None or limit >= len(specs):
        return specs
    if limit <= 0:
        raise InputError("--limit-clips", f"must be positive, got {limit}")
    order = np.random.default_rng(seed).permutation(len(specs))
    return sorted((specs[i] for i in order[:limit]), key=lambda s: s.rel)


def _patch_db(source_dir: Path, out_dir: Path, opts: BuildOptions, log) -> tuple[Path, PatchDB]:
    if opts.patch_db:
        p = Path(opts.patch_db)
        return p, PatchDB.load(p)
    p = out_dir / "patches.npz"
    maps = sorted(str(m) for m in (source_dir / "pfnn" / "heightmaps").glob("*.txt"))
    if p.is_file():
        db = PatchDB.load(p)
        m = db.meta
        if (m.get("n_patches") == opts.n_patches and m.get("seed") == opts.seed
                and sorted(m.get("heightmaps", [])) == maps):
            return p, db
    t = time.perf_counter()
    db = build_patch_db(maps, n_patches=opts.n_patches, seed=opts.seed, progress=opts.progress)
    db.save(p)
    log(f"patch database: {len(db)} patches {db.counts()} in {time.perf_counter() - t:.1f} s -> {p}")
    return p, PatchDB.load(p)


def build_dataset(source_dir: str | os.PathLike, out_dir: str | os.PathLike, options: BuildOptions | None = None,
                  **kw) -> dict:
    """Build the dataset (see the module doc); returns the ``meta.json`` dict.

    Keyword arguments override ``BuildOptions`` fields (``workers=2, n_patches=20000,
    limit_clips=None, seed=0, ...``). InputError for a missing source directory or no clips.
    """
    opts = options or BuildOptions()
    for k, v in kw.items():
        if not hasattr(opts, k):
            raise TypeError(f"unknown build option {k!r}")
        setattr(opts, k, v)
    source_dir, out_dir = Path(source_dir), Path(out_dir)
    log = (lambda msg: __import__("tqdm").tqdm.write(msg)) if opts.progress else (lambda msg: None)
    specs = _select(discover_clips(source_dir, opts.include_mirror_files, opts.skip_sources), opts.limit_clips,
                    opts.seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    parts = out_dir / "parts"
    parts.mkdir(exist_ok=True)
    t_start = time.perf_counter()
    db_path, db = _patch_db(source_dir, out_dir, opts, log)
    fp = opts.fingerprint(db.meta)

    done: dict[str, dict] = {}
    todo: list[ClipSpec] = []
    for s in specs:
        mk = parts / f"{clip_key(s.rel)}.json"
        if opts.resume and mk.is_file():
            try:
                m = json.loads(mk.read_text())
            except json.JSONDecodeError:
                m = {}
            if m.get("fingerprint") == fp and ("error" in m or (parts / f"{clip_key(s.rel)}.npz").is_file()):
                done[s.rel] = m
                continue
        todo.append(s)
    skipped = len(done)
    t_fit = time.perf_counter()
    from tqdm import tqdm

    bar = tqdm(total=len(todo), unit="clip", desc="fitting", disable=not opts.progress, dynamic_ncols=True)
    if todo:
        if opts.workers <= 1 or len(todo) == 1:
            for s in todo:
                m = process_clip(s, str(parts), fp, opts, db)
                done[s.rel] = m
                bar.update(1)
                bar.set_postfix_str(f"{m.get('windows', 0)} windows")
        else:
            from scenic_usd.parallel import imap

            big_first = sorted(todo, key=lambda s: -os.path.getsize(s.path))  # long clips first: better balance
            # One thread per worker process: the pool already fills the cores, and OpenBLAS threads
            # that the parent started before the fork would busy-wait against the other workers.
            for m in imap(_process_star, [(s, str(parts), fp, opts) for s in big_first], opts.workers,
                          torch_threads=1, blas_threads=1, initializer=_init_worker, initargs=(str(db_path), {}),
                          ordered=False):
                done[m["rel"]] = m
                bar.update(1)
                bar.set_postfix_str(f"{m.get('windows', 0)} windows")
    bar.close()
    fit_seconds = time.perf_counter() - t_fit

    held: dict[str, set[str]] = {}  # split group -> classes with at least one segment of frames
    for s in specs:
        frames = done.get(s.rel, {}).get("class_frames") or {}
        held.setdefault(s.split_id, set()).update(c for c, n in frames.items() if n >= SEGMENT)
    groups = assign_split(sorted({s.split_id for s in specs}), opts.seed, opts.test_fraction, held)
    split = {s.rel: groups[s.split_id] for s in specs}
    meta = _assemble(out_dir, specs, done, split, opts, db, fp)
    meta["timing"] = {"total_s": round(time.perf_counter() - t_start, 2), "fit_s": round(fit_seconds, 2),
                      "clips_processed": len(todo), "clips_skipped_done": skipped,
                      "clips_per_min": round(60.0 * len(todo) / fit_seconds, 2) if todo and fit_seconds > 0 else None,
                      "workers": opts.workers}
    _write_json(out_dir / "meta.json", meta)
    return meta


def _write_json(path: Path, obj) -> None:
    write_text_atomic(path, json.dumps(obj, indent=1, sort_keys=True, default=str))


def _assemble(out_dir: Path, specs, done, split, opts: BuildOptions, db: PatchDB, fp: str) -> dict:
    """Parts -> shards per split (streamed, ``shard_size`` windows each) and the meta dict."""
    ok = [s for s in specs if s.rel in done and "error" not in done[s.rel] and done[s.rel].get("windows", 0) > 0]
    texts_all: set[str] = set()
    for s in ok:
        with np.load(out_dir / "parts" / f"{clip_key(s.rel)}.npz", allow_pickle=False) as z:
            texts_all.update(z["texts"].tolist())
    texts = np.array(sorted(texts_all), dtype=str)
    tpos = {t: i for i, t in enumerate(texts.tolist())}
    sources = np.array(sorted(s.rel for s in specs), dtype=str)
    spos = {r: i for i, r in enumerate(sources.tolist())}
    classes = np.array(L.LABELS, dtype=str)
    vocab = {"texts": texts, "classes": classes, "sources": sources, "patch_cell": np.array(db.cell, dtype=np.float32)}
    counts = {}
    for name in ("train", "test"):
        d = out_dir / name
        d.mkdir(exist_ok=True)
        buf: dict[str, list] = {}
        n_buf, n_shards, n_win = 0, 0, 0

        def flush():
            nonlocal n_buf, n_shards, buf
            if n_buf == 0:
                return
            arrays = {k: np.concatenate(v) for k, v in buf.items()}
            arrays.update(vocab)
            write_shard(d / f"shard_{n_shards:05d}.npz", arrays)
            n_shards += 1
            buf, n_buf = {}, 0

        clips_in = [s for s in ok if split[s.rel] == name]
        for s in clips_in:
            with np.load(out_dir / "parts" / f"{clip_key(s.rel)}.npz", allow_pickle=False) as z:
                local = z["texts"].tolist()
                remap = np.array([tpos[t] for t in local], dtype=np.int32) if local else np.zeros(0, np.int32)
                part = {k: z[k] for k in ("root_pos", "rot6d", "contacts", "text_ids", "label_ids", "patch", "boxes")}
            w = len(part["root_pos"])
            part["text_ids"] = remap[part["text_ids"]].astype(np.int32)
            part["source_ids"] = np.full(w, spos[s.rel], dtype=np.int32)
            a = 0
            while a < w:
                b = min(w, a + opts.shard_size - n_buf)
                for k, v in part.items():
                    buf.setdefault(k, []).append(v[a:b])
                n_buf += b - a
                n_win += b - a
                a = b
                if n_buf >= opts.shard_size:
                    flush()
        flush()
        for old in sorted(d.glob("shard_*.npz"))[n_shards:]:  # stale shards of an earlier, larger build
            old.unlink()
        minutes = {}
        for s in clips_in:
            for c, k in done[s.rel].get("class_frames", {}).items():
                minutes[c] = minutes.get(c, 0.0) + k / FPS / 60.0
        counts[name] = {"windows": n_win, "shards": n_shards, "clips": len(clips_in),
                        "frames": int(sum(done[s.rel].get("frames", 0) for s in clips_in)),
                        "class_minutes": {c: round(v, 4) for c, v in sorted(minutes.items())}}
    errs_b = [done[s.rel]["fit_err_before_cm"] for s in ok if done[s.rel].get("fit_err_before_cm") is not None]
    errs_a = [done[s.rel]["fit_err_after_cm"] for s in ok if done[s.rel].get("fit_err_after_cm") is not None]
    used = sorted({s.dataset for s in specs})
    clips_meta = {s.rel: {"split": split[s.rel], "dataset": s.dataset, "source": s.source, "style": s.style,
                          **{k: done.get(s.rel, {}).get(k) for k in ("frames", "windows", "segments", "floor_segments",
                                                                     "objects", "class_frames", "class_windows",
                                                                     "fit_err_before_cm", "fit_err_after_cm",
                                                                     "coverage", "error", "skipped", "seconds")}}
                  for s in specs}
    return {
        "format_version": FORMAT_VERSION,
        "distinct_texts": int(len(texts)),
        "fps": FPS, "window": WINDOW, "seed_frames": SEED_FRAMES, "segment": SEGMENT,
        "segment_stride": opts.segment_stride, "window_starts": list(opts.window_starts),
        "classes": list(L.LABELS), "counts": counts,
        "build_options": opts.to_dict(), "fingerprint": fp,
        "patch_db": {"n_patches": len(db), "per_source": db.counts(), "cell": db.cell,
                     **{k: db.meta.get(k) for k in ("seed", "max_slope_deg", "slope_percentile", "max_abs_height_m",
                                                    "pfnn_tries_per_map", "map_shapes_px", "map_share")}},
        "fit_error_cm": {"before_refinement_mean": _mean(errs_b), "after_refinement_mean": _mean(errs_a),
                         "note": "mean |f - h| over the contact samples of the best patch per segment, per-clip means "
                                 "averaged over clips"},
        "datasets": {k: DATASETS[k] for k in used},
        "clips": clips_meta,
        "split_rule": f"by clip: sha1('<seed>:<path>') < {opts.test_fraction} -> test",
        "shard_contract": "scenic_usd.data.shards (module doc)",
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "math": {"patch_pixel_centre": "x = (j - 63.5) * cell, y = (i - 63.5) * cell"},
    }
