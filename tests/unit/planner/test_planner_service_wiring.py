"""PlannerService control loop without Zenoh: a failing step is one log line and a stop, not a crash."""

from __future__ import annotations

import argparse
import logging
import threading

from schemas import Twist, keys
from services.planner.service import PlannerService
from services.runtime import RateLimitedLog


class FakeLatched:
    def put(self, msg) -> None:
        pass


class FakeBus:
    def __init__(self) -> None:
        self.bad = RateLimitedLog(logging.getLogger("test.planner"))
        self.published = []

    def latched(self, name: str) -> FakeLatched:
        return FakeLatched()

    def publish(self, name: str, msg) -> None:
        self.published.append((name, msg))

    def get_latest(self, *args, **kwargs):
        return None


class BrokenNav:
    state = "navigating"
    status_version = 0

    def __init__(self, stop: threading.Event) -> None:
        self.stop = stop
        self.calls = 0

    def status(self) -> dict:
        return {"state": "navigating", "goal": None, "remaining_m": 0.0, "replans": 0, "message": ""}

    def update(self, now: float):
        self.calls += 1
        if self.calls >= 3:
            self.stop.set()
        raise MemoryError("Unable to allocate 7.28 TiB")


def test_failing_step_logs_stops_the_robot_and_keeps_running():
    stop = threading.Event()
    bus = FakeBus()
    nav = BrokenNav(stop)
    service = PlannerService(nav, bus, argparse.Namespace(rate_hz=100.0, map_key="map", lidar_yaw_rad=0.0,
                                                           cmd_vel_key=keys.cmd_vel_source_key("planner")), stop)
    service._moving = True  # it was driving when the steps started failing
    service.run()  # returns when the stop event is set: the loop survived every failure
    assert nav.calls == 3
    assert bus.bad.counts.get("step:error") == 3
    stops = [m for k, m in bus.published if k == keys.cmd_vel_source_key("planner")]  # to the safety layer
    # one stop, not one per failed step (repeated zeros would fight teleop)
    assert len(stops) == 1 and isinstance(stops[0], Twist) and stops[0].vx == stops[0].vy == stops[0].wz == 0


class RecordingBus(FakeBus):
    def __init__(self) -> None:
        super().__init__()
        self.latches: dict[str, list] = {}

    def latched(self, name: str):
        items = self.latches.setdefault(name, [])

        class Latch:
            def put(self, msg) -> None:
                items.append(msg)
        return Latch()


def test_cancel_between_steps_publishes_canceled_at_once_and_clears_the_path():
    import numpy as np

    from services.planner.navigator import Navigator

    bus = RecordingBus()
    service = PlannerService(Navigator(), bus, argparse.Namespace(rate_hz=15.0, map_key="map", lidar_yaw_rad=0.0,
                                                           cmd_vel_key=keys.cmd_vel_source_key("planner")),
                             threading.Event())
    service.on_map(type("G", (), {"width": 100, "height": 80, "data": np.zeros((80, 100), np.int8),
                                  "resolution": 0.05, "origin_x": 0.0, "origin_y": 0.0})())
    service.on_pose(type("P", (), {"x": 1.0, "y": 1.0, "theta": 0.0})())
    service.on_goal(type("Goal", (), {"x": 4.0, "y": 3.0})())
    service.step()
    statuses, paths = bus.latches[keys.NAV_STATUS], bus.latches[keys.PATH]
    assert statuses[-1].state == "navigating" and len(paths[-1].points) > 0
    n_status = len(statuses)
    service.on_cancel(b"")  # on a Zenoh thread, between two control steps
    service.step()
    assert len(statuses) == n_status + 1 and statuses[-1].state == "canceled"  # on change, not at the next 1 Hz
    assert len(paths[-1].points) == 0  # the latched path is cleared


class RecordingNav:
    state = "navigating"
    message = ""

    def __init__(self) -> None:
        self.overrides = 0
        self.goals = []

    def set_goal(self, x: float, y: float, now: float, theta: float | None = None) -> None:
        self.goals.append((x, y))

    def teleop_override(self, now: float) -> bool:
        self.overrides += 1
        return True


def test_teleop_twist_stamped_just_before_the_goal_does_not_cancel_it():
    from schemas import Goal

    nav = RecordingNav()
    service = PlannerService(nav, FakeBus(), argparse.Namespace(rate_hz=10.0, map_key="map", lidar_yaw_rad=0.0,
                                                           cmd_vel_key=keys.cmd_vel_source_key("planner")),
                             threading.Event())
    service.on_goal(Goal(2.0, 1.0, stamp=100.0))
    service.on_cmd_vel(Twist(99.9, 0.0, source="teleop"))   # the TUI's stop, delivered after the goal
    assert nav.overrides == 0
    service.on_cmd_vel(Twist(100.2, 0.3, source="teleop"))  # driving by hand after the goal
    assert nav.overrides == 1
    service.on_cmd_vel(Twist(90.0, 0.3, source="teleop"))   # a skewed clock, far older: still an override
    assert nav.overrides == 2
    service.on_cmd_vel(Twist(100.5, 0.3, source="planner"))  # not teleop: never an override
    assert nav.overrides == 2


def test_stale_pose_stop_comes_at_the_deadline_not_at_the_next_tick():
    import time

    import numpy as np

    from services.planner.navigator import Navigator
    from tests.helpers import wait_for

    bus = RecordingBus()
    stop = threading.Event()
    service = PlannerService(Navigator(), bus, argparse.Namespace(rate_hz=15.0, map_key="map", lidar_yaw_rad=0.0,
                                                                   cmd_vel_key="cmd_vel/planner"),
                             stop)
    service.on_map(type("G", (), {"width": 100, "height": 80, "data": np.zeros((80, 100), np.int8),
                                  "resolution": 0.05, "origin_x": 0.0, "origin_y": 0.0})())
    service.on_pose(type("P", (), {"x": 1.0, "y": 1.0, "theta": 0.0})())
    service.on_goal(type("Goal", (), {"x": 4.0, "y": 3.0})())
    service.step()
    assert service._moving  # driving
    n = len(bus.published)
    # the next control tick is 60 s away: only the stale-pose wake-up can send the stop
    waiter = threading.Thread(target=service._wait_until, args=(time.monotonic() + 60.0,), daemon=True)
    waiter.start()
    wait_for(lambda: len(bus.published) > n, 20.0, what="stop Twist after the pose went stale")
    name, twist = bus.published[n]
    assert name == keys.cmd_vel_source_key("planner") and (twist.vx, twist.vy, twist.wz) == (0.0, 0.0, 0.0)
    assert "stale" in bus.latches[keys.NAV_STATUS][-1].message  # and nav/status says why
    stop.set()
    waiter.join(5.0)
    assert not waiter.is_alive()


def test_slam_status_lost_reaches_the_navigator():
    from schemas import SlamStatus
    from services.planner.navigator import Navigator

    nav = Navigator()
    service = PlannerService(nav, FakeBus(), argparse.Namespace(rate_hz=15.0, map_key="map", lidar_yaw_rad=0.0,
                                                               cmd_vel_key="cmd_vel/planner"),
                             threading.Event())
    service.on_slam_status(SlamStatus(stamp=1.0, mode="mapping", state="lost"))
    assert nav._slam_state == "lost"
    service.on_slam_status(SlamStatus(stamp=2.0, mode="mapping", state="tracking"))
    assert nav._slam_state == "tracking"
