"""Path-planner benchmark: a 20 x 20 m room at 5 cm cells, corner to corner.

Run: ``python benchmarks/bench_planner.py`` (about a minute: two shots are generated).
``run()`` returns rows {name, value, unit, note}.

The room is a floor slab with four walls, an inner partition with a door, a table (top only)
and a few furniture boxes, rasterised into a ``SurfaceField`` at 5 cm (401 x 401 cells). Timed:
the navigation grid from the field (support, headroom), the first plan (obstacles, clearance
and the sparse graph, built once per step height and cached, plus the search and string
pulling) and a re-plan on the cached grid (what a rollout pays per segment). The issue's bar is
under 0.5 s for grid + first plan. Each time is the best of 3 (the machine is shared). The
baseline, measured in the same run, is a textbook Python ``heapq`` A* over the same graph: the
reason the planner uses scipy's compiled Dijkstra instead.

The planner's share of a shot: ``generate`` on the furnished room sample (``samples/room.usda``,
three goals with tables on the straight lines) with the shipped model (``SCENIC_BENCH_MODEL``
names another), loaded beforehand as batch workers do, the shot written to a temporary folder;
every planner call (``NavGrid.from_surface``, ``plan_path``, ``PlannedPath.next_subgoal``: the
route checked before generating and the re-plan before each segment) is timed inside that same
run (after a one-segment warm-up run that pays for lazy imports). Once with DDPM (100 steps,
the default) and once with DDIM (20 steps). Texts come from a stand-in encoder so the
sentence encoder's one-off load is not timed; torch runs on 1 thread (``SCENIC_BENCH_THREADS``),
as in ``bench_generate``.
"""

from __future__ import annotations

import os
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import trimesh

from scenic_usd.scene import planner as planner_module
from scenic_usd.scene.planner import NavGrid, plan_path
from scenic_usd.scene.surface import SurfaceField

ROOM_SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "room.usda"


def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(hi - lo, trimesh.transformations.translation_matrix((lo + hi) / 2))


def room() -> tuple[np.ndarray, np.ndarray]:
    parts = [
        _box((0, 0, -0.2), (20, 20, 0)),  # floor
        _box((0, 0, 0), (20, 0.2, 2.5)), _box((0, 19.8, 0), (20, 20, 2.5)),  # walls
        _box((0, 0, 0), (0.2, 20, 2.5)), _box((19.8, 0, 0), (20, 20, 2.5)),
        _box((9.9, 0.2, 0), (10.1, 8.0, 2.5)), _box((9.9, 9.2, 0), (10.1, 19.8, 2.5)),  # partition, 1.2 m door
        _box((3, 3, 0.72), (5, 4, 0.75)),  # table top
        _box((6, 12, 0), (8, 13, 1.0)), _box((13, 5, 0), (15, 7, 0.45)),  # boxes (a sofa, a crate)
        _box((14, 14, 0), (16, 15, 2.0)), _box((2, 15, 0), (3, 18, 0.9)),  # a wardrobe, a bed
    ]
    mesh = trimesh.util.concatenate(parts)
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces)


def _best(fn, n=3):
    best, out = float("inf"), None
    for _ in range(n):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return out, best


