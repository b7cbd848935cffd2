"""Pure rendering: map-frame scene -> terminal character cells.

No Textual, no Zenoh: plain numpy (plus Rich's ``Segment``/``Style`` value
types for the last step), so tests and ``lasernav bench tui`` call it directly.

Geometry. The view draws with Unicode upper half-blocks (``▀``): every
character cell holds two square *pixels* stacked vertically (foreground colour =
top pixel, background colour = bottom pixel), so a terminal of W x H characters
is a W x 2H pixel canvas (a terminal cell is about twice as tall as it is wide,
so pixels are square on screen). A pixel covers ``m_per_px`` metres of the
``map`` frame; pixel column ``u`` grows east (+x), pixel row ``v`` grows
*down* the screen (-y). ``ViewTransform`` converts both ways.

Pipeline (all vectorised, no Python loop over pixels or points):
1. ``GridLayer.from_grid`` classifies an OccupancyGrid once per map ``seq``
   (unknown / free / uncertain / occupied) and builds a max-pool pyramid so a
   zoomed-out view never drops a one-cell wall (occupied wins over free, free
   over unknown).
2. ``render_view`` samples the pyramid level whose cell is at least one pixel at
   the pixel centres, paints overlays (planner cells, true map, path, scan,
   goal, robot) into a pixel-class image, then folds pixel pairs into
   characters: ``Cells(glyph, fg, bg)`` with palette indices.
3. ``cells_to_segments`` run-length encodes each line into Rich Segments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

# --- palette -----------------------------------------------------------------
# Pixel classes double as palette indices. Later classes paint over earlier ones.
OUTSIDE = 0  # beyond the map's bounds
UNKNOWN = 1  # occupancy -1
FREE = 2  # occupancy <= free_threshold
UNCERTAIN = 3  # between the thresholds
OCCUPIED = 4  # occupancy >= occupied_threshold
CELL_FREE = 5  # planner cell grid overlay: free cell
CELL_OCCUPIED = 6  # planner cell: occupied
CELL_UNKNOWN = 7  # planner cell: unknown
CELL_EDGE = 8  # planner cell boundary line
TRUE_WALL = 9  # simulator's true map where SLAM shows no wall
PATH = 10
SCAN = 11
GOAL = 12
ROBOT = 13
TRUE_ROBOT = 14
MEASURE = 15
BLACK = 16  # glyph ink on a light background
WHITE = 17

PALETTE: tuple[str, ...] = (
    "#0c0c10",  # OUTSIDE
    "#4b4b5c",  # UNKNOWN
    "#b4b4aa",  # FREE
    "#85857c",  # UNCERTAIN
    "#141414",  # OCCUPIED
    "#8fb98f",  # CELL_FREE
    "#b86a6a",  # CELL_OCCUPIED
    "#56566e",  # CELL_UNKNOWN
    "#6d7fa8",  # CELL_EDGE
    "#e0a000",  # TRUE_WALL
    "#2f8fff",  # PATH
    "#ff3b30",  # SCAN
    "#ff2bd6",  # GOAL
    "#00c853",  # ROBOT
    "#ffd600",  # TRUE_ROBOT
    "#00e5ff",  # MEASURE
    "#000000",  # BLACK
    "#ffffff",  # WHITE
)

CLASS_NAMES: dict[int, str] = {
    OUTSIDE: "outside",
    UNKNOWN: "unknown",
    FREE: "free",
    UNCERTAIN: "uncertain",
    OCCUPIED: "occupied",
    CELL_FREE: "cell free",
    CELL_OCCUPIED: "cell occupied",
    CELL_UNKNOWN: "cell unknown",
    CELL_EDGE: "cell edge",
    TRUE_WALL: "true wall",
    PATH: "path",
    SCAN: "scan",
    GOAL: "goal",
    ROBOT: "robot",
    TRUE_ROBOT: "true robot",
    MEASURE: "measure",
}

UPPER_HALF = "▀"
HEADING_ARROWS = "→↗↑↖←↙↓↘"  # index k: heading k*45 deg CCW from east
GOAL_GLYPH = "✕"
MEASURE_GLYPH = "+"

_PIXEL_PAIR_BLANK = " "
_BIG = 1e12  # clip continuous pixel/cell coordinates to this before casting to int64


def _index(coords: np.ndarray, origin: float, cell: float) -> np.ndarray:
    """floor((coords - origin) / cell) as int64, far-off values clipped (never overflow)."""
    with np.errstate(over="ignore", invalid="ignore"):
        f = np.floor((coords - origin) / cell)
    return np.clip(np.nan_to_num(f, nan=-1.0), -_BIG, _BIG).astype(np.int64)


def heading_arrow(theta_rad: float) -> str:
    """Arrow character nearest to a map-frame heading (CCW from +x)."""
    k = int(round(theta_rad / (math.pi / 4.0))) % 8
    return HEADING_ARROWS[k]


# --- view transform --------------------------------------------------------------


@dataclass(frozen=True)
class ViewTransform:
    """Map frame <-> screen mapping of a W x H character view.

    ``center_x_m, center_y_m``: map-frame point at the view's centre [m].
    ``m_per_px``: metres per pixel (a character is 1 pixel wide, 2 tall).
    ``width``, ``height``: view size in characters.
    """

    center_x_m: float
    center_y_m: float
    m_per_px: float
    width: int
    height: int

    @property
    def px_width(self) -> int:
        return self.width

    @property
    def px_height(self) -> int:
        return 2 * self.height

    # pixels (u right, v down; integer index = pixel whose centre is at +0.5)
    def world_to_pixel(self, x_m, y_m):
        """Map-frame metres -> continuous pixel coordinates (u, v); floor() gives the index."""
        u = (np.asarray(x_m, dtype=float) - self.center_x_m) / self.m_per_px + self.px_width / 2.0
        v = (self.center_y_m - np.asarray(y_m, dtype=float)) / self.m_per_px + self.px_height / 2.0
        return u, v

    def pixel_to_world(self, u, v):
        """Continuous pixel coordinates -> map-frame metres (use index + 0.5 for a centre)."""
        x = self.center_x_m + (np.asarray(u, dtype=float) - self.px_width / 2.0) * self.m_per_px
        y = self.center_y_m - (np.asarray(v, dtype=float) - self.px_height / 2.0) * self.m_per_px
        return x, y

    # characters (col right, row down)
    def world_to_char(self, x_m, y_m):
        """Map-frame metres -> integer character (col, row) containing the point."""
        u, v = self.world_to_pixel(x_m, y_m)
        u = np.clip(np.nan_to_num(u, nan=-1.0), -_BIG, _BIG)  # far-off / non-finite -> off screen
        v = np.clip(np.nan_to_num(v, nan=-1.0), -_BIG, _BIG)
        return np.floor(u).astype(np.int64), np.floor(v / 2.0).astype(np.int64)

    def char_to_world(self, col, row):
        """Character (col, row) -> map-frame metres of the character's centre."""
        return self.pixel_to_world(np.asarray(col, dtype=float) + 0.5, 2.0 * np.asarray(row, dtype=float) + 1.0)

    def pixel_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame x of every pixel column (W,) and y of every pixel row (2H,) [m]."""
        xs, _ = self.pixel_to_world(np.arange(self.px_width) + 0.5, 0.0)
        _, ys = self.pixel_to_world(0.0, np.arange(self.px_height) + 0.5)
        return np.atleast_1d(xs), np.atleast_1d(ys)

    # derived views
    def resized(self, width: int, height: int) -> "ViewTransform":
        return ViewTransform(self.center_x_m, self.center_y_m, self.m_per_px, max(1, width), max(1, height))

    def zoomed(self, factor: float, *, min_m_per_px: float = 1e-3, max_m_per_px: float = 10.0) -> "ViewTransform":
        """Zoom in (factor > 1) or out (< 1) about the centre."""
        m = min(max(self.m_per_px / factor, min_m_per_px), max_m_per_px)
        return ViewTransform(self.center_x_m, self.center_y_m, m, self.width, self.height)

    def zoomed_at(self, factor: float, col: int, row: int, **kw) -> "ViewTransform":
        """Zoom keeping the map point under character (col, row) fixed on screen."""
        x, y = self.char_to_world(col, row)
        z = self.zoomed(factor, **kw)
        x2, y2 = z.char_to_world(col, row)
        return z.centered(z.center_x_m + float(x - x2), z.center_y_m + float(y - y2))

    def centered(self, x_m: float, y_m: float) -> "ViewTransform":
        return ViewTransform(float(x_m), float(y_m), self.m_per_px, self.width, self.height)

    def panned(self, cols: float, rows: float) -> "ViewTransform":
        """Move the view by characters (cols right, rows down)."""
        return self.centered(
            self.center_x_m + cols * self.m_per_px, self.center_y_m - 2.0 * rows * self.m_per_px
        )

    @staticmethod
    def fit(x_min: float, y_min: float, x_max: float, y_max: float, width: int, height: int,
            margin: float = 1.05) -> "ViewTransform":
        """View of W x H characters showing the map-frame box, centred."""
        width, height = max(1, width), max(1, height)
        w_m = max(x_max - x_min, 1e-3) * margin
        h_m = max(y_max - y_min, 1e-3) * margin
        m = max(w_m / width, h_m / (2.0 * height), 1e-3)
        return ViewTransform((x_min + x_max) / 2.0, (y_min + y_max) / 2.0, m, width, height)


# --- map layers ----------------------------------------------------------------------


def classify_occupancy(data: np.ndarray, *, free_threshold: int = 25, occupied_threshold: int = 65) -> np.ndarray:
    """int8 occupancy [height, width] (-1 unknown, 0..100 %) -> uint8 class image."""
    d = np.asarray(data)
    out = np.full(d.shape, UNCERTAIN, dtype=np.uint8)
    out[d < 0] = UNKNOWN
    out[(d >= 0) & (d <= free_threshold)] = FREE
    out[d >= occupied_threshold] = OCCUPIED
    return out


def max_pool_pyramid(classes: np.ndarray, max_levels: int = 16) -> list[np.ndarray]:
    """Level k = max over 2^k x 2^k blocks of level 0 (padded with OUTSIDE)."""
    levels = [np.ascontiguousarray(classes, dtype=np.uint8)]
    while len(levels) < max_levels and max(levels[-1].shape) > 1:
        a = levels[-1]
        h, w = a.shape
        ph, pw = h + (h & 1), w + (w & 1)
        if (ph, pw) != (h, w):
            padded = np.zeros((ph, pw), dtype=np.uint8)
            padded[:h, :w] = a
            a = padded
        levels.append(a.reshape(ph // 2, 2, pw // 2, 2).max(axis=(1, 3)))
    return levels


@dataclass(frozen=True)
class GridLayer:
    """A classified grid ready to sample: row 0 = lowest y, like OccupancyGrid.

    ``resolution`` m/cell; ``origin_x, origin_y``: map-frame corner of cell (0, 0) [m].
    ``levels``: max-pool pyramid of class images (level k cell = 2^k cells).
    """

    resolution: float
    origin_x: float
    origin_y: float
    levels: tuple[np.ndarray, ...]
    seq: int = 0

    @property
    def height(self) -> int:
        return self.levels[0].shape[0]

    @property
    def width(self) -> int:
        return self.levels[0].shape[1]

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the grid in the map frame [m]."""
        return (self.origin_x, self.origin_y,
                self.origin_x + self.width * self.resolution, self.origin_y + self.height * self.resolution)

    @classmethod
    def from_classes(cls, classes: np.ndarray, resolution: float, origin_x: float, origin_y: float,
                     seq: int = 0) -> "GridLayer":
        return cls(float(resolution), float(origin_x), float(origin_y), tuple(max_pool_pyramid(classes)), seq)

    @classmethod
    def from_grid(cls, grid, *, free_threshold: int = 25, occupied_threshold: int = 65) -> "GridLayer":
        """From a schemas.OccupancyGrid-like object (data, resolution, origin_x, origin_y, seq)."""
        classes = classify_occupancy(grid.data, free_threshold=free_threshold, occupied_threshold=occupied_threshold)
        return cls.from_classes(classes, grid.resolution, grid.origin_x, grid.origin_y, getattr(grid, "seq", 0))

    @classmethod
    def from_occupied(cls, occupied: np.ndarray, unknown: np.ndarray | None, resolution: float,
                      origin_x: float, origin_y: float) -> "GridLayer":
        """From boolean images (a sim MapImage's ``occupied``/``unknown``)."""
        classes = np.full(occupied.shape, FREE, dtype=np.uint8)
        if unknown is not None:
            classes[unknown] = UNKNOWN
        classes[occupied] = OCCUPIED
        return cls.from_classes(classes, resolution, origin_x, origin_y)

    def level_for(self, m_per_px: float) -> int:
        """Smallest pyramid level whose cell is at least one pixel (so no cell is skipped)."""
        if m_per_px <= self.resolution:
            return 0
        level = int(math.ceil(math.log2(m_per_px / self.resolution) - 1e-9))
        return min(max(level, 0), len(self.levels) - 1)

    def sample(self, xs: np.ndarray, ys: np.ndarray, m_per_px: float) -> np.ndarray:
        """Class at every (ys[i], xs[j]) pixel centre -> uint8 [len(ys), len(xs)]; OUTSIDE off-grid."""
        level = self.level_for(m_per_px)
        img = self.levels[level]
        cell = self.resolution * (1 << level)
        cols = _index(xs, self.origin_x, cell)
        rows = _index(ys, self.origin_y, cell)
        h, w = img.shape
        col_ok = (cols >= 0) & (cols < w)
        row_ok = (rows >= 0) & (rows < h)
        out = img[np.clip(rows, 0, h - 1)[:, None], np.clip(cols, 0, w - 1)[None, :]]
        out[~row_ok, :] = OUTSIDE
        out[:, ~col_ok] = OUTSIDE
        return out


