"""``scenic-usd export``: a shot as glTF 2.0 for engines and tools without USD."""

from __future__ import annotations

import click


@click.command("export")
@click.argument("shot_path", metavar="SHOT")
@click.option("-o", "--output", required=True, metavar="OUT",
              help="The file to write: .glb (binary) or .gltf (JSON with the buffer inline).")
@click.option("--sample", type=int, default=None, metavar="K",
              help="Export motion sample K only (variant sample_K). Default: every sample, one animation each.")
@click.option("--max-triangles", type=int, default=None, metavar="N",
              help="Decimate the scene meshes to about N triangles in all (quadric decimation).")
def export_cmd(shot_path, output, sample, max_triangles):
    """Export SHOT (the scene, its goals, the planned path and the skinned
    character with one animation per motion sample) to glTF 2.0.

    Metres, Y up: it lands upright in Godot, Unity, Unreal, Blender and
    three.js. Scene meshes are named by their semantic class (extras keep the
    USD path); goals are empty nodes turned to their heading, with their text
    in extras; each animation is named like its motionSample variant and
    carries its prompts in extras. Nothing is written when the shot has no
    motion.

    \b
    Example:
      scenic-usd generate samples/stairs.usda -o shot.usda --samples 2
      scenic-usd export shot.usda -o shot.glb
      scenic-usd export shot.usda -o take1.gltf --sample 1 --max-triangles 50000
    """
    from tqdm import tqdm

    from scenic_usd.export.gltf import export_gltf  # it checks the output first

    bar = None

    def progress(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, unit="sample", desc="export", dynamic_ncols=True, leave=False)
        bar.update(done - bar.n)

    try:
        result = export_gltf(shot_path, output, sample=sample, max_triangles=max_triangles, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    for note in result.notes:
        click.echo(f"note: {note}", err=True)
    click.echo(f"wrote {result.path}: {result.summary()}")