def astar_python(grid, start, goal) -> tuple[float, int]:
    """Baseline: textbook heapq A* (octile heuristic, admissible: weights >= length) over the
    same cached graph. Returns (cost, settled cells)."""
    import heapq

    G = grid.graph()
    indptr, indices, data = G.indptr, G.indices, G.data
    ny, nx = grid.shape
    (sj, si, _), (gj, gi, _) = grid.cell_of(np.array(start)), grid.cell_of(np.array(goal))
    s, g = int(sj) * nx + int(si), int(gj) * nx + int(gi)
    c, r2 = grid.cell, 2 ** 0.5 - 2

    def h(n):
        dx, dy = abs(n % nx - gi), abs(n // nx - gj)
        return c * (max(dx, dy) + r2 * min(dx, dy) + min(dx, dy))

    best = {s: 0.0}
    done = set()
    heap = [(h(s), 0.0, s)]
    while heap:
        _, d, n = heapq.heappop(heap)
        if n in done:
            continue
        if n == g:
            return d, len(done)
        done.add(n)
        for k in range(indptr[n], indptr[n + 1]):
            m = int(indices[k])
            nd = d + data[k]
            if nd < best.get(m, float("inf")):
                best[m] = nd
                heapq.heappush(heap, (nd + h(m), nd, m))
    return float("inf"), len(done)


@contextmanager
def timed_planner():
    """Time every planner call while inside: yields a dict with the total seconds and calls.
    ``generate`` and the rollout import ``plan_path`` from the module at each call, so the
    patched one is what they call."""
    spent = {"s": 0.0, "calls": 0}

    def wrap(fn):
        def timed(*args, **kw):
            t = time.perf_counter()
            try:
                return fn(*args, **kw)
            finally:
                spent["s"] += time.perf_counter() - t
                spent["calls"] += 1
        return timed

    saved = (planner_module.plan_path, NavGrid.__dict__["from_surface"], planner_module.PlannedPath.next_subgoal)
    planner_module.plan_path = wrap(saved[0])
    NavGrid.from_surface = classmethod(wrap(saved[1].__func__))
    planner_module.PlannedPath.next_subgoal = wrap(saved[2])
    try:
        yield spent
    finally:
        planner_module.plan_path, NavGrid.from_surface, planner_module.PlannedPath.next_subgoal = saved


def _stand_in_encoder(texts):
    from scenic_usd.model.text import RAW_DIM

    return np.stack([np.random.default_rng(len(t)).normal(size=RAW_DIM) for t in texts]).astype(np.float32)


def planner_share() -> list[dict]:
    """Planning time inside whole ``generate`` runs of the furnished room sample."""
    import torch

    from scenic_usd.generate import DEFAULT_MODEL, GenerateOptions, generate, load_generator

    torch.set_num_threads(int(os.environ.get("SCENIC_BENCH_THREADS", "1")))
    model = os.environ.get("SCENIC_BENCH_MODEL") or DEFAULT_MODEL
    loaded = load_generator(model, text_encoder=_stand_in_encoder)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        # warm-up: the first generate of a process pays for its lazy imports (seconds)
        generate(ROOM_SAMPLE, GenerateOptions(sampler="ddim", steps=2, max_segments=1), write=False, loaded=loaded)
        for name, opts in (("DDPM 100 steps", GenerateOptions(seed=0)),
                           ("DDIM 20 steps", GenerateOptions(seed=0, sampler="ddim", steps=20))):
            with timed_planner() as spent:
                t = time.perf_counter()
                result = generate(ROOM_SAMPLE, opts, output=Path(tmp) / "room_shot.usda", loaded=loaded)
                total = time.perf_counter() - t
            s = result.samples[0]
            rows.append(dict(name=f"planner_share_room_{name.split()[0].lower()}",
                             value=round(100 * spent["s"] / total, 1), unit="%",
                             note=f"{spent['s']:.2f} s of planning ({spent['calls']} calls) in a {total:.1f} s "
                                  f"generate of {ROOM_SAMPLE.name}, {name}: {len(s.root_pos)} frames, "
                                  f"goals reached {sum(s.reached)}/{len(s.reached)}, model {Path(model).name}"))
    return rows


def run() -> list[dict]:
    v, f = room()
    field, dt_field = _best(lambda: SurfaceField.from_triangles(v, f, cell=0.05))
    start, goal = (0.7, 0.7), (19.3, 19.3)
    grid, dt_grid = _best(lambda: NavGrid.from_surface(field))

    def first():
        g = NavGrid.from_surface(field)  # a fresh grid: nothing cached
        t = time.perf_counter()
        p = plan_path(g, start, goal)
        return p, time.perf_counter() - t

    times = [first() for _ in range(3)]
    path, dt_first = min(times, key=lambda r: r[1])
    plan_path(grid, start, goal)  # warm the cache
    _, dt_replan = _best(lambda: plan_path(grid, start, goal))
    (cost_a, settled), dt_astar = _best(lambda: astar_python(grid, start, goal), n=1)
    search = plan_path(grid, start, goal)
    ny, nx = grid.shape
    nodes = int(grid.standable().sum())
    edges = int(grid.graph().nnz)
    rows = [
        dict(name="grid_cells", value=nx * ny, unit="cells", note=f"{nx} x {ny} at 5 cm, 20 x 20 m room"),
        dict(name="standable_cells", value=nodes, unit="cells", note=f"{edges} directed edges"),
        dict(name="surface_field_build", value=round(dt_field, 4), unit="s",
             note=f"{len(f)} triangles (not part of the bar)"),
        dict(name="navgrid_build", value=round(dt_grid, 4), unit="s", note="support + headroom from the field"),
        dict(name="first_plan", value=round(dt_first, 4), unit="s",
             note="clearance + graph (cached per step) + Dijkstra + string pulling"),
        dict(name="grid_plus_first_plan", value=round(dt_grid + dt_first, 4), unit="s", note="issue bar: < 0.5 s"),
        dict(name="replan_cached_grid", value=round(dt_replan, 4), unit="s", note="per rollout segment"),
        dict(name="python_astar_search", value=round(dt_astar, 4), unit="s",
             note=f"baseline: heapq A* on the same graph, {settled} cells settled, "
                  f"cost {cost_a:.3f} vs {search.cost:.3f}"),
        dict(name="speedup_replan_vs_python_astar", value=round(dt_astar / dt_replan, 1), unit="x",
             note="whole re-plan (scipy Dijkstra + pulling) vs the Python A* search alone"),
        dict(name="path_length", value=round(path.length, 2), unit="m",
             note=f"corner to corner, {len(path.cells)} cells → {len(path.points)} polyline points "
                  f"(straight line {np.hypot(goal[0] - start[0], goal[1] - start[1]):.2f} m)"),
    ]
    return rows + planner_share()


if __name__ == "__main__":
    for r in run():
        print(f"{r['name']:28s} {r['value']!s:>14} {r['unit']:10s} {r['note']}")
