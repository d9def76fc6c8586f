"""``scenic-usd eval`` (the paper's Table 1 on the test split, and scene metrics on stages) and
``scenic-usd train-recogniser`` (the action recogniser those metrics need)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import click

import scenic_usd
from scenic_usd.errors import InputError

DEFAULT_RECOGNISER = Path(scenic_usd.__file__).resolve().parent / "assets" / "recogniser"
DEFAULT_METHODS = "gt,scenic,motion-matching"


def _dataset_root(path: str) -> Path:
    """Accept the dataset folder or its test/ split folder."""
    p = Path(path)
    if p.name == "test" and (p.parent / "train").is_dir():
        p = p.parent
    if not (p / "test").is_dir():
        raise InputError(path, "not a dataset folder (expected test/ and train/ shard folders)")
    return p


def parse_methods(spec: str, default_model: str | None) -> list[tuple[str, str, str | None]]:
    """'gt,scenic,no-canon=runs/x,motion-matching' -> [(name, kind, model path)]."""
    from scenic_usd.generate import DEFAULT_MODEL

    out = []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        name, sep, path = item.partition("=")
        if sep:
            out.append((name, "model", path))
        elif name in ("gt", "ground-truth"):
            out.append(("ground truth", "gt", None))
        elif name == "scenic":
            out.append(("SCENIC (ours)", "model", default_model or str(DEFAULT_MODEL)))
        elif name in ("mm", "motion-matching"):
            out.append(("motion matching", "mm", None))
        else:
            raise InputError("--methods", f"unknown method {item!r} (gt, scenic, motion-matching or NAME=MODEL_FOLDER)")
    if not out:
        raise InputError("--methods", "no methods given")
    return out


@click.command("eval")
@click.option("--data", "data_dir", required=True, help="Dataset folder from 'scenic-usd dataset build' (or its test/).")
@click.option("--model", default=None, help="Model folder for the 'scenic' method; default: the shipped model.")
@click.option("--methods", default=DEFAULT_METHODS, show_default=True,
              help="Comma list: gt, scenic, motion-matching, NAME=MODEL_FOLDER (e.g. an ablation).")
@click.option("--windows", type=int, default=100, show_default=True,
              help="Test windows (stratified by class); 0: only the --stage stages.")
@click.option("--repeats", type=int, default=3, show_default=True, help="Runs per method with different seeds.")
@click.option("--stage", "stages", multiple=True, help="Also evaluate on this stage's goals (repeatable).")
@click.option("--sampler", type=click.Choice(["ddpm", "ddim"]), default="ddpm", show_default=True)
@click.option("--steps", type=int, default=None, help="Denoising steps with --sampler ddim (default 20).")
@click.option("--guidance/--no-guidance", default=True, show_default=True, help="Physics and smoothness guidance.")
@click.option("--text-guidance", type=float, default=None,
              help="Classifier-free guidance scale of the model methods (1: off); default: each model's own.")
@click.option("--tolerance", type=float, default=0.15, show_default=True, help="Goal radius (m) of test windows.")
@click.option("--recogniser", default=None, help="Recogniser folder; default: the shipped one.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--workers", type=int, default=1, show_default=True, help="Processes scoring runs in parallel.")
@click.option("--json", "json_out", default=None, help="Write every number (per repeat and summary) to this file.")
@click.option("--markdown", "md_out", default=None, help="Write the tables as Markdown to this file.")
def eval_cmd(data_dir, model, methods, windows, repeats, stages, sampler, steps, guidance, text_guidance, tolerance,
             recogniser, seed, workers, json_out, md_out):
    """Measure methods side by side with the paper's metrics; prints one table per test set.

    \b
    Example:
      scenic-usd eval --data out/dataset --windows 100 --repeats 3 \\
        --methods gt,scenic,no-canon=models/no_canonicalization,motion-matching \\
        --stage samples/stairs.usda --stage samples/room.usda --json out/eval.json
    """
    import torch
    from tqdm import tqdm

    from scenic_usd.diffusion.guidance import GuidanceConfig
    from scenic_usd.eval import protocol as P
    from scenic_usd.eval.motion_matching import MotionMatcher, nearest_phrase_class
    from scenic_usd.eval.recogniser import dataset_split, load_recogniser
    from scenic_usd.generate import DEFAULT_MODEL
    from scenic_usd.model.bundle import load_model
    from scenic_usd.model.pipeline import RolloutConfig, ScenicPipeline
    from scenic_usd.train.dataset import MotionWindows

    torch.set_num_threads(int(os.environ.get("SCENIC_THREADS", "1")))  # see ``generate``
    if windows < 0 or repeats < 1 or workers < 1:
        raise InputError("--windows/--repeats", "windows must be >= 0, repeats and workers >= 1")
    if windows == 0 and not stages:
        raise InputError("--windows", "0 windows and no --stage: nothing to evaluate")
    root = _dataset_root(data_dir)
    spec = parse_methods(methods, model)
    for _, kind, path in spec:
        if kind == "model" and not Path(path).exists():
            raise InputError(path, "no such model folder")
    rec = rec_metrics = ref_feats = None
    picked, cases = [], []
    if windows:  # the test split and the recogniser; a stages-only run needs neither
        rec, rec_metrics = load_recogniser(recogniser or DEFAULT_RECOGNISER)
        test = MotionWindows(root, "test")
        if list(rec.cfg.classes) != list(test.classes):
            raise InputError(recogniser or DEFAULT_RECOGNISER, f"recogniser classes {rec.cfg.classes} differ from "
                                                               f"the dataset's {test.classes}")
        ref = dataset_split(test, len(test.classes))
        ref_feats, _ = rec.embed(ref["joints"])
        picked = P.select_windows(ref["labels"], windows, seed)
        cases = P.window_cases(test, picked, tolerance_m=tolerance)
    stage_cases = [_stage_case(s) for s in stages]

    rollout = RolloutConfig(sampler=sampler, steps=steps, guidance=GuidanceConfig(enabled=guidance))
    if text_guidance is not None:
        rollout.cfg_scale = text_guidance
    built = []
    for name, kind, path in spec:
        if kind == "gt":
            built.append(P.ground_truth_method())
        elif kind == "model":
            pipe = ScenicPipeline.from_pretrained(path)
            built.append(P.rollout_method(name, lambda *a, pipe=pipe, **kw: pipe(*a, config=rollout, **kw),
                                          batched=lambda *a, pipe=pipe, **kw: pipe.rollouts(*a, config=rollout, **kw)))
    for name, kind, _ in spec:
        if kind == "mm":
            # unseen prompts are classified in the shipped model's text space, whatever else runs
            default_text = load_model(DEFAULT_MODEL)[1].conditioner()
            mm = MotionMatcher.from_windows(MotionWindows(root, "train"),
                                            text_to_class=nearest_phrase_class(default_text.embed))
            built.insert([s[1] for s in spec].index("mm"), P.rollout_method(name, mm, deterministic=True))

    def n_runs(cases_, ms):
        return sum((1 if m.deterministic else repeats) * len(cases_) for m in ms)

    stage_methods = [m for m in built if not m.needs_truth]
    bar = tqdm(total=n_runs(cases, built) + n_runs(stage_cases, stage_methods), unit="run", desc="eval",
               dynamic_ncols=True)
    tick = lambda name: (bar.set_postfix(method=name, refresh=False), bar.update())  # noqa: E731
    results = P.evaluate(built, cases, repeats, seed, rec, ref_feats, progress=tick, workers=workers) if cases else []
    stage_results = []
    for case in stage_cases:  # one row per stage and method: goal reaching differs too much to pool
        for r in P.evaluate(stage_methods, [case], repeats, seed, progress=tick, workers=workers):
            r.name = f"{case.name}: {r.name}"
            stage_results.append(r)
    bar.close()

    tables = []
    if results:
        title = (f"Test split: {len(cases)} windows of {root}, {repeats} repeats, {sampler}"
                 f"{'' if sampler == 'ddpm' else f' {steps or 20} steps'}, guidance {'on' if guidance else 'off'}"
                 f"{'' if text_guidance is None else f', text guidance {text_guidance:g}'}; "
                 f"recogniser test accuracy {rec_metrics.get('test_accuracy', float('nan')):.3f}")
        tables.append(P.format_table(results, title=title))
    if stage_results:
        tables.append(P.format_table(stage_results, title=f"Stages: {', '.join(str(s) for s in stages)}; {repeats} "
                                                           f"repeats, the stage's goals (scene metrics and goals reached)"))
    text = "\n\n".join(tables)
    click.echo(text)
    if md_out:
        from scenic_usd.io.atomic import write_text_atomic

        write_text_atomic(md_out, text + "\n")
    if json_out:
        from scenic_usd.io.atomic import write_text_atomic

        doc = {"data": str(root), "windows": [int(i) for i in picked], "repeats": repeats, "sampler": sampler,
               "steps": steps, "guidance": guidance, "text_guidance": text_guidance, "seed": seed, "recogniser": rec_metrics,
               "methods": [{"name": n, "kind": k, "model": p} for n, k, p in spec],
               "test": [_result_json(r) for r in results], "stages": [_result_json(r) for r in stage_results],
               "stage_files": list(stages)}
        write_text_atomic(json_out, json.dumps(doc, indent=2, default=float) + "\n")


def _stage_case(path: str):
    from scenic_usd.eval.protocol import stage_case
    from scenic_usd.generate import read_scene
    from scenic_usd.stage.contract import open_stage

    scene = read_scene(open_stage(path))
    return stage_case(Path(path).stem, scene.goals, scene.start, scene.surface)


def _result_json(r) -> dict:
    return {"name": r.name, "summary": {k: {"mean": m, "ci95": c} for k, (m, c) in r.summary.items()},
            "repeats": r.repeats}


@click.command("train-recogniser")
@click.option("--data", "data_dir", required=True, help="Dataset folder from 'scenic-usd dataset build'.")
@click.option("--out", "out_dir", required=True, help="Folder for recogniser.safetensors + recogniser.json.")
@click.option("--steps", type=int, default=1500, show_default=True)
@click.option("--batch-size", type=int, default=64, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
def train_recogniser_cmd(data_dir, out_dir, steps, batch_size, seed):
    """Train the ST-GCN action recogniser used by 'eval' for FID, diversity and text accuracy.

    \b
    Example:
      scenic-usd train-recogniser --data out/dataset --out scenic_usd/assets/recogniser
    """
    import torch

    from scenic_usd.eval.recogniser import RecogniserTrainConfig, dataset_split, save_recogniser, train_recogniser
    from scenic_usd.train.dataset import MotionWindows

    torch.set_num_threads(int(os.environ.get("SCENIC_THREADS", "1")))
    root = _dataset_root(data_dir)
    train = MotionWindows(root, "train")
    test = MotionWindows(root, "test")
    if train.classes != test.classes:
        raise InputError(root, "train and test splits have different class lists")
    cfg = RecogniserTrainConfig(steps=steps, batch_size=batch_size, seed=seed)
    model, metrics = train_recogniser(dataset_split(train, len(train.classes)), dataset_split(test, len(test.classes)),
                                      train.classes, cfg, progress=True)
    metrics["train_config"] = vars(cfg)
    metrics["data"] = str(root)
    save_recogniser(model, out_dir, metrics)
    click.echo(json.dumps(metrics, indent=2))
