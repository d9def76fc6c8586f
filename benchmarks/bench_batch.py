"""``scenic-usd batch generate`` throughput: rows per minute with 1 and 2 local workers.

One manifest of 16 generate rows (the four samples, four seeds each; shipped model, DDIM 20
steps with guidance, up to 3 segments) runs into fresh output folders with
``LocalEngine(1)`` and ``LocalEngine(2)``, then again with 2 workers when every output is up
to date (all rows skipped). Times are wall clock for the whole batch, worker start-up, model
and sentence-encoder loading included, as a user sees them. Each worker uses one torch thread,
so 2 workers need 2 free cores to reach 2x.

    python benchmarks/run.py batch
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROWS = {"sampler": "ddim", "steps": 20, "max_segments": 3}


def write_manifest(folder: Path, out: str) -> Path:
    for name in ("stairs", "flat", "rough", "room"):
        shutil.copy(REPO / "samples" / f"{name}.usda", folder / f"{name}.usda")
    rows = [{"id": f"{name}_{seed}", "input": f"{name}.usda", "output": f"{out}/{name}_{seed}.usda", "seed": seed,
             **ROWS} for name in ("stairs", "flat", "rough", "room") for seed in (1, 2, 3, 4)]
    path = folder / f"{out}.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def run() -> list[dict]:
    from scenic_usd.batch import LocalEngine, run_batch

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rates = {}
        for workers in (1, 2):
            manifest = write_manifest(tmp, f"w{workers}")
            summary = run_batch("generate", manifest, LocalEngine(workers), progress=False)
            assert summary.counts["done"] == summary.rows, summary.failures
            rates[workers] = summary.rows_per_minute
            rows.append({"name": f"generate rows/min, {workers} local worker{'s' * (workers > 1)}",
                         "value": summary.rows_per_minute, "unit": "rows/min",
                         "note": f"{summary.rows} rows in {summary.seconds:.1f} s, start-up included"})
        rows.append({"name": "2 workers vs 1", "value": rates[2] / rates[1], "unit": "x", "note": "2 cores: <= 2x"})
        again = run_batch("generate", manifest, LocalEngine(2), progress=False)
        assert again.counts["skipped"] == again.rows
        rows.append({"name": "rerun, every row up to date (2 workers)", "value": again.seconds, "unit": "s",
                     "note": f"{again.rows} rows skipped: worker start-up + hashing"})
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