@dataclass(frozen=True)
class CellLayer:
    """The planner's CellGrid: data u1 [height, width] 0 free, 1 occupied, 2 unknown; row 0 lowest y."""

    resolution: float
    origin_x: float
    origin_y: float
    data: np.ndarray

    @classmethod
    def from_cellgrid(cls, cg) -> "CellLayer":
        return cls(float(cg.resolution), float(cg.origin_x), float(cg.origin_y), np.asarray(cg.data, dtype=np.uint8))


# --- scene and cells ----------------------------------------------------------------


@dataclass(frozen=True)
class Scene:
    """Everything the map view draws, in the map frame (metres, radians)."""

    map: GridLayer | None = None
    true_map: GridLayer | None = None  # drawn only where the SLAM map shows no wall
    cells: CellLayer | None = None
    scan_xy: np.ndarray | None = None  # (N, 2) scan end points, map frame [m]
    path_xy: np.ndarray | None = None  # (N, 2) planned path, map frame [m]
    goal_xy: tuple[float, float] | None = None
    robot: tuple[float, float, float] | None = None  # (x, y, theta) estimated (SLAM) pose
    true_robot: tuple[float, float, float] | None = None  # simulator truth
    robot_radius_m: float = 0.18
    measure_xy: tuple[tuple[float, float], ...] = ()  # distance tool points (0, 1 or 2)


