"""Action labels and texts: PFNN per-frame gaits, clip-name labels, the paper's ten classes.

Classes: SCENIC's ten (stand, walk, run, crouch, climb, jump, hop, balance, zombie, push) and
what the larger data adds: sit and lie (SAMP), crawl (LAFAN1 ground clips, PFNN's crawl gait),
turn and wave (Bandai Namco contents).

PFNN ``.gait`` files (data README, ``pfnn/labels``): one row per 120 fps BVH frame, 8 columns
``stand, walk, jog, run, crouch, jump, crawl, unknown``; the first 7 sum to 1 and cross-fade
between key labels, column 8 is an independent 0/1 flag (``scol``/``ecol`` spans). Most are
stored gzip-compressed (``.gait.gz``). A frame's class is the argmax of the first 7 columns,
mapped by ``PFNN_TO_CLASS`` (jog and run -> run, as PFNN's own ``generate_database.py`` merges
them; crawl is its own class since LAFAN1 gives it real data); the flag column is kept apart. PFNN's only balance-beam
clip (``WalkingUpSteps06_000``, terrain type "beam") has its walking frames relabelled
``balance`` (``beam_as_balance``).

Other sources only have clip-level descriptions (file names, CMU index descriptions in the data
README): ``clip_label`` maps them with ``CLIP_RULES``. ``COVERAGE`` is the table of which classes
each source provides; ``coverage_seconds`` measures it on the data.

Texts: ``PHRASES`` holds several phrasings per class; ``text_for(label, rng)`` picks one
deterministically from a seed or ``numpy.random.Generator``; ``frame_texts`` gives each run of
equal labels one phrase.

Dataset labels (``clip_labels``, used by ``scenic_usd.data``): the vocabulary is ``LABELS`` =
the ten ``CLASSES`` plus ``OTHER`` (``"other"``), the label of motion outside the ten (flips,
cartwheels, dances, kicks, punches, rolls, get-ups, a baseball pitch, and clips no rule
recognises). ``"other"`` frames keep their clip description as text (``CLIP_DESCRIPTIONS``,
e.g. ``"a person does a backflip"``; ``OTHER_TEXT`` when a clip has none), so text conditioning
still learns them; dataset statistics list them as ``"other"``. ``clip_labels`` gives per-frame
(labels, texts) for a clip at its own fps:

* PFNN clips with a ``.gait``: the nearest 120 fps gait row of each frame, mapped onto the ten
  (``pfnn_frame_labels``), texts from ``frame_texts``.
* Other clips: one clip-level label (``CLIP_DESCRIPTIONS`` first, then ``clip_label`` on the file
  name, else ``"other"``); the clip's description is the text when there is one, else a phrasing
  from ``PHRASES``. For walk/run clips, frames where the smoothed horizontal pelvis speed stays
  below ``STAND_SPEED`` (0.15 m/s) for at least half a second become ``stand`` ("Start Walk
  Stop" clips start and end standing).

Phrasings are chosen with an rng seeded from the clip path (``zlib.crc32``), so a rebuild gives
the same texts; ``MotionClip.mirror`` swaps left/right in them.
"""

from __future__ import annotations

import os
import re
import zlib
from pathlib import Path

import numpy as np

from scenic_usd.errors import InputError
from scenic_usd.io.compressed import read_bytes

__all__ = ["CLASSES", "OTHER", "LABELS", "OTHER_TEXT", "STAND_SPEED", "CLIP_DESCRIPTIONS", "PFNN_GAIT_COLUMNS", "PFNN_TO_CLASS", "CLIP_RULES", "UAL_CLIPS", "UAL_SKIP", "COVERAGE", "MISSING_CLASSES", "PHRASES",
           "read_pfnn_gait", "pfnn_frame_labels", "find_pfnn_gait", "clip_label", "text_for", "frame_texts",
           "label_segments", "mask_runs", "coverage_seconds", "clip_description", "clip_labels", "stand_frames"]

