"""``scenic-usd blender install|zip``: the Blender add-on into Blender's add-on folder, or as a zip."""

from __future__ import annotations

import click

from scenic_usd.cli.group import ScenicGroup

ADDONS_ENV = "SCENIC_USD_BLENDER_ADDONS"


@click.group("blender", cls=ScenicGroup)
def blender_group():
    """The Blender add-on: a sidebar panel in the 3D viewport that turns a
    collection into the environment, Empty objects into goals and the
    character start, generates in-process and brings the motion back as an
    armature with one action per sample.

    The add-on needs scenic-usd importable from Blender's own Python (see the
    README's "Blender" section); its panel says so when it is not.

    \b
    Example:
      scenic-usd blender install
      scenic-usd blender install --blender /opt/blender-4.2/blender
      scenic-usd blender zip -o scenic_usd_blender.zip
    """


@blender_group.command("install")
@click.option("--blender", "blender", default=None, metavar="PATH",
              help="A Blender executable: install into the add-on folder it reports "
                   "(bpy.utils.user_resource('SCRIPTS', path='addons')) and say whether scenic-usd is "
                   "importable from its Python.")
@click.option("--version", "version", default=None, metavar="X.Y",
              help="Install for this Blender version's user folder (default: the newest one found).")
@click.option("--target", "target", default=None, metavar="DIR", envvar=ADDONS_ENV, show_envvar=True,
              help="Install into this add-on folder instead (a studio's shared scripts folder, a test).")
@click.option("--link", is_flag=True,
              help="Link to the installed package's add-on file instead of copying it, so upgrading "
                   "scenic-usd upgrades the add-on (not on Windows without symlink rights).")
def install_cmd(blender, version, target, link):
    """Install the add-on into Blender's user add-on folder as
    scenic_usd_blender/ (an earlier install is replaced), then enable it in
    Blender: Edit > Preferences > Add-ons, search "scenic".

    The folder is ~/.config/blender/X.Y/scripts/addons on Linux,
    ~/Library/Application Support/Blender/X.Y/scripts/addons on macOS and
    %APPDATA%\\Blender Foundation\\Blender\\X.Y\\scripts\\addons on Windows
    ($BLENDER_USER_SCRIPTS/addons when that is set).

    \b
    Example:
      scenic-usd blender install
      scenic-usd blender install --version 4.2 --link
      scenic-usd blender install --blender /Applications/Blender.app/Contents/MacOS/Blender
      scenic-usd blender install --target /studio/blender/scripts/addons
    """
    from scenic_usd.blender.install import install

    result = install(target=target, blender=blender, version=version, link=link)
    how = "linked" if result.linked else "installed"
    click.echo(f"{how} the add-on at {result.path}" + (" (replaced the earlier one)" if result.replaced else ""))
    info = result.blender
    if info is not None and not info.has_scenic_usd:
        click.echo(f"note: scenic-usd is not importable from Blender {info.version}'s Python; install it there: "
                   f"\"{info.python}\" -m pip install scenic-usd", err=True)
    click.echo("enable it in Blender: Edit > Preferences > Add-ons, search \"scenic\"")


@blender_group.command("zip")
@click.option("-o", "--output", default="scenic_usd_blender.zip", show_default=True, metavar="OUT.zip",
              help="The zip to write.")
def zip_cmd(output):
    """Write the add-on as a zip (scenic_usd_blender/ at its top level) for
    Blender's own installer: Edit > Preferences > Add-ons > Install from Disk
    (Blender 4.2: the drop-down at the top right of the Add-ons or Get
    Extensions tab).

    \b
    Example:
      scenic-usd blender zip -o scenic_usd_blender.zip
    """
    from scenic_usd.blender.install import build_zip

    out = build_zip(output)
    click.echo(f"wrote {out}")
