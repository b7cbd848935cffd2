"""Closed-loop exploration without the bus: simulator core + SLAM core + planner core + explorer.

``explore_closed_loop(map_image, start, ...)`` runs the pieces the way the services do, in
SIM time (deterministic for a seed, faster than real time): the simulator's scans go to the
SLAM core; SLAM's pose and (at ``map_hz``) its map go to the planner's ``Navigator`` and to
the ``Explorer``; the explorer's goals and cancels go to the navigator (as over
``{ns}/goal`` and ``{ns}/goal/cancel``), the navigator's status back to the explorer (as
``{ns}/nav/status``), its velocity commands to the simulated base. The planner is used
only through its public core API (``Navigator``: set_pose / set_map / set_scan / set_goal /
cancel / update / status).

``glass``: a bool[H, W] mask of the map's pixels that the lidar sees through but the robot
collides with (a glass wall): the simulator collides with ``map | glass`` while its scan
model casts against ``map`` alone.

Figures come from ground truth: the true trajectory's length, the simulator's collision
count, the share of the robot-reachable free space (``floorplan.reachable_free``) that the
final SLAM map knows as free, and the wall recall (true wall pixels bordering that space with
an occupied SLAM cell within ``wall_tolerance_m``). No zenoh, no printing.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from services.maps.floorplan import reachable_free
from services.maps.map_io import MapImage

from .explorer import CLOSING, Event, Explorer, ExplorerOptions

CONTROL_HZ = 10.0
SCAN_HZ = 5.0
MAP_HZ = 1.0
# spare clearance of the second coverage figure: gaps a robot disc just fits through (but no
# planner with a safety margin drives: the cell planner needs ~0.27 m centre clearance) do not count
SAFE_MARGIN_M = 0.1


@dataclass
class LoopResult:
    """One exploration run, measured against the true map."""

    state: str
    message: str
    sim_time_s: float
    wall_time_s: float
    distance_m: float  # true trajectory length [m]
    collisions: int
    coverage: float  # share of the reachable free space known free in the final SLAM map (0..1)
    coverage_margin: float  # the same for the space reachable with SAFE_MARGIN_M of spare clearance
    wall_recall: float  # share of the true walls bordering it that SLAM mapped as occupied (0..1)
    goals: int  # frontiers selected
    blacklisted: int
    deferred: int  # planner no_path verdicts that postponed a frontier (retried later)
    reselected: int  # selections within visited_radius_m of an earlier reached / blacklisted goal
    explored_m2: float
    events: list[Event] = field(default_factory=list)
    slam_max_error_m: float = 0.0
    loop_closure: bool = True  # SLAM's back end (pose graph + loop closure) was on
    loop_closures: int = 0  # loop-closure edges SLAM accepted
    slam_final_error_m: float = 0.0  # SLAM pose vs truth at the end [m]
    final_grid: object = None
    then_result: object = None  # what ``then(live)`` returned (explore_closed_loop's ``then``)

    def figures(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in self.__dict__.items()
                if k not in ("events", "final_grid", "message")}



class SimSlamNav:
    """The simulator, SLAM and navigator cores stepped together in sim time (no bus).

    ``sense()`` at the current time: at scan ticks the simulated scan goes to SLAM, SLAM's pose
    and the scan to the navigator; at map ticks SLAM's occupancy grid to the navigator. Returns
    (SLAM pose or None, grid or None) for other consumers (the explorer). ``step()``: the
    navigator's control step, its command to the simulated base, one control period of
    simulation; the true travelled length and SLAM's largest position error accumulate."""

    def __init__(self, world, slam, nav, *, control_hz: float = CONTROL_HZ, scan_hz: float = SCAN_HZ,
                 map_hz: float = MAP_HZ):
        self.world, self.slam, self.nav = world, slam, nav
        self.dt = 1.0 / control_hz
        self.scan_period, self.map_period = 1.0 / scan_hz, 1.0 / map_hz
        self.t = 0.0
        self.next_scan = self.next_map = 0.0
        self.travelled = 0.0  # true trajectory length [m]
        self.slam_max_error_m = 0.0
        self._last_xy = world.pose[:2]

    def sense(self):
        p = grid = None
        t = self.t
        if t >= self.next_scan - 1e-9:
            angles, ranges, _q = self.world.scan()
            ok = ranges > 0
            try:
                p = self.slam.update(angles, ranges, t)
            except ValueError:
                p = None
            if p is not None:
                self.slam_max_error_m = max(self.slam_max_error_m,
                                            math.hypot(p.x - self.world.pose[0], p.y - self.world.pose[1]))
                self.nav.set_pose(p.x, p.y, p.theta, t)
            self.nav.set_scan(angles[ok], ranges[ok], t)
            if t >= self.next_map - 1e-9:
                grid = self.slam.occupancy_grid(t)
                self.nav.set_map(grid.data, grid.resolution, grid.origin_x, grid.origin_y, t)
                self.next_map += self.map_period
            self.next_scan += self.scan_period
        return p, grid

    def step(self):
        out = self.nav.update(self.t)
        if out.cmd is not None:
            self.world.command(*out.cmd, self.t)
        self.world.step(self.dt)
        self.t += self.dt
        xy = self.world.pose[:2]
        self.travelled += math.hypot(xy[0] - self._last_xy[0], xy[1] - self._last_xy[1])
        self._last_xy = xy
        return out


