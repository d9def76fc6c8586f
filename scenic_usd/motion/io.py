"""``load_motion(path, **opts) -> MotionClip``: one entry point for every motion file we read.

Dispatch (on the extension, then on the content):

========================  ==============================================================
``.bvh``                  ``bvh.load_bvh`` -> ``retarget.retarget`` (joint map detected)
``.txt`` / ``.json``      DeepMimic JSON -> ``deepmimic.load_deepmimic`` -> ``retarget``
``.npz``                  AMASS (has ``poses``) -> ``smpl_params.load_amass``; a clip shard
                          written from ``MotionClip.to_arrays`` (has ``local_rot``) -> as is
``.pkl`` / ``.pickle``    ``smpl_params.load_smpl_pickle`` (HPS, SCENIC segment, LaserHuman),
                          through the restricted unpickler
``.glb`` / ``.gltf``      (and their ``.gz``) ``gltf.load_gltf_animations`` -> ``gltf.source_to_clip``:
                          the first non-static animation, or ``animation=`` (name or index)
========================  ==============================================================

Options (all keyword): ``fps`` output rate (30; None keeps the source's), ``scale`` / ``up`` /
``source_fps`` for BVH (see ``bvh``), ``joint_map`` and ``rest`` for retargeting,
``tpose_frame`` ("auto": the chrystianosaraujo CMU files, whose frame 0 is an added T-pose,
use it as the rest pose and drop it; an int or None to choose), ``character`` for DeepMimic,
``trust_pickle``, ``labels`` (True: PFNN per-frame gait labels when the ``.gait`` is found,
else the clip-name class; False: none), ``texts`` (True: per-frame texts from the labels,
seeded by the clip name), ``contacts`` (True), ``animation`` and ``root_motion`` for glTF
(see ``gltf.in_place_root_motion``; "auto").

The retarget report (``retarget.RetargetReport`` as a dict) goes to ``clip.meta["report"]``.
"""

from __future__ import annotations

import os
import re
import zlib
from dataclasses import asdict
from pathlib import Path

import numpy as np

from scenic_usd.errors import InputError
from scenic_usd.motion.clip import MotionClip

__all__ = ["load_motion", "LEADING_TPOSE_FOLDERS"]

LEADING_TPOSE_FOLDERS = (r"cmu/chrystianosaraujo_motion-viewer/",)  # frame 0 = added T-pose (data README)


def _attach_labels(clip: MotionClip, labels_opt, texts_opt) -> MotionClip:
    from scenic_usd.motion.labels import clip_label, frame_texts

    if labels_opt and clip.labels is None:
        lab = clip_label(clip.source or clip.name)
        if lab is not None:
            clip.labels = np.full(clip.num_frames, lab, dtype="<U16")
    if texts_opt and clip.labels is not None and clip.texts is None:
        seed = zlib.crc32((clip.name or "").encode("utf-8"))
        clip.texts = frame_texts(clip.labels, seed)
    return clip


def _retargeted(src, opts: dict, labels=None, skip: int = 0) -> MotionClip:
    from scenic_usd.motion.retarget import retarget

    clip, report = retarget(src, joint_map=opts.get("joint_map"), rest=opts.get("rest", "zero"),
                            fps=opts.get("fps", 30.0), compute_contacts=opts.get("contacts", True), labels=labels,
                            skip_frames=skip)
    clip.meta["report"] = asdict(report)
    return clip


