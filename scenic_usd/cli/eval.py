"""``scenic-usd eval`` (the paper's Table 1 on the test split, and scene metrics on stages) and
``scenic-usd train-recogniser`` (the action recogniser those metrics need)."""

from __future__ import annotations

import json
import os
from dataclasses import replace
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


def parse_methods(spec: str, default_model: str | None) -> list[tuple[str, str, str | None, dict]]:
    """'gt,scenic,no-canon=runs/x,all-points=scenic?active_margin=0,motion-matching' ->
    [(name, kind, model path, guidance overrides)]. After a model, ``?FIELD=VALUE&...`` sets
    ``GuidanceConfig`` fields for that method alone (a before / after pair in one run); the
    model ``scenic`` is --model or the shipped one."""
    from dataclasses import asdict

    from scenic_usd.diffusion.guidance import GuidanceConfig
    from scenic_usd.generate import DEFAULT_MODEL

    known = {name: type(value) for name, value in asdict(GuidanceConfig()).items()}  # each field's type
    out = []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        name, sep, path = item.partition("=")
        if sep:
            path, _, query = path.partition("?")
            overrides = {}
            for pair in filter(None, query.split("&")):
                key, eq, value = pair.partition("=")
                if key not in known or not eq:
                    raise InputError("--methods", f"{item!r}: {pair!r} is not FIELD=VALUE of a guidance field "
                                                  f"({', '.join(known)})")
                kind = known[key]
                try:
                    overrides[key] = (value.lower() in ("1", "true", "yes", "on")) if kind is bool else kind(value)
                except ValueError:
                    raise InputError("--methods", f"{item!r}: {value!r} is not a {kind.__name__} for {key}") from None
            model_path = (default_model or str(DEFAULT_MODEL)) if path == "scenic" else path
            out.append((name, "model", model_path, overrides))
        elif name in ("gt", "ground-truth"):
            out.append(("ground truth", "gt", None, {}))
        elif name == "scenic":
            out.append(("SCENIC (ours)", "model", default_model or str(DEFAULT_MODEL), {}))
        elif name in ("mm", "motion-matching"):
            out.append(("motion matching", "mm", None, {}))
        else:
            raise InputError("--methods", f"unknown method {item!r} (gt, scenic, motion-matching or NAME=MODEL_FOLDER)")
    if not out:
        raise InputError("--methods", "no methods given")
    return out


@click.command("eval")
@click.option("--data", "data_dir", required=True, help="Dataset folder from 'scenic-usd dataset build' (or its test/).")
@click.option("--model", default=None, help="Model folder for the 'scenic' method; default: the shipped model.")
@click.option("--methods", default=DEFAULT_METHODS, show_default=True,
              help="Comma list: gt, scenic, motion-matching, NAME=MODEL_FOLDER (e.g. an ablation); "
                   "NAME=MODEL_FOLDER?FIELD=VALUE&... also sets guidance fields for that method "
                   "(before=scenic?active_margin=0: the shipped model with the guidance posing every point).")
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
@click.option("--interaction-windows", type=int, default=None,
              help="Interaction table: test windows with a seat or lie box (stratified sit / lie); default 60 when "
                   "--interaction-model or --interaction-stage is given, else no interaction table; 0: only the "
                   "--interaction-stage stages.")
@click.option("--interaction-model", default=None,
              help="Interaction table: the sit / lie model folder (a checkpoint folder works); default: the shipped one.")
@click.option("--interaction-stage", "interaction_stages", multiple=True,
              help="Interaction table: also generate this stage's goals and score its sit / lie goals (repeatable).")
