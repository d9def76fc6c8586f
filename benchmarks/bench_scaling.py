"""Cost that grows with the work, not faster (issue 22): a 2-goal shot against a 20-goal shot.

Both shots walk the flat sample's ground along a serpentine of goals 1.5 m apart, with the
shipped model, DDIM 20 steps (the cost per segment is what matters here, not the sampler), one
thread, each in a fresh process so its peak memory is its own; what a process pays once (the
weights, the sentence encoder, imports, the ONNX session) is paid before the clock starts, by
loading the model and a one-segment shot, so the rows measure what grows with the shot. Rows:
seconds per generated
frame for each shot and their ratio (flat: ~1), peak resident memory for each and their
ratio, and the share of the UsdSkel writing (sample layers + composing) in the 20-goal run.

    python benchmarks/run.py scaling
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, resource, shutil, sys, time
from pathlib import Path
import torch
torch.set_num_threads(1)
from scenic_usd.generate import GenerateOptions, _write, generate, load_generator
from scenic_usd.goal import Goal
from scenic_usd.stage.contract import open_stage, save_stage
from scenic_usd.stage.goals import add_goal, clear_goals

stage_path, n = Path(sys.argv[1]), int(sys.argv[2])
stage = open_stage(stage_path)
clear_goals(stage)
for i in range(n):  # a serpentine over the 10 x 10 m ground, 1.5 m a leg
    row, col = divmod(i, 5)
    col = col if row % 2 == 0 else 4 - col
    add_goal(stage, Goal((-3.0 + 1.5 * col, -3.0 + 1.5 * row, 0.0), 0.0, "a person walks forward", name=f"g{i}"))
save_stage(stage)
opts = GenerateOptions(sampler="ddim", steps=20, max_segments=4 * n, seed=0)
loaded = load_generator(None)  # the one-off costs (weights, sentence encoder) are not per frame
loaded.pipeline.text.embed(["a person walks forward"])
# nor are the process's (imports: scipy for the planner, the ONNX session): a one-segment shot first
generate(stage_path, GenerateOptions(sampler="ddim", steps=2, max_segments=1, seed=0), write=False, loaded=loaded)
t = time.perf_counter()
result = generate(stage_path, opts, write=False, loaded=loaded)
gen_s = time.perf_counter() - t
t = time.perf_counter()
_write(result, stage_path, stage_path.with_name("shot.usda"), opts)
write_s = time.perf_counter() - t
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
s = result.samples[0]
print(json.dumps({"frames": len(s.root_pos), "reached": sum(s.reached), "gen_s": gen_s, "write_s": write_s,
                  "rss_mb": rss}))
"""


def _shot(n_goals: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        stage = Path(tmp) / "flat.usda"
        shutil.copy(ROOT / "samples" / "flat.usda", stage)
        out = subprocess.run([sys.executable, "-c", CHILD, str(stage), str(n_goals)], capture_output=True, text=True,
                             check=True, env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})
        return json.loads(out.stdout.strip().splitlines()[-1])


def run() -> list[dict]:
    few, many = _shot(2), _shot(20)
    per = {k: (r["gen_s"] + r["write_s"]) / r["frames"] for k, r in (("few", few), ("many", many))}
    note = lambda r: f"{r['frames']} frames, {r['reached']} goals reached"  # noqa: E731
    return [
        {"name": "seconds per generated frame, 2-goal shot (DDIM 20, write incl.)", "value": per["few"] * 1e3,
         "unit": "ms/frame", "note": note(few)},
        {"name": "seconds per generated frame, 20-goal shot", "value": per["many"] * 1e3, "unit": "ms/frame",
         "note": note(many)},
        {"name": "20-goal / 2-goal time per frame", "value": per["many"] / per["few"], "unit": "ratio",
         "note": "flat is 1"},
        {"name": "peak RSS, 2-goal / 20-goal shot", "value": f"{few['rss_mb']:.0f}/{many['rss_mb']:.0f}",
         "unit": "MB", "note": f"ratio {many['rss_mb'] / few['rss_mb']:.2f}"},
        {"name": "UsdSkel writing's share of the 20-goal run", "value": many["write_s"] / (many["gen_s"] + many["write_s"]),
         "unit": "fraction", "note": f"{many['write_s']:.2f} s of {many['gen_s'] + many['write_s']:.1f} s"},
    ]


if __name__ == "__main__":
    for row in run():
        print(row)
