"""The evaluation protocol: test windows and stages in, one table of metrics per method out.

Test windows (SCENIC's Table 1). Each test window of the dataset is one case: its first 10
frames are the seed, its terrain patch is the scene, the pelvis at its last frame (position on
the ground, heading) is the goal, with the window's text. Every method rolls out
autoregressively until it reaches the goal (within ``tolerance_m``, heading within 45 deg) or
runs out of segments, exactly as ``scenic-usd generate`` does on a stage. Metrics are computed
on the frames after the seed:

* penetration, contact distance, foot skate, jerk (``scenic_usd.eval.metrics``), on the same
  surface field that generation queried;
* goal position and rotation offsets at the last frame;
* recogniser features of the 40 frames ending at the last frame: FID against the ground-truth
  features of *all* test windows, diversity, multimodality (over the repeats of one case) and
  text-control accuracy (the recogniser's class against the window's class).

Each method runs ``repeats`` times with different seeds; the table reports the mean over repeats
and the half-width of its 95 % Student-t interval (multimodality, which needs all repeats at
once, gets a bootstrap interval over cases). Ground truth is deterministic and runs once.

Stages (converted real scenes, the samples): the stage's own goals, character start and
surface; scene metrics and goal reaching only (no recogniser: a stage has no ground truth).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.proxy import default_proxy
from scenic_usd.body.rotations import rotation_6d_to_matrix
from scenic_usd.errors import InputError
from scenic_usd.eval import metrics as M
from scenic_usd.eval.recogniser import ActionRecogniser, fixed_length, window_labels
from scenic_usd.eval.stats import bootstrap_ci, diversity, fid, mean_ci, multimodality
from scenic_usd.goal import Goal
from scenic_usd.model.features import heading_from_matrix
from scenic_usd.scene.surface import SurfaceField

N_SEED = 10
SEARCH_UP = 0.3  # ground lookups start this far above a foot

# --------------------------------------------------------------------------- cases


@dataclass
class Case:
    """One thing to generate: goals on a surface from a start (or a seed motion)."""

    name: str
    goals: list[Goal]
    surface: SurfaceField
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_heading_deg: float = 0.0
    seed_motion: dict | None = None
    label: int = -1  # class of a test window; -1 for stages
    max_segments: int = 40  # 1-second segments a rollout may use
    truth: dict | None = None  # the test window itself: root_pos, local_rot, contacts


def patch_surface(patch: np.ndarray, cell: float) -> SurfaceField:
    """A dataset patch (H, W) centred on the origin as a one-layer surface field."""
    h, w = patch.shape
    origin = (-(w - 1) / 2 * cell, -(h - 1) / 2 * cell)  # centre of pixel (0, 0)
    return SurfaceField(origin, cell, np.asarray(patch, np.float32)[..., None])


def select_windows(labels: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """``n`` test windows stratified by class (proportional, at least a few of each), sorted."""
    labels = np.asarray(labels)
    if n >= len(labels):
        return np.arange(len(labels))
    rng = np.random.default_rng(seed)
    classes, counts = np.unique(labels, return_counts=True)
    want = np.maximum(np.round(counts / counts.sum() * n).astype(int), np.minimum(counts, 4))
    while want.sum() > n:  # trim the largest classes back to n
        want[np.argmax(want)] -= 1
    picks = [rng.choice(np.flatnonzero(labels == c), k, replace=False) for c, k in zip(classes, want)]
    return np.sort(np.concatenate(picks))


def window_cases(data, indices: Sequence[int], tolerance_m: float = 0.15, max_segments: int = 3) -> list[Case]:
    """Cases from test windows of a ``MotionWindows`` split (see the module docstring)."""
    cell = float(data.patch_cell[0])
    labels = window_labels(data.label_ids, len(data.classes))
    cases = []
    for i in indices:
        root = data.root_pos[i].astype(np.float64)
        rot = rotation_6d_to_matrix(torch.as_tensor(data.rot6d[i], dtype=torch.float32)).numpy()
        surface = patch_surface(data.patch[i].astype(np.float32), cell)
        end = root[-1]
        ground = float(surface.height_below(np.array([[end[0], end[1], end[2]]]))[0])
        if not math.isfinite(ground):  # a fast window can end past its patch: stand on its own lowest sole
            joints, _ = forward_kinematics(torch.as_tensor(root[-1:], dtype=torch.float32), torch.as_tensor(rot[-1:]))
            ground = float(M.soles(joints.numpy())[0, :, 2].min())
        heading = math.degrees(float(heading_from_matrix(rot[-1, 0])))
        text = data.texts[int(data.text_ids[i, -1])]
        goal = Goal((float(end[0]), float(end[1]), ground), heading, text, tolerance_m=tolerance_m, name=f"window {i}")
        truth = {"root_pos": root.astype(np.float32), "local_rot": rot, "contacts": data.contacts[i]}
        seed = {k: v[:N_SEED] for k, v in truth.items()}
        cases.append(Case(f"window {i}", [goal], surface, seed_motion=seed, label=int(labels[i]),
                          max_segments=max_segments, truth=truth))
    return cases


def stage_case(name: str, goals: list[Goal], start, surface: SurfaceField) -> Case:
    """A case from what ``scenic_usd.generate.read_scene`` reads off a stage."""
    return Case(name, list(goals), surface, tuple(start.position), float(start.heading_deg))


# --------------------------------------------------------------------------- methods


@dataclass
class Method:
    """A named way to produce motion for a case: ``run(case, seed) -> dict`` of world arrays
    (root_pos (T, 3), local_rot (T, 22, 3, 3), contacts (T, 4), goal_index (T,), reached, n_seed)."""

    name: str
    run: Callable[[Case, int], dict]
    deterministic: bool = False  # runs once, whatever the repeats
    needs_truth: bool = False  # only for dataset windows (ground truth)
    run_many: Callable[[Case, list[int]], list[dict]] | None = None  # all repeats of a case in one go

    def runs(self, case: Case, seeds: list[int]) -> list[dict]:
        """One motion per seed: in one batch where the method can, else one by one."""
        if self.run_many is not None and len(seeds) > 1:
            return self.run_many(case, seeds)
        return [self.run(case, s) for s in seeds]


def result_dict(res) -> dict:
    """A ``GenerationResult`` as the arrays the metrics score."""
    return {"root_pos": res.root_pos, "local_rot": res.local_rot, "contacts": res.contacts,
            "goal_index": res.goal_index, "reached": list(res.reached), "n_seed": res.n_seed}


def ground_truth_method() -> Method:
    def run(case: Case, seed: int) -> dict:
        if case.truth is None:
            raise InputError(case.name, "ground truth exists only for dataset windows")
        t = case.truth
        return {**t, "goal_index": np.zeros(len(t["root_pos"]), np.int64), "reached": [True], "n_seed": N_SEED}

    return Method("ground truth", run, deterministic=True, needs_truth=True)


def rollout_method(name: str, rollout, deterministic: bool = False, batched=None) -> Method:
    """A method from anything called like ``ScenicPipeline`` (the model, motion matching);
    ``batched``: called like ``ScenicPipeline.rollouts`` (``seeds=``), to run a case's repeats
    as one batch."""

    def kwargs(case: Case) -> dict:
        return dict(surface=case.surface, start=case.start, start_heading_deg=case.start_heading_deg,
                    seed_motion=case.seed_motion, max_segments=case.max_segments)

    def run(case: Case, seed: int) -> dict:
        return result_dict(rollout(case.goals, seed=seed, **kwargs(case)))

    def run_many(case: Case, seeds: list[int]) -> list[dict]:
        return [result_dict(r) for r in batched(case.goals, seeds=list(seeds), **kwargs(case))]

    return Method(name, run, deterministic, run_many=run_many if batched is not None else None)


# --------------------------------------------------------------------------- scoring


def score_motion(motion: dict, case: Case) -> dict:
    """Per-case metrics on the frames after the seed (see the module docstring)."""
    k = int(motion["n_seed"])
    root = np.asarray(motion["root_pos"], np.float32)
    rot = np.asarray(motion["local_rot"], np.float32)
    joints_t, grot = forward_kinematics(torch.as_tensor(root), torch.as_tensor(rot))
    joints = joints_t.numpy().astype(np.float64)
    gen = slice(k, None)
    pts = default_proxy().pose_points(grot[gen], joints_t[gen]).numpy()
    toes = M.soles(joints[gen])[:, 2:]
    toe_ground = case.surface.height_below(toes + [0.0, 0.0, SEARCH_UP])
    toe_ground = np.where(np.isfinite(toe_ground), toe_ground, toes[..., 2])
    heading = heading_from_matrix(rot[:, 0])
    out = {
        "penetration_cm": M.penetration_cm(pts, case.surface),
        "contact_cm": M.contact_distance_cm(joints[gen], np.asarray(motion["contacts"])[gen], case.surface),
        "skate_cm": M.foot_skate_cm(joints[gen], toe_ground),
        "jerk": M.jerk(joints[max(k - 3, 0):]),
        "frames": int(len(root) - k),
        "goals_reached": float(np.mean(motion["reached"])),
    }
    # goal offsets at arrival: the last frame spent on each goal
    gi = np.asarray(motion["goal_index"])
    pos, rad = [], []
    for i, g in enumerate(case.goals):
        on = np.flatnonzero(gi == i)
        if len(on) == 0:
            continue
        end = on[-1] + 1
        p, r = M.goal_offsets(root[:end], heading[:end], g.position[:2], math.radians(g.heading_deg))
        pos.append(p)
        rad.append(r)
    out["goal_pos_cm"] = float(np.mean(pos)) if pos else float("nan")
    out["goal_rot_rad"] = float(np.mean(rad)) if rad else float("nan")
    out["joints40"] = fixed_length(joints).astype(np.float32)
    return out


PER_CASE = ("penetration_cm", "contact_cm", "skate_cm", "goal_pos_cm", "goal_rot_rad", "jerk", "goals_reached",
            "frames")


@dataclass
class MethodResult:
    name: str
    repeats: list[dict] = field(default_factory=list)  # per repeat: metric -> value
    summary: dict = field(default_factory=dict)  # metric -> (mean, ci)
    per_case: dict = field(default_factory=dict)  # metric -> (repeats, cases) array


def evaluate(methods: Sequence[Method], cases: Sequence[Case], repeats: int = 3, seed: int = 0,
             recogniser: ActionRecogniser | None = None, reference_features: np.ndarray | None = None,
             progress: Callable[[str], None] | None = None, workers: int = 1) -> list[MethodResult]:
    """Run every method on every case ``repeats`` times and summarise (see the module docstring).

    ``workers`` > 1 scores the runs in that many forked processes (one torch thread each); the
    seeds depend only on (repeat, case), so the numbers are the same for any ``workers``.
    """
    # one job per method and case, its repeats together (a batch for methods that can batch)
    jobs = [(m, c, 1 if method.deterministic else repeats) for m, method in enumerate(methods)
            for c in range(len(cases))]
    scores: dict[tuple[int, int, int], dict] = {}
    global _JOBS
    _JOBS = (methods, cases, seed)
    try:
        from scenic_usd.parallel import imap

        # fork: the workers inherit the loaded models and the motion-matching database; with one
        # worker (or one job) the jobs run here. strict: the pool is closed once the last arrives.
        for (m, c, n_rep), per_repeat in zip(jobs, imap(_run_job, jobs, workers, start="fork", torch_threads=1),
                                             strict=True):
            for r, score in enumerate(per_repeat):
                scores[(m, r, c)] = score
                if progress:
                    progress(methods[m].name)
    finally:
        _JOBS = None
    results = []
    for m, method in enumerate(methods):
        n_rep = 1 if method.deterministic else repeats
        per = [[scores[(m, r, c)] for c in range(len(cases))] for r in range(n_rep)]
        results.append(summarise(method.name, per, cases, recogniser, reference_features))
    return results


_JOBS = None  # (methods, cases, seed) while ``evaluate`` runs; read by forked workers


def _run_job(job: tuple[int, int, int]) -> list[dict]:
    """(method, case, repeats) -> the scores of each repeat; repeat r runs with seed + 1000 r + case."""
    methods, cases, seed = _JOBS
    m, c, n_rep = job
    motions = methods[m].runs(cases[c], [seed + 1000 * r + c for r in range(n_rep)])
    return [score_motion(motion, cases[c]) for motion in motions]


def summarise(name: str, scores: list[list[dict]], cases: Sequence[Case], recogniser=None,
              reference_features=None) -> MethodResult:
    res = MethodResult(name)
    labels = np.array([c.label for c in cases])
    feats = []
    for rep in scores:
        row = {m: float(np.nanmean([s[m] for s in rep])) if any(np.isfinite(s[m]) for s in rep) else float("nan")
               for m in PER_CASE}
        if recogniser is not None:
            f, pred = recogniser.embed(np.stack([s["joints40"] for s in rep]))
            feats.append(f)
            if reference_features is not None:
                row["fid"] = fid(f, reference_features)
            row["diversity"] = diversity(f)
            if (labels >= 0).all():
                row["text_accuracy"] = float(np.mean(pred == labels))
        res.repeats.append(row)
    for m in res.repeats[0]:
        res.summary[m] = mean_ci([row[m] for row in res.repeats])
    res.per_case = {m: np.array([[s[m] for s in rep] for rep in scores], np.float64) for m in PER_CASE}
    if len(feats) >= 2:
        per_case_mm = [multimodality(np.stack([f[c] for f in feats])[None]) for c in range(len(cases))]
        res.summary["multimodality"] = bootstrap_ci(np.array(per_case_mm))
    return res


# --------------------------------------------------------------------------- table

COLUMNS = (  # key, heading, format, better
    ("fid", "FID", "{:.2f}", "lower"),
    ("diversity", "Diversity", "{:.2f}", "closer to GT"),
    ("multimodality", "MModality", "{:.2f}", "higher"),
    ("text_accuracy", "Text acc.", "{:.3f}", "higher"),
    ("penetration_cm", "Penetr. cm", "{:.2f}", "lower"),
    ("contact_cm", "Contact cm", "{:.2f}", "lower"),
    ("skate_cm", "Skate cm", "{:.3f}", "lower"),
    ("goal_pos_cm", "Goal pos cm", "{:.1f}", "lower"),
    ("goal_rot_rad", "Goal rot rad", "{:.3f}", "lower"),
    ("goals_reached", "Reached", "{:.2f}", "higher"),
    ("jerk", "Jerk m/s3", "{:.0f}", "lower"),
)


def format_table(results: Sequence[MethodResult], markdown: bool = True, title: str = "", columns=COLUMNS,
                 by_metric: bool = False) -> str:
    """The results as a Markdown (or plain) table: mean ± 95 % CI half-width per cell.
    ``columns``: (key, heading, format, better) of the metrics shown (default this table's);
    ``by_metric``: one row per metric and one column per method instead (``eval.interaction``)."""
    keys = [c for c in columns if any(c[0] in r.summary for r in results)]

    def cell(r: MethodResult, key: str, fmt: str) -> str:
        mean, ci = r.summary.get(key, (float("nan"), float("nan")))
        if not math.isfinite(mean):
            return "-"
        if ci and math.isfinite(ci) and ci > 0:
            return f"{fmt.format(mean)} ± {fmt.format(ci)}"
        return fmt.format(mean)

    if by_metric:
        head = ["Metric"] + [r.name for r in results]
        rows = [[f"{h} ({better})" if better and better != "-" else h] + [cell(r, key, fmt) for r in results]
                for key, h, fmt, better in keys]
    else:
        head = ["Method"] + [h for _, h, _, _ in keys]
        rows = [[r.name] + [cell(r, key, fmt) for key, _, fmt, _ in keys] for r in results]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    line = lambda cells: "| " + " | ".join(str(c).ljust(w) for c, w in zip(cells, widths)) + " |"  # noqa: E731
    out = [title] if title else []
    out.append(line(head))
    out.append("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    out += [line(r) for r in rows]
    text = "\n".join(out)
    return text if markdown else text.replace("|", " ")
