"""The SLAM back end: key frames -> pose graph -> loop closures -> optimised poses and map.

The front end (``Slam.update``, the scan thread) only appends: ``add_keyframe`` adds a node,
the sequential edge from the previous key frame (std ``edge_sigma_*``) and, every
``loop_every_keyframes``, a loop-closure job. A worker thread (``loop_background``; inline
otherwise, for deterministic tests and benches) takes the newest job (older waiting ones are
dropped: the search never blocks or queues up behind the scans), searches it
(services/slam/loop_closure.py), adds verified closures, optimises a snapshot of the graph
(services/slam/pose_graph.py, GTSAM) and, when a node moved by more than 1 cm / 0.3 deg,
re-renders the grid from every key frame at its optimised pose. The result waits until the
front end takes it (``take_result``, at the start of the next update): key frames added since
the snapshot are moved rigidly with the last optimised one and integrated into the new grid,
and the front end's pose is corrected the same way.
"""

from __future__ import annotations

import atexit
import logging
import math
import threading
import time
import weakref

import numpy as np

from .keyframes import KeyFrame, integrate_keyframe, render
from .occupancy_grid import GridCapError
from .options import SlamOptions
from .pose_graph import Edge, PoseGraph, gtsam_error

log = logging.getLogger("lasernav.slam")
RERENDER_M = 0.01
RERENDER_RAD = math.radians(0.3)


def backend_unavailable() -> str | None:
    """None when the back end can run (gtsam importable), else why not."""
    return gtsam_error()


def _compose(p, d):
    c, s = math.cos(p[2]), math.sin(p[2])
    return (p[0] + c * d[0] - s * d[1], p[1] + s * d[0] + c * d[1], math.atan2(math.sin(p[2] + d[2]), math.cos(p[2] + d[2])))


def _relative(a, b):
    dx, dy = b[0] - a[0], b[1] - a[1]
    c, s = math.cos(a[2]), math.sin(a[2])
    return (c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2])))


_open_backends: "weakref.WeakSet[Backend]" = weakref.WeakSet()


@atexit.register
def _close_at_exit() -> None:
    """Let a running loop-closure job finish before the interpreter goes: a daemon thread still
    inside OpenCV / gtsam at finalisation dies in C++ (``terminate called without an active
    exception``, exit status 134: seen after ``slam --replay`` in about one run in three)."""
    for backend in list(_open_backends):
        backend.close()