def eval_cmd(data_dir, model, methods, windows, repeats, stages, sampler, steps, guidance, text_guidance, tolerance,
             recogniser, seed, workers, json_out, md_out, interaction_windows, interaction_model, interaction_stages):
    """Measure methods side by side with the paper's metrics; prints one table per test set.

    \b
    Example:
      scenic-usd eval --data out/dataset --windows 100 --repeats 3 \\
        --methods gt,scenic,no-canon=models/no_canonicalization,motion-matching \\
        --stage samples/stairs.usda --stage samples/room.usda --json out/eval.json

    \b
    Sitting and lying (the Interaction table: ground truth, the interaction model, a nearest-
    neighbour baseline; see scenic_usd.eval.interaction):
      scenic-usd eval --data out/dataset --windows 0 --interaction-windows 60 \\
        --interaction-model out/run_sit/model --interaction-stage samples/sit_room.usda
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
    interaction_on = interaction_windows is not None or bool(interaction_model) or bool(interaction_stages)
    n_interaction = (60 if interaction_windows is None else interaction_windows) if interaction_on else 0
    if n_interaction < 0:
        raise InputError("--interaction-windows", "must be >= 0")
    interaction_on = bool(n_interaction or interaction_stages)
    if windows == 0 and not stages and not interaction_on:
        raise InputError("--windows", "0 windows and no --stage: nothing to evaluate")
    root = _dataset_root(data_dir)
    interaction_folder = _interaction_model(interaction_model) if interaction_on else None
    navigation_on = bool(windows or stages)
    spec = parse_methods(methods, model)
    for _, kind, path, _ in spec:
        if kind == "model" and not Path(path).exists():
            raise InputError(path, "no such model folder")
    if not navigation_on:  # the interaction table alone: no navigation methods to build or run
        spec = []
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
    pipes = {}  # one pipeline per model folder: methods that differ only in guidance share it
    for name, kind, path, overrides in spec:
        if kind == "gt":
            built.append(P.ground_truth_method())
        elif kind == "model":
            if path not in pipes:
                pipes[path] = ScenicPipeline.from_pretrained(path)
            pipe = pipes[path]
            rc = replace(rollout, guidance=replace(rollout.guidance, **overrides)) if overrides else rollout
            built.append(P.rollout_method(name, lambda *a, pipe=pipe, rc=rc, **kw: pipe(*a, config=rc, **kw),
                                          batched=lambda *a, pipe=pipe, rc=rc, **kw: pipe.rollouts(*a, config=rc, **kw)))
    for name, kind, _, _ in spec:
        if kind == "mm":
            # unseen prompts are classified in the shipped model's text space, whatever else runs
            default_text = load_model(DEFAULT_MODEL)[1].conditioner()
            mm = MotionMatcher.from_windows(MotionWindows(root, "train"),
                                            text_to_class=nearest_phrase_class(default_text.embed))
            built.insert([s[1] for s in spec].index("mm"), P.rollout_method(name, mm, deterministic=True))

    def n_runs(cases_, ms):
        return sum((1 if m.deterministic else repeats) * len(cases_) for m in ms)

    stage_methods = [m for m in built if not m.needs_truth]
    interaction = None
    if interaction_on:  # everything it needs is read before the navigation section spends its time
        interaction = _interaction_setup(root, n_interaction, interaction_stages, interaction_folder, model,
                                         recogniser, seed)
    bar = tqdm(total=n_runs(cases, built) + n_runs(stage_cases, stage_methods), unit="run", desc="eval",
               dynamic_ncols=True, disable=not navigation_on)
    tick = lambda name: (bar.set_postfix(method=name, refresh=False), bar.update())  # noqa: E731
    results = P.evaluate(built, cases, repeats, seed, rec, ref_feats, progress=tick, workers=workers) if cases else []
    stage_results = []
    for case in stage_cases:  # one row per stage and method: goal reaching differs too much to pool
        for r in P.evaluate(stage_methods, [case], repeats, seed, progress=tick, workers=workers):
            r.name = f"{case.name}: {r.name}"
            stage_results.append(r)
    bar.close()
    interaction_results = []
    if interaction is not None:
        interaction_results = _interaction_run(interaction, rollout, repeats, seed, workers)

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
    if interaction is not None:
        from scenic_usd.eval.interaction import format_table as interaction_table

        tables.append(interaction_table(interaction_results, title=_interaction_title(interaction, repeats, sampler,
                                                                                      steps, guidance)))
    text = "\n\n".join(tables)
    click.echo(text)
    if md_out:
        from scenic_usd.io.atomic import write_text_atomic

        write_text_atomic(md_out, text + "\n")
    if json_out:
        from scenic_usd.io.atomic import write_text_atomic

        doc = {"data": str(root), "windows": [int(i) for i in picked], "repeats": repeats, "sampler": sampler,
               "steps": steps, "guidance": guidance, "text_guidance": text_guidance, "seed": seed, "recogniser": rec_metrics,
               "methods": [{"name": n, "kind": k, "model": p, "guidance": g} for n, k, p, g in spec],
               "test": [_result_json(r) for r in results], "stages": [_result_json(r) for r in stage_results],
               "stage_files": list(stages)}
        if interaction is not None:
            doc["interaction"] = {
                "model": _shown(interaction["model"]), "interaction_windows": [int(i) for i in interaction["picked"]],
                "cases": [{"name": c.name, "action": c.action} for c in interaction["cases"]],
                "stage_files": list(interaction_stages), "results": [_result_json(r) for r in interaction_results]}
        write_text_atomic(json_out, json.dumps(doc, indent=2, default=float) + "\n")


def _stage_case(path: str):
    from scenic_usd.eval.protocol import stage_case
    from scenic_usd.generate import read_scene
    from scenic_usd.stage.contract import open_stage

    scene = read_scene(open_stage(path))
    return stage_case(Path(path).stem, scene.goals, scene.start, scene.surface)


def _shown(path) -> str:
    """A path as the tables show it: relative to the working directory when it lies below it (the
    shipped model's absolute path would tie a committed table to one checkout)."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def _interaction_model(path: str | None) -> Path:
    """The interaction model folder: ``path`` (a model, run or checkpoint folder), else the
    shipped one; refused when there is none."""
    from scenic_usd.generate import DEFAULT_INTERACTION_MODEL
    from scenic_usd.model.bundle import resolve_model_folder

    if path:
        return resolve_model_folder(path)
    if not (DEFAULT_INTERACTION_MODEL / "model.safetensors").is_file():
        raise InputError("--interaction-model", f"no shipped interaction model ({DEFAULT_INTERACTION_MODEL}); pass "
                                                f"--interaction-model FOLDER")
    return DEFAULT_INTERACTION_MODEL


def _interaction_setup(root: Path, n: int, stage_paths, folder: Path, model: str | None, recogniser: str | None,
                       seed: int) -> dict:
    """The interaction table's inputs: cases, stages, the pipeline with both models, the
    nearest-neighbour database (the training split's interaction windows) and the recogniser."""
    from scenic_usd.eval import interaction as I
    from scenic_usd.eval.recogniser import load_recogniser
    from scenic_usd.generate import load_generator
    from scenic_usd.train.dataset import InteractionWindows, MotionWindows

    from scenic_usd.model.bundle import resolve_model_folder

    try:
        pipe = load_generator(resolve_model_folder(model) if model else None, interaction_model=folder).pipeline
    except InputError:
        raise
    except ValueError as e:  # a navigation model given as the interaction model
        raise InputError(folder, str(e)) from None
    rec, rec_metrics = load_recogniser(recogniser or DEFAULT_RECOGNISER)
    missing = [a for a in ("sit", "lie") if a not in rec.cfg.classes]
    if missing:
        raise InputError(recogniser or DEFAULT_RECOGNISER, f"recogniser has no class {' or '.join(missing)}: it cannot "
                                                           f"score the interaction table's text accuracy")
    cases, picked, ref, nn = [], [], None, None
    if n:
        test = InteractionWindows.of(MotionWindows(root, "test"))
        picked = I.select_cases(test, n, seed)
        cases = I.interaction_cases(test, picked, basis=pipe.interaction.basis)
        ref = I.reference_features(rec, test)
        nn = I.NearestNeighbour.from_windows(InteractionWindows.of(MotionWindows(root, "train")))
    stages = [I.stage_case(p) for p in stage_paths]
    return {"cases": cases, "picked": picked, "stages": stages, "pipe": pipe, "nn": nn, "recogniser": rec,
            "rec_metrics": rec_metrics, "reference": ref, "model": folder, "root": root}


def _interaction_run(setup: dict, rollout, repeats: int, seed: int, workers: int) -> list:
    from tqdm import tqdm

    from scenic_usd.eval import interaction as I

    bar = tqdm(total=len(setup["cases"]) + len(setup["stages"]), unit="case", desc="interaction", dynamic_ncols=True)
    try:
        return I.evaluate(setup["cases"], setup["stages"], setup["pipe"], setup["nn"], repeats, seed,
                          setup["recogniser"], setup["reference"], config=rollout, workers=workers,
                          progress=lambda name: (bar.set_postfix(case=name, refresh=False), bar.update()))
    finally:
        bar.close()


def _interaction_title(setup: dict, repeats: int, sampler: str, steps, guidance: bool) -> str:
    cases = setup["cases"]
    sit = sum(c.action == "sit" for c in cases)
    parts = []
    if cases:
        parts.append(f"{len(cases)} test windows with a seat or lie box of {setup['root']} ({sit} sit, "
                     f"{len(cases) - sit} lie)")
    if setup["stages"]:
        parts.append(f"stages {', '.join(s.name for s in setup['stages'])} (their sit / lie goals)")
    return (f"Interaction: {'; '.join(parts)}; {repeats} repeats, {sampler}"
            f"{'' if sampler == 'ddpm' else f' {steps or 20} steps'}, guidance {'on' if guidance else 'off'}; "
            f"interaction model {_shown(setup['model'])}; recogniser test accuracy "
            f"{setup['rec_metrics'].get('test_accuracy', float('nan')):.3f}")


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
