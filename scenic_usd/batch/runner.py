"""Run a manifest on an engine: the results file, the progress bar and the summary."""

from __future__ import annotations

import functools
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from scenic_usd.batch.manifest import read_manifest
from scenic_usd.batch.tasks import init_worker, models_of, run_row

STATUSES = ("done", "skipped", "failed")


@dataclass
class Summary:
    rows: int
    seconds: float
    results: Path
    counts: dict = field(default_factory=lambda: dict.fromkeys(STATUSES, 0))
    failures: list[dict] = field(default_factory=list)

    @property
    def rows_per_minute(self) -> float:
        return 60.0 * self.rows / self.seconds if self.seconds > 0 else 0.0

    def line(self) -> str:
        c = self.counts
        return (f"{self.rows} rows: {c['done']} done, {c['skipped']} skipped, {c['failed']} failed in "
                f"{self.seconds:.1f} s ({self.rows_per_minute:.1f} rows/min); results in {self.results}")


def default_results_path(manifest: str | os.PathLike) -> Path:
    """``jobs.csv`` -> ``jobs.results.jsonl`` beside it."""
    manifest = Path(manifest)
    return manifest.with_name(manifest.stem + ".results.jsonl")


def run_batch(kind: str, manifest: str | os.PathLike, engine, results: str | os.PathLike | None = None,
              progress: bool = True) -> Summary:
    """Every row of ``manifest`` through ``kind``'s task on ``engine``.

    The whole manifest is checked first (bad manifest: ``InputError``). Each row's result is
    appended to the results file (JSONL) as soon as it finishes, so a driver stopped halfway
    still leaves the finished rows' results; a rerun skips the outputs already made.
    """
    from tqdm import tqdm

    rows = read_manifest(manifest, kind)
    out = Path(results) if results else default_results_path(manifest)
    out.parent.mkdir(parents=True, exist_ok=True)
    summary = Summary(rows=len(rows), seconds=0.0, results=out)
    task = functools.partial(run_row, kind)
    t0 = time.perf_counter()
    bar = tqdm(total=len(rows), unit="row", desc=f"batch {kind}", disable=not progress, dynamic_ncols=True)
    try:
        with open(out, "w") as log:
            for res in engine.map(task, rows, init_worker, (kind, models_of(rows) if kind == "generate" else [])):
                log.write(json.dumps(res) + "\n")
                log.flush()
                summary.counts[res["status"]] += 1
                if res["status"] == "failed":
                    summary.failures.append(res)
                bar.set_postfix(summary.counts, refresh=False)
                bar.update(1)
    finally:
        bar.close()
        summary.seconds = time.perf_counter() - t0
    return summary