@dataclass
class Cells:
    """Rendered characters: glyph '<U1' [H, W]; fg, bg palette indices uint8 [H, W]."""

    glyph: np.ndarray
    fg: np.ndarray
    bg: np.ndarray
    pixels: np.ndarray = field(repr=False, default=None)  # class image [2H, W] before glyph overlays

    @property
    def height(self) -> int:
        return self.glyph.shape[0]

    @property
    def width(self) -> int:
        return self.glyph.shape[1]

    def lines(self) -> list[str]:
        """Each row's text (for tests and plain-text dumps)."""
        w = self.width
        if w == 0:
            return [""] * self.height
        return [str(s) for s in np.ascontiguousarray(self.glyph).view(f"<U{w}")[:, 0]]


def _paint_points(px: np.ndarray, view: ViewTransform, xy: np.ndarray, cls: int) -> None:
    if xy is None or len(xy) == 0:
        return
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    u, v = view.world_to_pixel(xy[:, 0], xy[:, 1])
    ok = np.isfinite(u) & np.isfinite(v) & (np.abs(u) < _BIG) & (np.abs(v) < _BIG)
    u, v = u[ok], v[ok]
    ui, vi = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    inside = (ui >= 0) & (ui < px.shape[1]) & (vi >= 0) & (vi < px.shape[0])
    px[vi[inside], ui[inside]] = cls


