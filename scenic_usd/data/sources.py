"""Which clips of ``shared/data`` go into the dataset, and how each becomes a 30 fps SMPL22 clip.

``discover_clips(source_dir)`` walks the three source folders (paths relative to the data root):

* ``pfnn/bvh/*.bvh`` (not ``rest.bvh``), labels from ``pfnn/labels/<clip>.gait[.gz]``;
* ``cmu/**/*.bvh``, except ``yuki-koyama_bvh11/scaled_*`` (the same takes rescaled);
* ``terrainrlsim/mocap_raw/**/*.bvh`` and ``terrainrlsim/motions/*.txt`` (DeepMimic JSON; the
  single-step ``motions/mocap/`` files, 18-28 frames, are too short for a 60-frame segment);
* ``clips/**/*.npz``: ready SMPL22 clips (``MotionClip.to_arrays`` saved with ``np.savez``;
  dataset "custom"), used as they are (resampled to 30 fps if needed); their own ``labels`` /
  ``texts`` are kept when present (labels must be ``motion.labels.LABELS`` names: the ten
  classes or "other").

Duplicates are left out: a ``*_mirror*`` file whose un-mirrored twin is there (mirror
augmentation makes that copy; keeping both would put the same motion twice, possibly in both
splits) and a ``*_wrist``/``*_wrists`` DeepMimic file whose wrist-less twin is there.

``load_clip(spec)``: importer (``motion.bvh.load_bvh`` / ``motion.deepmimic.load_deepmimic``),
``motion.retarget.retarget`` to SMPL22 at 30 fps, per-frame labels and texts
(``motion.labels.clip_labels``). The cgspeed MotionBuilder files (``chrystianosaraujo``) start
with an added T-pose frame, which is dropped. Looping DeepMimic clips shorter than a segment
are repeated (``tile_loop``) until they are.
"""

from __future__ import annotations

import functools
import math
import os
import re
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from scenic_usd.errors import InputError

__all__ = ["ClipSpec", "DATASETS", "SOURCES", "discover_clips", "load_clip", "tile_loop", "clip_key"]

DATASETS = {
    "pfnn": {
        "licence": "academic / non-commercial use only (pfnn/LICENSE.md: 'free for academic and non-commercial "
                   "purposes'; cite Holden, Komura, Saito, Phase-Functioned Neural Networks for Character Control, "
                   "SIGGRAPH 2017; commercial licences: contact the author)",
        "provenance": "edwardraymondhe/PFNN @ 369239ce5e04 (BVH, heightmap), labels @ db40e01ba833 "
                      "(= sreyafrancis/PFNN @ 61a50342b693)",
        "commercial_use": False,
    },
    "terrainrlsim": {
        "licence": "code: GNU LGPL-3.0 (terrainrlsim/license.txt); motion data: provenance and licence unknown "
                   "(no README or credit for the clips; some names follow the SFU mocap database)",
        "provenance": "Neo-X/TerrainRLSim @ 8fa55f5a6263",
        "commercial_use": None,
    },
    "custom": {
        "licence": "unknown: SMPL22 clips placed under clips/ by the user",
        "provenance": "clips/ folder of the source directory",
        "commercial_use": None,
    },
    "bandai": {
        "licence": "CC BY-NC 4.0 (Bandai Namco Research Inc.; non-commercial, derivatives allowed, attribution: "
                   "Kobayashi et al., Motion Capture Dataset for Practical Use of AI-based Motion Editing and "
                   "Stylization, arXiv 2306.08861)",
        "provenance": "BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset @ 74ead3ba1ae4 (dataset 1 complete, "
                      "1137 of 2902 dataset-2 files)",
        "commercial_use": False,
    },
    "lafan1": {
        "licence": "CC BY-NC-ND 4.0 (Ubisoft La Forge; non-commercial, no modified copies may be shared; cite Harvey "
                   "et al., Robust Motion In-Betweening, SIGGRAPH 2020)",
        "provenance": "20 LAFAN1 BVH files from HighTorque-Robotics/Mini-Pi-Plus_BeyondMimic @ 07630fd11c13 "
                      "(licence: ubisoft/ubisoft-laforge-animation-dataset @ 94084601bacd)",
        "commercial_use": False,
    },
    "samp": {
        "licence": "SAMP licence (Hassan et al., ICCV 2021): non-commercial research only, NO redistribution of the "
                   "data or data derived from it",
        "provenance": "mohamedhassanmus/SAMP @ ecca0c988c11 Unity MotionData assets, converted to AMASS-style npz "
                      "(samp/README.md)",
        "commercial_use": False,
        "redistributable": False,
    },
    "quaternius": {
        "licence": "CC0 1.0 (Quaternius Universal Animation Library, as re-exported by Mesh2Motion)",
        "provenance": "Mesh2Motion/mesh2motion-app @ 84752f68dd4a static/animations/human-base-animations.glb",
        "commercial_use": True,
    },
    "cmu": {
        "licence": "CMU Graphics Lab Motion Capture Database: free for research and commercial use "
                   "(mocap.cs.cmu.edu; acknowledge 'The data used in this project was obtained from mocap.cs.cmu.edu. "
                   "The database was created with funding from NSF EIA-0196217.')",
        "provenance": "yuki-koyama/bvh11 @ c9072174fe89, chrystianosaraujo/motion-viewer @ 6d7ca60c300f, "
                      "Przestr/motion-capture @ c200c31036a2 (cgspeed / amc2bvh conversions; cmu_more/ from the "
                      "last two)",
        "commercial_use": True,
    },
}


