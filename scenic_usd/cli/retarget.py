"""``scenic-usd retarget``: a shot's generated motion on the studio's own skinned character."""

from __future__ import annotations

import json

import click


@click.command("retarget")
@click.argument("shot_path", metavar="SHOT")
@click.option("--rig", "rig_path", required=True, metavar="RIG",
              help="The character: a USD stage with a SkelRoot (Skeleton + skinned meshes), or a glTF file "
                   "(.glb, .gltf, optionally .gz), converted on the way.")
@click.option("-o", "--output", required=True, metavar="OUT",
              help="The new layer to write: it sublayers SHOT, references the rig and binds its animations.")
@click.option("--map", "joint_map", default=None, metavar="FILE",
              help="A JSON joint map {\"smpl_joint\": \"rig joint\", ...} (either direction; null unmaps), merged "
                   "over the one found from the joint names.")
@click.option("--ground/--no-ground", default=True, show_default=True,
              help="Keep the feet on the scene's walkable surface (soles lifted out of steps, feet slid off risers).")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary.")
def retarget_cmd(shot_path, rig_path, output, joint_map, ground, as_json):
    """Retarget every motion sample of SHOT onto your own rig.

    Joint maps by name for Mixamo (mixamorig:Hips ...), Unreal's UE4 mannequin
    and UE5 Manny (pelvis, spine_01 ...), Blender Rigify deform bones
    (DEF-hips ...), Bandai Namco, the CMU BVH families, LAFAN1, Daz,
    TerrainRLSim and DeepMimic, with a fallback on the skeleton's structure;
    unmapped rig joints keep their rest pose. OUT sublayers SHOT: the
    motionSample variants stay variants (each now also binds the rig's
    SkelAnimation) and the SMPL proxy is hidden, not deleted. Nothing is
    written when the rig has no usable joint map.

    \b
    Example:
      scenic-usd generate samples/stairs.usda -o shot.usda --samples 2
      scenic-usd retarget shot.usda --rig hero.usd -o shot_hero.usda
      scenic-usd retarget shot.usda --rig mannequin.glb -o shot_mannequin.usda
      scenic-usd retarget shot.usda --rig custom.usda --map custom_map.json -o shot_custom.usda
      scenic-usd preview shot_hero.usda -o hero.mp4
    """
    from tqdm import tqdm

    from scenic_usd.retarget import RetargetOptions, retarget

    bar = None

    def progress(ev):
        nonlocal bar
        if bar is None:
            bar = tqdm(total=ev.total, unit="frame", desc="retarget", dynamic_ncols=True)
        bar.set_postfix(sample=f"{ev.sample + 1}/{ev.samples}", stage=ev.stage, refresh=False)
        bar.update(ev.frames)

    try:
        result = retarget(shot_path, rig_path, output, RetargetOptions(joint_map=joint_map, ground=ground),
                          progress=progress)
    finally:
        if bar is not None:
            bar.close()
    if as_json:
        click.echo(json.dumps(result.to_dict(), indent=2))
        return
    click.echo(f"joint map: {result.family} ({len(result.joint_map)} of 22 SMPL joints)")
    for name, rep in result.reports.items():
        click.echo(f"{name}: {rep.summary()}")
    click.echo(f"wrote {result.written}")
