"""Frontier exploration: which frontier to visit next, and when to give one up (pure core).

No bus and no clock: the caller passes ``now`` [s] and feeds the live SLAM map, the pose and
the planner's NavStatus for the goal it sent; ``update(now)`` says what to do (a new goal,
a cancel, the exploration finished). The service (service.py) and the benchmark (bench.py)
drive it the same way.

Selecting the next frontier (``strategy="cost"``, the greedy rule): every candidate frontier gets a goal
- the reachable, traversable cell nearest its middle (within ``goal_search_m``) - and a
path distance ``d`` [m] along the grid from the robot (one Dijkstra, costmap.py). The
chosen one minimises

    cost = d  -  gain_weight * min(gain, gain_cap_m2)  +  turn_weight_m * |turn|

``gain`` is the unknown area [m^2] around the frontier (its expected information gain,
frontiers.py), ``turn`` the angle [rad] between the direction the robot travelled to its
last goal and the direction to the new one (keeps it sweeping on instead of zig-zagging).
``strategy="tour"`` (ours, the default) orders the candidates as a tour instead (tour.py,
after Kulich et al. 2011 and the global tour of TARE / FUEL): the candidates within
``tour_radius_m`` more path than the nearest one (at most ``tour_nodes``) are visited in the
order of the shortest open path from the robot over costmap path distances (one bounded
Dijkstra per candidate) that ends towards the nearest of the other candidates - finish the
region the robot is in, then move on - and the robot drives to the first of them. The tour
is re-planned at every selection; the previous tour's next frontier is kept unless the new
tour is ``tour_hysteresis_m`` shorter (no flip-flopping between directions). The room comes
first: while the robot's room (rooms.py: the free space wider than a door) has a candidate,
every candidate in another room counts ``room_penalty_m`` more path. Ours skips a frontier whose
unknown side is an enclosed pocket smaller than ``min_pocket_m2`` (frontiers.py: the largest
connected unknown region it borders): a shadow behind a box or a sliver along a wall, which no
trip can turn into more than that much map.
``strategy="nearest"`` is Yamauchi's (1997) nearest-frontier rule: ``cost = d``, and the
robot drives to its frontier until it arrives (``switch_on_vanish`` off), the baseline of
``lasernav bench explore``.

Giving a frontier up: the target is *reached* when the planner reports ``reached`` or the
robot comes within ``reach_m`` of the goal; it is *observed* (``switch_on_vanish``) when the
frontier disappeared from the map - seen on the way, no need to drive there; a frontier
whose middle comes back within ``observed_radius_m`` of an observed target's middle (edge
cells flickering between free and wall) is the same place and not selected again. It is
*deferred* when the planner reports ``no_path`` (a SLAM map still being built can close a
door for a moment): it is not selected for ``retry_after_s``, and the exploration does not end
while one waits; the ``max_no_path``-th no_path blacklists it. It is *blacklisted* when the
planner reports ``blocked``, when the robot did not move ``stall_progress_m`` for
``stall_timeout_s`` (pushing against glass it cannot see), or when the goal takes longer
than ``goal_timeout_s``. A frontier whose goal or middle lies within ``visited_radius_m``
of a reached or blacklisted goal is never selected again: no oscillation between frontiers
(an observed frontier is gone; new frontiers near it are new unknown space, not the same one).

Stopping: when ``done_confirm_maps`` fresh maps in a row leave no selectable frontier the
exploration ends (``done``), after driving back to the start first with
``return_to_start``. An ``area`` (x0, y0, x1, y1) [m] bounds it: frontiers outside are ignored.
A ``canceled`` NavStatus for our goal (a teleop override) stops the exploration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .costmap import Costmap, CostmapOptions
from .frontiers import Frontier, FrontierOptions, find_frontiers
from .rooms import room_labels
from .tour import open_tour, path_matrix, tour_length

STRATEGIES = ("tour", "cost", "nearest")
ACTIVE = ("exploring", "returning")
CLOSING = ("reached", "blacklisted")  # event kinds after which a frontier is never selected again


@dataclass(frozen=True)
class ExplorerOptions:
    """Frontier selection and give-up rules (see the module docstring)."""

    costmap: CostmapOptions = field(default_factory=CostmapOptions)
    frontiers: FrontierOptions = field(default_factory=FrontierOptions)
    strategy: str = "tour"  # "tour" (first of a shortest tour) | "cost" (path distance vs gain) | "nearest" (Yamauchi)
    tour_nodes: int = 10  # the tour orders at most this many candidates, the nearest by path distance ...
    tour_radius_m: float = 2.0  # ... within this much more path than the nearest one (0 = no bound); it
    #                             ends towards the nearest of the others (finish this region, then move on)
    room_penalty_m: float = 8.0  # ours: frontiers outside the robot's room (rooms.py) count this much more
    #                             path while its room has any left: finish the room first (0 = off)
    room_door_m: float = 1.0  # rooms are the free space wider than this (doors are narrower) [m]
    tour_hysteresis_m: float = 1.0  # keep the previous tour's next frontier unless a new tour is this much shorter [m]
    gain_weight: float = 0.5  # metres of path one m^2 of expected gain is worth [m / m^2]
    gain_cap_m2: float = 4.0  # gain above this counts as this [m^2]
    turn_weight_m: float = 0.0  # metres of path one radian of turning away is worth [m / rad] (off:
    #                             it lengthened the complex map's tour in lasernav bench explore)
    switch_on_vanish: bool = True  # a target frontier that disappeared from the map is done
    min_pocket_m2: float = 2.0  # ours: a frontier bordering only an enclosed unknown pocket smaller than
    #                             this (frontiers.py: a shadow behind a box, a sliver by a wall) is not
    #                             worth the trip: it can reveal no more (0 = off; the baseline takes
    #                             every frontier; 0.5 / 1 / 2 m^2: see docs/explore.md) [m^2]
    goal_search_m: float = 0.8  # goal = reachable cell nearest the frontier's middle, at most this far [m]
    goal_clearance_m: float = 0.0  # ... preferring cells this much clearer than radius + margin [m]
    #                               (0.15 lengthened the generic map's tour by 17 % in bench explore)
    visited_radius_m: float = 0.8  # frontiers this close to a reached / blacklisted goal are never selected [m]
    vanish_radius_m: float = 0.5  # the target is gone when no frontier cell lies this close to its middle [m]
    observed_radius_m: float = 0.5  # a frontier whose middle lies this close to an observed target's middle
    #                                 is never selected (0 = off; the baseline never drops a target as observed)
    reach_m: float = 0.35  # the robot this close to the goal: done [m]
    min_goal_m: float = 0.3  # a frontier whose goal is this close to the robot is done at once [m]
    stall_timeout_s: float = 15.0  # no stall_progress_m of motion for this long: blacklist [s]
    stall_progress_m: float = 0.25  # [m]
    goal_timeout_base_s: float = 30.0  # a goal may take base + path / speed ... [s]
    goal_timeout_speed_mps: float = 0.1  # ... at this (pessimistic) average speed [m/s]
    done_confirm_maps: int = 2  # fresh maps in a row without a frontier before done
    max_no_path: int = 3  # planner no_path verdicts on one frontier before it is blacklisted
    retry_after_s: float = 30.0  # wait before retrying a frontier after a no_path verdict [s]
    status_grace_s: float = 1.0  # a terminal NavStatus this soon after a goal, before "navigating", is stale [s]
    return_to_start: bool = False  # drive back to the start pose when done
    area: tuple[float, float, float, float] | None = None  # (x0, y0, x1, y1) map frame [m]; None = anywhere
    max_pose_jump_m: float = 1.0  # pose steps larger than this do not count as distance driven [m]
    remember_seen: bool = True  # cells once known stay "seen": SLAM's re-render after a loop closure
    #                             (key frames only) reopens unknown holes in explored space; those
    #                             are no frontiers and no gain (off: 2.2x the distance on maze)

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ValueError(f"explore: strategy must be one of {', '.join(STRATEGIES)}, got {self.strategy!r}")
        for name in ("gain_weight", "gain_cap_m2", "turn_weight_m", "goal_search_m", "visited_radius_m",
                     "vanish_radius_m", "observed_radius_m", "tour_radius_m",
                     "tour_hysteresis_m", "room_penalty_m", "min_pocket_m2", "room_door_m", "reach_m", "min_goal_m",
                     "stall_timeout_s", "stall_progress_m",
                     "goal_timeout_base_s", "goal_timeout_speed_mps", "max_pose_jump_m", "retry_after_s", "goal_clearance_m",
                     "status_grace_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"explore: {name} must be a finite number >= 0, got {value!r}")
        if self.goal_timeout_speed_mps <= 0:
            raise ValueError("explore: goal_timeout_speed_mps must be > 0")
        if self.tour_nodes < 1:
            raise ValueError("explore: tour_nodes must be >= 1")
        if self.done_confirm_maps < 1:
            raise ValueError("explore: done_confirm_maps must be >= 1")
        if self.area is not None:
            x0, y0, x1, y1 = (float(v) for v in self.area)
            if not (all(math.isfinite(v) for v in (x0, y0, x1, y1)) and x0 < x1 and y0 < y1):
                raise ValueError(f"explore: area must be (x0, y0, x1, y1) with x0 < x1, y0 < y1, got {self.area!r}")


@dataclass(frozen=True)
class Candidate:
    """A selectable frontier with its goal and cost terms."""

    frontier: Frontier
    goal: tuple[float, float]  # map frame [m]
    path_m: float  # grid path distance robot -> goal [m]
    cost: float
    reposition: bool = False  # not a frontier: a roomier spot to plan from after no_path verdicts


@dataclass(frozen=True)
class ExplorerOutput:
    """What one update asks for: a goal to send, a cancel, and whether it just finished."""

    goal: tuple[float, float] | None = None  # send this Goal (map frame, m)
    cancel: bool = False  # cancel the planner's goal (send goal/cancel)
    finished: bool = False  # the exploration just ended with "done" (save the map now)
    status_changed: bool = False


@dataclass
class Event:
    """One decision, for benchmarks and logs: kind in selected | reached | observed | deferred | stuck |
    repositioned | blacklisted."""

    time_s: float
    kind: str
    goal: tuple[float, float]
    middle: tuple[float, float]
    reason: str = ""


class Explorer:
    """One robot's exploration; not thread-safe (the service serialises calls)."""

    def __init__(self, options: ExplorerOptions | None = None) -> None:
        self.options = options or ExplorerOptions()
        self.state = "idle"
        self.message = "not started"
        self.status_version = 0
        self.events: list[Event] = []
        self.distance_m = 0.0
        self.explored_m2 = 0.0
        self.frontiers_left = 0
        self.costmap: Costmap | None = None
        self.candidates: list[Candidate] = []
        self.tour: list[Candidate] = []  # the planned visiting order at the last selection (first = target)
        self._plan: list[tuple[float, float]] = []  # middles of the rest of that tour
        self._last_frontiers: list[Frontier] = []
        self.target: Candidate | None = None
        self.start_pose: tuple[float, float, float] | None = None
        self._pose: tuple[float, float, float] | None = None
        self._last_xy: tuple[float, float] | None = None
        self._map = None
        self._map_seq = 0
        self._evaluated_seq = -1
        self._empty_maps = 0
        self._excluded: list[tuple[float, float]] = []  # goals and middles of reached / blacklisted frontiers
        self._observed: list[tuple[float, float]] = []  # middles of target frontiers observed on the way
        # goals the planner found no path to: (x, y, retry_after_time, tries, settled)
        self._deferred: list[tuple[float, float, float, int, bool]] = []
        self._evaluated_t = -math.inf
        self._target_since = 0.0
        self._checkpoint: tuple[float, float] | None = None
        self._checkpoint_t = 0.0
        self._travel_dir: float | None = None  # heading of the last goal-to-goal travel [rad]
        self._leg_start: tuple[float, float] | None = None
        self._nav: str | None = None  # the planner's state for our current goal
        self._nav_seen = False  # the planner said "navigating" for it
        self._no_path_xy: tuple[float, float] | None = None  # robot position at the last no_path
        self._no_path_streak = 0  # no_path verdicts in a row from (about) there
        self._repositioned_xy: tuple[float, float] | None = None  # where the last reposition started
        self._return_goal: tuple[float, float] | None = None
        self._seen: np.ndarray | None = None  # bool: cells ever known during this exploration
        self._seen_free: np.ndarray | None = None  # bool: ... and free when last known
        self._seen_at: tuple[int, int, float] = (0, 0, 0.0)  # (row, col) of _seen[0, 0] in cells, resolution

    # ----------------------------------------------------------------------------- inputs
    def set_map(self, data: np.ndarray, resolution_m: float, origin_x_m: float, origin_y_m: float,
                now: float) -> None:
        """Latest SLAM occupancy grid (i1[H, W], row 0 = lowest y, -1 unknown, 0..100)."""
        self._map = (np.asarray(data), float(resolution_m), float(origin_x_m), float(origin_y_m))
        self._map_seq += 1

    def set_pose(self, x: float, y: float, theta: float, now: float) -> None:
        """Latest robot pose (map frame) [m, m, rad]; accumulates the distance driven while active."""
        if not all(math.isfinite(v) for v in (x, y, theta)):
            return
        if self.state in ACTIVE and self._last_xy is not None:
            step = math.hypot(x - self._last_xy[0], y - self._last_xy[1])
            if step <= self.options.max_pose_jump_m:
                self.distance_m += step
        self._last_xy = (float(x), float(y))
        self._pose = (float(x), float(y), float(theta))

    def set_nav_status(self, state: str, goal: tuple[float, float] | None, now: float) -> None:
        """The planner's NavStatus; only one about our current goal (within 1 cm) counts."""
        current = self.target.goal if self.target is not None else self._return_goal
        if current is None or goal is None:
            return
        if math.hypot(goal[0] - current[0], goal[1] - current[1]) > 0.01:
            return
        if state == "navigating":
            self._nav_seen = True
        elif not self._nav_seen and now - self._target_since < self.options.status_grace_s:
            return  # a verdict published before our (re-sent) goal reached the planner
        self._nav = state

    def start(self, now: float) -> bool:
        """Begin (or restart) exploring from the current pose. False while already active."""
        if self.state in ACTIVE:
            return False
        self.target = None
        self._return_goal = None
        self._nav = None
        self._excluded = []
        self._observed = []
        self._plan = []
        self._deferred = []
        self.events = []
        self.distance_m = 0.0
        self._seen = None
        self._empty_maps = 0
        self._evaluated_seq = -1
        self._travel_dir = None
        self.start_pose = self._pose
        self._set_state("exploring", "exploring: waiting for map and pose")
        return True

    def stop(self, now: float, message: str = "stopped by request") -> bool:
        """Stop exploring (state stopped); the caller cancels the planner's goal. False if not active."""
        if self.state not in ACTIVE:
            return False
        self.target = None
        self._return_goal = None
        self._set_state("stopped", message)
        return True

    # ----------------------------------------------------------------------------- status
    def status(self) -> dict:
        """Fields of an ExploreStatus (without stamp)."""
        return {"state": self.state, "frontiers": int(self.frontiers_left), "explored_m2": float(self.explored_m2),
                "distance_m": float(self.distance_m), "message": self.message}

    def _set_state(self, state: str, message: str) -> None:
        if state != self.state or message != self.message:
            self.state = state
            self.message = message
            self.status_version += 1

    # ----------------------------------------------------------------------------- update
    def update(self, now: float) -> ExplorerOutput:
        """One decision step at time ``now`` [s]."""
        version = self.status_version
        out = self._update(now)
        if self.status_version != version:
            out = ExplorerOutput(out.goal, out.cancel, out.finished, True)
        return out

    def _update(self, now: float) -> ExplorerOutput:
        if self.state not in ACTIVE:
            return ExplorerOutput()
        if self._map is None or self._pose is None:
            self._set_state(self.state, "waiting for " + ("map" if self._map is None else "pose"))
            return ExplorerOutput()
        if self.start_pose is None:
            self.start_pose = self._pose
        if self.state == "returning":
            return self._update_return(now)
        fresh = self._map_seq != self._evaluated_seq
        expired = any(self._evaluated_t < until <= now and not done for _x, _y, until, _n, done in self._deferred)
        if fresh or expired:
            self._evaluate(now)
        dropped = False
        if self.target is not None:
            verdict = self._judge_target(now)
            if verdict is None:
                return ExplorerOutput()
            kind, reason = verdict
            self._drop_target(now, kind, reason)
            if kind == "canceled":
                return ExplorerOutput()
            dropped = True
            self._evaluate(now)
            if kind == "stuck":
                move = self._reposition_candidate()
                if move is not None:
                    self._repositioned_xy = self._pose[:2]
                    self._select(move, now)
                    return ExplorerOutput(goal=move.goal)
        # no target: pick one (a new goal replaces the planner's old one; no cancel, which could
        # arrive after the new goal on the bus)
        if self.candidates:
            self._empty_maps = 0
            self._select(self._next_candidate(), now)
            if self.target is not None:
                return ExplorerOutput(goal=self.target.goal)
        if fresh:
            self._empty_maps += 1
        waiting = [until for _x, _y, until, _n, done in self._deferred if not done and until > now]
        if waiting:
            self._set_state("exploring", f"exploring: {len(waiting)} frontier(s) the planner found no path to; "
                                         f"retrying in {min(waiting) - now:.0f} s")
            return ExplorerOutput(cancel=dropped)
        if self._empty_maps >= self.options.done_confirm_maps:
            return self._finish(now, dropped)
        self._set_state("exploring", "exploring: looking for frontiers")
        return ExplorerOutput(cancel=dropped)

    def _finish(self, now: float, cancel: bool) -> ExplorerOutput:
        unreachable = len(self._last_frontiers) - len(self.candidates)
        note = f" ({unreachable} unreachable or excluded frontier(s) left)" if unreachable > 0 else ""
        if self.options.return_to_start and self.start_pose is not None:
            sx, sy = self.start_pose[0], self.start_pose[1]
            x, y, _ = self._pose
            if math.hypot(sx - x, sy - y) > self.options.reach_m:
                self._return_goal = (sx, sy)
                self._nav = None
                self._nav_seen = False
                self._target_since = now
                self._checkpoint, self._checkpoint_t = (x, y), now
                self._set_state("returning", f"no frontier left{note}: returning to the start")
                return ExplorerOutput(goal=self._return_goal)
        self._set_state("done", f"done: no reachable frontier left{note}")
        return ExplorerOutput(cancel=cancel, finished=True)

    def _update_return(self, now: float) -> ExplorerOutput:
        x, y, _ = self._pose
        gx, gy = self._return_goal
        near = math.hypot(gx - x, gy - y) <= self.options.reach_m
        if near or self._nav == "reached":
            self._return_goal = None
            self._set_state("done", "done: explored and back at the start")
            return ExplorerOutput(finished=True)
        if self._nav in ("no_path", "blocked") or self._stalled(now):
            self._return_goal = None
            self._set_state("done", f"done: explored; could not return to the start ({self._nav or 'stalled'})")
            return ExplorerOutput(cancel=True, finished=True)
        if self._nav == "canceled":
            self._return_goal = None
            self._set_state("stopped", "stopped: the return to the start was canceled (manual override?)")
            return ExplorerOutput()
        return ExplorerOutput()

    # ----------------------------------------------------------------------------- frontiers
    def _evaluate(self, now: float = 0.0) -> None:
        """Recompute the costmap, frontiers and ranked candidates from the latest map."""
        o = self.options
        self._evaluated_t = now
        data, res, ox, oy = self._map
        cm = Costmap.from_grid(data, res, ox, oy, o.costmap)
        if o.remember_seen:
            ghost, ghost_free = self._remember_seen(cm)
            cm = replace(cm, unknown=cm.unknown & ~ghost, free=cm.free | ghost_free)
        self.costmap = cm
        self._evaluated_seq = self._map_seq
        self.explored_m2 = cm.known_free_area_m2()
        x, y, theta = self._pose
        frontiers = find_frontiers(cm, o.frontiers)
        if o.area is not None:
            ax0, ay0, ax1, ay1 = o.area
            frontiers = [f for f in frontiers if ax0 <= f.middle[0] <= ax1 and ay0 <= f.middle[1] <= ay1]
        self._last_frontiers = frontiers
        if o.min_pocket_m2 > 0 and o.strategy != "nearest":
            frontiers = [f for f in frontiers if f.pocket_m2 >= o.min_pocket_m2]
        dist = cm.distances_from(x, y)
        cands: list[Candidate] = []
        if dist is not None and frontiers:
            reach = np.isfinite(dist)
            nearest = _nearest_index(reach)
            roomy = reach & (cm.clearance_m >= o.costmap.robot_radius_m + o.costmap.clearance_margin_m
                             + o.goal_clearance_m)
            nearest_roomy = _nearest_index(roomy)
            k = max(1, int(math.ceil(o.goal_search_m / res)))
            for f in frontiers:
                # prefer a goal with room around it: a robot parked in a tight spot may be one the
                # planner cannot plan out of
                goal_cell = _nearest_reachable(nearest_roomy, roomy, f.middle_cell, k) \
                    or _nearest_reachable(nearest, reach, f.middle_cell, k)
                if goal_cell is None:
                    continue
                gx, gy = cm.cell_to_world(*goal_cell)
                if self._is_excluded((gx, gy)) or self._is_excluded(f.middle) or self._was_observed(f.middle):
                    continue
                if self._is_deferred((gx, gy), now) or self._is_deferred(f.middle, now):
                    continue
                path_m = float(dist[goal_cell])
                cands.append(Candidate(f, (gx, gy), path_m, self._cost(f, (gx, gy), path_m, (x, y))))
        cands.sort(key=lambda c: c.cost)
        self.candidates = cands
        self.frontiers_left = len(cands)

    def _remember_seen(self, cm: Costmap) -> tuple[np.ndarray, np.ndarray]:
        """(ghost, ghost_free) bool[H, W]: cells unknown in this map but known in an earlier one,
        and those of them last seen free (remembering the known ones and whether they were free).
        Ghosts are no unknown space (no frontier, no gain); ghost-free cells still border the
        never-seen space, so the frontier at the edge of what was seen stays where it was when
        a re-render drops the latest scans (frontiers only: the distances and goals use the
        current map). The memory is kept in whole cells of the map frame, so a grid that grows
        (new origin) lines up; a new resolution, or a map that lost most of what was seen (SLAM
        reset or a new map), starts it afresh."""
        res = cm.resolution_m
        h, w = cm.shape
        r0, c0 = int(round(cm.origin_y_m / res)), int(round(cm.origin_x_m / res))
        known = ~cm.unknown
        if self._seen is not None and abs(self._seen_at[2] - res) > 1e-9:
            self._seen = None
        none = np.zeros_like(known)
        if self._seen is None:
            self._seen, self._seen_free, self._seen_at = known.copy(), cm.free.copy(), (r0, c0, res)
            return none, none
        sr, sc, _ = self._seen_at
        sh, sw = self._seen.shape
        nr0, nc0 = min(sr, r0), min(sc, c0)
        nr1, nc1 = max(sr + sh, r0 + h), max(sc + sw, c0 + w)
        if (nr0, nc0, nr1, nc1) != (sr, sc, sr + sh, sc + sw):
            grown = np.zeros((nr1 - nr0, nc1 - nc0), dtype=bool)
            grown_free = np.zeros_like(grown)
            grown[sr - nr0:sr - nr0 + sh, sc - nc0:sc - nc0 + sw] = self._seen
            grown_free[sr - nr0:sr - nr0 + sh, sc - nc0:sc - nc0 + sw] = self._seen_free
            self._seen, self._seen_free, self._seen_at = grown, grown_free, (nr0, nc0, res)
            sr, sc = nr0, nc0
        window = self._seen[r0 - sr:r0 - sr + h, c0 - sc:c0 - sc + w]
        window_free = self._seen_free[r0 - sr:r0 - sr + h, c0 - sc:c0 - sc + w]
        ghost = window & cm.unknown
        if ghost.sum() > known.sum():  # most of what was seen is gone: a new map, not a re-render
            self._seen, self._seen_free, self._seen_at = known.copy(), cm.free.copy(), (r0, c0, res)
            return none, none
        ghost_free = ghost & window_free
        window |= known
        window_free[known] = cm.free[known]
        return ghost, ghost_free

    def _reposition_candidate(self) -> Candidate | None:
        """A roomy reachable spot within 2 m of path (the most clearance, then the nearest)."""
        cm = self.costmap
        if cm is None or self._pose is None:
            return None
        dist = cm.distances_from(self._pose[0], self._pose[1])
        if dist is None:
            return None
        ok = np.isfinite(dist) & (dist <= 2.0) & (dist >= 0.5)
        if not ok.any():
            return None
        score = np.where(ok, cm.clearance_m.astype(np.float64) - 0.01 * np.nan_to_num(dist, posinf=0.0), -np.inf)
        r, c = np.unravel_index(int(np.argmax(score)), score.shape)
        gx, gy = cm.cell_to_world(int(r), int(c))
        f = Frontier(cells=np.array([[r, c]], dtype=np.int64), size_m=0.0, centroid=(gx, gy), middle=(gx, gy),
                     middle_cell=(int(r), int(c)), gain_m2=0.0)
        return Candidate(f, (gx, gy), float(dist[r, c]), 0.0, reposition=True)

    def _next_candidate(self) -> Candidate:
        """The candidate to go to now: the best by cost, or (``tour``) the first of the shortest
        open tour from the robot through the ``tour_nodes`` nearest candidates (tour.py)."""
        o = self.options
        cands = self.candidates
        if o.strategy != "tour" or len(cands) <= 1 or self.costmap is None:
            self.tour = list(cands[:1])
            return cands[0]
        cm = self.costmap
        extra = self._room_penalties(cands)
        key = {id(c): c.path_m + e for c, e in zip(cands, extra)}
        ranked = sorted(cands, key=lambda c: (key[id(c)], c.goal))
        if o.tour_radius_m > 0:
            near = [c for c in ranked if key[id(c)] <= key[id(ranked[0])] + o.tour_radius_m][:o.tour_nodes]
            rest = ranked[len(near):len(near) + 2 * o.tour_nodes]
        else:
            near, rest = ranked[:o.tour_nodes], []
        pool = near
        if len(pool) == 1:
            self.tour = list(pool)
            return pool[0]
        cells = [cm.world_to_cell(*c.goal) for c in near + rest]
        between = path_matrix(cm.traversable, cells, sources=len(near)) * cm.resolution_m
        end = between[:, len(near):].min(axis=1) if rest else None
        start = np.array([key[id(c)] for c in near])
        square = between[:, :len(near)]
        order = open_tour(start, square, end)
        keep = self._plan_next(near)
        if keep is not None and keep != order[0] and o.tour_hysteresis_m > 0:
            # the previous plan's next frontier first, the rest re-ordered: kept unless the new
            # tour is shorter by more than the hysteresis (no flip-flopping between directions)
            rest_idx = [k for k in range(len(near)) if k != keep]
            sub = open_tour(square[keep, rest_idx], square[np.ix_(rest_idx, rest_idx)],
                            None if end is None else end[rest_idx])
            kept = [keep] + [rest_idx[k] for k in sub]
            if tour_length(start, square, kept, end) <= tour_length(start, square, order, end) + o.tour_hysteresis_m:
                order = kept
        self.tour = [pool[k] for k in order]
        self._plan = [c.frontier.middle for c in self.tour[1:]]
        return self.tour[0]

    def _room_penalties(self, cands: list[Candidate]) -> list[float]:
        """``room_penalty_m`` for every candidate outside the robot's room (rooms.py) while that
        room has a candidate left, else 0."""
        o = self.options
        cm = self.costmap
        if o.room_penalty_m <= 0 or cm is None or self._pose is None:
            return [0.0] * len(cands)
        labels = room_labels(cm, 0.5 * o.room_door_m)
        r, c = cm.world_to_cell(self._pose[0], self._pose[1])
        here = int(labels[r, c]) if cm.contains(r, c) else 0
        rooms = [int(labels[cm.world_to_cell(*k.goal)]) for k in cands]
        if here == 0 or here not in rooms:
            return [0.0] * len(cands)
        return [0.0 if k == here else o.room_penalty_m for k in rooms]

    def _plan_next(self, pool: list[Candidate]) -> int | None:
        """Index in ``pool`` of the first frontier of the previous tour (after its target) that is
        still a candidate (its middle within vanish_radius_m of one), else None."""
        r2 = self.options.vanish_radius_m ** 2
        for mx, my in self._plan:
            best, where = r2, None
            for k, c in enumerate(pool):
                d2 = (c.frontier.middle[0] - mx) ** 2 + (c.frontier.middle[1] - my) ** 2
                if d2 <= best:
                    best, where = d2, k
            if where is not None:
                return where
        return None

    def _cost(self, f: Frontier, goal: tuple[float, float], path_m: float, robot_xy) -> float:
        o = self.options
        if o.strategy in ("nearest", "tour"):
            return path_m
        cost = path_m - o.gain_weight * min(f.gain_m2, o.gain_cap_m2)
        if self._travel_dir is not None and o.turn_weight_m > 0:
            d = math.atan2(goal[1] - robot_xy[1], goal[0] - robot_xy[0])
            turn = abs(math.atan2(math.sin(d - self._travel_dir), math.cos(d - self._travel_dir)))
            cost += o.turn_weight_m * turn
        return cost

    def _deferral(self, xy: tuple[float, float]) -> int | None:
        r2 = self.options.visited_radius_m ** 2
        for i, (dx, dy, _until, _n, _done) in enumerate(self._deferred):
            if (xy[0] - dx) ** 2 + (xy[1] - dy) ** 2 <= r2:
                return i
        return None

    def _is_deferred(self, xy: tuple[float, float], now: float) -> bool:
        i = self._deferral(xy)
        return i is not None and self._deferred[i][2] > now

    def _was_observed(self, xy: tuple[float, float]) -> bool:
        """A frontier middle within ``observed_radius_m`` of an observed target's middle: the same
        place seen already (a re-render or a wall cell flickering brings it back), not new space."""
        r2 = self.options.observed_radius_m ** 2
        return any((xy[0] - ox) ** 2 + (xy[1] - oy) ** 2 <= r2 for ox, oy in self._observed)

    def _is_excluded(self, xy: tuple[float, float]) -> bool:
        r2 = self.options.visited_radius_m ** 2
        return any((xy[0] - ex) ** 2 + (xy[1] - ey) ** 2 <= r2 for ex, ey in self._excluded)

    # ----------------------------------------------------------------------------- target
    def _select(self, cand: Candidate, now: float) -> None:
        x, y, _ = self._pose
        if not cand.reposition and math.hypot(cand.goal[0] - x, cand.goal[1] - y) <= self.options.min_goal_m:
            # standing at it and it is still a frontier: nothing more to see by driving there
            self.target = cand
            self._drop_target(now, "reached", "at the goal already")
            self._evaluate(now)
            if self.candidates:
                return self._select(self._next_candidate(), now)
            self.target = None
            return None
        self.target = cand
        self._nav = None
        self._nav_seen = False
        self._target_since = now
        self._checkpoint, self._checkpoint_t = (x, y), now
        self._leg_start = (x, y)
        if cand.reposition:
            self.events.append(Event(now, "reposition", cand.goal, cand.frontier.middle))
            self._set_state("exploring", f"exploring: no path from here; moving to ({cand.goal[0]:.2f}, "
                                         f"{cand.goal[1]:.2f}) to plan from a roomier spot")
            return None
        self.events.append(Event(now, "selected", cand.goal, cand.frontier.middle))
        self._set_state("exploring", f"exploring: frontier at ({cand.goal[0]:.2f}, {cand.goal[1]:.2f}), "
                                     f"{cand.path_m:.1f} m away, {self.frontiers_left} left")
        return None

    def _stalled(self, now: float) -> bool:
        x, y, _ = self._pose
        o = self.options
        if self._checkpoint is None or math.hypot(x - self._checkpoint[0], y - self._checkpoint[1]) >= o.stall_progress_m:
            self._checkpoint, self._checkpoint_t = (x, y), now
            return False
        return now - self._checkpoint_t >= o.stall_timeout_s

    def _judge_target(self, now: float) -> tuple[str, str] | None:
        """(kind, reason) when the current target must be dropped, else None."""
        o = self.options
        t = self.target
        x, y, _ = self._pose
        if self._nav == "reached" or math.hypot(t.goal[0] - x, t.goal[1] - y) <= o.reach_m:
            return ("repositioned", "repositioned") if t.reposition else ("reached", "reached")
        if t.reposition:
            if self._nav in ("no_path", "blocked") or self._stalled(now) or now - self._target_since > 30.0:
                return "repositioned", f"reposition failed ({self._nav or 'no progress'})"
            return None
        if self._nav == "no_path":
            here = self._no_path_xy is not None and math.hypot(x - self._no_path_xy[0],
                                                                y - self._no_path_xy[1]) < 0.3
            self._no_path_streak = self._no_path_streak + 1 if here else 1
            self._no_path_xy = (x, y)
            tried_here = self._repositioned_xy is not None and math.hypot(
                x - self._repositioned_xy[0], y - self._repositioned_xy[1]) < 0.3
            if self._no_path_streak >= 2 and not tried_here:
                # two frontiers in a row without a path from here: the robot's spot is the problem
                return "stuck", "planner: no_path twice from here; repositioning"
        if self._nav == "no_path" and o.max_no_path > 1:
            i = self._deferral(t.goal)
            tries = 1 if i is None else self._deferred[i][3] + 1
            if tries < o.max_no_path:  # a map still being built may close a door for a moment
                return "deferred", f"planner: no_path ({tries}/{o.max_no_path}); retry in {o.retry_after_s:g} s"
            return "blacklisted", f"planner: no_path ({tries}/{o.max_no_path})"
        if self._nav in ("no_path", "blocked"):
            return "blacklisted", f"planner: {self._nav}"
        if self._nav == "canceled":
            return "canceled", "canceled outside exploration"
        if self._stalled(now):
            return "blacklisted", f"no progress for {o.stall_timeout_s:g} s"
        if now - self._target_since > o.goal_timeout_base_s + t.path_m / o.goal_timeout_speed_mps:
            return "blacklisted", "goal timeout"
        if o.switch_on_vanish and self.costmap is not None and not self._frontier_still_there(t):
            return "observed", "observed on the way"
        return None

    def _frontier_still_there(self, t: Candidate) -> bool:
        frontiers = self._last_frontiers
        r2 = self.options.vanish_radius_m ** 2
        mx, my = t.frontier.middle
        cm = self.costmap
        for f in frontiers:
            fx, fy = cm.cell_to_world(f.cells[:, 0], f.cells[:, 1])
            if np.any((fx - mx) ** 2 + (fy - my) ** 2 <= r2):
                return True
        return False

    def _drop_target(self, now: float, kind: str, reason: str) -> None:
        t = self.target
        self.target = None
        if self._nav != "no_path":
            self._no_path_streak = 0  # the streak counts no_path verdicts in a row
        if kind == "canceled":
            self._set_state("stopped", "stopped: the planner's goal was canceled (manual override?)")
            return
        if kind in CLOSING:
            self._excluded.append(t.goal)
            self._excluded.append(t.frontier.middle)
        elif kind == "observed" and self.options.observed_radius_m > 0:  # its place only, not its goal
            self._observed.append(t.frontier.middle)
        if kind == "repositioned":
            return
        i = self._deferral(t.goal)
        if kind in ("deferred", "stuck"):
            n = (1 if i is None else self._deferred[i][3] + 1) if kind == "deferred" else \
                (0 if i is None else self._deferred[i][3])  # stuck: not the frontier's fault
            record = (t.goal[0], t.goal[1], now + self.options.retry_after_s, n, False)
            if i is None:
                self._deferred.append(record)
            else:
                self._deferred[i] = record
        elif i is not None:  # settled: no longer waiting for a retry
            gx, gy, until, n, _done = self._deferred[i]
            self._deferred[i] = (gx, gy, until, n, True)
        self.events.append(Event(now, kind, t.goal, t.frontier.middle, reason))
        if self._leg_start is not None and self._pose is not None:
            dx, dy = self._pose[0] - self._leg_start[0], self._pose[1] - self._leg_start[1]
            if math.hypot(dx, dy) > 0.2:
                self._travel_dir = math.atan2(dy, dx)


def _nearest_index(mask: np.ndarray) -> np.ndarray:
    """i8[H, W]: flat index of the nearest True cell of ``mask`` for every cell (-1 if none)."""
    import cv2

    if not mask.any():
        return np.full(mask.shape, -1, dtype=np.int64)
    src = (~mask).astype(np.uint8)  # zero pixels = the cells we want the nearest of
    _dist, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, cv2.DIST_MASK_5,
                                                    labelType=cv2.DIST_LABEL_PIXEL)
    flat = np.flatnonzero(src.ravel() == 0)  # label k (1-based) = k-th zero pixel in raster order
    return flat[labels.astype(np.int64) - 1]


def _nearest_reachable(nearest: np.ndarray, reach: np.ndarray, cell: tuple[int, int], k: int):
    """The reachable cell nearest ``cell`` if within ``k`` cells, else None."""
    idx = int(nearest[cell])
    if idx < 0:
        return None
    w = reach.shape[1]
    r, c = divmod(idx, w)
    if (r - cell[0]) ** 2 + (c - cell[1]) ** 2 > k * k:
        return None
    return r, c
