"""``scenic-usd generate``: motion for a stage's character over its goals, written as UsdSkel
layers and composed into the stage (or into a new shot layer with ``-o``)."""

from __future__ import annotations

import json

import click

from scenic_usd.generate import GenerateOptions, generate


@click.command("generate")
@click.argument("stage_path", metavar="STAGE")
@click.option("-o", "--output", default=None, help="Write a new shot layer that sublayers STAGE (STAGE stays untouched).")
@click.option("--samples", type=int, default=1, show_default=True, help="How many motion samples (variants).")
@click.option("--seed", type=int, default=None, help="Random seed (default: the character's scenic:character:seed).")
@click.option("--steps", type=int, default=None, help="Denoising steps with --sampler ddim (default 20); ddpm takes every step of the model's schedule.")
@click.option("--sampler", type=click.Choice(["ddpm", "ddim"]), default="ddpm", show_default=True)
@click.option("--guidance/--no-guidance", default=True, show_default=True,
              help="Physics (contact, penetration) and smoothness guidance at the last step.")
@click.option("--text-guidance", type=float, default=None,
              help="Classifier-free guidance scale on text (1: off); default: the model's own (its card says which).")
@click.option("--max-segments", type=int, default=40, show_default=True, help="Stop after this many 1-second segments.")
@click.option("--model", default=None, help="Model folder (model.safetensors + config.json); default: the shipped model.")
@click.option("--interaction-model", default=None,
              help="Sit / lie model folder for goals with --action sit or lie; default: the shipped one.")
@click.option("--body-model", default=None, help="Your SMPL model file (.npz or .pkl) for a real skinned mesh.")
@click.option("--plan/--no-plan", default=True, show_default=True,
              help="Walk around furniture and walls along a planned path; --no-plan aims straight at each goal.")
@click.option("--runtime", type=click.Choice(["auto", "eager", "compile", "onnx"]), default=None,
              help="How the denoiser runs on the CPU (default auto: onnxruntime where it matches torch, "
                   "exported once per model into ~/.cache/scenic-usd; $SCENIC_RUNTIME sets the default).")
@click.option("--keep", is_flag=True,
              help="Keep the samples already on the stage: the new ones become further variants (their seeds "
                   "continue after the kept ones), so earlier takes stay selectable.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary.")
def generate_cmd(stage_path, output, samples, seed, steps, sampler, guidance, text_guidance, max_segments, model,
                 interaction_model, body_model, plan, runtime, keep, as_json):
    """Generate motion toward the stage's goals and write it back as UsdSkel layers.

    \b
    Example:
      scenic-usd generate samples/stairs.usda -o shot.usda --samples 3 --seed 7
      scenic-usd generate room.usda --sampler ddim --steps 20
      scenic-usd generate shot.usda --keep --samples 2   # two more takes beside the earlier ones
    """
    import os

    import torch
    from tqdm import tqdm

    # One thread: the denoiser is small, and two thread pools fighting over two shared cores
    # were measured 100x slower than one thread (SCENIC_THREADS overrides).
    torch.set_num_threads(int(os.environ.get("SCENIC_THREADS", "1")))

    options = GenerateOptions(samples=samples, seed=seed, sampler=sampler, steps=steps, guidance=guidance,
                              text_guidance=text_guidance, max_segments=max_segments, model=model,
                              body_model=body_model, plan=plan, keep=keep, runtime=runtime,
                              interaction_model=interaction_model)
    options.check()
    # The bar counts denoising steps of the batch (all samples run together; the model's sampler
    # says how many per segment: the first event sets the total); the total assumes the batch runs
    # all segments, so the ETA is an upper bound, reached early when the goals are.
    bar = tqdm(total=None, unit="step", desc="generate", dynamic_ncols=True)

    def progress(ev):
        if bar.total is None:
            bar.total = max_segments * ev.steps
        bar.set_postfix(running=f"{ev.samples}/{samples}", segment=ev.segment + 1, frames=ev.frames, refresh=False)
        bar.update(1)

    try:
        result = generate(stage_path, options, output=output, progress=progress)
    finally:
        bar.close()
    if as_json:
        click.echo(json.dumps(result.to_dict(), indent=2))
        return
    for i, s in enumerate(result.samples):
        reached = sum(s.reached)
        click.echo(f"sample {i}: {len(s.root_pos)} frames, {reached}/{len(s.reached)} goals reached (seed {s.seed})")
    click.echo(f"wrote {result.written}")