@dataclass(frozen=True)
class ClipSpec:
    rel: str  # posix path relative to the data root (+ "#variant" for derived clips): the clip's id
    path: str
    kind: str  # "bvh", "deepmimic", "clip", "gltf", "samp" or "stairs"
    dataset: str  # a DATASETS key
    gait: str | None = None  # PFNN .gait labels
    drop_first: int = 0  # source frames to drop (added T-pose)
    source: str = ""  # the sources/--skip-source group ("pfnn", "bandai", "stairs", ...)
    variant: str = ""  # glTF animation name; stairs "up"/"down"
    style: str = ""  # canonical style (Bandai, Michael Jackson, zombie), "" when none
    split_key: str = ""  # clips with one key share a split (a stairs clip follows its walk)

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def split_id(self) -> str:
        return self.split_key or self.rel


def clip_key(rel: str) -> str:
    """A file-name-safe id for a clip (its relative path with separators replaced)."""
    stem = rel
    for suffix in (".gz", ".bvh", ".txt", ".npz", ".glb"):
        stem = stem[: -len(suffix)] if stem.lower().endswith(suffix) else stem
    return re.sub(r"[^A-Za-z0-9_.-]+", "__", stem.replace("#", "__"))


def _twin_exists(p: Path, pattern: str) -> bool:
    m = re.search(pattern, p.name.split(".")[0])
    if not m:
        return False
    stem = p.name.split(".")[0]
    twin = stem[: m.start()] + stem[m.end():]
    return (p.parent / (twin + p.name[len(stem):])).exists()


def _bvhs(folder: Path, recursive: bool = True) -> list[Path]:
    """``*.bvh`` and ``*.bvh.gz`` below ``folder``, sorted."""
    g = folder.rglob if recursive else folder.glob
    return sorted([*g("*.bvh"), *g("*.bvh.gz")])


def _style_of(rel: str) -> str:
    from scenic_usd.motion.style_texts import bandai_fields

    name = rel.rsplit("/", 1)[-1]
    if name.startswith("dataset-"):
        return bandai_fields(name)["style"]
    if re.search(r"(^|/)131_0[123]", rel):
        return "michael-jackson"
    if "zombie" in name:
        return "zombie"
    return ""


# --------------------------------------------------------------------------- sources
# Each source is one small function from the data root to its clip specs; SOURCES names them
# in build order, and ``--skip-source`` switches any of them off.


def _pfnn(root: Path) -> list[dict]:
    from scenic_usd.motion.labels import find_pfnn_gait

    out = []
    for p in _bvhs(root / "pfnn" / "bvh", recursive=False):
        if p.name.split(".")[0] == "rest":
            continue
        g = find_pfnn_gait(p)
        out.append(dict(path=p, kind="bvh", dataset="pfnn", gait=None if g is None else str(g)))
    return out


