"""The map view: occupancy grid, robot, scan, path, goal and overlays, drawn by tui.render.

Click = goal (or a distance-tool point in measure mode); wheel = zoom at the
cursor; drag = pan. Redraws are throttled to ``max_fps`` and the whole frame is
rebuilt only when something changed (the grid's pyramid is cached per map seq).
"""

from __future__ import annotations

import math

import numpy as np
from textual import events
from textual.geometry import Size
from textual.message import Message
from textual.reactive import reactive
from textual.strip import Strip
from textual.widget import Widget

from .. import render
from ..render import Scene, ViewTransform


class MapView(Widget, can_focus=False):
    """Map-frame scene in a half-block canvas."""

    DEFAULT_CSS = """
    MapView { width: 1fr; height: 1fr; }
    """

    follow: reactive[bool] = reactive(False)
    show_truth: reactive[bool] = reactive(True)
    show_cells: reactive[bool] = reactive(False)
    show_scan: reactive[bool] = reactive(True)
    mode: reactive[str] = reactive("goal")  # "goal" | "measure"

    class Clicked(Message):
        """A click in goal mode at map-frame (x, y) [m]."""

        def __init__(self, x_m: float, y_m: float) -> None:
            super().__init__()
            self.x_m = x_m
            self.y_m = y_m

    class Measured(Message):
        """Distance tool: the second point was placed; distance [m]."""

        def __init__(self, a: tuple[float, float], b: tuple[float, float]) -> None:
            super().__init__()
            self.a = a
            self.b = b
            self.distance_m = math.hypot(b[0] - a[0], b[1] - a[1])

    def __init__(self, *, robot_radius_m: float = 0.18, max_fps: float = 15.0, **kw) -> None:
        super().__init__(**kw)
        self.robot_radius_m = robot_radius_m
        self.max_fps = max_fps
        self.view: ViewTransform | None = None
        self.map_layer: render.GridLayer | None = None
        self.true_layer: render.GridLayer | None = None
        self.cell_layer: render.CellLayer | None = None
        self.scan: tuple[np.ndarray, np.ndarray] | None = None  # robot frame angles, ranges
        self.pose: tuple[float, float, float] | None = None  # SLAM estimate
        self.truth: tuple[float, float, float] | None = None  # simulator truth
        self.path_xy: np.ndarray | None = None
        self.goal_xy: tuple[float, float] | None = None
        self.measure_xy: list[tuple[float, float]] = []
        self._strips: list[Strip] | None = None
        self._dirty = True
        self._user_moved = False  # user zoomed/panned: don't auto-fit on the next map
        self._drag: tuple[int, int, ViewTransform] | None = None
        self._dragged = False
        self.frames = 0

    # --- life cycle
    def on_mount(self) -> None:
        self.set_interval(1.0 / self.max_fps, self._maybe_refresh)

    def on_resize(self, event: events.Resize) -> None:
        w, h = event.size.width, event.size.height
        if self.view is None or not self._user_moved:
            self.fit()
        else:
            self.view = self.view.resized(w, h)
        self._invalidate(now=True)

    def _maybe_refresh(self) -> None:
        if self._dirty:
            self._dirty = False
            self._strips = None
            self.refresh()

    def _invalidate(self, now: bool = False) -> None:
        self._dirty = True
        if now:
            self._maybe_refresh()

    # --- data in (UI thread only)
    def set_map(self, layer: render.GridLayer) -> None:
        grown = self.map_layer is None or self.map_layer.bounds != layer.bounds
        self.map_layer = layer
        if grown and not self._user_moved:  # SLAM's map grows: keep it all in view until the user zooms/pans
            self.fit()
        self._invalidate()

    def set_true_map(self, layer: render.GridLayer | None) -> None:
        self.true_layer = layer
        if not self._user_moved:
            self.fit()
        self._invalidate()

    def set_cells(self, layer: render.CellLayer | None) -> None:
        self.cell_layer = layer
        if self.show_cells:
            self._invalidate()

    def set_scan(self, angles_rad: np.ndarray, ranges_m: np.ndarray) -> None:
        self.scan = (angles_rad, ranges_m)
        if self.show_scan:
            self._invalidate()

    def set_pose(self, x: float, y: float, theta: float) -> None:
        first = self.pose is None and self.truth is None
        self.pose = (x, y, theta)
        if first and self.map_layer is None and self.true_layer is None and not self._user_moved:
            self.fit()
        self._invalidate()

    def set_truth(self, x: float, y: float, theta: float) -> None:
        first = self.pose is None and self.truth is None
        self.truth = (x, y, theta)
        if first and self.map_layer is None and self.true_layer is None and not self._user_moved:
            self.fit()
        self._invalidate()

    def set_path(self, points: np.ndarray | None) -> None:
        self.path_xy = None if points is None or len(points) == 0 else np.asarray(points, dtype=float)
        self._invalidate()

    def set_goal(self, xy: tuple[float, float] | None) -> None:
        self.goal_xy = xy
        self._invalidate()

    def watch_follow(self, old: bool, new: bool) -> None:
        robot = self.robot_xy_theta
        if old and not new and self.view is not None and robot is not None:
            self.view = self.view.centered(robot[0], robot[1])  # stay where following left us
        self._invalidate(now=True)

    def watch_show_truth(self, _old: bool, _new: bool) -> None:
        self._invalidate(now=True)

    def watch_show_cells(self, _old: bool, _new: bool) -> None:
        self._invalidate(now=True)

    def watch_show_scan(self, _old: bool, _new: bool) -> None:
        self._invalidate(now=True)

    def watch_mode(self, _old: str, new: str) -> None:
        if new != "measure":
            self.measure_xy = []
        self._invalidate(now=True)

    # --- view control
    @property
    def robot_xy_theta(self) -> tuple[float, float, float] | None:
        return self.pose or self.truth

    def fit(self) -> None:
        """Show the whole map (or the true map, or 10 m around the robot)."""
        w, h = max(1, self.size.width), max(1, self.size.height)
        boxes = [layer.bounds for layer in (self.map_layer, self.true_layer) if layer is not None]
        if boxes:
            b = np.array(boxes)
            self.view = ViewTransform.fit(b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max(), w, h)
        else:
            cx, cy = (self.robot_xy_theta or (0.0, 0.0, 0.0))[:2]
            self.view = ViewTransform.fit(cx - 5, cy - 5, cx + 5, cy + 5, w, h)
        self._invalidate(now=True)

    def reset_view(self) -> None:
        self._user_moved = False
        self.fit()

    def set_view(self, view: ViewTransform) -> None:
        self._user_moved = True
        self.view = view.resized(max(1, self.size.width), max(1, self.size.height))
        self._invalidate(now=True)

    def zoom(self, factor: float, at: tuple[int, int] | None = None) -> None:
        if self.view is None:
            return
        self._user_moved = True
        if at is None or self.follow:
            self.view = self.view.zoomed(factor)
        else:
            self.view = self.view.zoomed_at(factor, at[0], at[1])
        self._invalidate(now=True)

    def pan(self, cols: float, rows: float) -> None:
        if self.view is None:
            return
        self._user_moved = True
        new = self.current_view().panned(cols, rows)
        self.follow = False
        self.view = new
        self._invalidate(now=True)

    def current_view(self) -> ViewTransform:
        """The transform the next frame uses (follow mode centres on the robot)."""
        if self.view is None:
            self.fit()
        view = self.view.resized(max(1, self.size.width), max(1, self.size.height))
        robot = self.robot_xy_theta
        if self.follow and robot is not None:
            view = view.centered(robot[0], robot[1])
        return view

    def char_to_world(self, col: int, row: int) -> tuple[float, float]:
        x, y = self.current_view().char_to_world(col, row)
        return float(x), float(y)

    # --- drawing
    def scene(self) -> Scene:
        robot = self.pose
        truth = self.truth if self.show_truth or self.pose is None else None
        if robot is None:  # no SLAM: the truth is the only pose we have
            robot, truth = truth, None
        scan_xy = None
        if self.show_scan and self.scan is not None and robot is not None:
            scan_xy = render.scan_to_map_xy(self.scan[0], self.scan[1], robot)
        return Scene(
            map=self.map_layer,
            true_map=self.true_layer if self.show_truth else None,
            cells=self.cell_layer if self.show_cells else None,
            scan_xy=scan_xy,
            path_xy=self.path_xy,
            goal_xy=self.goal_xy,
            robot=robot,
            true_robot=truth,
            robot_radius_m=self.robot_radius_m,
            measure_xy=tuple(self.measure_xy),
        )

    def render_cells(self) -> render.Cells:
        """The frame as characters (no map yet: an OUTSIDE canvas with whatever markers we have)."""
        return render.render_view(self.current_view(), self.scene())

    def _rebuild(self) -> None:
        width = self.size.width
        cells = self.render_cells()
        rows = render.cells_to_segments(cells)
        self._strips = [Strip(segs, width) for segs in rows]
        self.frames += 1

    def render_line(self, y: int) -> Strip:
        if self._strips is None or len(self._strips) != self.size.height:
            self._rebuild()
        if 0 <= y < len(self._strips):
            return self._strips[y]
        return Strip.blank(self.size.width)

    def get_content_height(self, container: Size, viewport: Size, width: int) -> int:
        return container.height

    # --- mouse
    def on_mouse_down(self, event: events.MouseDown) -> None:
        self._dragged = False
        if event.button == 1 and self.view is not None:
            self._drag = (event.screen_x, event.screen_y, self.current_view())
            self.capture_mouse()

    def on_mouse_move(self, event: events.MouseMove) -> None:
        if self._drag is None or not event.button:
            return
        x0, y0, start = self._drag
        dx, dy = event.screen_x - x0, event.screen_y - y0
        if dx or dy:
            self._dragged = True
            self._user_moved = True
            self.follow = False
            self.view = start.panned(-dx, -dy)
            self._invalidate(now=True)

    def on_mouse_up(self, event: events.MouseUp) -> None:
        if self._drag is not None:
            self._drag = None
            self.capture_mouse(False)

    def on_click(self, event: events.Click) -> None:
        if self._dragged:
            self._dragged = False
            return
        offset = event.get_content_offset(self)
        if offset is None:
            return
        x, y = self.char_to_world(offset.x, offset.y)
        if self.mode == "measure":
            if len(self.measure_xy) >= 2:
                self.measure_xy = []
            self.measure_xy.append((x, y))
            if len(self.measure_xy) == 2:
                self.post_message(self.Measured(self.measure_xy[0], self.measure_xy[1]))
            self._invalidate(now=True)
        else:
            self.post_message(self.Clicked(x, y))

    def on_mouse_scroll_up(self, event: events.MouseScrollUp) -> None:
        off = event.get_content_offset(self)
        self.zoom(1.25, (off.x, off.y) if off is not None else None)

    def on_mouse_scroll_down(self, event: events.MouseScrollDown) -> None:
        off = event.get_content_offset(self)
        self.zoom(0.8, (off.x, off.y) if off is not None else None)