CLASSES = ("stand", "walk", "run", "crouch", "climb", "jump", "hop", "balance", "zombie", "push",
           "sit", "lie", "crawl", "turn", "wave")
OTHER = "other"  # motion outside the ten (flips, cartwheels, dances, kicks, ...); keeps its description
LABELS = CLASSES + (OTHER,)  # the dataset vocabulary (ids stable across builds)
OTHER_TEXT = "a person moves"  # an "other" clip without a description
STAND_SPEED = 0.15  # m/s, smoothed horizontal pelvis speed below which walk/run frames are "stand"
_LOCOMOTION = {"walk", "run"}
PFNN_GAIT_COLUMNS = ("stand", "walk", "jog", "run", "crouch", "jump", "crawl", "unknown")
PFNN_TO_CLASS = {"stand": "stand", "walk": "walk", "jog": "run", "run": "run", "crouch": "crouch",
                 "jump": "jump", "crawl": "crawl"}
PFNN_BEAM_CLIPS = ("WalkingUpSteps06_000",)  # generate_database.py terrain type "beam"

# (regex on the file stem, class or None) -- first match wins. None = a motion outside the ten.
CLIP_RULES: tuple[tuple[str, str | None], ...] = (
    (r"zombie", "zombie"),
    (r"balance", "balance"),
    (r"push|pull", "push"),
    (r"climb|stairs", "climb"),
    (r"(^|_)hop|^131_03$", "hop"),
    (r"flip|cartwheel|roll|spin|dance|kick|punch|jab|pitch|getup|helicopter", None),
    (r"jump|^13_\d+$|^16_\d+$|^02_04$", "jump"),
    (r"crawl", "crawl"),
    (r"crouch|sneak", "crouch"),
    (r"run|jog", "run"),
    (r"walk|^03_\d+$|^131_0[12]$", "walk"),
    (r"stand|idle", "stand"),
)

# (regex on the posix path relative to the data root, label in LABELS, description) -- first match
# wins; checked before CLIP_RULES. The description is the text of the clip's frames.
CLIP_DESCRIPTIONS: tuple[tuple[str, str, str], ...] = (
    (r"cmu/Przestr_motion-capture/13_(11|13|32)", "jump", "a person jumps forward"),
    (r"cmu/chrystianosaraujo_motion-viewer/02_04", "jump", "a person jumps and keeps balance"),
    (r"cmu/chrystianosaraujo_motion-viewer/03_", "walk", "a person walks on uneven terrain"),
    (r"cmu/yuki-koyama_bvh11/131_0[12]", "walk", "a person walks in a Michael Jackson style"),
    (r"cmu/yuki-koyama_bvh11/131_03", "hop", "a person hops in a Michael Jackson style"),
    (r"RunTurnLeft|run_left_turn", "run", "a person runs and turns left"),
    (r"RunTurnRight|run_right_turn", "run", "a person runs and turns right"),
    (r"RunTurnAround", "run", "a person runs and turns around"),
    (r"RunTurnChangeDirection", "run", "a person runs and changes direction"),
    (r"CircularRun|run_circle", "run", "a person runs in a circle"),
    (r"Jogging", "run", "a person jogs in a circle"),
    (r"zombie_walk", "zombie", "a person walks like a zombie"),
    (r"balance_beam", "balance", "a person walks along a balance beam"),
    (r"crawl", "crawl", "a person crawls on all fours"),
    (r"cmu_more/01_01", "jump", "a person does forward jumps on a playground and turns around"),
    (r"cmu_more/01_(0[2-9]|1[0-4])", "climb", "a person climbs on playground equipment"),
    (r"cmu_more/1[34]_", "jump", "a person jumps up to grab something"),
    (r"baseball_pitch", OTHER, "a person pitches a baseball"),
    (r"backflip", OTHER, "a person does a backflip"),
    (r"frontflip", OTHER, "a person does a front flip"),
    (r"sideflip", OTHER, "a person does a side flip"),
    (r"cartwheel", OTHER, "a person does a cartwheel"),
    (r"getup_facedown", OTHER, "a person gets up from lying face down"),
    (r"getup_faceup", OTHER, "a person gets up from lying on the back"),
    (r"helicopter", OTHER, "a person breakdances"),
    (r"dance", OTHER, "a person dances"),
    (r"spinkick", OTHER, "a person does a spin kick"),
    (r"jab|punch", OTHER, "a person punches"),
    (r"kick", OTHER, "a person kicks"),
    (r"roll", OTHER, "a person rolls on the ground"),
    (r"spin", OTHER, "a person spins around"),
)

