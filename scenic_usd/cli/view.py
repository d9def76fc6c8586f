"""``scenic-usd view``: a shot as one self-contained web page that plays it in a browser."""

from __future__ import annotations

import click


@click.command("view")
@click.argument("shot_path", metavar="SHOT")
@click.option("-o", "--output", required=True, metavar="OUT.html", help="The page to write (.html).")
@click.option("--sample", type=int, default=None, metavar="K",
              help="Show motion sample K only (variant sample_K). Default: every sample, picked in the page.")
@click.option("--max-triangles", type=int, default=None, metavar="N",
              help="Decimate the scene meshes to about N triangles in all (a lighter page).")
@click.option("--open", "open_browser", is_flag=True, help="Open the page in the default web browser.")
def view_cmd(shot_path, output, sample, max_triangles, open_browser):
    """Write SHOT as one HTML page that plays it: the scene, the goals with
    their text, the planned path and the skinned character, with play/pause,
    a frame slider, speed, a motion sample picker, a follow or orbit camera
    and the prompt of the current frame.

    Everything is inside the file (the shot as glTF, three.js, the viewer),
    so it works offline and from file://; send it, or open it in any browser
    with WebGL. The URL may pin the view: page.html#frame=40&sample=1&paused=1.
    Nothing is written when the shot has no motion.

    \b
    Example:
      scenic-usd generate samples/stairs.usda -o shot.usda --samples 2
      scenic-usd view shot.usda -o shot.html --open
      scenic-usd view shot.usda -o take1.html --sample 1 --max-triangles 50000
    """
    from scenic_usd.export.viewer import view  # it checks the shot and the output first

    result = view(shot_path, output, sample=sample, max_triangles=max_triangles, open_browser=open_browser)
    for note in result.export.notes:
        click.echo(f"note: {note}", err=True)
    click.echo(f"wrote {result.path}: {result.summary()}")
