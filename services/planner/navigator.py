"""The navigation state machine (pure: no bus, no clock; the caller passes ``now``).

Inputs: ``set_goal`` / ``cancel`` / ``teleop_override``, ``set_pose`` (map frame; none for
``pose_timeout_s`` stops the robot until one arrives),
``set_map`` (occupancy grid), ``set_scan`` (robot-frame polar). ``update(now)`` returns
the velocity command to publish (or None), and any new path or decomposition.

States (schemas.NAV_STATES): ``idle`` -> ``navigating`` -> ``reached`` | ``no_path`` |
``blocked`` | ``canceled``. While navigating, every update:

1. reached? -- the robot within ``goal_tolerance_m`` of the goal stops and latches
   ``reached`` (checked before replanning, so it never oscillates around the goal);
2. replan on every new pose or map (the thesis replanned every step): decomposition of
   the map (+ obstacle points remembered from recent scans) -> A* from the robot's cell,
   or from the nearest traversable cell when the robot's own cell reads blocked;
   a goal outside the map or inside an obstacle -> ``no_path`` at once with a message;
   ``no_path_patience`` failed replans in a row -> ``no_path`` (one noisy map does not
   abort a run);
3. obstacle stop: a point of the latest scan within the robot's radius of the next
   ``stop_distance_m`` of motion (ahead of the robot) stops it at once; the scan points
   around it are remembered as occupied for ``obstacle_memory_s`` and a replan is forced;
4. follow the path (follower.py);
5. progress watch: no progress of ``progress_m`` for ``blocked_timeout_s`` runs a
   recovery (back off from the nearest scan point, rotate in place, replan), at most
   ``max_recoveries`` times, then ``blocked``.
A Twist from teleop cancels navigation (``canceled``, "manual override").
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import astar as astar_mod
from .costmap_planner import CostmapPlanner, CostmapPlannerOptions, NoPath
from .decomposition import OCCUPIED, Decomposition, DecompositionOptions, decompose, mark_points
from .follower import FollowerOptions, follow, point_at, project_on_path

TERMINAL = ("reached", "no_path", "blocked", "canceled")
PLANNERS = ("costmap", "cells")
SLAM_STOP_STATES = ("lost", "relocalizing")  # SlamStatus states that stop the robot until SLAM tracks again


@dataclass(frozen=True)
class NavigatorOptions:
    """Navigation parameters (costmap planner, decomposition and follower options nested).

    planner: ``costmap`` (default: costmap at the map's resolution, exact A*, smoothing) or
    ``cells`` (the thesis's cell decomposition + A* on cells).
    """

    planner: str = "costmap"
    costmap: CostmapPlannerOptions = field(default_factory=CostmapPlannerOptions)
    decomposition: DecompositionOptions = field(default_factory=DecompositionOptions)
    follower: FollowerOptions = field(default_factory=FollowerOptions)
    heuristic: str = "octile"  # manhattan | euclidean | octile
    connectivity: int = 8  # 4 | 8
    stop_distance_m: float = 0.35  # obstacle look-ahead along the motion [m]
    obstacle_margin_m: float = 0.03  # a scan point closer than radius + this to the motion stops [m]
    explained_m: float = 0.10  # costmap planner: scan points this near a mapped obstacle are the map's [m]
    shortcut_margin_m: float = 0.05  # follower shortcuts keep radius + this from mapped walls [m]
    obstacle_memory_s: float = 4.0  # how long stop-triggering scan points stay occupied [s]
    obstacle_mark_radius_m: float = 1.5  # scan points within this of the robot are remembered [m]
    blocked_timeout_s: float = 6.0  # no progress for this long starts a recovery [s]
    progress_m: float = 0.10  # remaining distance must shrink by this to count as progress [m]
    max_recoveries: int = 2  # recoveries before giving up with "blocked"
    backoff_speed_mps: float = 0.12  # recovery back-off speed [m/s]
    backoff_s: float = 1.0  # recovery back-off duration [s]
    recovery_wz_radps: float = 0.8  # recovery rotation speed [rad/s]
    recovery_rotate_s: float = 2.0  # recovery rotation duration [s]
    unknown_margin_m: float = 50.0  # goals farther than this outside the map are refused [m] (closer
    #                                 ones are planned through unknown space while unknown = free)
    outside_patience_m: float = 8.0  # a goal outside the map: if the robot drives this far while the map
    #                                  does not grow towards it, every plan goes round the mapped area
    #                                  outside it and the trip (driven + planned) keeps growing, it lies
    #                                  behind walls: no_path [m] (0 = off)
    outside_steady_m: float = 6.0  # ... but the count restarts after this much driving with the trip not
    #                                growing: the route holds, the robot drives down it [m]
    outside_trip_growth_m: float = 0.5  # the trip (driven + planned) grows when it exceeds its last
    #                                     growth by this much [m]
    outside_detour_m: float = 3.0  # a plan that runs outside the map this much more than
    #                                outside_detour_ratio x the goal's own distance outside it goes round the map [m]
    outside_detour_ratio: float = 2.0  # a route into an unseen room crosses the map's edge (the goal's
    #                                    distance out) and may run along it as far again to the goal
    #                                    (its door up to 45 deg off the goal's direction) [-]
    outside_min_m: float = 2.0  # goals nearer the map than this are always pursued (an unseen room
    #                             along the mapped area's edge) [m]
    grid_margin_m: float = 1.0  # unknown (free) margin kept around robot and goal [m]
    map_margin_m: float = 2.0  # unknown (free) margin planned in around the map [m] (SLAM maps
    #                            grow as the robot explores; 0 for a fixed, walled map)
    start_search_m: float = 1.0  # how far to look for a free start cell [m]
    goal_search_m: float = 0.5  # a goal too close to a wall moves to a free cell this near [m]
    no_path_patience: int = 3  # consecutive failed replans before no_path
    scan_timeout_s: float = 1.0  # older scans are not used for the obstacle stop [s]
    pose_timeout_s: float = 0.25  # no pose for this long (SLAM stalled or gone): stop and wait [s]
    yaw_tolerance_rad: float = 0.10  # a goal with a heading: reached when within this of it [rad]
    max_grid_px: int = 25_000_000  # planning area (map + robot + goal + margins) larger than this many
    #                                map pixels is refused (a pose or map far off would exhaust memory)

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ValueError(f"planner must be one of {', '.join(PLANNERS)}, got {self.planner!r}")
        astar_mod.heuristic_code(self.heuristic)
        if self.connectivity not in astar_mod.CONNECTIVITIES:
            raise ValueError(f"connectivity must be 4 or 8, got {self.connectivity}")
        if not (math.isfinite(self.pose_timeout_s) and self.pose_timeout_s > 0):
            raise ValueError(f"pose_timeout_s must be > 0, got {self.pose_timeout_s}")

    @property
    def robot_radius_m(self) -> float:
        """The robot disc radius of the active planner [m]."""
        if self.planner == "costmap":
            return self.costmap.costmap.robot_radius_m
        return self.decomposition.robot_radius_m


@dataclass(frozen=True)
class Plan:
    """A planned path: points f[N, 2] (map frame, cell centres, last = target) [m], cells i[N, 2]."""

    points: np.ndarray
    cells: np.ndarray
    length_m: float
    cost_cells: float
    plan_ms: float
    expanded: int
    heuristic: str
    start_moved: bool  # the robot's cell was blocked: planned from the nearest free cell


@dataclass(frozen=True)
class NavOutput:
    """What one update produced. cmd: (vx, vy, wz) to publish or None (nothing to publish)."""

    cmd: tuple[float, float, float] | None
    plan: Plan | None = None
    decomposition: Decomposition | None = None
    status_changed: bool = False


_NoPath = NoPath


class Navigator:
    """One robot's navigation; not thread-safe (the service serialises calls)."""

    def __init__(self, options: NavigatorOptions | None = None) -> None:
        self.options = options or NavigatorOptions()
        self.state = "idle"
        self.message = "no goal"
        self.goal: tuple[float, float] | None = None
        self.goal_theta: float | None = None  # requested final heading [rad], or None
        self.remaining_m = 0.0
        self.replans = 0
        self.obstacle_stops = 0
        self.recoveries = 0
        self.status_version = 0
        self.plan: Plan | None = None
        self.decomposition: Decomposition | None = None
        self.plan_times_ms: list[float] = []
        self.build_times_ms: list[float] = []  # costmap (re)builds [ms]
        self._pose: tuple[float, float, float] | None = None
        self._pose_time = -math.inf
        self._pose_seq = 0
        self._planned_pose_seq = -1
        self._map = None  # (data, resolution, origin_x, origin_y)
        self._map_seq = 0
        self._decomp_key: tuple | None = None
        self._scan_xy: np.ndarray | None = None  # robot frame points
        self._scan_pose: tuple[float, float, float] | None = None
        self._scan_time = -math.inf
        self._memory: list[tuple[float, np.ndarray]] = []  # (stamp, map-frame points)
        self._memory_seq = 0
        self._fails = 0
        self._stop_repeat = 0
        self._best_remaining = math.inf
        self._progress_time = 0.0
        self._odometer = 0.0  # distance driven (pose to pose) [m]
        self._outside_best = math.inf  # the goal's least distance outside the map since it was set [m]
        self._outside_odometer = 0.0  # the odometer at the last update of the outside watch [m]
        self._outside_driven = 0.0  # driving counted against outside_patience_m [m]
        self._outside_trip = math.inf  # the trip (driven + planned) when it last grew [m]
        self._outside_flat = 0.0  # driving since the trip last grew [m]
        self._recovery: list[tuple[float, tuple[float, float, float]]] = []
        self._target: tuple[float, float] | None = None
        self._checkpoint: tuple[float, float] | None = None
        self._force_replan = False
        self._costmap_planner = CostmapPlanner(self.options.costmap)
        self._cmd_log: list[tuple[float, tuple[float, float, float]]] = []  # commands since the pose
        self._slam_state = "tracking"
        self._aligning = False

    # ----------------------------------------------------------------------------- inputs
    def set_options(self, options: NavigatorOptions) -> None:
        """New parameters (config change); the decomposition and path are recomputed."""
        self.options = options
        self._decomp_key = None
        self._costmap_planner = CostmapPlanner(options.costmap)
        if self._map is not None:
            self._costmap_planner.set_map(*self._map, self._memory_points())
        self._force_replan = True

    def set_pose(self, x: float, y: float, theta: float, now: float) -> None:
        """Latest robot pose (map frame) [m, m, rad]."""
        if self._pose is not None:
            step = math.hypot(float(x) - self._pose[0], float(y) - self._pose[1])
            if math.isfinite(step):
                self._odometer += step
        self._pose = (float(x), float(y), float(theta))
        self._pose_time = float(now)
        self._pose_seq += 1
        self._cmd_log = [(float(now), self._cmd_log[-1][1])] if self._cmd_log else []

    def set_map(self, data: np.ndarray, resolution: float, origin_x: float, origin_y: float, now: float) -> None:
        """Latest occupancy grid (i1[H, W], row 0 = lowest y, -1 unknown, 0..100)."""
        self._map = (np.asarray(data), float(resolution), float(origin_x), float(origin_y))
        self._map_seq += 1
        self._costmap_planner.set_map(*self._map, self._memory_points())

    def pose_deadline(self) -> float:
        """When the latest pose goes stale (``now`` clock) [s]; inf when not navigating."""
        if self.state != "navigating" or self._pose is None:
            return math.inf
        return self._pose_time + self.options.pose_timeout_s

    def set_slam_state(self, state: str, now: float) -> None:
        """SLAM's state (SlamStatus.state): ``lost`` or ``relocalizing`` stops the robot until it tracks again."""
        self._slam_state = str(state)

    def _memory_points(self) -> np.ndarray | None:
        if not self._memory:
            return None
        return np.concatenate([p for _, p in self._memory])

    def set_scan(self, angles_rad: np.ndarray, ranges_m: np.ndarray, now: float) -> None:
        """Latest scan, robot frame (CCW rad, m; invalid returns already dropped)."""
        a = np.asarray(angles_rad, dtype=float)
        r = np.asarray(ranges_m, dtype=float)
        ok = np.isfinite(a) & np.isfinite(r) & (r > 0)
        self._scan_xy = np.stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])], axis=1)
        self._scan_pose = self._pose  # where the robot was (latest pose) when the scan was taken
        self._scan_time = float(now)

    def set_goal(self, x: float, y: float, now: float, theta: float | None = None) -> None:
        """Start navigating to (x, y) [m, map frame], optionally ending at heading ``theta`` [rad].

        Replaces any current goal. A non-finite goal is refused: state ``no_path`` with the
        reason (the robot stops); a goal absurdly far outside the map is refused by the first
        update, once the map is known.
        """
        try:
            x, y = float(x), float(y)
            theta = None if theta is None else float(theta)
        except (TypeError, ValueError):
            x = y = math.nan
        if not (math.isfinite(x) and math.isfinite(y) and (theta is None or math.isfinite(theta))):
            self.goal = None
            self.plan = None
            self._target = None
            self._finish("no_path", f"goal refused: coordinates must be finite numbers (got x={x!r}, y={y!r}"
                         + ("" if theta is None else f", theta={theta!r}") + ")")
            return
        self.goal = (x, y)
        self.goal_theta = theta
        self._aligning = False
        self._target = self.goal
        self.plan = None
        self.replans = 0
        self.recoveries = 0
        self._fails = 0
        self._recovery = []
        self._best_remaining = math.inf
        self._progress_time = now
        self._checkpoint = None
        self._outside_best = math.inf
        self._outside_reset()
        self._force_replan = True
        self._set_state("navigating", f"navigating to ({x:.2f}, {y:.2f})")

    def cancel(self, now: float, message: str = "canceled by request") -> bool:
        """Stop navigating (state canceled). True when a navigation was running."""
        if self.state != "navigating":
            return False
        self._finish("canceled", message)
        return True

    def teleop_override(self, now: float) -> bool:
        """A teleop Twist arrived: manual override cancels navigation.

        No stop Twists follow (unlike cancel / no_path / blocked): teleop is driving now, and
        zero Twists from the planner would fight its commands.
        """
        canceled = self.cancel(now, "manual override")
        if canceled:
            self._stop_repeat = 0
        return canceled

    # ----------------------------------------------------------------------------- status
    def status(self) -> dict:
        """Fields of a NavStatus (without stamp)."""
        goal = None if self.goal is None else {"x": self.goal[0], "y": self.goal[1]}
        return {"state": self.state, "goal": goal, "remaining_m": float(self.remaining_m),
                "replans": int(self.replans), "message": self.message}

    def _set_state(self, state: str, message: str) -> None:
        if state != self.state or message != self.message:
            self.state = state
            self.message = message
            self.status_version += 1

    def _finish(self, state: str, message: str) -> None:
        self._set_state(state, message)
        self._recovery = []
        self._stop_repeat = 3

    # ----------------------------------------------------------------------------- update
    def update(self, now: float) -> NavOutput:
        """One control step at time ``now`` [s]."""
        version = self.status_version
        out = self._update(now)
        if out.cmd is not None:
            self._cmd_log.append((float(now), out.cmd))
        if self.status_version != version:
            out = NavOutput(out.cmd, out.plan, out.decomposition, True)
        return out

    def _stop(self, plan=None, decomposition=None) -> NavOutput:
        return NavOutput((0.0, 0.0, 0.0), plan, decomposition)

    def _update(self, now: float) -> NavOutput:
        o = self.options
        if self.state != "navigating":
            if self._stop_repeat > 0:
                self._stop_repeat -= 1
                return self._stop()
            return NavOutput(None)
        if self._pose is None or self._map is None:
            self._set_state("navigating", "waiting for " + ("pose" if self._pose is None else "map"))
            return self._stop()
        if now - self._pose_time > o.pose_timeout_s:
            self._set_state("navigating", f"waiting for pose (stale: none for over {o.pose_timeout_s:g} s): stopped")
            self._progress_time = now  # the wait is not "no progress"
            return self._stop()
        if self._slam_state in SLAM_STOP_STATES:
            self._set_state("navigating", f"SLAM {self._slam_state}: stopped until it tracks again")
            self._progress_time = now
            self._force_replan = True
            return self._stop()
        x, y, theta = self._predicted_pose(now)
        if self.message.startswith(("waiting for pose", "SLAM ")):
            self._set_state("navigating", f"navigating to ({self.goal[0]:.2f}, {self.goal[1]:.2f})")

        # absurd goal: far outside the map (checked once the map is known)
        out = self._outside_distance(*self.goal)
        if not out <= o.unknown_margin_m:
            self.plan = None
            self._finish("no_path", f"goal refused: ({self.goal[0]:.4g}, {self.goal[1]:.4g}) is {out:.4g} m outside "
                         f"the map (more than {o.unknown_margin_m:g} m beyond its edge)")
            return self._stop()
        if self._outside_unreachable(out):
            return self._stop()

        # 1. reached (before any replanning: no oscillation at the goal)
        tx, ty = self._target if self._target is not None else self.goal
        if self._aligning or math.hypot(tx - x, ty - y) <= o.follower.goal_tolerance_m:
            self.remaining_m = math.hypot(tx - x, ty - y)
            return self._arrive(theta)

        # recovery in progress: play it, replan when done
        if self._recovery:
            while self._recovery and now >= self._recovery[0][0]:
                self._recovery.pop(0)
            if self._recovery:
                return NavOutput(self._recovery[0][1])
            self._force_replan = True
            self._progress_time = now
            self._best_remaining = math.inf
            self._checkpoint = None

        # 2. replan
        new_plan = new_decomp = None
        self._expire_memory(now)
        if self._force_replan or self._pose_seq != self._planned_pose_seq or self.plan is None:
            try:
                if o.planner == "cells":
                    new_decomp = self._decompose()
                    new_plan = self._plan(self.decomposition)
                else:
                    new_decomp = self._ensure_costmap()
                    new_plan = self._plan_costmap()
            except _NoPath as exc:
                self._fails += 1
                if exc.terminal or self._fails >= o.no_path_patience:
                    self.plan = None
                    self._finish("no_path", str(exc))
                    return self._stop(None, new_decomp)
                if self.plan is None:
                    self._set_state("navigating", f"replanning: {exc}")
                    return self._stop(None, new_decomp)
            else:
                self._fails = 0
                self.plan = new_plan
                self.replans += 1
                self.plan_times_ms.append(new_plan.plan_ms)
                self._planned_pose_seq = self._pose_seq
                self._force_replan = False
                if self.message.startswith(("replanning", "obstacle", "waiting", "recover")):
                    self._set_state("navigating", f"navigating to ({self.goal[0]:.2f}, {self.goal[1]:.2f})")
        plan = self.plan
        decomp = self.decomposition if o.planner == "cells" else self._costmap_planner.costmap

        # 4. follower command (computed first: the obstacle check looks along its motion)
        radius = o.robot_radius_m
        if o.planner == "costmap":  # the path keeps its own clearance; shortcuts keep out of lethal space
            need = o.costmap.costmap.lethal_m + 0.01
        else:
            need = radius + o.shortcut_margin_m

        def segment_ok(x0, y0, x1, y1):
            return decomp.segment_clear(x0, y0, x1, y1, need)

        cmd = follow((x, y, theta), plan.points, o.follower, segment_ok if radius > 0 else None)
        self.remaining_m = cmd.remaining_m
        if cmd.at_goal:
            out = self._arrive(theta)
            return NavOutput(out.cmd, new_plan, new_decomp)

        # 3. obstacle stop on the latest scan
        if self._scan_xy is not None and now - self._scan_time <= o.scan_timeout_s and radius > 0:
            if self._obstacle_ahead((x, y, theta), cmd.target, plan.points):
                self.obstacle_stops += 1
                self._remember_scan((x, y, theta), now)
                self._force_replan = True
                self._set_state("navigating", "obstacle ahead: stopped, replanning")
                self._watch_progress(now)
                return self._stop(new_plan, new_decomp)

        # 5. progress watch
        if self._watch_progress(now):
            return self._stop(new_plan, new_decomp)
        return NavOutput((cmd.vx, cmd.vy, cmd.wz), new_plan, new_decomp)

    # ----------------------------------------------------------------------------- helpers
    def _predicted_pose(self, now: float) -> tuple[float, float, float]:
        """The latest pose moved on by the commands sent since (poses come at the scan rate,
        commands at the control rate: between two poses the robot is where it was told to go)."""
        x, y, th = self._pose
        log = self._cmd_log
        for k, (t0, (vx, vy, wz)) in enumerate(log):
            t1 = log[k + 1][0] if k + 1 < len(log) else now
            dt = min(t1, now) - max(t0, self._pose_time)
            if dt <= 0:
                continue
            c, s = math.cos(th), math.sin(th)
            x += (c * vx - s * vy) * dt
            y += (s * vx + c * vy) * dt
            th = math.atan2(math.sin(th + wz * dt), math.cos(th + wz * dt))
        return x, y, th

    def _arrive(self, theta: float) -> NavOutput:
        """At the goal position: turn in place to the requested heading, then latch ``reached``."""
        o = self.options
        if self.goal_theta is not None:
            err = math.atan2(math.sin(self.goal_theta - theta), math.cos(self.goal_theta - theta))
            if abs(err) > o.yaw_tolerance_rad:
                self._aligning = True
                self._set_state("navigating", f"turning to the goal heading {self.goal_theta:.2f} rad")
                wz = max(0.15, min(o.follower.max_wz_radps, 1.5 * abs(err)))
                return NavOutput((0.0, 0.0, math.copysign(wz, err)))
        heading = "" if self.goal_theta is None else f", heading {self.goal_theta:.2f} rad"
        self._finish("reached", f"reached ({self.goal[0]:.2f}, {self.goal[1]:.2f}{heading})")
        return self._stop()

    def _outside_reset(self) -> None:
        self._outside_odometer = self._odometer
        self._outside_driven = 0.0
        self._outside_trip = math.inf
        self._outside_flat = 0.0

    def _outside_unreachable(self, out: float) -> bool:
        """A goal outside the map's extent (``out`` m beyond it) is planned through unknown space. SLAM's
        map grows towards it as the robot drives, unless walls hide it: a goal beyond the building's
        outer walls never comes into view, and every route to it ends at a wall seen late. So while the
        goal comes no ``progress_m`` closer to the map and every plan goes round the mapped area outside
        it (``_detour_outside``), the driving is counted; ``outside_patience_m`` of it is terminal
        no_path (True: the caller stops). The count restarts when the trip (distance driven + the
        planned route's length) has not grown by ``outside_trip_growth_m`` for ``outside_steady_m`` of
        driving: the robot is driving down a route that holds. Round a building to a goal behind its
        outer walls each stretch of wall seen pushes the route further out, and the trip keeps growing
        (bundled generic map, (-3, -3): 23.5 -> 44.5 m over 12 m of driving, never steady for more than
        3.3 m). Towards a reachable goal behind a dead end the trip grows once, when the dead end is
        seen, and then holds while the robot drives back along the new route (random floor plan 2,
        goal (17.32, 1.53): 50.3 -> 49.3 m over 7 m; counted regardless, that goal was given up 8 m
        into the way back; it is now given up 7 m later, when the robot's next route runs round the
        outside of the building through the planning margin, past an unseen corner of its outer
        wall, and the trip grows as that wall is seen)."""
        o = self.options
        if out < o.outside_min_m or not o.outside_patience_m > 0:
            self._outside_best = min(self._outside_best, out)
            self._outside_reset()
            return False
        if out < self._outside_best - o.progress_m or not self._detour_outside(out):
            self._outside_best = min(self._outside_best, out)
            self._outside_reset()
            return False
        step = self._odometer - self._outside_odometer
        self._outside_odometer = self._odometer
        trip = self._odometer + self.plan.length_m
        self._outside_driven += step
        if not math.isfinite(self._outside_trip) or trip > self._outside_trip + o.outside_trip_growth_m:
            self._outside_trip = trip
            self._outside_flat = 0.0
        else:
            self._outside_flat += step
            if self._outside_flat >= o.outside_steady_m:  # the route holds: the robot is driving it
                self._outside_driven = 0.0
                self._outside_flat = 0.0
                self._outside_trip = trip
        driven = self._outside_driven
        if driven < o.outside_patience_m:
            return False
        self.plan = None
        gx, gy = self.goal
        self._finish("no_path", f"no path: goal ({gx:.2f}, {gy:.2f}) is {out:.1f} m outside the mapped area, and "
                     f"the map has not grown towards it while the robot drove {driven:.1f} m, every route going "
                     f"round the mapped area outside it and growing longer: it is behind walls (outside the "
                     f"building?); explore first or pick a goal inside the map")
        return True

    def _detour_outside(self, out: float) -> bool:
        """The current plan runs outside the map's extent for more than ``outside_detour_ratio`` x
        ``out`` + ``outside_detour_m``: it goes round the mapped area, outside it, because the way
        towards the goal across the map's edge is walled (a goal beyond the building's outer walls:
        on the bundled generic map, (-3, -3) 3.9 m out, every plan ran 15-27 m outside). A plan into
        unseen space near the goal (an unseen room) leaves the map close to the goal instead: across
        the edge (``out``) and, when the room's door is not straight across, along the edge to the
        goal; ratio 2 allows an along-edge leg as long as the crossing (random floor plan 0, goal
        (18.9, 4.6) 3.5 m out behind a door: 6.9 m outside, given up at ratio 1 before the robot
        reached the door)."""
        if self.plan is None or self._map is None or len(self.plan.points) < 2:
            return False
        data, res, ox, oy = self._map
        h, w = data.shape
        p = np.asarray(self.plan.points, dtype=float)
        inside = (p[:, 0] >= ox) & (p[:, 0] <= ox + w * res) & (p[:, 1] >= oy) & (p[:, 1] <= oy + h * res)
        seg = np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1]))
        outside_m = float(seg[~(inside[:-1] & inside[1:])].sum())
        o = self.options
        return outside_m > o.outside_detour_ratio * out + o.outside_detour_m

    def _watch_progress(self, now: float) -> bool:
        """Track progress; start a recovery or give up. True when the caller must stop.

        Progress = the robot moved ``progress_m`` since the last checkpoint, or the remaining
        path shrank by that much (the remaining length alone can grow when new walls appear).
        """
        o = self.options
        x, y, _ = self._pose
        if self._checkpoint is None:
            self._checkpoint = (x, y)
        moved = math.hypot(x - self._checkpoint[0], y - self._checkpoint[1]) >= o.progress_m
        if moved or self.remaining_m < self._best_remaining - o.progress_m:
            self._best_remaining = min(self._best_remaining, self.remaining_m)
            self._checkpoint = (x, y)
            self._progress_time = now
            return False
        if now - self._progress_time < o.blocked_timeout_s:
            return False
        if self.recoveries >= o.max_recoveries:
            self._finish("blocked", f"stuck for {o.blocked_timeout_s:.0f} s; {self.recoveries} recoveries failed")
            return True
        self.recoveries += 1
        self._recovery = self._recovery_plan(now)
        self._set_state("navigating", f"recovering ({self.recoveries}/{o.max_recoveries}): back off and rotate")
        return True

    def _recovery_plan(self, now: float) -> list[tuple[float, tuple[float, float, float]]]:
        """Back off from the nearest scan point, then rotate in place: [(end_time, cmd)]."""
        o = self.options
        steps: list[tuple[float, tuple[float, float, float]]] = []
        pts = self._scan_xy
        if pts is not None and len(pts):
            d = np.hypot(pts[:, 0], pts[:, 1])
            i = int(np.argmin(d))
            ax, ay = -pts[i, 0] / max(d[i], 1e-9), -pts[i, 1] / max(d[i], 1e-9)  # away, robot frame
            if o.follower.kinematics == "diff":
                ax, ay = (math.copysign(1.0, ax), 0.0)
            # only back off if nothing else is right behind
            along = pts @ np.array([ax, ay])
            lateral = np.abs(pts @ np.array([-ay, ax]))
            radius = o.robot_radius_m
            room = not np.any((along > 0) & (along < radius + o.backoff_speed_mps * o.backoff_s + 0.05)
                              & (lateral < radius))
            if room:
                v = o.backoff_speed_mps
                steps.append((now + o.backoff_s, (v * ax, v * ay, 0.0)))
        t0 = steps[-1][0] if steps else now
        steps.append((t0 + o.recovery_rotate_s, (0.0, 0.0, o.recovery_wz_radps)))
        return steps

    def _expire_memory(self, now: float) -> None:
        keep = [(t, p) for t, p in self._memory if now - t <= self.options.obstacle_memory_s]
        if len(keep) != len(self._memory):
            self._memory = keep
            self._memory_seq += 1
            if self._map is not None:
                self._costmap_planner.set_map(*self._map, self._memory_points())

    def _remember_scan(self, pose, now: float) -> None:
        x, y, theta = self._scan_pose or pose  # the scan's own pose: points stay where they were seen
        pts = self._scan_xy
        near = pts[np.hypot(pts[:, 0], pts[:, 1]) <= self.options.obstacle_mark_radius_m]
        c, s = math.cos(theta), math.sin(theta)
        world = np.stack([x + c * near[:, 0] - s * near[:, 1], y + s * near[:, 0] + c * near[:, 1]], axis=1)
        world = self._unexplained(world)
        if len(world) == 0:
            return
        self._memory.append((now, world))
        self._memory_seq += 1
        if self._map is not None:
            self._costmap_planner.set_map(*self._map, self._memory_points())

    def _unexplained(self, world: np.ndarray) -> np.ndarray:
        """Costmap planner: the scan points (map frame) the map does not explain, i.e. farther than
        ``explained_m`` from every mapped obstacle. Mapped walls are already kept at the robot's
        clearance by the costmap; stopping for them would refuse every narrow passage."""
        cm = self._costmap_planner.costmap if self.options.planner == "costmap" else None
        if cm is None or len(world) == 0:
            return world
        return world[cm.clearance_at(world[:, 0], world[:, 1]) > self.options.explained_m]

    def _obstacle_ahead(self, pose, target, path_points) -> bool:
        """A scan point within radius + margin of the motion ahead (robot -> target, path) ?"""
        o = self.options
        x, y, theta = pose
        pts = self._scan_xy
        if pts is None or len(pts) == 0:
            return False
        sx, sy, sth = self._scan_pose or pose  # map-frame points from the pose the scan was taken at
        c, s = math.cos(sth), math.sin(sth)
        world = self._unexplained(
            np.stack([sx + c * pts[:, 0] - s * pts[:, 1], sy + s * pts[:, 0] + c * pts[:, 1]], axis=1))
        if len(world) == 0:
            return False
        tx, ty = target
        ux, uy = tx - x, ty - y
        n = math.hypot(ux, uy)
        if n < 1e-9:
            return False
        ux, uy = ux / n, uy / n
        rel = world - np.array([x, y])
        ahead = rel @ np.array([ux, uy]) > 0.0
        if not np.any(ahead):
            return False
        cand = world[ahead]
        need = o.robot_radius_m + o.obstacle_margin_m
        # motion: the straight segment to the look-ahead target, clipped to stop_distance_m
        reach = min(n, o.stop_distance_m)
        segs = [((x, y), (x + ux * reach, y + uy * reach))]
        if reach < o.stop_distance_m:  # target closer than the stop distance: continue along the path
            segs.append(((tx, ty), _walk_from(path_points, tx, ty, o.stop_distance_m - reach)))
        for (ax, ay), (bx, by) in segs:
            if _min_dist_to_segment(cand, ax, ay, bx, by) < need:
                return True
        return False

    def _ensure_costmap(self):
        """The costmap planner's costmap when it was rebuilt now (to publish), else None."""
        x, y, _ = self._pose
        try:
            rebuilt = self._costmap_planner.ensure_costmap((x, y), self.goal)
        except NoPath as exc:
            raise NoPath(f"no path: {exc}", exc.terminal) from None
        if rebuilt:
            self.build_times_ms.append(self._costmap_planner.build_ms)
            return self._costmap_planner.costmap
        return None

    def _plan_costmap(self) -> Plan:
        x, y, _ = self._pose
        try:
            res = self._costmap_planner.plan((x, y), self.goal)
        except NoPath as exc:
            raise NoPath(f"no path: {exc}", exc.terminal) from None
        self._target = res.target
        return Plan(points=res.points, cells=res.cells, length_m=res.length_m, cost_cells=res.cost,
                    plan_ms=res.plan_ms, expanded=res.expanded, heuristic="octile", start_moved=res.start_moved)

    def _decompose(self) -> Decomposition | None:
        """Recompute the decomposition when the map, memory, goal or extent changed."""
        o = self.options
        data, res, ox, oy = self._map
        x, y, _ = self._pose
        gx, gy = self.goal
        # grid extent must cover robot and goal; re-decompose when they leave the covered area
        d = self.decomposition
        covered = d is not None and all(
            d.contains(*d.world_to_cell(px, py)) and 0 < d.world_to_cell(px, py)[0] < d.height - 1
            and 0 < d.world_to_cell(px, py)[1] < d.width - 1 for px, py in ((x, y), (gx, gy)))
        key = (self._map_seq, self._memory_seq, self.goal)
        if covered and key == self._decomp_key:
            return None
        if self._memory:
            data = mark_points(data, res, ox, oy, np.concatenate([p for _, p in self._memory]))
        h, w = data.shape
        mm, gm = o.map_margin_m, o.grid_margin_m
        pts = [(x, y)]
        if self._outside_distance(gx, gy) <= o.unknown_margin_m:  # not absurdly far outside the map
            pts.append((gx, gy))
        xs = [p[0] for p in pts]
        ys = [p[1] for p in pts]
        cover = (min(ox - mm, min(xs) - gm), min(oy - mm, min(ys) - gm),
                 max(ox + w * res + mm, max(xs) + gm), max(oy + h * res + mm, max(ys) + gm))
        area_px = (cover[2] - cover[0]) / res * ((cover[3] - cover[1]) / res)
        if not area_px <= o.max_grid_px:  # also catches inf / nan
            raise _NoPath(f"no path: planning area {cover[2] - cover[0]:.0f} m x {cover[3] - cover[1]:.0f} m at "
                          f"{res:g} m/px is too large (robot at ({x:.1f}, {y:.1f}), "
                          f"{self._outside_distance(x, y):.1f} m outside the map)", terminal=False)
        self.decomposition = decompose(data, res, ox, oy, o.decomposition, cover=cover)
        self._decomp_key = key
        return self.decomposition

    def _outside_distance(self, px: float, py: float) -> float:
        """How far (m) a point lies outside the map's extent (0 inside)."""
        data, res, ox, oy = self._map
        h, w = data.shape
        dx = max(ox - px, 0.0, px - (ox + w * res))
        dy = max(oy - py, 0.0, py - (oy + h * res))
        return math.hypot(dx, dy)

    def _plan(self, d: Decomposition) -> Plan:
        o = self.options
        gx, gy = self.goal
        x, y, _ = self._pose
        out = self._outside_distance(gx, gy)
        if out > o.unknown_margin_m:
            raise _NoPath(f"no path: goal ({gx:.2f}, {gy:.2f}) is outside the map ({out:.1f} m beyond its edge)",
                          terminal=True)
        gr, gc = d.world_to_cell(gx, gy)
        if not d.contains(gr, gc) or d.state[gr, gc] == OCCUPIED:
            raise _NoPath(f"no path: goal ({gx:.2f}, {gy:.2f}) is inside an obstacle", terminal=True)
        target = (gx, gy)
        if not d.traversable[gr, gc]:
            near = d.nearest_traversable(gr, gc, max_cells=max(1, int(o.goal_search_m / d.cell_m)))
            if near is None:
                raise _NoPath(f"no path: goal ({gx:.2f}, {gy:.2f}) is too close to an obstacle for a "
                              f"{o.decomposition.robot_radius_m:.2f} m robot", terminal=True)
            gr, gc = near
            cx, cy = d.cell_to_world(gr, gc)
            target = (float(cx), float(cy))
        sr, sc = d.world_to_cell(x, y)
        start_moved = False
        if not (d.contains(sr, sc) and d.traversable[sr, sc]):
            near = d.nearest_traversable(sr, sc, max_cells=max(1, int(o.start_search_m / d.cell_m)))
            if near is None:
                raise _NoPath(f"no free cell within {o.start_search_m:.1f} m of the robot", terminal=False)
            sr, sc = near
            start_moved = True
        t0 = time.perf_counter()
        res = astar_mod.astar(d.traversable, (sr, sc), (gr, gc), connectivity=o.connectivity,
                              heuristic=o.heuristic)
        plan_ms = (time.perf_counter() - t0) * 1e3
        if res is None:
            raise _NoPath(f"no path: no free route to goal ({gx:.2f}, {gy:.2f}) (path not found)", terminal=False)
        cx, cy = d.cell_to_world(res.cells[:, 0], res.cells[:, 1])
        points = np.stack([cx, cy], axis=1).astype(float)
        # end exactly at the goal when the last stretch inside the goal cell is clear
        need = o.decomposition.robot_radius_m + o.obstacle_margin_m
        if target == (gx, gy) and (need <= 0 or d.segment_clear(points[-1, 0], points[-1, 1], gx, gy, need)):
            points[-1] = (gx, gy)
        else:
            target = (float(points[-1, 0]), float(points[-1, 1]))
        self._target = target
        seg = np.diff(points, axis=0)
        length = float(np.hypot(seg[:, 0], seg[:, 1]).sum()) if len(points) > 1 else 0.0
        return Plan(points=points, cells=res.cells, length_m=length, cost_cells=res.cost, plan_ms=plan_ms,
                    expanded=res.expanded, heuristic=o.heuristic, start_moved=start_moved)


def _min_dist_to_segment(pts: np.ndarray, ax: float, ay: float, bx: float, by: float) -> float:
    """Smallest distance [m] of points f[N, 2] to segment a-b."""
    if len(pts) == 0:
        return math.inf
    a = np.array([ax, ay])
    ab = np.array([bx - ax, by - ay])
    denom = float(ab @ ab)
    rel = pts - a
    t = np.zeros(len(pts)) if denom <= 0 else np.clip(rel @ ab / denom, 0.0, 1.0)
    d = rel - t[:, None] * ab
    return float(np.sqrt((d * d).sum(axis=1)).min())


def _walk_from(points: np.ndarray, x: float, y: float, dist: float) -> tuple[float, float]:
    """Point ``dist`` further along the polyline than its closest point to (x, y)."""
    s, cum = project_on_path(points, x, y)
    return point_at(points, cum, s + dist)