# Quaternius UAL glTF clips (``quaternius_ual/<file>#<animation>``): the animation name -> (label,
# description). Animations not listed (static poses, in-place duplicates of a root-motion clip,
# swimming, an airborne loop without vertical motion) are not used (``UAL_SKIP``).
UAL_CLIPS: dict[str, tuple[str, str]] = {
    "Crouch_Fwd_Loop": ("crouch", "a person walks forward in a low crouch"),
    "Crouch_Idle_Loop": ("crouch", "a person stays crouched low"),
    "Dance_Loop": (OTHER, "a person dances in place"),
    "Death01": ("lie", "a person collapses and ends lying on the ground"),
    "Driving_Loop": ("sit", "a person sits and steers a vehicle"),
    "Fixing_Kneeling": ("crouch", "a person kneels to work on the ground and stands up"),
    "Hit_Chest": (OTHER, "a person flinches from a hit to the chest"),
    "Hit_Head": (OTHER, "a person recoils from a blow to the head"),
    "Idle_Loop": ("stand", "a person stands idle"),
    "Idle_Talking_Loop": ("stand", "a person stands talking with hand gestures"),
    "Idle_Torch_Loop": ("stand", "a person stands holding up a torch"),
    "Interact": (OTHER, "a person reaches out to interact with something"),
    "Jog_Fwd_Loop": ("run", "a person runs forward"),
    "Jump_Land": ("jump", "a person lands from a jump"),
    "Jump_Start": ("jump", "a person crouches and jumps up"),
    "PickUp_Table": (OTHER, "a person picks something up from a table"),
    "Pistol_Idle_Loop": ("stand", "a person stands holding a pistol"),
    "Pistol_Reload": (OTHER, "a person reloads a pistol"),
    "Pistol_Shoot": (OTHER, "a person fires a pistol"),
    "Punch_Cross": (OTHER, "a person throws a cross punch"),
    "Punch_Enter": (OTHER, "a person raises fists into a fighting stance"),
    "Punch_Jab": (OTHER, "a person jabs"),
    "Push_Loop": ("push", "a person leans forward and pushes something heavy"),
    "Roll_RM": (OTHER, "a person dives forward into a roll"),
    "Sitting_Enter": ("sit", "a person sits down"),
    "Sitting_Exit": ("sit", "a person stands up from a seat"),
    "Sitting_Idle_Loop": ("sit", "a person sits still"),
    "Sitting_Talking_Loop": ("sit", "a person sits and talks, gesturing"),
    "Spell_Simple_Enter": (OTHER, "a person raises a hand to cast a spell"),
    "Spell_Simple_Exit": (OTHER, "a person lowers a casting hand"),
    "Spell_Simple_Idle_Loop": ("stand", "a person stands with a hand raised, ready to cast"),
    "Spell_Simple_Shoot": (OTHER, "a person casts a spell forward"),
    "Sprint_Loop": ("run", "a person sprints forward"),
    "Sword_Attack_RM": (OTHER, "a person lunges forward with a sword slash"),
    "Sword_Idle": ("stand", "a person stands in a sword-ready stance"),
    "Walk_Formal_Loop": ("walk", "a person walks forward upright and stiffly"),
    "Walk_Loop": ("walk", "a person walks forward"),
}
UAL_SKIP = ("A_TPose", "Idle", "Sit", "Walk", "T-Pose", "Jump_Loop", "Roll", "Swim_Fwd_Loop", "Swim_Idle_Loop",
            "Sword_Attack", "Pistol_Aim_Down", "Pistol_Aim_Neutral", "Pistol_Aim_Up")