def _cmu(root: Path) -> list[dict]:
    out = []
    for p in _bvhs(root / "cmu"):
        if p.name.startswith("scaled_"):
            continue
        out.append(dict(path=p, kind="bvh", dataset="cmu", drop_first=1 if "chrystianosaraujo" in p.as_posix() else 0))
    for p in _bvhs(root / "cmu_more", recursive=False):  # cgspeed 01_*: frame 0 is an added T-pose
        out.append(dict(path=p, kind="bvh", dataset="cmu", drop_first=1 if p.name.startswith("01_") else 0))
    return out


def _terrainrlsim(root: Path) -> list[dict]:
    out = [dict(path=p, kind="bvh", dataset="terrainrlsim") for p in _bvhs(root / "terrainrlsim" / "mocap_raw")]
    for p in sorted((root / "terrainrlsim" / "motions").glob("*.txt")):
        if not _twin_exists(p, r"_wrists?(?=$|_)"):
            out.append(dict(path=p, kind="deepmimic", dataset="terrainrlsim"))
    return out


def _bandai(root: Path) -> list[dict]:
    return [dict(path=p, kind="bvh", dataset="bandai") for p in _bvhs(root / "bandai" / "dataset")]


def _lafan1(root: Path) -> list[dict]:
    return [dict(path=p, kind="bvh", dataset="lafan1") for p in _bvhs(root / "lafan1", recursive=False)]


def _samp(root: Path) -> list[dict]:
    return [dict(path=p, kind="samp", dataset="samp") for p in sorted((root / "samp").glob("*.npz"))]


def _quaternius(root: Path) -> list[dict]:
    files = sorted((root / "quaternius_ual").glob("*.gl[bt]*"))
    if not files:
        return []
    from scenic_usd.motion.gltf import read_gltf
    from scenic_usd.motion.labels import UAL_CLIPS

    out = []
    for p in files:  # the animations labels.UAL_CLIPS describes (static poses and duplicates are left out)
        names = {a.name for a in read_gltf(p).gltf.animations}
        out += [dict(path=p, kind="gltf", dataset="quaternius", variant=n) for n in sorted(names & set(UAL_CLIPS))]
    return out


STAIRS_WALKS = r"bandai/.*/dataset-\d_walk_[a-z-]+_\d{3}\.bvh"  # straight walks in every style


def _stairs(root: Path) -> list[dict]:
    """One stair clip per straight Bandai walk, up or down by the walk's hash (``data.stairs``)."""
    out = []
    for p in _bvhs(root / "bandai" / "dataset"):
        rel = p.relative_to(root).as_posix()
        if re.search(STAIRS_WALKS, rel):
            direction = "up" if zlib.crc32(rel.encode()) % 2 == 0 else "down"
            out.append(dict(path=p, kind="stairs", dataset="bandai", variant=direction, split_key=rel))
    return out


def _custom(root: Path) -> list[dict]:
    return [dict(path=p, kind="clip", dataset="custom") for p in sorted((root / "clips").rglob("*.npz"))]


SOURCES = {"pfnn": _pfnn, "cmu": _cmu, "terrainrlsim": _terrainrlsim, "bandai": _bandai, "lafan1": _lafan1,
           "samp": _samp, "quaternius": _quaternius, "stairs": _stairs, "custom": _custom}


