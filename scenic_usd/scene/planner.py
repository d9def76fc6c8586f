"""A path planner on the walkable-surface field: navigation grid, shortest paths, sub-goals.

USD-free (numpy + scipy). Internal convention: metres, Z up, headings in radians
counter-clockwise from +X (the rollout's convention).

Navigation grid (``NavGrid``)
-----------------------------
One cell per field cell (or resampled to ``cell``, nearest neighbour), same layout as
``SurfaceField``: cell (j, i) is centred at ``origin + (i, j) * cell``, rows are y.

* **Support**: per cell, the *lowest* surface layer the body can stand on, i.e. with nothing
  solid (another upward layer or, when the field has them, a ceiling) between ``ankle`` and
  ``head`` metres above it; then raised to the highest layer within ``ankle`` above it (stand
  on the top of low things, not under them). So the floor under a table is not support (the
  table top is in the way: those cells carry the table top instead), the floor under an upper
  storey more than ``head`` up is, and a room's roof is never chosen over its floor. One
  support height per cell: this is a 2.5-D planner for one storey plus whatever stands on it
  (stairs, ramps, platforms); a cell whose floor is blocked takes the surface on top of the
  obstacle. Cells with no layer (holes, outside the scan) have no support.
* **Obstacles**: cells with no support, cells given as ``blocked`` (``from_arrays``), and
  *rims*: cells with an 8-neighbour lower by more than the step height (the top edge of a
  wall, a box, a table or a ledge: a wall for the walker below, a drop for one above).
  Everything off the grid counts as an obstacle too.
* **Clearance**: ``scipy.ndimage.distance_transform_edt`` of the free cells, in metres,
  measured from a cell centre to the nearest obstacle cell's edge (centre distance minus half
  a cell). A cell is *standable* when it is free with clearance >= ``body_radius``.
* **Edges**: 8-connected between standable cells whose supports differ by at most the step
  height (0.25 m: stair risers are walkable, a 0.75 m table top is not). Weight: the move's
  length times ``1 + w * mean(p_a, p_b)`` with ``p = clip(1 - (clearance - radius) / comfort,
  0, 1)``: moves next to obstacles cost up to ``1 + w`` times their length, moves farther
  than ``comfort`` from any obstacle cost their length (so in open space the plan is the
  straight line). Defaults w = 1, comfort = 0.5 m.

Obstacles, clearance and the graph depend on the step height, so they are computed per step
height on first use and cached on the grid (``plan_path(max_step=...)`` can climb onto a
0.5 m ledge on a grid built with the default 0.25 m).

Search
------
``scipy.sparse.csgraph.dijkstra`` from the start over a sparse graph of the grid (built once
per step height with vectorised numpy, ~1.3 M directed edges for a 400 x 400 room), with
predecessors back-tracked from the goal. Chosen over a Python ``heapq`` A*: the compiled
Dijkstra settles every reachable cell of a 400 x 400 grid faster than a Python A* settles the
few tens of thousands an octile heuristic leaves (each Python heap operation costs
microseconds), it is maintained (scipy is already a dependency), and it is exact. networkx
would be slower still (pure Python) and a new dependency.

Smoothing
---------
String pulling over the cell path: from each anchor the polyline jumps to the farthest later
path cell in line of sight. A segment is in line of sight when every sample on it (every half
cell) lies in a standable cell, consecutive samples' supports differ by at most the step
height, and its clearance is at least the smallest clearance the cell path itself keeps
between the two ends (less one cell, and never more than ``radius + comfort``): the pulled
line cuts corners but gets no closer to obstacles than the cost-optimal cell path did there.

Sub-goals
---------
``PlannedPath.subgoals(reach, final_heading)``: points every ``reach`` metres of arc length
along the polyline, each facing along the polyline there, then the goal itself with the goal's
heading (so consecutive sub-goals are at most ``reach`` apart). ``PlannedPath.next_subgoal(xy,
reach, final_heading)`` is the per-segment form for a rollout: the point one reach along the
path beyond the projection of the current position (the goal, with its heading, once it is
within reach along the path).

Errors
------
A start or goal off the grid, with no standable cell within ``snap`` (default: the body
radius) on its own level, or with a z more than a step below the support there (inside a
closed box, under a table) or more than ``max_hover`` (0.5 m) above it, and a goal no walkable
path reaches (a table top, a closed room), raise ``PlanningError``, an ``InputError`` naming
the start or goal, with a one-line reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from scenic_usd.errors import InputError

BODY_RADIUS = 0.25  # metres: the body's horizontal extent around the root
STEP_HEIGHT = 0.25  # largest support height difference between neighbouring cells
ANKLE = 0.15  # solid lower than this above the support is stepped over / onto
HEAD = 1.8  # solid up to this above the support blocks standing there
COMFORT = 0.5  # metres of clearance beyond the radius where the obstacle cost vanishes
OBSTACLE_WEIGHT = 1.0  # cost factor next to an obstacle: 1 + this
MAX_HOVER = 0.5  # a start / goal z may be this far above the support (generate.MAX_GOAL_HOVER_M)
# 8-neighbour offsets (di, dj), one per undirected pair
_HALF = ((1, 0), (0, 1), (1, 1), (1, -1))
_ALL8 = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))


class PlanningError(InputError):
    """A start or goal the planner cannot use, or no walkable path between them."""


@dataclass
class _Level:
    """Everything that depends on the step height."""

    step: float
    obstacle: np.ndarray  # (ny, nx) bool
    clearance: np.ndarray  # (ny, nx) float64, metres to the nearest obstacle cell edge
    standable: np.ndarray  # (ny, nx) bool
    graph: csr_matrix | None = None


class NavGrid:
    """Support heights, obstacles and clearance on a regular grid (see the module docstring)."""

    def __init__(
        self,
        origin,
        cell: float,
        support: np.ndarray,
        blocked: np.ndarray | None = None,
        body_radius: float = BODY_RADIUS,
        step_height: float = STEP_HEIGHT,
        comfort: float = COMFORT,
        obstacle_weight: float = OBSTACLE_WEIGHT,
    ):
        origin = np.asarray(origin, dtype=np.float64).reshape(-1)
        if origin.shape != (2,) or not np.isfinite(origin).all():
            raise InputError("navigation grid", f"origin must be 2 finite numbers, got {origin.tolist()!r}")
        self.origin = origin
        self.cell = _positive("cell", cell)
        support = np.asarray(support, dtype=np.float64)
        if support.ndim != 2 or support.size == 0:
            raise InputError("navigation grid",
                             f"support must be a non-empty (rows, columns) array, got {support.shape}")
        self.support = support
        if blocked is None:
            blocked = np.zeros(support.shape, dtype=bool)
        blocked = np.asarray(blocked, dtype=bool)
        if blocked.shape != support.shape:
            raise InputError("navigation grid", f"blocked shape {blocked.shape} != support shape {support.shape}")
        self.blocked = blocked | ~np.isfinite(support)
        self.body_radius = _positive("body_radius", body_radius, allow_zero=True)
        self.step_height = _positive("step_height", step_height, allow_zero=True)
        self.comfort = _positive("comfort", comfort)
        self.obstacle_weight = _positive("obstacle_weight", obstacle_weight, allow_zero=True)
        self._levels: dict[float, _Level] = {}

    # ------------------------------------------------------------------ building
    @classmethod
    def from_arrays(cls, support, origin=(0.0, 0.0), cell: float = 0.05, blocked=None, **kw) -> "NavGrid":
        """A grid from a (ny, nx) support height array (NaN: no surface) and an optional
        ``blocked`` mask (walls, furniture: obstacles whatever their support)."""
        return cls(origin, cell, support, blocked, **kw)

    @classmethod
    def from_surface(
        cls,
        field,
        body_radius: float = BODY_RADIUS,
        step_height: float = STEP_HEIGHT,
        ankle: float = ANKLE,
        head: float = HEAD,
        cell: float | None = None,
        **kw,
    ) -> "NavGrid":
        """A grid from a ``SurfaceField`` (support chosen per cell as the module docstring says).

        ``cell``: None keeps the field's cells; otherwise the field's layers are sampled at the
        new cell centres (nearest cell)."""
        ankle = _positive("ankle", ankle, allow_zero=True)
        head = _positive("head", head)
        if head <= ankle:
            raise InputError("navigation grid", f"head ({head:g} m) must be above ankle ({ankle:g} m)")
        H = np.asarray(field.heights, dtype=np.float64)
        C = None if getattr(field, "ceilings", None) is None else np.asarray(field.ceilings, dtype=np.float64)
        origin = np.asarray(field.origin, dtype=np.float64)
        if cell is not None and not math.isclose(float(cell), field.cell):
            cell = _positive("cell", cell)
            x0, y0, x1, y1 = field.bounds
            nx = max(int(round((x1 - x0) / cell)), 1)
            ny = max(int(round((y1 - y0) / cell)), 1)
            new_origin = np.array([x0 + cell / 2, y0 + cell / 2])
            fny, fnx = field.shape
            xs = new_origin[0] + np.arange(nx) * cell
            ys = new_origin[1] + np.arange(ny) * cell
            ii = np.clip(np.rint((xs - origin[0]) / field.cell), 0, fnx - 1).astype(int)
            jj = np.clip(np.rint((ys - origin[1]) / field.cell), 0, fny - 1).astype(int)
            H = H[jj[:, None], ii[None, :]]
            C = None if C is None else C[jj[:, None], ii[None, :]]
            origin = new_origin
        else:
            cell = float(field.cell)
        support = _support(H, C, ankle, head)
        return cls(origin, cell, support, None, body_radius=body_radius, step_height=step_height, **kw)

    # ------------------------------------------------------------------ properties
    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.support.shape[0]), int(self.support.shape[1]))

    def __repr__(self) -> str:
        ny, nx = self.shape
        return (f"NavGrid({nx} x {ny} cells of {self.cell:g} m, radius {self.body_radius:g} m, "
                f"step {self.step_height:g} m)")

    def cell_of(self, xy) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(..., 2) → (rows, columns, inside) of the nearest cells."""
        xy = np.asarray(xy, dtype=np.float64)
        gi = np.rint((xy[..., 0] - self.origin[0]) / self.cell)
        gj = np.rint((xy[..., 1] - self.origin[1]) / self.cell)
        ny, nx = self.shape
        ok = (gi >= 0) & (gi < nx) & (gj >= 0) & (gj < ny)
        return np.where(ok, gj, 0).astype(np.int64), np.where(ok, gi, 0).astype(np.int64), ok

    def centre(self, rows, cols) -> np.ndarray:
        """Cell indices → (..., 2) centres."""
        return np.stack([self.origin[0] + np.asarray(cols) * self.cell,
                         self.origin[1] + np.asarray(rows) * self.cell], axis=-1)

    def support_at(self, xy) -> np.ndarray:
        """(..., 2) → (...,) support height of the nearest cell (NaN off the grid / no support)."""
        j, i, ok = self.cell_of(xy)
        return np.where(ok, self.support[j, i], np.nan)

    def level(self, step: float | None = None) -> _Level:
        """Obstacles, clearance and standable cells for a step height (cached)."""
        step = self.step_height if step is None else _positive("max_step", step, allow_zero=True)
        lv = self._levels.get(step)
        if lv is None:
            obstacle = self.blocked | _rims(self.support, step)
            free = np.pad(~obstacle, 1, constant_values=False)  # off the grid is an obstacle
            dist = ndimage.distance_transform_edt(free)[1:-1, 1:-1]
            clearance = np.maximum(dist * self.cell - self.cell / 2, 0.0)
            clearance[obstacle] = 0.0
            standable = ~obstacle & (clearance >= self.body_radius - 1e-9)
            lv = _Level(step, obstacle, clearance, standable)
            self._levels[step] = lv
        return lv

    def clearance(self, step: float | None = None) -> np.ndarray:
        return self.level(step).clearance

    def standable(self, step: float | None = None) -> np.ndarray:
        return self.level(step).standable

    def graph(self, step: float | None = None) -> csr_matrix:
        """The weighted 8-connected graph over all cells (non-standable cells have no edges)."""
        lv = self.level(step)
        if lv.graph is None:
            lv.graph = self._build_graph(lv)
        return lv.graph

    def _penalty(self, clearance: np.ndarray) -> np.ndarray:
        return self.obstacle_weight * np.clip(1.0 - (clearance - self.body_radius) / self.comfort, 0.0, 1.0)

    def _build_graph(self, lv: _Level) -> csr_matrix:
        ny, nx = self.shape
        n = ny * nx
        ok = lv.standable
        pen = self._penalty(lv.clearance)
        idx = np.arange(n, dtype=np.int32).reshape(ny, nx)
        src, dst, wt = [], [], []
        for di, dj in _HALF:
            # pairs (j, i) -> (j + dj, i + di) inside the grid
            ja, jb = slice(max(-dj, 0), ny - max(dj, 0)), slice(max(dj, 0), ny - max(-dj, 0))
            ia, ib = slice(max(-di, 0), nx - max(di, 0)), slice(max(di, 0), nx - max(-di, 0))
            m = ok[ja, ia] & ok[jb, ib]
            m &= np.abs(self.support[ja, ia] - self.support[jb, ib]) <= lv.step + 1e-9
            a = idx[ja, ia][m]
            b = idx[jb, ib][m]
            length = self.cell * math.hypot(di, dj)
            w = length * (1.0 + 0.5 * (pen[ja, ia][m] + pen[jb, ib][m]))
            src += [a, b]
            dst += [b, a]
            wt += [w, w]
        src = np.concatenate(src)
        dst = np.concatenate(dst)
        wt = np.concatenate(wt)
        return csr_matrix((wt, (src, dst)), shape=(n, n))

    # ------------------------------------------------------------------ line of sight
    def visible(self, p, q, need: float | None = None, step: float | None = None) -> bool:
        """Whether the straight segment p → q (xy) is walkable: every sample (each half cell)
        in a standable cell with clearance >= ``need`` (default: the body radius), and
        consecutive samples' supports within the step height."""
        lv = self.level(step)
        p = np.asarray(p, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
        n = int(math.ceil(float(np.hypot(*(q - p))) / (0.5 * self.cell))) + 1
        t = np.linspace(0.0, 1.0, max(n, 2))
        pts = p[None] + t[:, None] * (q - p)[None]
        j, i, inside = self.cell_of(pts)
        if not inside.all():
            return False
        if not lv.standable[j, i].all():
            return False
        if need is not None and lv.clearance[j, i].min() < need:
            return False
        h = self.support[j, i]
        return bool((np.abs(np.diff(h)) <= lv.step + 1e-9).all())


@dataclass
class PlannedPath:
    """A planned path. ``cells``: (N, 2) int (row, column) of the cell path; ``points``: (M, 3)
    string-pulled polyline (x, y, support z), from the start to the goal position; ``length``:
    its horizontal length (metres); ``cost``: the graph cost of the cell path."""

    grid: NavGrid
    cells: np.ndarray
    points: np.ndarray
    length: float
    cost: float
    goal_heading: float | None = None

    @property
    def cell_xy(self) -> np.ndarray:
        """(N, 2) centres of the cell path."""
        return self.grid.centre(self.cells[:, 0], self.cells[:, 1])

    def _arc(self) -> np.ndarray:
        seg = np.hypot(*np.diff(self.points[:, :2], axis=0).T)
        return np.concatenate([[0.0], np.cumsum(seg)])

    def point_at(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Arc length(s) → ((..., 2) xy on the polyline, (...,) heading of the segment there)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        arc = self._arc()
        xy = self.points[:, :2]
        if len(xy) < 2 or self.length <= 0:
            h = np.full(s.shape, self.goal_heading if self.goal_heading is not None else 0.0)
            return np.broadcast_to(xy[-1], s.shape + (2,)).copy(), h
        k = np.clip(np.searchsorted(arc, s, side="left") - 1, 0, len(xy) - 2)
        d = xy[k + 1] - xy[k]
        seg = np.maximum(arc[k + 1] - arc[k], 1e-12)
        f = ((s - arc[k]) / seg)[..., None]
        return xy[k] + f * d, np.arctan2(d[..., 1], d[..., 0])

    def project(self, xy) -> float:
        """Arc length of the polyline point nearest to xy."""
        xy = np.asarray(xy, dtype=np.float64)[:2]
        p = self.points[:, :2]
        if len(p) < 2:
            return 0.0
        a, b = p[:-1], p[1:]
        d = b - a
        dd = np.maximum((d * d).sum(1), 1e-24)
        t = np.clip(((xy - a) * d).sum(1) / dd, 0.0, 1.0)
        dist = np.hypot(*(a + t[:, None] * d - xy).T)
        k = int(np.argmin(dist))
        return float(self._arc()[k] + t[k] * math.sqrt(dd[k]))

    def subgoals(self, reach: float, final_heading: float | None = None) -> np.ndarray:
        """(K, 4) sub-goals (x, y, z, heading): one every ``reach`` metres along the polyline,
        facing along it, then the goal with ``final_heading`` (None: the goal heading given
        to ``plan_path``, else the direction of the last segment)."""
        reach = _positive("reach", reach)
        s = np.arange(1, max(int(math.ceil(self.length / reach)), 1)) * reach
        s = s[s < self.length - 1e-6]
        xy, hd = self.point_at(s)
        last = self._goal_row(final_heading)
        rows = np.column_stack([xy, self.grid.support_at(xy), hd]) if len(s) else np.zeros((0, 4))
        return np.vstack([rows, last[None]])

    def next_subgoal(self, xy, reach: float, final_heading: float | None = None) -> np.ndarray:
        """(4,) x, y, z, heading: the point one ``reach`` along the path beyond the projection
        of ``xy`` (the current root), or the goal with its heading when that is within reach."""
        reach = _positive("reach", reach)
        s = self.project(xy) + reach
        if s >= self.length - 1e-6:
            return self._goal_row(final_heading)
        p, h = self.point_at(s)
        return np.array([p[0], p[1], float(self.grid.support_at(p)), float(h)])

    def next_corner(self, xy, min_dist: float = 0.3) -> np.ndarray | None:
        """(4,) x, y, z, heading of the first bend of the path still ahead of ``xy`` (a polyline
        vertex before the goal, more than ``min_dist`` along the path beyond xy's projection),
        facing along the leg that leaves it; None when the rest of the path is straight."""
        if len(self.points) < 3:
            return None
        arc = self._arc()
        ahead = np.flatnonzero(arc[1:-1] > self.project(xy) + min_dist) + 1
        if len(ahead) == 0:
            return None
        k = int(ahead[0])
        p = self.points[k, :2]
        d = self.points[k + 1, :2] - p
        return np.array([p[0], p[1], float(self.grid.support_at(p)), math.atan2(d[1], d[0])])

    def _goal_row(self, final_heading) -> np.ndarray:
        if final_heading is None:
            final_heading = self.goal_heading
        if final_heading is None:
            final_heading = float(self.point_at(self.length)[1])
        g = self.points[-1]
        return np.array([g[0], g[1], g[2], float(final_heading)])


# A goal (or the character) may stand closer to furniture or a wall than the body radius (a
# goal beside the sofa it names): its path then joins the nearest standable cell within this
# distance and the final approach walks the rest.
PLAN_SNAP_M = 0.75


def plan_path(
    grid: NavGrid,
    start,
    goal,
    max_step: float | None = None,
    goal_heading: float | None = None,
    start_name: str | None = None,
    goal_name: str | None = None,
    snap: float | None = None,
    max_hover: float = MAX_HOVER,
) -> PlannedPath:
    """Shortest walkable path from ``start`` to ``goal`` ((x, y) or (x, y, z): a z is a point
    on or above the ground, at most the step height below the support there and at most
    ``max_hover`` above it, as goals are; not a pelvis height), smoothed and ready for
    ``subgoals``. The polyline's ends keep the given z (else the support there).

    ``max_step``: step height for this plan (default: the grid's). ``snap``: a start or goal
    whose own cell is free but closer than the body radius to an obstacle is joined to the
    nearest standable cell within this distance (default: the body radius). ``start_name`` /
    ``goal_name`` name them in errors (e.g. a goal prim path). Raises ``PlanningError``."""
    lv = grid.level(max_step)
    step = lv.step
    snap = grid.body_radius if snap is None else _positive("snap", snap, allow_zero=True)
    s_xy, s_cell, s_z = _endpoint(grid, lv, start, snap, max_hover, "start", start_name)
    g_xy, g_cell, g_z = _endpoint(grid, lv, goal, snap, max_hover, "goal", goal_name)
    ny, nx = grid.shape
    si = int(s_cell[0] * nx + s_cell[1])
    gi = int(g_cell[0] * nx + g_cell[1])
    where = goal_name or _fmt("goal", g_xy)
    if si == gi:
        cells = np.array([s_cell])
        cost = 0.0
    else:
        G = grid.graph(step)
        dist, pred = dijkstra(G, directed=True, indices=si, return_predecessors=True)
        if not np.isfinite(dist[gi]):
            dz = grid.support[g_cell[0], g_cell[1]] - grid.support[s_cell[0], s_cell[1]]
            why = f", {dz:.2f} m above the start" if dz > step else ""
            raise PlanningError(where, f"no walkable path from the start reaches the goal{why} "
                                       f"(step height {step:g} m, body radius {grid.body_radius:g} m)")
        cost = float(dist[gi])
        chain = [gi]
        while chain[-1] != si:
            chain.append(int(pred[chain[-1]]))
        chain = np.array(chain[::-1])
        cells = np.column_stack([chain // nx, chain % nx])
    pts = _string_pull(grid, lv, cells, s_xy, g_xy)
    z = grid.support[_cells_of_points(grid, pts)]
    z[0], z[-1] = s_z, g_z
    points = np.column_stack([pts, z])
    length = float(np.hypot(*np.diff(pts, axis=0).T).sum()) if len(pts) > 1 else 0.0
    return PlannedPath(grid, cells, points, length, cost, goal_heading)


# ---------------------------------------------------------------------- internals


def _support(H: np.ndarray, C: np.ndarray | None, ankle: float, head: float) -> np.ndarray:
    """(ny, nx, L) ascending layers (NaN last) [+ ceilings] → (ny, nx) support (NaN: none)."""
    ny, nx, L = H.shape
    out = np.full((ny, nx), np.nan)
    todo = np.ones((ny, nx), dtype=bool)
    with np.errstate(invalid="ignore"):
        for k in range(L):
            h = H[..., k]
            cand = todo & np.isfinite(h)
            if not cand.any():
                continue
            rel = H[..., k + 1:] - h[..., None]
            bad = ((rel > ankle) & (rel <= head)).any(axis=2)
            if C is not None and C.shape[2]:
                relc = C - h[..., None]
                bad |= ((relc > ankle) & (relc <= head)).any(axis=2)
            cand &= ~bad
            # stand on the top of anything within ankle height above the chosen layer
            near = np.where((rel >= 0) & (rel <= ankle), rel, 0.0).max(axis=2, initial=0.0)
            out[cand] = (h + near)[cand]
            todo &= ~cand
    return out


def _rims(support: np.ndarray, step: float) -> np.ndarray:
    """Cells with an 8-neighbour (with support) lower by more than ``step``."""
    s = np.where(np.isfinite(support), support, np.inf)  # no support never makes a rim
    p = np.pad(s, 1, constant_values=np.inf)
    ny, nx = support.shape
    low = np.full(support.shape, np.inf)
    for di, dj in _ALL8:
        np.minimum(low, p[1 + dj:1 + dj + ny, 1 + di:1 + di + nx], out=low)
    with np.errstate(invalid="ignore"):
        return np.isfinite(support) & (support - low > step + 1e-9)


def _endpoint(grid: NavGrid, lv: _Level, p, snap: float, max_hover: float, role: str, name: str | None):
    """Validate a start / goal → (xy, cell (row, col) of the graph node, z)."""
    p = np.asarray(p, dtype=np.float64).reshape(-1)
    if p.shape not in ((2,), (3,)) or not np.isfinite(p).all():
        raise PlanningError(name or role, f"{role} must be 2 or 3 finite numbers, got {p.tolist()!r}")
    xy = p[:2]
    where = name or _fmt(role, p)
    j, i, inside = (int(v) for v in grid.cell_of(xy))
    if not inside:
        raise PlanningError(where, f"{role} is off the navigation grid")
    h = grid.support[j, i]
    if not np.isfinite(h):
        raise PlanningError(where, f"{role} has no walkable surface under it")
    if len(p) == 3 and p[2] < h - lv.step - 1e-9:
        raise PlanningError(where, f"{role} is not on a surface the body can stand on (the standing height "
                                   f"there is {h:.2f} m: inside or under an obstacle)")
    if len(p) == 3 and p[2] > h + max_hover + 1e-9:
        raise PlanningError(where, f"{role} floats {p[2] - h:.2f} m above the standing height there ({h:.2f} m)")
    z = float(p[2]) if len(p) == 3 else float(h)
    if lv.standable[j, i]:
        return xy, (j, i), z
    if grid.blocked[j, i] or lv.obstacle[j, i]:
        raise PlanningError(where, f"{role} is inside an obstacle")
    r = int(math.ceil(snap / grid.cell))
    ny, nx = grid.shape
    j0, j1, i0, i1 = max(j - r, 0), min(j + r + 1, ny), max(i - r, 0), min(i + r + 1, nx)
    jj, ii = np.mgrid[j0:j1, i0:i1]
    d = np.hypot(jj - j, ii - i) * grid.cell
    ok = lv.standable[j0:j1, i0:i1] & (d <= snap + 1e-9)
    ok &= np.abs(grid.support[j0:j1, i0:i1] - h) <= lv.step + 1e-9
    if not ok.any():
        c = lv.clearance[j, i]
        raise PlanningError(where, f"{role} is {c:.2f} m from an obstacle, closer than the body radius "
                                   f"{grid.body_radius:g} m, with no standable cell within {snap:g} m")
    k = np.argmin(np.where(ok, d, np.inf))
    return xy, (int(jj.flat[k]), int(ii.flat[k])), z


def _string_pull(grid: NavGrid, lv: _Level, cells: np.ndarray, s_xy, g_xy) -> np.ndarray:
    """Cell path → polyline (M, 2) from s_xy to g_xy (see the module docstring)."""
    c = grid.centre(cells[:, 0], cells[:, 1])
    clr = lv.clearance[cells[:, 0], cells[:, 1]]
    cap = grid.body_radius + grid.comfort
    n = len(c)
    if n == 1:
        poly = np.array([s_xy, g_xy], dtype=np.float64)
        return poly[-1:] if np.hypot(*(poly[1] - poly[0])) <= 1e-9 else poly
    # the exact start / goal stand in for their own cells; snapped ones are joined by a leg
    pts = c.copy()
    s_own = tuple(int(v) for v in grid.cell_of(s_xy)[:2]) == tuple(int(v) for v in cells[0])
    g_own = tuple(int(v) for v in grid.cell_of(g_xy)[:2]) == tuple(int(v) for v in cells[-1])
    if s_own:
        pts[0] = s_xy
    if g_own:
        pts[-1] = g_xy
    out = [] if s_own else [np.asarray(s_xy, dtype=np.float64)]
    out.append(pts[0])
    a = 0
    while a < n - 1:
        best = a + 1
        lo_clr = min(clr[a], clr[a + 1])
        j = a + 2
        while j < n:
            lo_clr = min(lo_clr, clr[j])
            need = max(min(lo_clr, cap) - grid.cell, grid.body_radius)
            if not grid.visible(pts[a], pts[j], need=need, step=lv.step):
                break
            best = j
            j += 1
        a = best
        out.append(pts[a])
    if not g_own:
        out.append(np.asarray(g_xy, dtype=np.float64))
    poly = np.array(out, dtype=np.float64)
    keep = np.ones(len(poly), dtype=bool)  # drop repeated points
    keep[1:] = np.hypot(*np.diff(poly, axis=0).T) > 1e-9
    keep[-1] = True
    return poly[keep]


def _cells_of_points(grid: NavGrid, xy) -> tuple[np.ndarray, np.ndarray]:
    j, i, _ = grid.cell_of(xy)
    return j, i


def _fmt(role: str, p) -> str:
    return f"{role} (" + ", ".join(f"{v:.2f}" for v in p) + ")"


def _positive(name: str, v, allow_zero: bool = False) -> float:
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise InputError("navigation grid", f"{name} must be a number, got {v!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise InputError("navigation grid", f"{name} must be a {'non-negative' if allow_zero else 'positive'} "
                                            f"number of metres, got {v!r}")
    return v
