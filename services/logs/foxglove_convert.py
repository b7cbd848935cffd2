"""lasernav messages -> Foxglove well-known schemas (the one place that knows Foxglove's layouts).

Used by ``lasernav export foxglove`` (into an MCAP file) and ``lasernav foxglove`` (the live
WebSocket bridge): both log into a ``foxglove.Context`` through :class:`FoxgloveConverter`.

| lasernav key | Foxglove topic | schema | frame |
|---|---|---|---|
| scan | /scan | foxglove.LaserScan (samples sorted by angle, no return = NaN) | base_link |
| pose | /pose, /tf, /trajectory | PoseInFrame; FrameTransform map -> base_link; PosesInFrame (whole path so far, <= 1 Hz) | map |
| map, sim/map | /map, /sim/map | foxglove.Grid, one int8 field ``occupancy`` (-1 unknown, 0..100 %) | map |
| planner/cells | /planner/cells | foxglove.Grid, one uint8 field ``cell`` (0 free, 1 occupied, 2 unknown) | map |
| path | /path | foxglove.SceneUpdate: a green line strip | map |
| goal, nav/status goal | /goal | foxglove.SceneUpdate: a red sphere (deleted when the goal ends) | map |
| sim/truth, reference/pose | /sim/truth, /reference/pose | PoseInFrame | map |
| odom | /odom | PoseInFrame | odom |

Without any ``pose`` (a log of sim scans only), ``sim/truth`` or ``reference/pose`` drives the
map -> base_link transform, so the scans still appear where they were taken.
Grid cells: Foxglove's row 0 is at the grid's pose, like ours (row 0 = lowest y).
"""

from __future__ import annotations

import math
import threading

import numpy as np

TRAJECTORY_PERIOD_S = 1.0


def _ts(stamp_s: float):
    from foxglove.messages import Timestamp

    stamp_s = max(float(stamp_s), 0.0)
    sec = int(math.floor(stamp_s))
    return Timestamp(sec, int(round((stamp_s - sec) * 1e9)) % 1_000_000_000)


def _pose(x: float, y: float, theta: float, z: float = 0.0):
    from foxglove.messages import Pose, Quaternion, Vector3

    return Pose(position=Vector3(x=float(x), y=float(y), z=z),
                orientation=Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0)))


