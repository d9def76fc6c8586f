"""``scenic-usd dataset``: build the terrain-fitted training set and print its statistics.

The group reports ``InputError`` as one line with exit code 2 on its own (``ScenicGroup``), so it
behaves the same stand-alone and nested under the main group.
"""

from __future__ import annotations

import json

import click

from scenic_usd.cli.group import ScenicGroup
from scenic_usd.errors import InputError

@click.group("dataset", cls=ScenicGroup, context_settings={"help_option_names": ["-h", "--help"]})
def dataset():
    """Build the SCENIC training set (terrain-fitted 40-frame windows) and show its statistics.

    \b
    Example:
      scenic-usd dataset build --source ../shared/data -o data/scenic --workers 2
      scenic-usd dataset stats data/scenic
    """


@dataset.command("build")
@click.option("--source", "source", default="../shared/data", show_default=True,
              type=click.Path(file_okay=False), help="Data root with pfnn/, cmu/, terrainrlsim/.")
@click.option("-o", "--out", "out", required=True, type=click.Path(file_okay=False),
              help="Output directory (train/, test/, meta.json, parts/, patches.npz).")
@click.option("--workers", default=2, show_default=True, type=click.IntRange(1, 64), help="Worker processes.")
@click.option("--patches", "n_patches", default=20000, show_default=True, type=click.IntRange(1, 10_000_000),
              help="Patches in the terrain database.")
@click.option("--limit-clips", default=None, type=click.IntRange(1, None),
              help="Use only this many clips (a deterministic random subset).")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed for patches, split and subset.")
@click.option("--variants", default=1, show_default=True, type=click.IntRange(1, 50),
              help="Best-fitting terrains kept per fitted segment (each gives its own windows).")
@click.option("--skip-source", "skip_sources", multiple=True,
              type=click.Choice(["pfnn", "cmu", "terrainrlsim", "bandai", "lafan1", "samp", "quaternius", "stairs",
                                 "custom"]),
              help="Leave a source out (repeatable).")
@click.option("--no-mirror", is_flag=True, help="Skip the mirrored copy of every window.")
@click.option("--patch-db", default=None, type=click.Path(dir_okay=False),
              help="Use this patch database (.npz from an earlier build) instead of building one.")
@click.option("--no-resume", is_flag=True, help="Redo clips that already have a done marker.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def build_cmd(source, out, workers, n_patches, limit_clips, seed, variants, skip_sources, no_mirror, patch_db,
              no_resume, quiet):
    """Fit terrain patches to every clip and write train/test shards.

    Sources (each can be left out with --skip-source): pfnn, cmu (cmu/ and cmu_more/),
    terrainrlsim, bandai (stylised locomotion), lafan1 (obstacles, crawling, lying, pushing,
    falls), samp (sitting and lying, with fitted seats), quaternius (glTF loops), stairs (Bandai
    walks warped onto stairs) and custom (clips/*.npz). Clips are cut into 60-frame segments
    (stride 30); a segment on level floor with boxes (seats, obstacles, steps) keeps them, any
    other is fitted against the whole patch database (PFNN's terrain fitting). Each gives
    40-frame windows (the first and the last 40 frames of each segment), also mirrored. Reruns
    skip finished clips.

    \b
    Example:
      scenic-usd dataset build --source ../shared/data -o data/scenic
      scenic-usd dataset build --source ../shared/data -o /tmp/small --limit-clips 4 --patches 2000
      scenic-usd dataset build --source ../shared/data -o data/nosamp --skip-source samp
    """
    from scenic_usd.data.build import build_dataset

    meta = build_dataset(source, out, workers=workers, n_patches=n_patches, limit_clips=limit_clips, seed=seed,
                         variants=variants, mirror=not no_mirror, patch_db=patch_db, resume=not no_resume,
                         progress=not quiet, skip_sources=tuple(skip_sources))
    c = meta["counts"]
    fe = meta["fit_error_cm"]
    click.echo(f"train: {c['train']['windows']} windows from {c['train']['clips']} clips; "
               f"test: {c['test']['windows']} windows from {c['test']['clips']} clips -> {out}")
    click.echo(f"contact fit error: {fe['before_refinement_mean']:.2f} cm before, "
               f"{fe['after_refinement_mean']:.2f} cm after refinement; "
               f"{meta['timing']['clips_processed']} clips fitted, {meta['timing']['clips_skipped_done']} already done")


@dataset.command("stats")
@click.argument("directory", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print the statistics as JSON.")
@click.option("--all-classes", is_flag=True, help="List classes with no data too.")
def stats_cmd(directory, as_json, all_classes):
    """Minutes and windows per class, source and style, per split, and the number of distinct texts.

    \b
    Example:
      scenic-usd dataset stats data/scenic
      scenic-usd dataset stats data/scenic --json
    """
    from scenic_usd.data.stats import dataset_stats, format_stats

    st = dataset_stats(directory)
    if as_json:
        click.echo(json.dumps(st, indent=1, sort_keys=True))
    else:
        click.echo(format_stats(st, all_classes=all_classes))


@dataset.command("export-usd")
@click.argument("directory", type=click.Path())
@click.option("--index", "index", required=True, type=click.IntRange(0, None), help="Window index in the split.")
@click.option("--split", default="train", show_default=True, type=click.Choice(["train", "test"]))
@click.option("-o", "--output", required=True, help="Output stage (.usda or .usdc).")
def export_usd_cmd(directory, index, split, output):
    """Write one training window as a stage: its fitted terrain patch and the animated body.

    \b
    Example:
      scenic-usd dataset export-usd data/scenic --index 12 -o window_12.usda
      scenic-usd preview window_12.usda -o window_12.gif
    """
    from scenic_usd.stage.window import export_window

    path = export_window(directory, split, index, output)
    click.echo(f"wrote {path}")