# Which classes each source of /work/shared/data provides (clip names, CMU descriptions, PFNN
# gait columns). "labels only": PFNN clips whose BVH is not in the snapshot.
COVERAGE: dict[str, dict[str, str]] = {
    "pfnn/bvh (6 clips, per-frame .gait)": {"stand": "yes", "walk": "yes", "run": "yes (jog+run)"},
    "pfnn/labels (80 .gait, most without BVH)": {
        "stand": "labels only", "walk": "labels only", "run": "labels only", "crouch": "labels only (crouch+crawl)",
        "jump": "labels only", "balance": "labels only (WalkingUpSteps06 beam)"},
    "cmu (19 BVH)": {"walk": "03_*, 131_01/02 (MJ style)", "jump": "13_*, 16_*, 02_04", "hop": "131_03 (MJ style)",
                     "balance": "02_04 (jump, balance)"},
    "terrainrlsim/mocap_raw (14 BVH)": {"walk": "walk/*", "run": "run0, run1, run_circle"},
    "cmu_more (17 BVH)": {"climb": "01_02-01_14 (playground)", "jump": "01_01, 13_10, 14_07, 14_08"},
    "bandai (1311 BVH, 16 styles)": {"walk": "walk, walk-back/left/right", "run": "run, dash",
                                     "turn": "walk-turn-left/right", "wave": "bye, byebye, wave-*-hand",
                                     "stand": "before and after the walks"},
    "lafan1 (20 BVH)": {"climb": "obstacles* (fitted boxes)", "crawl": "ground*", "lie": "ground*, fallAndGetUp*",
                        "push": "push1, pushAndFall*", "crouch": "ground*", "walk": "walk4, obstacles*",
                        "run": "obstacles*"},
    "samp (78 npz)": {"sit": "armchair, chair, stools, sofa, table (fitted seats)", "lie": "lie_down_* (sofa)"},
    "quaternius_ual (glTF)": {"crouch": "Crouch_* loops", "push": "Push_Loop", "sit": "Sitting_*"},
    "stairs (warped Bandai walks)": {"climb": "up and down flights, every style"},
    "terrainrlsim/motions (83 DeepMimic)": {"stand": "stand_wrap (2 frames)", "walk": "walk*, mocap/*",
                                            "run": "run*, jog_mirror", "crawl": "crawl_wrap",
                                            "jump": "jump", "balance": "balance_beam*", "zombie": "zombie_walk_wrap"},
}
MISSING_CLASSES: tuple[str, ...] = ()  # every class has data since the 2026-12-17 additions