def discover_clips(source_dir: str | os.PathLike, include_mirrors: bool = False,
                   skip: tuple[str, ...] | list[str] = ()) -> list[ClipSpec]:
    """All usable clips under ``source_dir`` (sorted by id); InputError when none.

    ``skip``: ``SOURCES`` names to leave out.
    """
    root = Path(source_dir)
    if not root.is_dir():
        raise InputError(root, "source directory does not exist")
    unknown = sorted(set(skip) - set(SOURCES))
    if unknown:
        raise InputError("--skip-source", f"unknown source(s) {', '.join(unknown)}; known: {', '.join(SOURCES)}")
    specs: list[ClipSpec] = []
    for name, find in SOURCES.items():
        if name in skip:
            continue
        for d in find(root):
            p = Path(d.pop("path"))
            if not include_mirrors and _twin_exists(p, r"_mirror"):
                continue
            rel = p.relative_to(root).as_posix()
            if d.get("variant"):
                rel = f"{rel}#{d['variant']}"
            style = _style_of(rel) if d["kind"] != "stairs" else _style_of(p.name)
            specs.append(ClipSpec(rel, str(p), source=name, style=style, **d))
    if not specs:
        raise InputError(root, "no motion clips found (expected pfnn/bvh, cmu, terrainrlsim, bandai, lafan1, samp, "
                               "quaternius_ual or clips/*.npz below it)")
    specs.sort(key=lambda s: s.rel)
    return specs


def _heading(rot0: np.ndarray) -> np.ndarray:
    """Yaw (radians) of each pelvis global rotation (its local +X projected on the ground)."""
    fwd = rot0[:, :, 0]
    return np.arctan2(fwd[:, 1], fwd[:, 0])


def tile_loop(clip, min_frames: int):
    """Repeat a looping clip (last frame = first frame moved) until it has ``min_frames`` frames.

    Each repeat is the cycle moved by the cycle's own change of heading (about Z) and of
    horizontal position, composed k times, so turning loops keep turning.
    """
    from scenic_usd.motion.clip import MotionClip

    t = clip.num_frames
    if t >= min_frames or t < 3:
        return clip
    cyc = t - 1  # the last frame repeats the first
    dyaw = float(np.angle(np.exp(1j * (_heading(clip.local_rot[[-1], 0]) - _heading(clip.local_rot[[0], 0]))))[0])
    pos, rot = clip.root_pos, clip.local_rot
    p0 = pos[0].copy()
    r_pos, r_rot = [pos[:cyc]], [rot[:cyc]]
    total, k = cyc, 1
    while total < min_frames:
        a = k * dyaw
        c, s = math.cos(a), math.sin(a)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        rp = (pos[:cyc] - p0) @ rz.T + _repeat_offset(pos, k, dyaw, p0)
        rp[:, 2] = pos[:cyc, 2]
        rr = rot[:cyc].copy()
        rr[:, 0] = rz @ rr[:, 0]
        r_pos.append(rp)
        r_rot.append(rr)
        total += cyc
        k += 1
    n = total
    reps = k

    def tile(v):
        return None if v is None else np.concatenate([v[:cyc]] * reps)[:n]

    meta = dict(clip.meta, tiled_loop=reps)
    return MotionClip(np.concatenate(r_pos)[:n], np.concatenate(r_rot)[:n], clip.fps, tile(clip.contacts),
                      tile(clip.labels), tile(clip.texts), clip.name, clip.source, meta)


def _repeat_offset(pos: np.ndarray, k: int, dyaw: float, p0: np.ndarray) -> np.ndarray:
    """Start position of repeat k: p0 + sum_{m<k} Rz(m dyaw) (p_last - p0), horizontal only."""
    d = pos[-1] - p0
    d[2] = 0.0
    off = p0.copy()
    for m in range(k):
        c, s = math.cos(m * dyaw), math.sin(m * dyaw)
        off = off + np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], 0.0])
    return off


def load_clip(spec: ClipSpec, fps: float = 30.0, min_frames: int = 60):
    """The clip as a retargeted SMPL22 ``MotionClip`` at ``fps`` with labels, texts and contacts.

    Returns (clip, info dict). Looping DeepMimic and glTF clips shorter than ``min_frames`` are
    tiled. ``clip.meta["terrain"]`` says how the build gives it ground: "fit" (patch database
    search) or "floor" (the flat floor at z = 0 plus the terrain boxes of ``meta["objects"]``,
    a list of ``data.objects.ObjectTrack`` dicts in the clip's frame).
    """
    if spec.kind == "clip":
        return _load_ready_clip(spec, fps)
    loader = _LOADERS.get(spec.kind)
    if loader is None:
        raise InputError(spec.path, f"unknown clip kind {spec.kind!r}")
    clip, info = loader(spec, fps, min_frames)
    clip.name = clip.source = spec.rel
    clip.meta.setdefault("terrain", "fit")
    clip.meta.setdefault("objects", [])
    if spec.style:
        clip.meta["style"] = spec.style
    info.setdefault("frames", clip.num_frames)
    return clip, info