def densify_polyline(xy: np.ndarray, step_m: float, max_points: int = 20000) -> np.ndarray:
    """Points every ``step_m`` along a polyline (N, 2), including both ends."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) < 2:
        return xy
    seg = np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1]))
    s = np.concatenate(([0.0], np.cumsum(seg)))
    total = s[-1]
    if total <= 0:
        return xy[:1]
    step = max(step_m, total / max_points)
    t = np.append(np.arange(0.0, total, step), total)
    return np.column_stack((np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])))


def _paint_disc(px: np.ndarray, view: ViewTransform, x: float, y: float, r_m: float, cls: int) -> bool:
    """Filled disc; returns True if it covered at least one pixel centre."""
    u0, v0 = (float(a) for a in view.world_to_pixel(x, y))
    r = r_m / view.m_per_px
    if not (math.isfinite(u0) and math.isfinite(v0) and abs(u0) < _BIG and abs(v0) < _BIG):
        return False
    lo_u, hi_u = int(max(math.floor(u0 - r), 0)), int(min(math.ceil(u0 + r), px.shape[1]))
    lo_v, hi_v = int(max(math.floor(v0 - r), 0)), int(min(math.ceil(v0 + r), px.shape[0]))
    if lo_u >= hi_u or lo_v >= hi_v:
        return False
    uu = np.arange(lo_u, hi_u) + 0.5
    vv = np.arange(lo_v, hi_v) + 0.5
    mask = (uu[None, :] - u0) ** 2 + (vv[:, None] - v0) ** 2 <= r * r
    if not mask.any():
        return False
    px[lo_v:hi_v, lo_u:hi_u][mask] = cls
    return True


def _paint_cells(px: np.ndarray, view: ViewTransform, layer: CellLayer, xs: np.ndarray, ys: np.ndarray) -> None:
    """Planner cells tint the floor (free/unknown map pixels); map walls stay on top."""
    h, w = layer.data.shape
    cols = _index(xs, layer.origin_x, layer.resolution)
    rows = _index(ys, layer.origin_y, layer.resolution)
    col_ok = (cols >= 0) & (cols < w)
    row_ok = (rows >= 0) & (rows < h)
    vals = layer.data[np.clip(rows, 0, h - 1)[:, None], np.clip(cols, 0, w - 1)[None, :]]
    lut = np.array([CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN] + [CELL_UNKNOWN] * 253, dtype=np.uint8)
    tint = lut[vals]
    inside = row_ok[:, None] & col_ok[None, :]
    floor = (px != OCCUPIED) & inside
    px[floor] = tint[floor]
    if layer.resolution / view.m_per_px >= 3.0:  # cell boundaries only when cells are >= 3 px
        edge_c = np.zeros(len(cols), dtype=bool)
        edge_c[1:] = cols[1:] != cols[:-1]
        edge_r = np.zeros(len(rows), dtype=bool)
        edge_r[1:] = rows[1:] != rows[:-1]
        edges = (edge_r[:, None] | edge_c[None, :]) & inside & (px != OCCUPIED)
        px[edges] = CELL_EDGE


def render_pixels(view: ViewTransform, scene: Scene) -> np.ndarray:
    """Pixel class image uint8 [2H, W] of the scene (before glyph overlays)."""
    xs, ys = view.pixel_centres()
    if scene.map is not None:
        px = scene.map.sample(xs, ys, view.m_per_px)
    else:
        px = np.full((view.px_height, view.px_width), OUTSIDE, dtype=np.uint8)
    if scene.cells is not None:
        _paint_cells(px, view, scene.cells, xs, ys)
    if scene.true_map is not None:
        truth = scene.true_map.sample(xs, ys, view.m_per_px)
        px[(truth == OCCUPIED) & (px != OCCUPIED)] = TRUE_WALL
    if scene.path_xy is not None and len(scene.path_xy) > 0:
        _paint_points(px, view, densify_polyline(scene.path_xy, 0.5 * view.m_per_px), PATH)
    if scene.scan_xy is not None:
        _paint_points(px, view, scene.scan_xy, SCAN)
    if len(scene.measure_xy) == 2:
        _paint_points(px, view, densify_polyline(np.array(scene.measure_xy), 0.5 * view.m_per_px), MEASURE)
    if scene.goal_xy is not None:
        gx, gy = scene.goal_xy
        _paint_disc(px, view, gx, gy, max(1.0 * view.m_per_px, 0.06), GOAL)
    if scene.true_robot is not None:
        tx, ty, _ = scene.true_robot
        _paint_disc(px, view, tx, ty, scene.robot_radius_m, TRUE_ROBOT)
    if scene.robot is not None:
        rx, ry, _ = scene.robot
        _paint_disc(px, view, rx, ry, scene.robot_radius_m, ROBOT)
    return px


def _overlay_glyph(cells: Cells, view: ViewTransform, x: float, y: float, glyph: str, ink: int) -> None:
    col, row = view.world_to_char(x, y)
    col, row = int(col), int(row)
    if not (0 <= col < cells.width and 0 <= row < cells.height):
        return
    top = int(cells.pixels[2 * row, col])
    bottom = int(cells.pixels[2 * row + 1, col])
    # Glyph ink on the pixel colour underneath; when that colour is the marker's
    # own (robot disc), draw the glyph in black/white for contrast.
    under = bottom if bottom != OUTSIDE else top
    if under == ink:
        cells.fg[row, col] = BLACK
    else:
        cells.fg[row, col] = ink
    cells.bg[row, col] = under
    cells.glyph[row, col] = glyph


def render_view(view: ViewTransform, scene: Scene) -> Cells:
    """Scene -> characters. Each char shows two pixels with '▀' (fg top, bg bottom)."""
    px = render_pixels(view, scene)
    top = px[0::2]
    bottom = px[1::2]
    same = top == bottom
    glyph = np.where(same, _PIXEL_PAIR_BLANK, UPPER_HALF).astype("<U1")
    fg = np.where(same, bottom, top).astype(np.uint8)  # blank: fg = bg so runs merge
    bg = bottom.astype(np.uint8).copy()
    cells = Cells(glyph=glyph, fg=fg, bg=bg, pixels=px)
    for (mx, my) in scene.measure_xy:
        _overlay_glyph(cells, view, mx, my, MEASURE_GLYPH, MEASURE)
    if scene.goal_xy is not None:
        _overlay_glyph(cells, view, scene.goal_xy[0], scene.goal_xy[1], GOAL_GLYPH, GOAL)
    if scene.true_robot is not None:
        x, y, th = scene.true_robot
        _overlay_glyph(cells, view, x, y, heading_arrow(th), TRUE_ROBOT)
    if scene.robot is not None:
        x, y, th = scene.robot
        _overlay_glyph(cells, view, x, y, heading_arrow(th), ROBOT)
    return cells


# --- to Rich segments ---------------------------------------------------------------------


_STYLES: dict[int, object] = {}  # fg * 256 + bg -> rich Style (built on first use)


def _style_for(key: int):
    style = _STYLES.get(key)
    if style is None:
        from rich.style import Style

        style = _STYLES[key] = Style(color=PALETTE[key >> 8], bgcolor=PALETTE[key & 0xFF])
    return style


def cells_to_segments(cells: Cells) -> list[list]:
    """Run-length encode each row into Rich Segments (one Segment per fg/bg run).

    The run boundaries, keys and row splits are computed with numpy; the only Python
    loop builds one Segment per colour run (not per character)."""
    from rich.segment import Segment

    h, w = cells.glyph.shape
    if w == 0:
        return [[] for _ in range(h)]
    key = cells.fg.astype(np.int64) * 256 + cells.bg
    change = np.empty((h, w), dtype=bool)
    change[:, 0] = True
    np.not_equal(key[:, 1:], key[:, :-1], out=change[:, 1:])
    flat = np.flatnonzero(change)  # run starts, row-major
    rows = flat // w
    starts = flat - rows * w
    ends = np.empty_like(starts)
    ends[:-1] = starts[1:]
    ends[np.append(rows[1:] != rows[:-1], True)] = w  # last run of each row ends at the edge
    uniq, inverse = np.unique(key.ravel()[flat], return_inverse=True)
    table = [_style_for(int(k)) for k in uniq]  # a handful of colour pairs per frame
    styles = [table[i] for i in inverse.tolist()]
    texts = cells.lines()
    bounds = np.searchsorted(rows, np.arange(h + 1)).tolist()
    starts_l = starts.tolist()
    ends_l = ends.tolist()
    out: list[list] = []
    for r in range(h):
        text = texts[r]
        a, b = bounds[r], bounds[r + 1]
        out.append([Segment(text[s0:e0], st) for s0, e0, st in zip(starts_l[a:b], ends_l[a:b], styles[a:b])])
    return out


def scan_to_map_xy(angles_rad: np.ndarray, ranges_m: np.ndarray, pose: Sequence[float]) -> np.ndarray:
    """Robot-frame polar scan + map-frame pose (x, y, theta) -> (N, 2) map-frame points [m]."""
    x, y, th = pose
    a = np.asarray(angles_rad, dtype=float) + th
    r = np.asarray(ranges_m, dtype=float)
    return np.column_stack((x + r * np.cos(a), y + r * np.sin(a)))