class Backend:
    """Pose graph + key frames + the loop-closure worker of one Slam."""

    def __init__(self, options: SlamOptions) -> None:
        _open_backends.add(self)
        self.options = options
        self.graph = PoseGraph()
        self.frames: list[KeyFrame] = []
        self.closures = 0            # loop edges accepted (before the optimiser's outlier check)
        self.last_closure_stamp = 0.0  # stamp of the newest key frame that closed a loop [s]
        self.searches = 0
        self.optimisations = 0
        self.rerenders = 0
        self.cpu_s = 0.0             # back-end CPU time (thread time) [s]
        self._lock = threading.RLock()
        self._cv = threading.Condition(self._lock)
        self._job: int | None = None
        self._result = None          # (M, poses[:M + 1], grid | None)
        self._thread: threading.Thread | None = None
        self._stop = False
        self._busy = False

    # --- front-end side ------------------------------------------------------------------
    def add_keyframe(self, pose, stamp: float, points: np.ndarray, no_return: np.ndarray,
                     sensor_xy: tuple[float, float], cov: np.ndarray | None = None) -> int:
        """Append a key frame at the front end's ``pose``; returns its node index. ``cov``: the
        front end's covariance (3x3, previous key frame's frame) of the motion since the previous
        key frame (the floor ``edge_sigma_*`` is added); None: the ``edge_sigma_*`` model."""
        o = self.options
        kf = KeyFrame(np.asarray(points, np.float32), np.asarray(no_return, np.float32),
                      (float(sensor_xy[0]), float(sensor_xy[1])), float(stamp))
        with self._lock:
            n = self.graph.add_node(pose, stamp)
            self.frames.append(kf)
            if n > 0:
                d = _relative(self.graph.poses[n - 1], pose)
                sxy = o.edge_sigma_xy_m + o.edge_sigma_xy_frac * math.hypot(d[0], d[1])
                c = None
                if cov is not None:
                    full = np.asarray(cov, np.float64).reshape(3, 3) + np.diag([sxy ** 2, sxy ** 2, o.edge_sigma_theta_rad ** 2])
                    c = tuple(float(v) for v in (0.5 * (full + full.T)).ravel())
                self.graph.add_edge(Edge(n - 1, n, *d, sxy, o.edge_sigma_theta_rad, "seq", c))
            if n > 0 and n % o.loop_every_keyframes == 0:
                self._job = n
                if o.loop_background:
                    if self._thread is None:
                        self._thread = threading.Thread(target=self._worker, name="slam-loop-closure", daemon=True)
                        self._thread.start()
                    self._cv.notify()
        if not o.loop_background and self._job is not None:
            self._run_job()
        return n

    @property
    def result_ready(self) -> bool:
        """An optimisation finished and waits for ``take_result`` (a hint: take_result decides)."""
        return self._result is not None

    def take_result(self, current_grid):
        """(grid, correct) when an optimisation finished since the last call, else None.
        ``correct(pose)`` moves a front-end pose into the optimised frame."""
        with self._lock:
            if self._result is None:
                return None
            m, new, grid = self._result
            self._result = None
            old_m = tuple(self.graph.poses[m])
            new_m = tuple(new[m])

            def correct(p):
                return _compose(new_m, _relative(old_m, p))

            tail = [correct(p) for p in self.graph.poses[m + 1:]]
            self.graph.poses[:m + 1] = new
            if tail:
                self.graph.poses[m + 1:] = np.array(tail)
            if grid is None:
                grid = current_grid
            else:
                try:
                    for k in range(m + 1, len(self.frames)):
                        integrate_keyframe(grid, self.options, self.graph.poses[k], self.frames[k])
                except GridCapError:
                    grid = current_grid
            self._cv.notify()
            return grid, correct

    def wait_idle(self, timeout_s: float = 30.0) -> bool:
        """Wait until no job is running and none could start (none waiting, or a result waiting
        to be taken first). True when idle, False on timeout."""
        end = time.monotonic() + timeout_s
        with self._lock:
            while self._busy or (self._job is not None and self._result is None):
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(timeout=min(left, 0.1))
        return True

    def close(self) -> None:
        with self._lock:
            self._stop = True
            self._cv.notify_all()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=5.0)

    # --- worker --------------------------------------------------------------------------
    def _worker(self) -> None:
        while True:
            with self._lock:
                while not self._stop and (self._job is None or self._result is not None):
                    self._cv.wait(timeout=0.5)
                if self._stop:
                    return
            try:
                self._run_job()
            except Exception as exc:   # a bug must not kill the back end: one line, keep going
                log.warning("loop closure failed: %s: %s", type(exc).__name__, exc)
            finally:
                with self._lock:
                    self._busy = False
                    self._cv.notify_all()

    def _run_job(self) -> None:
        from .loop_closure import search

        t0 = time.thread_time()
        o = self.options
        with self._lock:
            n, self._job = self._job, None
            if n is None or self._result is not None:
                return
            self._busy = True
            poses = self.graph.poses[:n + 1].copy()
            frames = self.frames[:n + 1]
            snap = PoseGraph()
            snap.poses = poses
            snap.stamps = self.graph.stamps[:n + 1]
            snap.edges = [e for e in self.graph.edges if max(e.i, e.j) <= n]
        try:
            self.searches += 1
            found = search(o, poses, frames, snap, n)
            if found:
                with self._lock:
                    for c in found:
                        self.graph.add_edge(c.edge)
                        snap.edges.append(c.edge)
                    self.closures += len(found)
                    self.last_closure_stamp = frames[n].stamp
                self._optimise(snap, poses, frames, n)
        finally:
            self.cpu_s += time.thread_time() - t0
            if not o.loop_background:
                self._busy = False

    def _optimise(self, snap: PoseGraph, poses: np.ndarray, frames: list[KeyFrame], n: int) -> None:
        o = self.options
        before = list(snap.edges)
        new = snap.optimise(o.loop_robust_kernel, o.loop_chi2_gate)
        self.optimisations += 1
        dropped = {id(e) for e in before} - {id(e) for e in snap.edges}
        with self._lock:
            if dropped:
                self.graph.edges = [e for e in self.graph.edges if id(e) not in dropped]
                self.graph.rejected_loops += len(dropped)
        moved = np.hypot(new[:, 0] - poses[:, 0], new[:, 1] - poses[:, 1]).max()
        turned = np.abs(np.arctan2(np.sin(new[:, 2] - poses[:, 2]), np.cos(new[:, 2] - poses[:, 2]))).max()
        grid = None
        if moved > RERENDER_M or turned > RERENDER_RAD:
            try:
                grid = render(o, new, frames)
                self.rerenders += 1
            except GridCapError as exc:
                log.warning("map not re-rendered: %s", exc)
        with self._lock:
            self._result = (n, new, grid)

    # --- persistence ---------------------------------------------------------------------
    def to_dict(self) -> dict:
        with self._lock:
            return {"version": 1, "graph": self.graph.to_dict(), "frames": [f.to_dict() for f in self.frames],
                    "closures": self.closures}

    def load_dict(self, d: dict) -> None:
        g = PoseGraph.from_dict(d["graph"])
        frames = [KeyFrame.from_dict(f) for f in d["frames"]]
        if len(frames) != len(g):
            raise ValueError(f"slam state: {len(g)} graph nodes but {len(frames)} key frames")
        with self._lock:
            self.graph, self.frames = g, frames
            self.closures = int(d.get("closures", 0))
            self._job = None
            self._result = None