def load_motion(path: str | os.PathLike, **opts) -> MotionClip:
    """Read any supported motion file as an SMPL22 ``MotionClip`` (see the module doc)."""
    where = os.fspath(path)
    p = Path(where)
    if not p.is_file():
        raise InputError(where, "no such file")
    ext = p.suffix.lower()
    labels_opt = opts.get("labels", True)
    texts_opt = opts.get("texts", True)
    fps = opts.get("fps", 30.0)
    known = {"fps", "scale", "up", "source_fps", "joint_map", "rest", "tpose_frame", "character", "trust_pickle",
             "labels", "texts", "contacts", "fix_amc2bvh_fps", "animation", "root_motion"}
    unknown = set(opts) - known
    if unknown:
        raise TypeError(f"load_motion: unknown option(s) {', '.join(sorted(unknown))}")

    if p.name.lower().endswith((".glb", ".gltf", ".glb.gz", ".gltf.gz")):
        from scenic_usd.motion.gltf import pick_animation, source_to_clip

        src = pick_animation(where, opts.get("animation"))
        clip, report = source_to_clip(src, fps=fps, min_seconds=0.0, root_motion=opts.get("root_motion", "auto"),
                                      joint_map=opts.get("joint_map"), compute_contacts=opts.get("contacts", True))
        clip.source = f"{where}#{src.name}"
        return _attach_labels(clip, labels_opt, texts_opt)

    if ext == ".bvh":
        from scenic_usd.motion.bvh import load_bvh
        from scenic_usd.motion.labels import find_pfnn_gait, pfnn_frame_labels, read_pfnn_gait

        src = load_bvh(where, scale=opts.get("scale", "auto"), up=opts.get("up", "y"), fps=opts.get("source_fps"),
                       fix_amc2bvh_fps=opts.get("fix_amc2bvh_fps", True))
        labels = None
        if labels_opt:
            gait = find_pfnn_gait(where)
            if gait is not None:
                lab = pfnn_frame_labels(read_pfnn_gait(gait), p.name)
                if len(lab) >= src.num_frames:
                    labels = lab[: src.num_frames]
                    src.meta["labels_from"] = str(gait)
                else:
                    src.meta["warnings"].append(f"{gait.name} has {len(lab)} rows for {src.num_frames} frames: ignored")
        tpose = opts.get("tpose_frame", "auto")
        if tpose == "auto":
            posix = p.resolve().as_posix()
            tpose = 0 if any(re.search(pat, posix) for pat in LEADING_TPOSE_FOLDERS) else None
        skip = 0
        if tpose is not None and src.num_frames > int(tpose) + 1:
            # the T-pose frame is the rest pose, and not part of the performance: drop it
            opts = dict(opts, rest=opts.get("rest", int(tpose)))
            skip = int(tpose) + 1
        clip = _retargeted(src, opts, labels, skip)
        if skip:
            clip.meta["tpose_frame_dropped"] = int(tpose)
        return _attach_labels(clip, labels_opt, texts_opt)

    if ext in (".txt", ".json"):
        from scenic_usd.motion.deepmimic import load_deepmimic

        src = load_deepmimic(where, character=opts.get("character"), fps=opts.get("source_fps"))
        return _attach_labels(_retargeted(src, opts), labels_opt, texts_opt)

    if ext == ".npz":
        try:
            with np.load(where, allow_pickle=False) as z:
                keys = set(z.files)
                arrays = {k: z[k] for k in z.files} if "local_rot" in keys else None
        except (OSError, ValueError, EOFError) as e:
            raise InputError(where, f"not a readable npz ({type(e).__name__}: {e})") from None
        if arrays is not None:
            clip = MotionClip.from_arrays(arrays)
        elif "poses" in keys:
            from scenic_usd.motion.smpl_params import load_amass

            clip = load_amass(where, up=opts.get("up", "z"))
        else:
            raise InputError(where,
                             f"npz is neither AMASS (poses, trans) nor a clip shard (keys: {', '.join(sorted(keys))})")
    elif ext in (".pkl", ".pickle"):
        from scenic_usd.motion.smpl_params import load_smpl_pickle

        clip = load_smpl_pickle(where, fps=opts.get("source_fps"), up=opts.get("up"),
                                trust=opts.get("trust_pickle", False))
    else:
        raise InputError(where, f"unsupported motion file type {ext or '(none)'!r} (bvh, txt/json, npz, pkl, glb/gltf)")
    if fps is not None and abs(clip.fps - fps) > 1e-9:
        clip = clip.resample(fps)
    if opts.get("contacts", True) and clip.contacts is None:
        clip.compute_contacts()
    return _attach_labels(clip, labels_opt, texts_opt)
