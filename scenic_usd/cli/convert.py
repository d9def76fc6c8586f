"""``scenic-usd convert``: a scene source into a stage that follows the contract (the work is
``scenic_usd.convert.convert``, shared with ``scenic-usd batch convert``)."""

from __future__ import annotations

import click

from scenic_usd import converters
from scenic_usd.convert import collect_goals, parse_start
from scenic_usd.convert import convert as convert_source
from scenic_usd.stage.scene_writer import DEFAULT_CELL_M


@click.command("convert")
@click.argument("source", metavar="SOURCE")
@click.option("-o", "--output", required=True, help="Output stage (.usda or .usdc).")
@click.option("--format", "fmt", default=None, help="Source format; detected from the file or folder when omitted.")
@click.option("--goals", "goals_file", default=None, help="JSON file with goals (metres, Z up).")
@click.option("--goal", "goal_specs", multiple=True, help='A goal X,Y,Z,HEADING_DEG,"text" (repeatable).')
@click.option("--start", default=None, help="Character start X,Y,Z,HEADING_DEG (default: middle of the scene).")
@click.option("--cell", type=float, default=DEFAULT_CELL_M, show_default=True, help="Surface-field cell size in metres.")
@click.option("--option", "options", multiple=True, help="Converter option key=value (see --list-formats).")
@click.option("--force", is_flag=True, help="Convert even when the output is up to date.")
@click.option("--trust-pickle", is_flag=True,
              help="Load pickles (HPS, LaserHuman) with the full unpickler. Pickles can run code: only for files you trust.")
@click.option("--list-formats", is_flag=True, is_eager=True, expose_value=False,
              callback=lambda ctx, _, v: _list_formats(ctx) if v else None, help="List formats and their options.")
def convert(source, output, fmt, goals_file, goal_specs, start, cell, options, force, trust_pickle):
    """Convert a scene source into a USD stage with a baked walkable-surface field.

    Formats: Replica and Matterport3D folders, HPS zips, LaserHuman folders, heightmaps
    (PFNN .txt, .npy, 16-bit .png, SCENIC patches.npz), terrain specs (.json) and any mesh
    trimesh reads. The output is skipped when it was made from the same input and options.

    \b
    Example:
      scenic-usd convert room_0/ -o room.usda --goal 1,2,0,90,"walk to the sofa"
      scenic-usd convert hmap.txt -o hills.usdc --option hscale=0.1
    """
    result = convert_source(
        source, output, fmt=fmt, goals=collect_goals(goals_file, goal_specs),
        start=parse_start(start) if start else None, cell=cell, options=options, trust_pickle=trust_pickle,
        force=force, log=lambda line: click.echo(line, err=True))
    if result.skipped:
        click.echo(f"{result.output}: up to date ({result.format}, {result.key[:12]})")
    else:
        click.echo(f"wrote {result.output}")


def _list_formats(ctx):
    import dataclasses

    for name, cls in converters.available().items():
        opts = ", ".join(f"{f.name}={f.default!r}" for f in dataclasses.fields(cls.Config))
        click.echo(f"{name:14s} {cls.description}" + (f"\n{'':14s} options: {opts}" if opts else ""))
    ctx.exit(0)