PHRASES: dict[str, tuple[str, ...]] = {
    "stand": ("a person stands still", "standing in place", "a person stands and waits", "someone stands idle",
              "a person is standing upright"),
    "walk": ("a person walks forward", "walking at a normal pace", "someone walks ahead", "a person strolls forward",
             "walking steadily"),
    "run": ("a person runs forward", "running quickly", "someone jogs ahead", "a person is running",
            "jogging at a steady pace"),
    "crouch": ("a person crouches down", "walking while crouching low", "someone sneaks forward in a crouch",
               "a person moves in a low crouch", "crouching and moving carefully"),
    "climb": ("a person climbs up", "climbing up the steps", "someone climbs onto the obstacle",
              "a person climbs the stairs", "climbing upward"),
    "jump": ("a person jumps forward", "jumping up", "someone leaps over a gap", "a person jumps with both feet",
             "jumping forward with both legs"),
    "hop": ("a person hops on one leg", "hopping forward", "someone hops in place", "a person does small hops",
            "hopping on one foot"),
    "balance": ("a person balances on a narrow beam", "walking carefully along a beam", "someone keeps their balance",
                "a person walks on a balance beam with arms out", "balancing while walking"),
    "zombie": ("walking like a zombie", "a person shuffles forward like a zombie",
               "someone walks stiffly with arms out",
               "a person does a zombie walk", "lurching forward like a zombie"),
    "push": ("a person pushes something", "pushing a heavy object forward", "someone pushes with both hands",
             "a person leans in and pushes", "pushing forward"),
    "sit": ("a person sits down", "sitting down on a chair", "someone takes a seat", "a person is seated",
            "a person sits and then stands up"),
    "lie": ("a person lies down", "lying on the sofa", "someone lies down to rest", "a person is lying down",
            "a person lies down and gets up again"),
    "crawl": ("a person crawls on all fours", "crawling forward on hands and knees", "someone crawls along the floor",
              "a person crawls low to the ground", "crawling on the floor"),
    "turn": ("a person turns around", "walking and turning", "someone turns to the side", "a person walks in a curve",
             "turning while walking"),
    "wave": ("a person waves", "waving a hand", "someone waves hello", "a person waves goodbye",
             "waving with one hand"),
}


# --------------------------------------------------------------------------- PFNN gait


def read_pfnn_gait(path: str | os.PathLike) -> np.ndarray:
    """A PFNN ``.gait`` / ``.gait.gz`` as a (T, 8) float array (columns ``PFNN_GAIT_COLUMNS``)."""
    where = os.fspath(path)
    raw = read_bytes(where, "gait file")
    try:
        vals = np.array(raw.split(), dtype=np.float64)
    except ValueError:
        raise InputError(where, "non-numeric value in gait file") from None
    lines = [ln for ln in raw.splitlines() if ln.strip()]
    if not lines or vals.size != 8 * len(lines):
        raise InputError(where, f"expected 8 columns per row, got {vals.size} values on {len(lines)} rows")
    return vals.reshape(len(lines), 8)


def pfnn_frame_labels(gait: np.ndarray, clip_name: str = "", beam_as_balance: bool = True) -> np.ndarray:
    """(T, 8) gait -> (T,) class names (argmax of the 7 blended gait columns)."""
    gait = np.asarray(gait)
    if gait.ndim != 2 or gait.shape[1] < 7:
        raise ValueError(f"gait must be (T, 8), got {gait.shape}")
    names = np.array([PFNN_TO_CLASS[c] for c in PFNN_GAIT_COLUMNS[:7]])
    labels = names[np.argmax(gait[:, :7], axis=1)]
    base = re.sub(r"_mirror$", "", Path(clip_name).name.split(".")[0]) if clip_name else ""
    if beam_as_balance and base in PFNN_BEAM_CLIPS:
        labels = np.where(np.isin(labels, ["walk", "run"]), "balance", labels)
    return labels.astype(str)


def find_pfnn_gait(bvh_path: str | os.PathLike, labels_dir: str | os.PathLike | None = None) -> Path | None:
    """The ``.gait`` or ``.gait.gz`` of a PFNN clip: next to the BVH, or in ``../labels/``."""
    p = Path(bvh_path)
    stem = p.stem
    dirs = [Path(labels_dir)] if labels_dir else [p.parent, p.parent.parent / "labels"]
    for d in dirs:
        for suffix in (".gait", ".gait.gz"):
            cand = d / f"{stem}{suffix}"
            if cand.is_file():
                return cand
    return None


# --------------------------------------------------------------------------- clip names


def clip_label(name: str | os.PathLike) -> str | None:
    """The class a clip's file name implies (``CLIP_RULES``), or None (outside the ten / unknown)."""
    stem = Path(name).name
    for suffix in (".gz", ".bvh", ".txt", ".npz", ".pkl", ".gait"):
        if stem.lower().endswith(suffix):
            stem = stem[: -len(suffix)]
    stem = re.sub(r"^(humanoid3d_|scaled_)", "", stem)
    for pattern, label in CLIP_RULES:
        if re.search(pattern, stem, flags=re.IGNORECASE):
            return label
    return None