class FoxgloveConverter:
    """Logs each lasernav message to Foxglove channels of ``context`` (created on first use).
    Thread-safe (the live bridge calls it from Zenoh threads)."""

    def __init__(self, context, lidar_yaw_rad: float = 0.0) -> None:
        self.context = context
        self.lidar_yaw_rad = lidar_yaw_rad
        self._channels: dict[str, object] = {}
        self._lock = threading.Lock()
        self._trajectory: list[tuple[float, float, float]] = []
        self._last_traj_log = -1e18
        self._have_pose = False
        self._goal_shown = False
        self.counts: dict[str, int] = {}

    def _channel(self, topic: str, kind: str):
        ch = self._channels.get(topic)
        if ch is None:
            import foxglove.channels as fc

            ch = getattr(fc, kind + "Channel")(topic, context=self.context)
            self._channels[topic] = ch
        return ch

    def _log(self, topic: str, kind: str, message, log_time_ns: int) -> None:
        self._channel(topic, kind).log(message, log_time=int(max(log_time_ns, 0)))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def handle(self, key: str, msg, log_time_ns: int) -> None:
        """Convert one decoded lasernav message received (or recorded) at ``log_time_ns``."""
        with self._lock:
            kind = getattr(msg, "TYPE", "")
            if kind == "Scan":
                self._scan(msg, log_time_ns)
            elif kind == "Pose" and key == "pose":
                self._have_pose = True
                self._robot_pose(msg.stamp, msg.x, msg.y, msg.theta, log_time_ns, "/pose")
            elif kind in ("Truth", "Pose") and key in ("sim/truth", "reference/pose", "initialpose"):
                self._log("/" + key, "PoseInFrame", self._pose_in_frame(msg.stamp, msg.x, msg.y, msg.theta), log_time_ns)
                if not self._have_pose and key != "initialpose":
                    self._tf(msg.stamp, msg.x, msg.y, msg.theta, log_time_ns)
            elif kind == "Odometry":
                self._log("/odom", "PoseInFrame", self._pose_in_frame(msg.stamp, msg.x, msg.y, msg.theta, "odom"),
                          log_time_ns)
            elif kind == "OccupancyGrid":
                self._grid("/" + key, msg, "occupancy", log_time_ns)
            elif kind == "CellGrid":
                self._grid("/" + key, msg, "cell", log_time_ns)
            elif kind == "Path":
                self._path(msg, log_time_ns)
            elif kind == "Goal":
                self._goal(msg.x, msg.y, msg.stamp if msg.stamp is not None else log_time_ns * 1e-9, log_time_ns)
            elif kind == "NavStatus":
                if msg.goal is not None and msg.state == "navigating" and not self._goal_shown:
                    self._goal(msg.goal["x"], msg.goal["y"], msg.stamp, log_time_ns)
                elif msg.state != "navigating" and self._goal_shown:
                    self._delete_goal(msg.stamp, log_time_ns)

    # -- conversions ---------------------------------------------------------------------------
    def _pose_in_frame(self, stamp, x, y, theta, frame: str = "map"):
        from foxglove.messages import PoseInFrame

        return PoseInFrame(timestamp=_ts(stamp), frame_id=frame, pose=_pose(x, y, theta))

    def _tf(self, stamp, x, y, theta, log_time_ns) -> None:
        from foxglove.messages import FrameTransform, Quaternion, Vector3

        tf = FrameTransform(timestamp=_ts(stamp), parent_frame_id="map", child_frame_id="base_link",
                            translation=Vector3(x=float(x), y=float(y), z=0.0),
                            rotation=Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0)))
        self._log("/tf", "FrameTransform", tf, log_time_ns)

    def _robot_pose(self, stamp, x, y, theta, log_time_ns, topic) -> None:
        from foxglove.messages import PosesInFrame

        self._log(topic, "PoseInFrame", self._pose_in_frame(stamp, x, y, theta), log_time_ns)
        self._tf(stamp, x, y, theta, log_time_ns)
        self._trajectory.append((x, y, theta))
        if log_time_ns - self._last_traj_log >= TRAJECTORY_PERIOD_S * 1e9:
            self._last_traj_log = log_time_ns
            self._log("/trajectory", "PosesInFrame",
                      PosesInFrame(timestamp=_ts(stamp), frame_id="map",
                                   poses=[_pose(*p) for p in self._trajectory]), log_time_ns)

    def _scan(self, scan, log_time_ns) -> None:
        from foxglove.messages import LaserScan

        from schemas import device_deg_to_robot_rad

        if len(scan) == 0:
            return
        angles = device_deg_to_robot_rad(scan.device_angles_deg(), self.lidar_yaw_rad)
        ranges = scan.ranges_m()
        order = np.argsort(angles, kind="stable")
        a, r = angles[order], ranges[order]
        r = np.where(r > 0, r, np.nan)
        msg = LaserScan(timestamp=_ts(scan.stamp), frame_id="base_link", pose=_pose(0.0, 0.0, 0.0),
                        start_angle=float(a[0]), end_angle=float(a[-1]), ranges=r.tolist(),
                        intensities=scan.quality[order].astype(np.float64).tolist())
        self._log("/scan", "LaserScan", msg, log_time_ns)

    def _grid(self, topic, grid, field_name, log_time_ns) -> None:
        from foxglove.messages import Grid, PackedElementField, PackedElementFieldNumericType, Vector2

        numeric = PackedElementFieldNumericType.Int8 if field_name == "occupancy" else PackedElementFieldNumericType.Uint8
        data = np.ascontiguousarray(grid.data, dtype=np.int8 if field_name == "occupancy" else np.uint8).tobytes()
        msg = Grid(timestamp=_ts(grid.stamp), frame_id="map", pose=_pose(grid.origin_x, grid.origin_y, 0.0),
                   column_count=int(grid.width), cell_size=Vector2(x=float(grid.resolution), y=float(grid.resolution)),
                   row_stride=int(grid.width), cell_stride=1,
                   fields=[PackedElementField(name=field_name, offset=0, type=numeric)], data=data)
        self._log(topic, "Grid", msg, log_time_ns)

    def _path(self, path, log_time_ns) -> None:
        from foxglove.messages import Color, LinePrimitive, LinePrimitiveLineType, Point3, SceneEntity, SceneUpdate

        pts = [Point3(x=float(x), y=float(y), z=0.02) for x, y in np.asarray(path.points, np.float64).reshape(-1, 2)]
        line = LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose(0, 0, 0), thickness=0.05,
                             scale_invariant=False, points=pts, color=Color(r=0.1, g=0.8, b=0.2, a=1.0))
        ent = SceneEntity(timestamp=_ts(path.stamp), frame_id="map", id="path", lines=[line])
        self._log("/path", "SceneUpdate", SceneUpdate(entities=[ent]), log_time_ns)

    def _goal(self, x, y, stamp, log_time_ns) -> None:
        from foxglove.messages import Color, SceneEntity, SceneUpdate, SpherePrimitive, Vector3

        sphere = SpherePrimitive(pose=_pose(x, y, 0.0, 0.1), size=Vector3(x=0.3, y=0.3, z=0.3),
                                 color=Color(r=0.9, g=0.1, b=0.1, a=0.9))
        ent = SceneEntity(timestamp=_ts(stamp), frame_id="map", id="goal", spheres=[sphere])
        self._log("/goal", "SceneUpdate", SceneUpdate(entities=[ent]), log_time_ns)
        self._goal_shown = True

    def _delete_goal(self, stamp, log_time_ns) -> None:
        from foxglove.messages import SceneEntityDeletion, SceneEntityDeletionType, SceneUpdate

        deletion = SceneEntityDeletion(timestamp=_ts(stamp), type=SceneEntityDeletionType.MatchingId, id="goal")
        self._log("/goal", "SceneUpdate", SceneUpdate(deletions=[deletion]), log_time_ns)
        self._goal_shown = False


def export_foxglove(source: str, output: str, warn=None) -> dict[str, int]:
    """Write a Foxglove view (well-known schemas, protobuf) of a lasernav log; counts per topic."""
    import foxglove

    from schemas import SchemaError
    from services.logs.mcap_io import LogError, _open_checked, iter_log

    _open_checked(source).close()           # a missing / non-MCAP source: error before creating the output
    ctx = foxglove.Context()
    try:
        writer = foxglove.open_mcap(output, allow_overwrite=True, context=ctx)
    except Exception as exc:  # foxglove raises its own error types for unwritable paths
        raise LogError(f"cannot create '{output}': {exc}") from exc
    conv = FoxgloveConverter(ctx)
    try:
        for m in iter_log(source, warn=warn):
            if not m.type_name:
                continue
            try:
                msg = m.decode()
            except SchemaError:
                continue
            conv.handle(m.key, msg, m.log_time_ns)
    finally:
        writer.close()
    return dict(conv.counts)