def make_navigator(kinematics: str, robot_radius_m: float):
    """The planner core exactly as ``lasernav planner`` builds it with its default options (the
    costmap planner, services/planner/params.py), for an omni or diff base and a robot radius."""
    from services.planner.navigator import Navigator
    from services.planner.params import OPTIONS
    from services.planner.service import options_from_config

    values = {name: spec.default for name, spec in OPTIONS.items()}
    values.update(kinematics=kinematics, robot_radius_m=robot_radius_m)
    return Navigator(options_from_config(values))


def slam_grid_on(map_image: MapImage, grid) -> np.ndarray:
    """i2[H, W]: the SLAM grid's value at every true-map pixel centre (-1 outside the grid)."""
    h, w = map_image.height, map_image.width
    xs, ys = map_image.pixel_to_world(np.arange(h)[:, None].repeat(w, 1), np.arange(w)[None, :].repeat(h, 0))
    data = np.asarray(grid.data).reshape(grid.height, grid.width).astype(np.int16)
    c = np.floor((xs - grid.origin_x) / grid.resolution).astype(np.int64)
    r = np.floor((ys - grid.origin_y) / grid.resolution).astype(np.int64)
    inside = (r >= 0) & (r < grid.height) & (c >= 0) & (c < grid.width)
    out = np.full((h, w), -1, dtype=np.int16)
    out[inside] = data[r[inside], c[inside]]
    return out


