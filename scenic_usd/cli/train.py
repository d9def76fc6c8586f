"""``scenic-usd train``: train (or resume) the SCENIC model on a dataset built by
``scenic-usd dataset build``. Under ``torchrun`` the same command trains with DDP."""

from __future__ import annotations

import json
import os
from pathlib import Path

import click

from scenic_usd.errors import InputError


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


@click.command("train")
@click.option("--data", "data_dir", required=True, help="Dataset folder (train/ and test/ shards, meta.json).")
@click.option("--out", "out_dir", required=True, help="Run folder: checkpoints, logs and the exported model/.")
@click.option("--config", "config_file", default=None, help="JSON file of TrainConfig/DenoiserConfig fields.")
@click.option("--steps", type=int, default=None, help="Total optimisation steps.")
@click.option("--batch-size", type=int, default=None, help="Windows per process and step.")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default=None, help="Where to train.")
@click.option("--set", "overrides", multiple=True, metavar="NAME=VALUE", help="Any config field, e.g. --set width=192.")
@click.option("--model", "kind", type=click.Choice(["navigation", "interaction"]), default="navigation", show_default=True,
              help="navigation: goals and terrain; interaction: sit / lie, conditioned on the target object "
                   "(trains on the windows with fitted seats or lying surfaces).")
@click.option("--no-canonicalization", is_flag=True, help="Ablation: canonicalise to the first frame, goal as a token.")
@click.option("--no-scene-embedding", is_flag=True, help="Ablation: no scene tokens.")
@click.option("--fresh", is_flag=True, help="Ignore existing checkpoints in --out.")
@click.option("--progress/--no-progress", default=True, show_default=True, help="Show the progress bar (rate, ETA).")
def train_cmd(data_dir, out_dir, config_file, steps, batch_size, device, overrides, kind, no_canonicalization,
              no_scene_embedding, fresh, progress):
    """Train the SCENIC diffusion model; checkpoints are safetensors + JSON, resumed automatically.

    \b
    Example:
      scenic-usd dataset build --source ../shared/data -o data/scenic
      scenic-usd train --data data/scenic --out runs/base --steps 6000
      scenic-usd train --data data/scenic --out runs/sit --model interaction --steps 4000
      torchrun --nproc_per_node 8 -m scenic_usd.cli.main train --data data/scenic --out runs/big --device cuda
    """
    from scenic_usd.train.loop import train

    over: dict = {}
    if config_file:
        try:
            over.update(json.loads(Path(config_file).read_text()))
        except FileNotFoundError:
            raise InputError(config_file, "no such file") from None
        except json.JSONDecodeError as exc:
            raise InputError(config_file, f"not valid JSON ({exc})") from None
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            raise InputError("--set", f"expected NAME=VALUE, got {item!r}")
        over[key.strip()] = _value(raw.strip())
    for key, value in (("steps", steps), ("batch_size", batch_size), ("device", device)):
        if value is not None:
            over[key] = value
    if kind == "interaction":
        from scenic_usd.model.objects import OBJECT_DIM

        if no_canonicalization or no_scene_embedding:
            raise InputError("--model", "the ablation flags are for the navigation model")
        over.update(object_dim=OBJECT_DIM, scene_embedding=False)
    if no_canonicalization:
        over["canonicalization"] = False
    if no_scene_embedding:
        over["scene_embedding"] = False
    if not Path(data_dir).is_dir():
        raise InputError(data_dir, "no such dataset folder")
    metrics = train(data_dir, out_dir, over, resume=not fresh, progress=progress)
    if int(os.environ.get("RANK", 0)) == 0:  # under torchrun: one summary, not one a process
        click.echo(json.dumps(metrics, indent=2, default=str))