def _retarget_source(spec: ClipSpec, fps: float):
    """BVH / DeepMimic -> retargeted clip at ``fps`` (the added T-pose frame dropped)."""
    from scenic_usd.motion.retarget import retarget

    if spec.kind in ("bvh", "stairs"):
        from scenic_usd.motion.bvh import load_bvh

        src = load_bvh(spec.path)
    else:
        from scenic_usd.motion.deepmimic import load_deepmimic

        src = load_deepmimic(spec.path)
    src_fps = float(src.fps)
    if spec.drop_first and src.num_frames > spec.drop_first + 1:
        src = src.slice(spec.drop_first, src.num_frames)
    clip, report = retarget(src, fps=fps)
    return src, clip, {"retarget": report.summary(), "src_fps": src_fps}


def _load_mocap(spec: ClipSpec, fps: float, min_frames: int):
    from scenic_usd.motion.labels import clip_labels

    src, clip, info = _retarget_source(spec, fps)
    if spec.dataset == "lafan1":
        return _lafan1_clip(spec, clip, info)
    clip.labels, clip.texts = clip_labels(spec.rel, clip, spec.gait, info["src_fps"])
    if spec.kind == "deepmimic" and bool(src.meta.get("loop")) and clip.num_frames < min_frames:
        clip = tile_loop(clip, min_frames)
        info["tiled_to"] = clip.num_frames
    return clip, info


def _lafan1_clip(spec: ClipSpec, clip, info):
    """LAFAN1: per-frame labels from the motion; obstacle clips keep the boxes they climb."""
    from scenic_usd.data import obstacles

    family = re.sub(r"\d*_subject\d+$", "", Path(spec.path).name.split(".")[0])
    clip, floor = obstacles.on_floor(clip)
    tracks = obstacles.fit_obstacles(clip) if family == "obstacles" else []
    clip.labels, clip.texts = obstacles.lafan_frame_labels(clip, family, tracks, seed=spec.rel)
    clip.meta["objects"] = [t.to_dict() for t in tracks]
    # only the obstacle course is walked on uneven ground; the floor clips crawl, lie and fall on it
    clip.meta["terrain"] = "fit" if family in ("obstacles", "walk") else "floor"
    info.update(family=family, floor_shift_m=floor, obstacles=len(obstacles.unique_boxes(tracks)))
    return clip, info


def _load_samp(spec: ClipSpec, fps: float, min_frames: int):
    """SAMP: the AMASS path, per-frame sit/lie phases, and the seat / sofa boxes the motion implies."""
    from scenic_usd.data import interaction

    clip = interaction.load_samp(spec.path)  # floor moved to z = 0, labels and texts from the phases
    phases = [tuple(p) for p in clip.meta["samp"]["phases"]]
    tracks = interaction.fit_interaction_objects(clip, phases)
    if abs(clip.fps - fps) > 1e-9:
        raise InputError(spec.path, f"SAMP clips are {fps:g} fps; this one is {clip.fps:g}")
    clip.meta["objects"] = [t.to_dict() for t in tracks]
    clip.meta["terrain"] = "floor"  # the capture room's floor; the seat is an object, not terrain
    return clip, {"object": clip.meta["samp"]["object"], "phases": len(phases)}


LOOP_SECONDS = 8.0  # glTF loops (1-3 s each) are repeated into clips this long


@functools.lru_cache(maxsize=2)
def _gltf_clips(path: str, fps: float, min_frames: int) -> dict:
    """Every moving animation of a glTF file, retargeted once per worker process."""
    from scenic_usd.motion.gltf import gltf_clips

    seconds = max(LOOP_SECONDS, min_frames / fps)
    return {c.source.rsplit("#", 1)[-1]: c for c in gltf_clips(path, fps=fps, min_seconds=seconds)}