# --------------------------------------------------------------------------- texts


def _rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(0 if rng is None else rng)


def text_for(label: str, rng=None) -> str:
    """One phrasing of ``label`` ("" for ""/None); deterministic for a given seed / generator state."""
    if not label:
        return ""
    if label not in PHRASES:
        raise ValueError(f"unknown class {label!r}; classes: {', '.join(CLASSES)}")
    options = PHRASES[label]
    return options[int(_rng(rng).integers(len(options)))]


def label_segments(labels: np.ndarray) -> list[tuple[int, int, str]]:
    """Runs of equal labels as (start, end exclusive, label)."""
    labels = np.asarray(labels, dtype=str)
    if labels.size == 0:
        return []
    cut = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [labels.size]])
    return [(int(a), int(b), str(labels[a])) for a, b in zip(starts, ends)]


def mask_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True in a (T,) bool mask as (start, end exclusive)."""
    d = np.diff(np.concatenate([[0], np.asarray(mask, dtype=bool).astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def frame_texts(labels: np.ndarray, rng=None) -> np.ndarray:
    """(T,) labels -> (T,) texts, one phrase per run of equal labels (same rng -> same texts)."""
    g = _rng(rng)
    out = np.empty(len(labels), dtype=object)
    for a, b, lab in label_segments(labels):
        out[a:b] = text_for(lab, g)
    return out.astype(str) if len(labels) else np.zeros(0, dtype=str)


# --------------------------------------------------------------------------- dataset labels


def clip_description(rel_path: str | os.PathLike) -> tuple[str, str | None]:
    """(label in ``LABELS``, description or None) of a clip from its path relative to the data root."""
    rel = Path(rel_path).as_posix()
    if "#" in rel and rel.split("#", 1)[1] in UAL_CLIPS:
        return UAL_CLIPS[rel.split("#", 1)[1]]
    for pattern, label, text in CLIP_DESCRIPTIONS:
        if re.search(pattern, rel, flags=re.IGNORECASE):
            return label, text
    return clip_label(rel) or OTHER, None


def stand_frames(root_pos: np.ndarray, fps: float, speed: float = STAND_SPEED, min_s: float = 0.5) -> np.ndarray:
    """(T,) bool: frames whose smoothed horizontal pelvis speed stays below ``speed`` for >= ``min_s``."""
    from scipy.ndimage import gaussian_filter1d, label

    root_pos = np.asarray(root_pos, dtype=np.float64)
    if len(root_pos) < 3:
        return np.zeros(len(root_pos), dtype=bool)
    v = np.linalg.norm(np.gradient(root_pos[:, :2], axis=0), axis=-1) * fps
    v = gaussian_filter1d(v, sigma=max(fps / 6.0, 1.0), mode="nearest")
    slow = v < speed
    lab, n = label(slow)
    out = np.zeros_like(slow)
    for k in range(1, n + 1):
        m = lab == k
        if m.sum() >= min_s * fps:
            out |= m
    return out


def _described(rel_path: str, rng: np.random.Generator) -> tuple[str, str | None, str | None]:
    """(label, text of the clip's own motion, text of its standing frames) from the path.

    Bandai Namco files: content x style (``style_texts``); others: ``clip_description``.
    """
    from scenic_usd.motion import style_texts as st

    name = Path(str(rel_path)).name
    if re.match(r"dataset-\d_", name):
        f = st.bandai_fields(name)
        options, stand = st.style_texts(f["content"], f["style"]), st.stand_texts(f["style"])
        return f["class"], options[int(rng.integers(len(options)))], stand[int(rng.integers(len(stand)))]
    label, desc = clip_description(rel_path)
    return label, desc, None


def clip_labels(rel_path: str, clip, gait_path: str | os.PathLike | None = None, src_fps: float = 120.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame (labels, texts) numpy str arrays (labels in ``LABELS``) for a ``MotionClip``.

    ``gait_path``: the clip's PFNN ``.gait[.gz]`` (rows at ``src_fps``); each frame takes the
    nearest row. Without it the clip-level label of ``clip_description`` is used, with stand
    detection for walk/run clips. Texts: the clip description when there is one, else phrasings
    from ``PHRASES`` chosen by an rng seeded from ``rel_path`` (same path -> same texts).
    """
    t = clip.num_frames
    rng = np.random.default_rng(zlib.crc32(str(rel_path).encode("utf-8")))
    if gait_path is not None:
        gait = read_pfnn_gait(gait_path)
        rows = np.clip(np.rint(np.arange(t) / clip.fps * src_fps).astype(int), 0, len(gait) - 1)
        labels = pfnn_frame_labels(gait[rows], Path(rel_path).name).astype("<U16")
        return labels.astype(str), frame_texts(labels, rng)
    label, desc, stand_desc = _described(rel_path, rng)
    labels = np.full(t, label, dtype="<U16")
    if label in _LOCOMOTION:
        labels[stand_frames(clip.root_pos, clip.fps)] = "stand"
    texts = np.empty(t, dtype=object)
    for a, b, lab in label_segments(labels):
        if lab == label and desc:
            texts[a:b] = desc
        elif lab == "stand" and stand_desc:
            texts[a:b] = stand_desc
        elif lab == OTHER:
            texts[a:b] = OTHER_TEXT
        else:
            texts[a:b] = text_for(lab, rng)
    return labels.astype(str), texts.astype(str) if t else np.zeros(0, dtype=str)


# --------------------------------------------------------------------------- coverage


def coverage_seconds(data_root: str | os.PathLike, include_mirrors: bool = False, pfnn_labels: bool = True
                     ) -> dict[str, dict[str, float]]:
    """Seconds per class per source, measured on ``/work/shared/data``-style folders.

    PFNN: per-frame gait labels at 120 fps (``pfnn/labels``, all 40 clips, plus mirrors if asked).
    BVH / DeepMimic: the clip-level label times the clip's duration (frames / fps, the 16_*
    files at 120 fps). Slow for the PFNN labels (~0.5 M rows): a script, not a test.
    """
    from scenic_usd.motion.bvh import parse_bvh
    from scenic_usd.motion.deepmimic import read_motion_json

    root = Path(data_root)
    out: dict[str, dict[str, float]] = {}

    def add(src: str, label: str | None, seconds: float) -> None:
        key = label or OTHER
        out.setdefault(src, {}).setdefault(key, 0.0)
        out[src][key] += seconds

    if pfnn_labels:
        for f in sorted((root / "pfnn" / "labels").glob("*.gait*")):
            if "_mirror" in f.name and not include_mirrors:
                continue
            labels = pfnn_frame_labels(read_pfnn_gait(f), f.name)
            for lab, n in zip(*np.unique(labels, return_counts=True)):
                add("pfnn/labels", str(lab), n / 120.0)
    for f in sorted(root.glob("cmu/*/*.bvh")) + sorted(root.glob("terrainrlsim/mocap_raw/*/*.bvh")):
        if f.name.startswith("scaled_"):
            continue
        b = parse_bvh(f)
        fps = 120.0 if f.name.startswith("16_") else 1.0 / b.frame_time
        add(f.relative_to(root).parts[0] + "/" + f.relative_to(root).parts[1], clip_label(f.name), b.num_frames / fps)
    for f in sorted(root.glob("terrainrlsim/motions/**/*.txt")):
        if "_mirror" in f.name and not include_mirrors:
            continue
        d = read_motion_json(f)
        add("terrainrlsim/motions", clip_label(f.name), float(d["Frames"][:, 0].sum()))
    return out