def map_figures(map_image: MapImage, grid, reachable: np.ndarray, wall_tolerance_m: float = 0.10,
                free_below: int = 50, occupied_from: int = 65) -> tuple[float, float]:
    """(coverage, wall_recall) of a SLAM grid against the true map (see the module docstring)."""
    on = slam_grid_on(map_image, grid)
    known_free = (on >= 0) & (on < free_below)
    # a pixel within one cell of a wall is free in the truth but may read as wall or unknown in a
    # map built from noisy scans: coverage counts reachable pixels known free OR next to a mapped wall
    occupied = on >= occupied_from
    near_wall = cv2.dilate(occupied.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    covered = reachable & (known_free | near_wall)
    coverage = float(covered.sum()) / max(1, int(reachable.sum()))
    grown = cv2.dilate(reachable.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    walls = map_image.occupied & grown
    k = 2 * int(math.ceil(wall_tolerance_m / map_image.resolution)) + 1
    occ_near = cv2.dilate(occupied.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
    recall = float((walls & occ_near).sum()) / max(1, int(walls.sum()))
    return coverage, recall


def count_reselected(events: list[Event], radius_m: float) -> int:
    """Selections whose goal or middle lies within ``radius_m`` of an EARLIER reached / blacklisted one."""
    closed: list[tuple[float, float]] = []
    bad = 0
    for e in events:
        if e.kind == "selected":
            if any(math.hypot(p[0] - q[0], p[1] - q[1]) <= radius_m - 1e-9 for p in (e.goal, e.middle)
                   for q in closed):
                bad += 1
        elif e.kind in CLOSING:
            closed.extend([e.goal, e.middle])
    return bad


def explore_closed_loop(map_image: MapImage, start: tuple[float, float, float], *,
                        options: ExplorerOptions | None = None, kinematics: str = "omni", seed: int = 0,
                        max_time_s: float = 900.0, glass: np.ndarray | None = None, robot_radius_m: float = 0.2,
                        scan_hz: float = SCAN_HZ, map_hz: float = MAP_HZ, control_hz: float = CONTROL_HZ,
                        stop_at_s: float | None = None, loop_closure: bool = True,
                        then: Callable[[SimSlamNav], object] | None = None) -> LoopResult:
    """Explore ``map_image`` from ``start`` until the explorer ends (or ``max_time_s`` of sim time).

    ``stop_at_s``: ask the explorer to stop at this sim time (what ``{ns}/explore/stop`` does).
    ``loop_closure``: SLAM's back end (pose graph, loop closure: ``lasernav slam``'s default), run
    inline (``loop_background`` off) so a run stays deterministic for a seed; False = front end only.
    ``then``: called with the still running cores (``SimSlamNav``: world, SLAM, navigator) once
    the exploration has ended, before SLAM is closed (e.g. to drive goals on the map just built,
    SLAM still in the loop: bench_costmap.premap_suite); its return value is the result's
    ``then_result``. The figures (coverage, distance, ...) are those of the exploration alone.
    """
    from services.sim.scan_model import ScanModel, ScanModelOptions
    from services.sim.world import SimOptions, World
    from services.slam.options import SlamOptions
    from services.slam.slam import Slam

    t_wall = time.perf_counter()
    o = options or ExplorerOptions()
    collide_map = map_image
    if glass is not None:
        collide_map = replace(map_image, occupied=map_image.occupied | glass)
    world = World(collide_map, start, SimOptions(kinematics=kinematics, robot_radius_m=robot_radius_m), seed=seed)
    if glass is not None:
        world.scan_model = ScanModel(map_image, ScanModelOptions(), seed=seed)  # sees through the glass
    slam = Slam(SlamOptions(initial_x_m=start[0], initial_y_m=start[1], initial_theta_rad=start[2],
                            loop_closure=loop_closure, loop_background=False))
    nav = make_navigator(kinematics, robot_radius_m)
    ex = Explorer(o)
    reachable = reachable_free(collide_map, start[:2], robot_radius_m)
    reachable_margin = reachable_free(collide_map, start[:2], robot_radius_m + SAFE_MARGIN_M)
    live = SimSlamNav(world, slam, nav, control_hz=control_hz, scan_hz=scan_hz, map_hz=map_hz)
    started = False
    while live.t < max_time_s:
        t = live.t
        p, grid = live.sense()
        if p is not None:
            ex.set_pose(p.x, p.y, p.theta, t)
        if grid is not None:
            ex.set_map(grid.data, grid.resolution, grid.origin_x, grid.origin_y, t)
        if not started:
            ex.start(t)
            started = True
        if stop_at_s is not None and t >= stop_at_s and ex.state in ("exploring", "returning"):
            ex.stop(t)
            nav.cancel(t)
        status = nav.status()
        if status["goal"] is not None:
            ex.set_nav_status(status["state"], (status["goal"]["x"], status["goal"]["y"]), t)
        out = ex.update(t)
        if out.goal is not None:
            nav.set_goal(out.goal[0], out.goal[1], t)
        elif out.cancel:
            nav.cancel(t)
        if ex.state not in ("exploring", "returning") and nav.state != "navigating":
            if stop_at_s is None or t >= stop_at_s + 2.0:
                break
        live.step()
    t = live.t
    travelled, slam_err = live.travelled, live.slam_max_error_m
    final = slam.occupancy_grid(t)  # what a save would write now
    closures = int(slam.loop_closures)
    backend_on = slam.backend is not None
    sx, sy = slam.pose[0], slam.pose[1]
    final_err = math.hypot(sx - world.pose[0], sy - world.pose[1])
    collisions = world.collisions
    then_result = then(live) if then is not None else None  # the same cores, still running
    slam.close()
    coverage, recall = map_figures(map_image, final, reachable)
    coverage_margin, _ = map_figures(map_image, final, reachable_margin)
    events = list(ex.events)
    state = ex.state if ex.state not in ("exploring", "returning") else "timeout"
    return LoopResult(state=state, message=ex.message, sim_time_s=t, wall_time_s=time.perf_counter() - t_wall,
                      distance_m=travelled, collisions=collisions, coverage=coverage,
                      coverage_margin=coverage_margin, wall_recall=recall,
                      goals=sum(e.kind == "selected" for e in events),
                      blacklisted=sum(e.kind == "blacklisted" for e in events),
                      deferred=sum(e.kind == "deferred" for e in events),
                      reselected=count_reselected(events, o.visited_radius_m), explored_m2=ex.explored_m2,
                      events=events, slam_max_error_m=slam_err, final_grid=final, loop_closure=backend_on,
                      loop_closures=closures, slam_final_error_m=final_err, then_result=then_result)


def glass_world(resolution_m: float = 0.05) -> tuple[MapImage, np.ndarray, tuple[float, float, float]]:
    """A 9 x 6 m walled room cut by a glass wall at x = 5.5 m (lidar-transparent, solid for the
    robot), with two boxes behind the glass that leave lidar shadows: frontiers the robot can
    see but never reach. Returns (map without the glass, glass mask, start pose)."""
    w, h = int(round(9.0 / resolution_m)), int(round(6.0 / resolution_m))
    occ = np.zeros((h, w), dtype=bool)
    t = 3
    occ[:t, :] = occ[-t:, :] = True
    occ[:, :t] = occ[:, -t:] = True

    def box(x0, y0, x1, y1):
        occ[int(y0 / resolution_m):int(y1 / resolution_m), int(x0 / resolution_m):int(x1 / resolution_m)] = True

    box(6.8, 1.2, 7.6, 2.0)  # behind the glass: shadows
    box(6.6, 3.8, 7.2, 4.8)
    box(2.0, 4.0, 2.6, 4.6)  # in front: something to map
    glass = np.zeros_like(occ)
    gc = int(5.5 / resolution_m)
    glass[:, gc:gc + 2] = True
    m = MapImage(occupied=occ, unknown=np.zeros_like(occ), resolution=resolution_m, name="glass")
    return m, glass, (1.5, 3.0, 0.0)
