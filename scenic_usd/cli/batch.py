"""``scenic-usd batch convert|generate MANIFEST``: one job per manifest row, on a local process
pool or on Ray (see ``scenic_usd.batch``)."""

from __future__ import annotations

import click

from scenic_usd.batch.engines import ENGINES


def _engine_options(command):
    """The options both batch commands take."""
    for decorator in reversed((
        click.argument("manifest", metavar="MANIFEST"),
        click.option("--engine", type=click.Choice(ENGINES), default="local", show_default=True,
                     help="local: a process pool on this machine; ray: Ray actors "
                          "(pip install 'scenic-usd[ray]')."),
        click.option("--address", default=None,
                     help="Ray cluster to join: auto (this machine's cluster) or ray://HOST:10001; "
                          "default: a new Ray instance on this machine."),
        click.option("--workers", type=click.IntRange(min=1), default=None,
                     help="Worker processes, each loading the model once (default: one per CPU)."),
        click.option("--results", default=None, help="Results file (JSONL; default: MANIFEST's name + .results.jsonl)."),
    )):
        command = decorator(command)
    return command


def _run(kind: str, manifest, engine, address, workers, results) -> None:
    from scenic_usd.batch import make_engine, run_batch

    summary = run_batch(kind, manifest, make_engine(engine, workers, address), results)
    for res in summary.failures:
        click.echo(f"failed: {res['id']}: {res['error']}", err=True)
    click.echo(summary.line())
    if summary.counts["failed"]:
        raise SystemExit(1)


@click.group("batch")
def batch():
    """Convert or generate many stages from a manifest, locally or on a Ray cluster.

    A manifest is a CSV (header row) or JSONL file with one row per job: input, output and
    the command's options as columns (max_segments for --max-segments). Outputs already made
    from the same inputs and options are skipped, so a rerun finishes only what is missing.

    \b
    Example:
      scenic-usd batch generate shots.jsonl --workers 2
      scenic-usd batch convert scenes.csv --engine ray --address auto
    """


@batch.command("generate")
@_engine_options
def generate_cmd(manifest, engine, address, workers, results):
    """Generate motion for every row's stage into the row's output shot layer.

    Columns: input, output (required), id, samples, seed, sampler, steps, guidance,
    text_guidance, max_segments, model, body_model. Each row is reported done, skipped (up to
    date) or failed in the results file; the exit code is 1 when any row failed.

    \b
    Example:
      # shots.jsonl: {"input": "stairs.usda", "output": "out/stairs_shot.usda", "samples": 2}
      scenic-usd batch generate shots.jsonl --workers 2
      scenic-usd batch generate shots.jsonl --engine ray --address auto --results runs/shots.jsonl
    """
    _run("generate", manifest, engine, address, workers, results)


@batch.command("convert")
@_engine_options
def convert_cmd(manifest, engine, address, workers, results):
    """Convert every row's scene source into the row's output stage.

    Columns: input, output (required), id, format, goals (a goals JSON file), goal and option
    (several values separated by | in CSV, a list in JSONL), start, cell, trust_pickle.

    \b
    Example:
      # scenes.csv: input,output,goal
      #             hills.txt,out/hills.usda,"0,0,0,0,a person walks forward"
      scenic-usd batch convert scenes.csv --workers 4
    """
    _run("convert", manifest, engine, address, workers, results)
