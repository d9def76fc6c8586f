"""Viewer benchmark: the size of the ``scenic-usd view`` page of a stairs shot and the time it
takes headless Chromium to show its first frame.

Run: ``python benchmarks/bench_viewer.py`` (about 15 s on 2 cores). ``run()`` returns rows
{name, value, unit, note}; without Debian's ``chromium`` the load-time rows are left out.

The shot is ``samples/stairs.usda`` plus 3 synthetic walks of 240 frames (8 s at 30 fps;
``scenic_usd.preview.demo``) composed as motion samples. "load" is ``window.viewerLoadMs``:
milliseconds from navigation start to the first frame drawn (the page's HTML and scripts
parsed, the GLB decoded and parsed, the scene built, the first pose rendered at 640 x 480),
from file://, WebGL on SwiftShader (Chromium's CPU renderer: a GPU browser is faster).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FRAMES = 240
SAMPLES = 3
REPEATS = 5
SIZE = (640, 480)


def run() -> list[dict]:
    from scenic_usd.export.headless import find_chromium, measure_load
    from scenic_usd.export.viewer import BUNDLE, three_version, view
    from scenic_usd.preview.demo import make_demo_stage

    repo = Path(__file__).resolve().parents[1]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        shot = make_demo_stage(repo / "samples" / "stairs.usda", folder / "stairs_shot.usda",
                               num_frames=FRAMES, num_samples=SAMPLES)
        t0 = time.perf_counter()
        result = view(shot, folder / "stairs_shot.html")
        write_s = time.perf_counter() - t0
        ex = result.export
        rows.append({"name": "page size (stairs shot)", "value": round(result.bytes / 1e6, 3), "unit": "MB",
                     "note": f"one HTML file: three.js {three_version()} bundle {BUNDLE.stat().st_size / 1e3:.0f} KB "
                             f"+ GLB {ex.bytes / 1e3:.0f} KB as base64 ({len(ex.samples)} samples x {ex.frames} "
                             f"frames, {ex.joints} joints, {ex.scene_triangles} scene triangles) + viewer"})
        rows.append({"name": "export + write page", "value": round(write_s, 3), "unit": "s",
                     "note": "scenic_usd.export.viewer.view: build_gltf in memory, base64, atomic write"})
        if find_chromium() is None:
            return rows
        m = measure_load(result.path, repeats=REPEATS, size=SIZE)
        if m["errors"]:
            raise RuntimeError("the page logged errors: " + "; ".join(m["errors"]))
        ms = np.asarray(m["load_ms"])
        split = {k: float(np.median([t[k] for t in m["timings"]])) for k in ("scriptsMs", "glbMs", "sceneMs")}
        steps = (f"scripts parsed at {split['scriptsMs']:.0f}, GLB parsed +{split['glbMs'] - split['scriptsMs']:.0f}, "
                 f"scene built +{split['sceneMs'] - split['glbMs']:.0f}, first frame "
                 f"+{float(np.median(ms)) - split['sceneMs']:.0f} ms")
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        rows.append({"name": f"load to first frame {SIZE[0]}x{SIZE[1]}", "value": round(float(np.median(ms))),
                     "unit": "ms",
                     "note": f"window.viewerLoadMs, median of {REPEATS} fresh loads from file:// (best "
                             f"{ms.min():.0f}, worst {ms.max():.0f}; {steps}), headless Chromium, WebGL on "
                             f"SwiftShader; "
                             f"load average {load:.1f} on {os.cpu_count()} CPUs"})
    return rows


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    for row in run():
        print(f"{row['name']:>30}: {row['value']} {row['unit']}  ({row['note']})")
