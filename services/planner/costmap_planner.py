"""The costmap planner: occupancy grid -> costmap -> exact A* -> smoothed path (pure, no I/O).

``CostmapPlanner.plan(robot_xy, goal_xy)`` plans at the map's own resolution (costmap.py) with
the resumable backward A* (search.py) and smooths the result within clearance (smooth.py).
The costmap is rebuilt only when the map (or the marked obstacle points) changes or the
robot / goal leave the planning area; the search is reused while costmap and goal pixel stay
the same, so a replan on a new pose usually costs a walk along parent pointers.

Refusals (``NoPath``, with ``terminal`` = give up at once):
- goal inside an obstacle (an occupied pixel) -> "inside an obstacle" (terminal);
- goal closer to a wall than the robot radius, no free pixel within ``goal_search_m`` ->
  "too close to an obstacle" (terminal);
- goal in unknown space while unknown is lethal (terminal);
- robot and goal in different connected components -> "no free route" (not terminal: a
  SLAM map can close a door for a moment; the navigator's patience decides).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .costmap import Costmap, CostmapOptions, build_costmap, planning_area, update_costmap
from .decomposition import mark_points
from .search import GoalSearch, PaddedGrid, Workspace
from .smooth import smooth_cells


class NoPath(Exception):
    """No path now; ``terminal``: the goal itself is impossible (do not retry)."""

    def __init__(self, message: str, terminal: bool):
        super().__init__(message)
        self.terminal = terminal


@dataclass(frozen=True)
class CostmapPlannerOptions:
    """Costmap planner parameters (costmap options nested)."""

    costmap: CostmapOptions = field(default_factory=CostmapOptions)
    smooth_clearance_m: float = 0.15  # smoothing keeps radius + this where there is room [m]
    smooth_horizon_m: float = 12.0  # smooth this much of the path ahead; beyond it, the A* pixels [m]
    #                                 (replanned at every pose, so the near part is always fresh)
    grid_margin_m: float = 1.0  # unknown (free) margin kept around robot and goal [m]
    map_margin_m: float = 2.0  # unknown margin planned in around the map [m] (0: fixed, walled map)
    start_search_m: float = 1.0  # a robot pixel reading lethal plans from the nearest free pixel this near [m]
    goal_search_m: float = 0.5  # a goal too close to a wall moves to the nearest free pixel this near [m]
    max_grid_px: int = 25_000_000  # planning areas larger than this many pixels are refused
    fine_resolution_m: float = 0.018  # maps are planned on pixels split k x k, k = round(res / this)
    fine_max_px: int = 400_000  # ... while the split planning area stays below this many pixels


@dataclass(frozen=True)
class CostmapPlan:
    """points f[N, 2] smoothed waypoints (map frame) [m], last = target; cells i[M, 2] A* pixels;
    cost (A* cost in pixel sides), plan_ms (A* + smoothing) [ms], expanded (nodes, this call),
    start_moved (planned from the nearest free pixel), target (x, y) [m]."""

    points: np.ndarray
    cells: np.ndarray
    length_m: float
    cost: float
    plan_ms: float
    expanded: int
    start_moved: bool
    target: tuple[float, float]


class CostmapPlanner:
    """Holds the costmap and the reusable search for one robot; not thread-safe."""

    def __init__(self, options: CostmapPlannerOptions | None = None) -> None:
        self.options = options or CostmapPlannerOptions()
        self.costmap: Costmap | None = None
        self.build_ms = 0.0
        self._map = None  # (data, res, ox, oy)
        self.split = 1  # costmap pixels per map pixel side (``_split``)
        self._connected_key = None  # (costmap, version, goal pixel) the components check last passed
        self._marked: np.ndarray | None = None  # buffer of the map with marked points (reused)
        self._pending: list = []  # costmap changes not yet applied to the search (``_apply_pending``)
        self._points: np.ndarray | None = None
        self._dirty = True
        self._area = None
        self._grid: PaddedGrid | None = None
        self._search: GoalSearch | None = None
        self._ws: Workspace | None = None
        self.builds = 0
        self.kept = 0  # rebuilds after which the search was kept (exact rule, see _keep_search)
        self.full_builds = 0
        self.repaired = 0  # rebuilds after which the search was repaired (reset where it depended on change)
        self.relaxed = 0  # rebuilds after which the search was relaxed (reopened around cheaper pixels)

    def set_map(self, data: np.ndarray, resolution: float, origin_x: float, origin_y: float,
                marked_points: np.ndarray | None = None) -> None:
        """New occupancy grid (and optional map-frame points f[N, 2] to mark as occupied)."""
        self._map = (np.asarray(data), float(resolution), float(origin_x), float(origin_y))
        self._points = None if marked_points is None or len(marked_points) == 0 else np.asarray(marked_points)
        self._dirty = True

    def outside_distance(self, px: float, py: float) -> float:
        """How far (m) a point lies outside the map's extent (0 inside)."""
        data, res, ox, oy = self._map
        h, w = data.shape
        return math.hypot(max(ox - px, 0.0, px - (ox + w * res)), max(oy - py, 0.0, py - (oy + h * res)))

    def _inside_area(self, x: float, y: float, slack_m: float) -> bool:
        cm = self.costmap
        r, c = cm.world_to_cell(x, y)
        s = int(math.ceil(slack_m / cm.resolution))
        return s <= r < cm.height - s and s <= c < cm.width - s

    def ensure_costmap(self, robot_xy: tuple[float, float], goal_xy: tuple[float, float]) -> bool:
        """(Re)build the costmap if needed; True when a new one was built."""
        if self._map is None:
            raise NoPath("no map yet", terminal=False)
        o = self.options
        covered = self.costmap is not None and all(
            self._inside_area(px, py, o.grid_margin_m * 0.5) for px, py in (robot_xy, goal_xy))
        if not self._dirty and covered:
            return False
        data, res, ox, oy = self._map
        area = planning_area(data.shape, res, ox, oy, [robot_xy, goal_xy], o.grid_margin_m, o.map_margin_m)
        if not area[2] * area[3] <= o.max_grid_px:
            raise NoPath(f"planning area {area[3] * res:.0f} m x {area[2] * res:.0f} m at {res:g} m/px is too "
                         f"large (limit {o.max_grid_px} px)", terminal=False)
        k = self._split(res, area)
        if k > 1:  # the same squares, split: paths through centres of finer pixels
            data = np.repeat(np.repeat(data, k, axis=0), k, axis=1)
            res = res / k
            area = planning_area(data.shape, res, ox, oy, [robot_xy, goal_xy], o.grid_margin_m, o.map_margin_m)
        self.split = k
        if self._points is not None:
            data = self._marked = mark_points(data, res, ox, oy, self._points, out=self._marked)
        t0 = time.perf_counter()
        changes = None
        if self.costmap is not None and area == self._area and self._grid is not None:
            changes = update_costmap(self.costmap, data, area)
        if changes is None:  # first, moved or widely changed: full build
            self.costmap = build_costmap(data, res, ox, oy, o.costmap, area=area)
            self.costmap.split = k
            self._grid = PaddedGrid(~self.costmap.lethal, self.costmap.cell_cost)
            if self._ws is None or self._ws.n != self._grid.size:
                self._ws = Workspace(self._grid.size)
            self._search = None
            self._pending = []
            self.full_builds += 1
        else:
            rows, cols, _old_lethal, _old_cost = changes
            if len(rows):
                self._grid.update(rows, cols, ~self.costmap.lethal[rows, cols], self.costmap.cell_cost[rows, cols])
                # the search is repaired / relaxed when next used, after the components check:
                # an unreachable goal is answered without touching it
                self._pending.append(changes)
            elif self._search is not None:
                self.kept += 1
        self._area = area
        self.build_ms = (time.perf_counter() - t0) * 1e3
        self._dirty = False
        self.builds += 1
        return True

    def _split(self, res: float, area) -> int:
        """How many finer pixels per map pixel side to plan on (1: the map's own).

        Centres of 5 cm pixels can all miss a corridor's middle by up to 2.5 cm, which at 1.25x
        the robot's diameter is more than the room left beside the disc: the costmap pixels are
        the map's pixels split k x k (the same squares; 5 cm -> 3, 1.7 cm; 2.5 cm -> 1), while
        the planning area stays small enough (``fine_max_px``; k shrinks first). The split
        costs k^2 pixels: bigger areas (the bundled maps with the SLAM margin, a 400 x 400
        building) are planned at the map's own resolution."""
        o = self.options
        k = max(1, int(round(res / o.fine_resolution_m))) if o.fine_resolution_m > 0 else 1
        while k > 1 and area[2] * area[3] * k * k > o.fine_max_px:
            k -= 1
        return k

    def _apply_pending(self, goal: tuple[int, int]) -> None:
        """Bring the search up to date with the costmap changes since it last ran: per pixel, its
        value when the search last saw it (the first pending record) against the current one."""
        pending, self._pending = self._pending, []
        if not pending or self._search is None:
            return
        if self._search.goal != goal:  # a new search starts anyway
            self._search = None
            return
        rows = np.concatenate([p[0] for p in pending])
        cols = np.concatenate([p[1] for p in pending])
        flat = rows * self.costmap.width + cols
        _u, first = np.unique(flat, return_index=True)
        old_lethal = np.concatenate([p[2] for p in pending])[first]
        old_cost = np.concatenate([p[3] for p in pending])[first]
        if not self._keep_search(rows[first], cols[first], old_lethal, old_cost):
            self._search = None

    def _keep_search(self, rows: np.ndarray, cols: np.ndarray, old_lethal: np.ndarray,
                     old_cost: np.ndarray) -> bool:
        """Can the current search survive these changed pixels (new values in self.costmap)?

        Exact either way. Pixels that got DEARER (or lethal) and that the search reached: it is
        repaired (GoalSearch.repair: everything whose parent chain runs through them is reset,
        the rest kept; unreached ones change nothing: the closed pixels' optimal paths run
        through closed pixels only). Pixels that got CHEAPER (or freed): the reached pixels
        around them are reopened (GoalSearch.relax) and the next queries propagate the lower
        costs, as LPA* / D* Lite do. Unknown space becoming known free changes nothing in the
        costmap (unknown = free), so SLAM's growing map keeps the search.
        """
        search = self._search
        if search is None:
            return False
        if len(rows) == 0:
            self.kept += 1
            return True
        new_lethal = self.costmap.lethal[rows, cols]
        new_cost = self.costmap.cell_cost[rows, cols]
        both = ~new_lethal & ~old_lethal
        up = (new_lethal & ~old_lethal) | (both & (new_cost > old_cost))
        down = (old_lethal & ~new_lethal) | (both & (new_cost < old_cost))
        flat = self._grid.flat_many(rows, cols)
        touched = up & search.touched(flat)
        if touched.any():  # repair: reset what depended on the dearer pixels, keep the rest (exact)
            if not search.repair(flat[touched]):
                return False
            self.repaired += 1
        if down.any():
            if not search.relax(flat[down]):
                return False
            self.relaxed += 1
        if not touched.any() and not down.any():
            self.kept += 1
        return True

    def plan(self, robot_xy: tuple[float, float], goal_xy: tuple[float, float]) -> CostmapPlan:
        """Plan from the robot to the goal (map frame, m); raises NoPath."""
        o = self.options
        self.ensure_costmap(robot_xy, goal_xy)
        cm = self.costmap
        gx, gy = goal_xy
        x, y = robot_xy
        gr, gc = cm.world_to_cell(gx, gy)
        target = (float(gx), float(gy))
        if not cm.contains(gr, gc):  # cannot happen: the area covers the goal
            raise NoPath(f"goal ({gx:.2f}, {gy:.2f}) is outside the planning area", terminal=True)
        if cm.lethal[gr, gc]:
            if cm.clearance_m[gr, gc] <= 0.0:
                raise NoPath(f"goal ({gx:.2f}, {gy:.2f}) is inside an obstacle", terminal=True)
            if o.costmap.unknown == "lethal" and not cm.known[gr, gc]:
                raise NoPath(f"goal ({gx:.2f}, {gy:.2f}) is in unknown space (unknown = lethal)", terminal=True)
            near = cm.nearest_free(gr, gc, max(1, int(o.goal_search_m / cm.resolution)))
            if near is None:
                raise NoPath(f"goal ({gx:.2f}, {gy:.2f}) is too close to an obstacle for a "
                             f"{o.costmap.robot_radius_m:.2f} m robot", terminal=True)
            gr, gc = near
            cx, cy = cm.cell_to_world(gr, gc)
            target = (float(cx), float(cy))
        sr, sc = cm.world_to_cell(x, y)
        start_moved = False
        if not cm.contains(sr, sc) or cm.lethal[sr, sc]:
            near = cm.nearest_free(sr, sc, max(1, int(o.start_search_m / cm.resolution)))
            if near is None:
                raise NoPath(f"no free pixel within {o.start_search_m:.1f} m of the robot", terminal=False)
            sr, sc = near
            start_moved = True
        key = (id(cm), cm.version, (gr, gc))
        if cm._labels is not None or key != self._connected_key:
            # components: from the labels, or (stale after a change) two bounded floods once per
            # costmap version and goal; undecided (both regions big) leaves it to the search
            if cm.reachable_now((sr, sc), (gr, gc), budget_px=25_000) is False:
                raise NoPath(f"no free route to goal ({gx:.2f}, {gy:.2f}) (path not found: robot and goal are "
                             f"in different free regions)", terminal=False)
            self._connected_key = key
        t0 = time.perf_counter()
        self._apply_pending((gr, gc))
        if self._search is None or self._search.goal != (gr, gc):
            self._search = GoalSearch(self._grid, (gr, gc), self._ws)
        found = self._search.path_from((sr, sc))
        if found is None:  # components undecided (both big) and the search ran out: separate regions
            raise NoPath(f"no free route to goal ({gx:.2f}, {gy:.2f}) (path not found: robot and goal are in "
                         f"different free regions)", terminal=False)
        cells, cost = found
        need = o.costmap.robot_radius_m + o.smooth_clearance_m
        horizon = max(2, int(o.smooth_horizon_m / cm.resolution))
        way = smooth_cells(cells[:horizon + 1], cm.clearance_m, need)
        if len(cells) > horizon + 1:  # the far part: the A* pixels themselves
            way = np.concatenate([way, cells[horizon + 1:]])
        plan_ms = (time.perf_counter() - t0) * 1e3
        px, py = cm.cell_to_world(way[:, 0], way[:, 1])
        points = np.stack([px, py], axis=1).astype(float)
        # end exactly at the goal when the last stretch keeps the lethal clearance
        if target == (float(gx), float(gy)) and cm.segment_clear(points[-1, 0], points[-1, 1], gx, gy,
                                                                    o.costmap.lethal_m):
            points[-1] = (gx, gy)
        else:
            target = (float(points[-1, 0]), float(points[-1, 1]))
        seg = np.diff(points, axis=0)
        length = float(np.hypot(seg[:, 0], seg[:, 1]).sum()) if len(points) > 1 else 0.0
        return CostmapPlan(points=points, cells=cells, length_m=length, cost=cost, plan_ms=plan_ms,
                           expanded=self._search.last_expanded, start_moved=start_moved, target=target)