def _load_gltf(spec: ClipSpec, fps: float, min_frames: int):
    from scenic_usd.motion.labels import clip_labels

    clips = _gltf_clips(spec.path, fps, min_frames)
    if spec.variant not in clips:
        raise InputError(spec.path, f"no moving animation named {spec.variant!r}")
    clip = clips[spec.variant].copy()
    clip.labels, clip.texts = clip_labels(spec.rel, clip)
    clip.meta["terrain"] = "floor"
    return clip, {"animation": spec.variant}


STAIRS_MAX_FRAMES = 150  # the walking stretch warped onto one flight (5 s at 30 fps)


def _load_stairs(spec: ClipSpec, fps: float, min_frames: int):
    """A straight walk warped onto a flight of stairs (``data.stairs``), up or down.

    The longest stretch of the walk without standing (at most ``STAIRS_MAX_FRAMES``) is turned
    to walk along +X with its floor at z = 0, as ``stairs.random_stair_warp`` expects. Texts
    join the flight's phrasing and the walk's style ("... the stairs like an elderly person").
    """
    from scenic_usd.data import stairs
    from scenic_usd.data.fitting import to_frame
    from scenic_usd.data.obstacles import floor_height
    from scenic_usd.motion.labels import mask_runs, stand_frames
    from scenic_usd.motion.style_texts import STYLES

    _, walk, info = _retarget_source(spec, fps)
    moving = ~stand_frames(walk.root_pos, walk.fps)
    a, b = max(mask_runs(moving), key=lambda r: r[1] - r[0], default=(0, 0))
    if b - a < min_frames:
        raise InputError(spec.path, f"no walking stretch of {min_frames} frames to put on stairs")
    mid = (a + b) // 2
    a, b = max(a, mid - STAIRS_MAX_FRAMES // 2), min(b, mid + STAIRS_MAX_FRAMES // 2)
    walk = walk.slice(a, b)
    d = walk.root_pos[-1, :2] - walk.root_pos[0, :2]
    walk = to_frame(walk, walk.root_pos[0, :2], math.atan2(d[1], d[0]), floor_height(walk))
    rng = np.random.default_rng(zlib.crc32(spec.rel.encode()))
    clip, boxes, winfo = stairs.random_stair_warp(walk, rng, direction=1 if spec.variant == "up" else -1)
    _, _, adv = STYLES.get(spec.style, ("", "", ""))
    if adv:
        clip.texts = np.char.add(clip.texts.astype(str), f" {adv}")
    clip.meta["objects"] = [{"box": bx.to_dict(), "start": 0, "end": clip.num_frames} for bx in boxes]
    clip.meta["terrain"] = "floor"
    info.update(frames_used=[int(a), int(b)], steps=len(boxes),
                **{k: winfo[k] for k in ("direction", "net_height", "unresolved") if k in winfo})
    return clip, info


_LOADERS = {"bvh": _load_mocap, "deepmimic": _load_mocap, "samp": _load_samp, "gltf": _load_gltf,
            "stairs": _load_stairs}


def _load_ready_clip(spec: ClipSpec, fps: float):
    from scenic_usd.motion.labels import LABELS, clip_labels
    from scenic_usd.motion.clip import MotionClip

    try:
        with np.load(spec.path, allow_pickle=False) as z:
            clip = MotionClip.from_arrays({k: z[k] for k in z.files})
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(spec.path, f"not a MotionClip .npz ({exc})") from None
    if abs(clip.fps - fps) > 1e-9:
        clip = clip.resample(fps)
    clip.name = clip.source = spec.rel
    if clip.labels is None or clip.texts is None:
        labels, texts = clip_labels(spec.rel, clip)
        clip.labels = clip.labels if clip.labels is not None else labels
        clip.texts = clip.texts if clip.texts is not None else texts
    bad = sorted(set(clip.labels.tolist()) - set(LABELS))
    if bad:
        raise InputError(spec.path, f"unknown labels {bad}; known: {', '.join(LABELS)}")
    return clip, {"frames": clip.num_frames, "src_fps": fps}
