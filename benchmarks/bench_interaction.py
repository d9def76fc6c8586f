"""Sitting and lying speed: the interaction model's script on this machine's CPU (issue 15).

Rows: generated frames per second while sitting down on a chair and holding the seat, and
while lying down on a sofa and holding, each a sit / lie goal's script started at once next to
the object (``ScenicPipeline.rollouts(..., begin_interaction=True)``, DDPM over the model's 100
steps, with the floor's and the object's guidance); and each rate as a ratio of the bound the
interaction denoiser alone allows (its forwards, timed in the same run). Issue 15's bar: >= 30
generated frames/s. The models are the shipped ones (``SCENIC_BENCH_MODEL`` /
``SCENIC_BENCH_INTERACTION`` name others); texts come from a stand-in encoder, so the sentence
encoder's one-off load is not timed. One torch thread (``SCENIC_BENCH_THREADS``).

    python benchmarks/run.py interaction
"""

from __future__ import annotations

import os
import time

import numpy as np
import torch
import trimesh


def _encoder(texts):
    from scenic_usd.model.text import RAW_DIM

    return np.stack([np.random.default_rng(len(t)).normal(size=RAW_DIM) for t in texts]).astype(np.float32)


def _box(centre, size) -> np.ndarray:
    m = trimesh.creation.box(size)
    m.apply_translation(centre)
    return m.triangles


OBJECTS = {  # a chair facing -x and a sofa facing -y, both 1.5 m from the origin
    "sit": np.concatenate([_box((1.5, 0.0, 0.225), (0.45, 0.45, 0.45)), _box((1.765, 0.0, 0.45), (0.08, 0.45, 0.9))]),
    "lie": np.concatenate([_box((0.0, 1.5, 0.21), (2.0, 0.8, 0.42)), _box((0.0, 2.0, 0.425), (2.0, 0.2, 0.85))]),
}


def run() -> list[dict]:
    from scenic_usd.body.rotations import rotation_6d_to_matrix
    from scenic_usd.generate import DEFAULT_INTERACTION_MODEL, DEFAULT_MODEL
    from scenic_usd.goal import Goal
    from scenic_usd.model.interaction import InteractionModel, InteractionTarget
    from scenic_usd.model.pipeline import ScenicPipeline
    from scenic_usd.model.text import TextEmbeddingCache

    torch.set_num_threads(int(os.environ.get("SCENIC_BENCH_THREADS", "1")))
    nav = os.environ.get("SCENIC_BENCH_MODEL") or str(DEFAULT_MODEL)
    inter_path = os.environ.get("SCENIC_BENCH_INTERACTION") or str(DEFAULT_INTERACTION_MODEL)
    if not os.path.exists(os.path.join(inter_path, "model.safetensors")):
        return [{"name": "interaction model", "value": "absent", "unit": "", "note": f"no model at {inter_path}"}]
    pipe = ScenicPipeline.from_pretrained(nav)
    pipe.text = pipe.bundle.conditioner(TextEmbeddingCache(_encoder))
    inter = InteractionModel.from_pretrained(inter_path)
    inter.text = inter.bundle.conditioner(TextEmbeddingCache(_encoder))
    pipe.interaction = inter
    calls, spent = [0], [0.0]
    inner = inter.model_fn

    def timed(*a, **k):
        t = time.perf_counter()
        out = inner(*a, **k)
        spent[0] += time.perf_counter() - t
        calls[0] += 1
        return out

    inter.model_fn = timed
    rows = []
    for action, tri in OBJECTS.items():
        target = InteractionTarget.from_triangles(tri, action, f"/bench/{action}", from_xy=(0.0, 0.0))
        x, y = target.seat.approach
        seed = pipe.standing_seed((x, y, 0.0), np.degrees(target.seat.yaw))
        motion = {"root_pos": seed[0].numpy(), "local_rot": rotation_6d_to_matrix(seed[1]).numpy()}
        goal = Goal((*target.seat.origin[:2], target.seat.top), np.degrees(target.seat.yaw), target.text(
            "sit_down" if action == "sit" else "lie_down"), action=action, target=f"/bench/{action}")
        kw = dict(seed_motion=motion, interactions={0: target}, begin_interaction=True, include_seed=False)
        pipe.rollouts([goal], max_segments=1, **kw)  # warm-up (runtimes, caches)
        calls[0], spent[0] = 0, 0.0
        t = time.perf_counter()
        res = pipe.rollouts([goal], **kw)[0]
        dt = time.perf_counter() - t
        rate, bound = res.num_frames / dt, res.num_frames / max(spent[0], 1e-9)
        rows.append({"name": f"generated frames/s, {action} script, DDPM + guidance", "value": rate, "unit": "frames/s",
                     "note": f"{res.num_frames} frames, {res.segments} segments, reached {res.reached[0]}; "
                             f"runtime {inner.kind}"})
        rows.append({"name": f"{action} rate / interaction denoiser-only bound", "value": rate / bound, "unit": "ratio",
                     "note": f"bound {bound:.1f} frames/s ({calls[0]} forwards in {spent[0]:.2f} s)"})
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
