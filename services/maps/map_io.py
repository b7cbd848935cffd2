"""Map images: ROS map_server YAML + PGM/PNG, or a bare image.

Semantics follow ROS map_server ("trinary" mode):
- ``p = (255 - v) / 255`` for a pixel value ``v`` (``p = v / 255`` when ``negate: 1``);
  colour images are averaged over their channels first, 16-bit images scaled to 8 bit;
- occupied if ``p > occupied_thresh``, free if ``p < free_thresh``, unknown otherwise;
- the image's bottom-left pixel sits at ``origin`` (metres, map frame).

A bare ``.png``/``.pgm`` (no YAML) loads with resolution 0.05 m/px, origin (0, 0) and the
default thresholds (0.65 / 0.196).

In memory (``MapImage``) the image is flipped so that row 0 is the LOWEST y, the same
layout as ``schemas.OccupancyGrid``: pixel (row, col) covers
``x in [origin_x + col*res, origin_x + (col+1)*res)``, ``y in [origin_y + row*res, ...)``.
``origin_yaw`` is stored but not applied (as most ROS consumers do).

Size limits: a map of more than ``MAX_MAP_CELLS`` (16 M cells, e.g. 4000 x 4000 = 200 m x
200 m at 0.05 m) is downsampled on load by the smallest integer factor that fits (a cell is
occupied if any pixel in its block is, free only if all are; resolution x factor), with one
log line saying so; an image of more than ``MAX_IMAGE_PIXELS`` (400 M, 20000 x 20000) is refused
before it is decoded (PNG and PGM headers are read first). Big images are classified through a
256-entry lookup table (one byte per pixel), never as floating point.

Every problem with a map file raises ``MapError`` whose message is one line saying what is
wrong and how to fix it; a YAML that is not valid map_server YAML is reported as a syntax
error with its line. No zenoh, no printing (progress goes to the ``lasernav.maps`` logger).
"""

from __future__ import annotations

import logging
import math
import os
import struct
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

DEFAULT_RESOLUTION_M = 0.05
DEFAULT_OCCUPIED_THRESH = 0.65
DEFAULT_FREE_THRESH = 0.196
IMAGE_EXTENSIONS = (".png", ".pgm", ".bmp", ".jpg", ".jpeg", ".tif", ".tiff", ".ppm")
YAML_EXTENSIONS = (".yaml", ".yml")

# Pixel values written by save_map (as ROS map_saver): occupied black, free white-ish, unknown grey.
PGM_OCCUPIED = 0
PGM_FREE = 254
PGM_UNKNOWN = 205

BUNDLED_MAPS = ("generic", "maze", "complex")
MAX_MAP_CELLS = 16_000_000       # above: downsampled on load (documented in docs/sim.md)
MAX_IMAGE_PIXELS = 400_000_000   # above: refused before decoding
BIG_IMAGE_PIXELS = 4_000_000     # above: one log line before decoding (it takes a moment)
log = logging.getLogger("lasernav.maps")


def _find_maps_dir() -> str:
    """Where the bundled maps are: $LASERNAV_MAPS_DIR, the source tree's maps/, the installed
    copy (``<prefix>/share/lasernav/maps``, from pyproject data-files), else ./maps."""
    candidates = [
        os.environ.get("LASERNAV_MAPS_DIR", ""),
        os.path.join(os.path.dirname(__file__), "..", "..", "maps"),
        os.path.join(sys.prefix, "share", "lasernav", "maps"),
        os.path.join(os.getcwd(), "maps"),
    ]
    for candidate in candidates:
        if candidate and os.path.isfile(os.path.join(candidate, "generic.yaml")):
            return os.path.normpath(candidate)
    return os.path.normpath(candidates[1])


MAPS_DIR = _find_maps_dir()

# Suggested start pose (x, y, theta) [m, m, rad] and a far-apart reachable goal (x, y) [m]
# per bundled map, map frame. Both lie in free space with >= 0.5 m clearance; the tests check
# that the goal is reachable from the start for a 0.2 m-radius robot.
_BUNDLED_INFO: dict[str, dict[str, tuple[float, ...]]] = {
    "generic": {"start": (2.0, 2.0, 0.0), "goal": (18.0, 13.0)},
    "maze": {"start": (1.5, 1.5, 0.0), "goal": (19.0, 9.0)},
    "complex": {"start": (1.5, 1.5, 0.0), "goal": (20.5, 16.5)},
}


class MapError(Exception):
    """A map file could not be used; the message says what was wrong and what to do."""


@dataclass(frozen=True)
class MapImage:
    """A loaded map. Arrays are ``bool[H, W]`` with row 0 at the LOWEST y (map frame)."""

    occupied: np.ndarray  # bool[H, W], True = obstacle
    unknown: np.ndarray  # bool[H, W], True = unknown (neither free nor occupied)
    resolution: float  # metres per pixel
    origin_x: float = 0.0  # map-frame x of pixel (0, 0)'s outer (lower-left) corner [m]
    origin_y: float = 0.0  # map-frame y of pixel (0, 0)'s outer corner [m]
    origin_yaw: float = 0.0  # [rad], stored only
    name: str = ""
    source_path: str = field(default="", compare=False)

    @property
    def height(self) -> int:
        """Rows (pixels along y)."""
        return int(self.occupied.shape[0])

    @property
    def width(self) -> int:
        """Columns (pixels along x)."""
        return int(self.occupied.shape[1])

    @property
    def width_m(self) -> float:
        """Extent along x [m]."""
        return self.width * self.resolution

    @property
    def height_m(self) -> float:
        """Extent along y [m]."""
        return self.height * self.resolution

    @property
    def free(self) -> np.ndarray:
        """bool[H, W]: neither occupied nor unknown."""
        return ~(self.occupied | self.unknown)

    def world_to_pixel(self, x, y):
        """Map-frame metres -> continuous (row, col); ``floor`` gives the pixel index.

        Works on scalars and numpy arrays alike.
        """
        col = (np.asarray(x, dtype=float) - self.origin_x) / self.resolution
        row = (np.asarray(y, dtype=float) - self.origin_y) / self.resolution
        if np.ndim(col) == 0 and np.ndim(row) == 0:
            return float(row), float(col)
        return row, col

    def pixel_to_world(self, row, col):
        """Pixel (row, col) -> map-frame (x, y) of the pixel centre [m]."""
        x = self.origin_x + (np.asarray(col, dtype=float) + 0.5) * self.resolution
        y = self.origin_y + (np.asarray(row, dtype=float) + 0.5) * self.resolution
        if np.ndim(x) == 0 and np.ndim(y) == 0:
            return float(x), float(y)
        return x, y

    def is_free_at(self, x: float, y: float) -> bool:
        """True when (x, y) [m] is inside the image on a free (not occupied, not unknown) pixel."""
        row, col = self.world_to_pixel(x, y)
        r, c = int(math.floor(row)), int(math.floor(col))
        if not (0 <= r < self.height and 0 <= c < self.width):
            return False
        return bool(not self.occupied[r, c] and not self.unknown[r, c])

    def occupancy_data(self) -> np.ndarray:
        """int8[H, W] ROS occupancy values: 100 occupied, 0 free, -1 unknown (row 0 lowest y)."""
        data = np.zeros(self.occupied.shape, dtype=np.int8)
        data[self.unknown] = -1
        data[self.occupied] = 100
        return data

    def to_occupancy_grid(self, stamp: float = 0.0, seq: int = 0):
        """This map as a ``schemas.OccupancyGrid`` (100 / 0 / -1)."""
        from schemas import OccupancyGrid  # local import: schemas is the lead's package

        return OccupancyGrid(
            stamp=float(stamp),
            seq=int(seq),
            resolution=float(self.resolution),
            width=self.width,
            height=self.height,
            origin_x=float(self.origin_x),
            origin_y=float(self.origin_y),
            data=self.occupancy_data(),
        )


# ---------------------------------------------------------------------------------------------
# YAML (the map_server subset) without PyYAML


def _parse_scalar(text: str) -> Any:
    text = text.strip()
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    if text.startswith("[") and text.endswith("]"):
        inner = text[1:-1].strip()
        return [] if not inner else [_parse_scalar(part) for part in inner.split(",")]
    low = text.lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    if low in ("null", "~", ""):
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _strip_comment(line: str) -> str:
    """Drop a ``# comment`` that is not inside quotes."""
    quote = ""
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            return line[:i]
    return line


def parse_map_yaml(text: str, where: str = "map YAML") -> dict[str, Any]:
    """Parse the flat ``key: value`` YAML that map_server uses.

    Supports scalars, quoted strings, flow lists (``[0.0, 0.0, 0.0]``) and block lists
    (``- 0.0`` lines under a key). Raises ``MapError`` on anything else.
    """
    result: dict[str, Any] = {}
    pending_key: str | None = None
    syntax = f"{where}: YAML syntax error at line"
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = _strip_comment(raw).rstrip()
        if not line.strip() or line.strip() in ("---", "..."):
            continue
        stripped = line.strip()
        _check_yaml_syntax(stripped, line, lineno, syntax, pending_key is not None)
        if stripped.startswith("- ") or stripped == "-":
            if pending_key is None:
                raise MapError(f"{where}: line {lineno}: list item without a key; write 'key: [a, b, c]'")
            if not isinstance(result[pending_key], list):
                result[pending_key] = []
            result[pending_key].append(_parse_scalar(stripped[1:]))
            continue
        if ":" not in stripped:
            raise MapError(f"{where}: line {lineno}: expected 'key: value', got {stripped[:40]!r}")
        key, _, value = stripped.partition(":")
        key = key.strip().strip("'\"")
        if not key:
            raise MapError(f"{where}: line {lineno}: empty key; expected 'key: value'")
        if any(c in key for c in " \t{}[],") :
            raise MapError(f"{syntax} {lineno}: {key!r} is not a key; map_server YAML is one 'key: value' per line")
        if value.strip() and not value.startswith((" ", "\t")):
            raise MapError(f"{syntax} {lineno}: a space must follow ':' in {stripped[:40]!r}")
        if value.strip() == "":
            result[key] = None
            pending_key = key
        else:
            result[key] = _parse_scalar(value)
            pending_key = None
    return result


def _check_yaml_syntax(stripped: str, line: str, lineno: int, syntax: str, in_block_list: bool) -> None:
    """Raise MapError for what YAML itself would reject (or read as something else) on one line."""
    for opener, closer in (("[", "]"), ("{", "}")):
        if stripped.count(opener) != stripped.count(closer):
            raise MapError(f"{syntax} {lineno}: unbalanced '{opener}' '{closer}' in {stripped[:40]!r}")
    for quote in ("'", '"'):
        if stripped.count(quote) % 2:
            raise MapError(f"{syntax} {lineno}: unclosed {quote} in {stripped[:40]!r}")
    if stripped.startswith("{"):
        raise MapError(f"{syntax} {lineno}: a flow mapping ({{...}}) is not map_server YAML; "
                       "write one 'key: value' per line")
    if "\t" in line[: len(line) - len(line.lstrip())]:
        raise MapError(f"{syntax} {lineno}: tab used for indentation (YAML allows spaces only)")
    if line[:1] in (" ", "\t") and not stripped.startswith("-") and not in_block_list:
        raise MapError(f"{syntax} {lineno}: unexpected indentation of {stripped[:40]!r}; "
                       "map_server keys start at column 1")
    key, sep, value = stripped.partition(":")
    if sep and ": " in value and not value.strip().startswith(("'", '"', "[")):
        raise MapError(f"{syntax} {lineno}: two 'key: value' pairs on one line ({stripped[:40]!r})")


# ---------------------------------------------------------------------------------------------
# loading


def _finite_number(value: Any, key: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MapError(f"{where}: key '{key}' must be a finite number, got {value!r}")
    return float(value)


def image_size(raw: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG or binary/ASCII PGM header without decoding, else None."""
    if raw[:8] == b"\x89PNG\r\n\x1a\n" and len(raw) >= 24 and raw[12:16] == b"IHDR":
        width, height = struct.unpack(">II", raw[16:24])
        return int(width), int(height)
    if raw[:2] in (b"P2", b"P5"):
        fields: list[int] = []
        for line in raw[2:512].split(b"\n"):
            for token in line.split(b"#", 1)[0].split():
                if not token.isdigit():
                    return None
                fields.append(int(token))
            if len(fields) >= 2:
                return fields[0], fields[1]
    return None


def _read_image_gray(path: str, where: str, max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """Image file -> uint8[H, W] as stored (row 0 = top)."""
    import cv2  # local import: the Pi build of the driver does not need OpenCV

    try:
        with open(path, "rb") as handle:
            raw = handle.read()
    except OSError as exc:
        raise MapError(f"{where}: cannot read image '{path}': {exc.strerror or exc}") from exc
    if not raw:
        raise MapError(f"{where}: image '{path}' is empty; give a PNG or PGM map image")
    size = image_size(raw)
    if size is not None:
        pixels = size[0] * size[1]
        if pixels > max_pixels:
            raise MapError(f"{where}: image '{os.path.basename(path)}' is {size[0]} x {size[1]} px "
                           f"({pixels / 1e6:.0f} M), above the {max_pixels / 1e6:.0f} M px limit; "
                           "shrink it (e.g. to 0.1 m/px) and scale 'resolution' to match")
        if pixels > BIG_IMAGE_PIXELS:
            log.info("%s: decoding a large image (%d x %d px, %.0f M px)...", where, size[0], size[1], pixels / 1e6)
    try:
        img = cv2.imdecode(np.frombuffer(raw, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # e.g. a header claiming more pixels than OpenCV accepts
        reason = str(exc).strip().splitlines()[-1]
        raise MapError(f"{where}: '{os.path.basename(path)}' is not a readable image ({reason}); "
                       "give a PNG or PGM map image") from exc
    if img is None or img.size == 0:
        raise MapError(f"{where}: '{os.path.basename(path)}' is not a readable image; give a PNG or PGM map image")
    if img.dtype == np.uint16:
        img = (img.astype(np.float64) / 257.0).round().astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(img.astype(np.float64), 0, 255).astype(np.uint8)
    if img.ndim == 3:
        channels = img.shape[2]
        if channels == 4:  # ignore alpha, as map_server trinary mode does
            img = img[:, :, :3]
        img = img.mean(axis=2).round().astype(np.uint8)
    if img.ndim != 2 or img.shape[0] < 2 or img.shape[1] < 2:
        raise MapError(f"{where}: image '{os.path.basename(path)}' is too small ({img.shape}); a map needs at least 2x2 pixels")
    return img


CLASS_FREE, CLASS_UNKNOWN, CLASS_OCCUPIED = 0, 1, 2  # ordered so a block's max is the safe class


def classify_to_classes(gray: np.ndarray, negate: bool, occupied_thresh: float, free_thresh: float,
                        inplace: bool = False) -> np.ndarray:
    """uint8 image -> uint8 classes (CLASS_*) through a 256-entry lookup table (1 byte per pixel;
    ``inplace`` overwrites ``gray``, for big images)."""
    import cv2

    v = np.arange(256, dtype=np.float64)
    p = v / 255.0 if negate else (255.0 - v) / 255.0
    lut = np.full(256, CLASS_UNKNOWN, np.uint8)
    lut[p > occupied_thresh] = CLASS_OCCUPIED
    lut[p < free_thresh] = CLASS_FREE
    gray = np.ascontiguousarray(gray)
    return cv2.LUT(gray, lut, dst=gray) if inplace else cv2.LUT(gray, lut)


def classify_pixels(
    gray: np.ndarray, negate: bool, occupied_thresh: float, free_thresh: float
) -> tuple[np.ndarray, np.ndarray]:
    """uint8 image -> (occupied, unknown) bool arrays, ROS map_server trinary semantics."""
    classes = classify_to_classes(gray, negate, occupied_thresh, free_thresh)
    return classes == CLASS_OCCUPIED, classes == CLASS_UNKNOWN


def downsample_classes(classes: np.ndarray, factor: int) -> np.ndarray:
    """Max over factor x factor blocks (occupied if any pixel is, free only if all are). A partial
    block at the far rows / columns counts its missing pixels as unknown, so cell (0, 0)'s corner
    (the map origin, for a row-0-lowest-y grid) stays where it was. OpenCV dilation, vectorised."""
    if factor <= 1:
        return classes
    import cv2

    h, w = classes.shape
    kernel = np.ones((factor, factor), np.uint8)
    out = cv2.dilate(np.ascontiguousarray(classes), kernel, anchor=(0, 0),
                     borderType=cv2.BORDER_CONSTANT, borderValue=0)[::factor, ::factor].copy()
    if h % factor:
        out[-1, :] = np.maximum(out[-1, :], CLASS_UNKNOWN)
    if w % factor:
        out[:, -1] = np.maximum(out[:, -1], CLASS_UNKNOWN)
    return out


def _fit_classes(classes: np.ndarray, resolution: float, where: str, max_cells: int) -> tuple[np.ndarray, float]:
    """Downsample so the map has at most ``max_cells`` cells; (classes, resolution)."""
    h, w = classes.shape
    if h * w <= max_cells:
        return classes, resolution
    factor = max(2, math.ceil(math.sqrt(h * w / max_cells)))
    while math.ceil(h / factor) * math.ceil(w / factor) > max_cells:
        factor += 1
    out = downsample_classes(classes, factor)
    log.warning("%s: %d x %d px is above the %.0f M cell limit: downsampled by %d to %d x %d at %.3g m/px",
                where, w, h, max_cells / 1e6, factor, out.shape[1], out.shape[0], resolution * factor)
    return out, resolution * factor


def _check_thresholds(occ: float, free: float, where: str) -> None:
    if not (0.0 <= free < occ <= 1.0):
        raise MapError(
            f"{where}: thresholds must satisfy 0 <= free_thresh < occupied_thresh <= 1 "
            f"(got free_thresh={free:g}, occupied_thresh={occ:g}); ROS defaults are 0.196 and 0.65"
        )


def _map_image(gray: np.ndarray, negate: bool, occ: float, free: float, resolution: float, where: str,
               max_cells: int, **kwargs: Any) -> MapImage:
    import cv2

    classes = classify_to_classes(gray, negate, occ, free, inplace=True)  # the image is ours: reuse its memory
    classes = cv2.flip(classes, 0, dst=classes)  # row 0 = lowest y from here on
    del gray
    classes, resolution = _fit_classes(classes, resolution, where, max_cells)  # pads at high y / x: origin kept
    return MapImage(occupied=np.ascontiguousarray(classes == CLASS_OCCUPIED),
                    unknown=np.ascontiguousarray(classes == CLASS_UNKNOWN), resolution=resolution, **kwargs)


def load_map(path: str, max_cells: int = MAX_MAP_CELLS, max_pixels: int = MAX_IMAGE_PIXELS) -> MapImage:
    """Load a ROS map_server YAML (and its image) or a bare PNG/PGM image.

    Above ``max_cells`` the map is downsampled, above ``max_pixels`` refused (module doc).

    Raises ``MapError`` for a missing file, an unreadable or garbage image, a missing image
    next to the YAML, bad or missing keys, bad thresholds or a non-positive resolution.
    """
    path = os.fspath(path)
    base = os.path.basename(path) or path
    where = f"map '{base}'"
    if not os.path.exists(path):
        raise MapError(f"{where}: file not found (looked for {os.path.abspath(path)}); give a map .yaml or .png/.pgm path")
    if os.path.isdir(path):
        raise MapError(f"{where}: is a directory; give a map .yaml or .png/.pgm file")
    name = os.path.splitext(base)[0]
    ext = os.path.splitext(base)[1].lower()
    if ext not in YAML_EXTENSIONS:
        gray = _read_image_gray(path, where, max_pixels)
        return _map_image(gray, False, DEFAULT_OCCUPIED_THRESH, DEFAULT_FREE_THRESH, DEFAULT_RESOLUTION_M, where,
                          max_cells, name=name, source_path=os.path.abspath(path))

    try:
        with open(path, "rb") as handle:
            raw = handle.read()
    except OSError as exc:
        raise MapError(f"{where}: cannot read: {exc.strerror or exc}") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MapError(f"{where}: not a text YAML file (bad UTF-8 at byte {exc.start}); give a map_server YAML") from exc
    if "\x00" in text:
        raise MapError(f"{where}: not a text YAML file (contains NUL bytes); give a map_server YAML")
    meta = parse_map_yaml(text, where)
    missing = [k for k in ("image", "resolution", "origin") if meta.get(k) is None]
    if missing:
        raise MapError(
            f"{where}: missing key(s) {', '.join(missing)}; a map_server YAML needs "
            "image, resolution, origin (and optionally negate, occupied_thresh, free_thresh)"
        )
    image_name = meta["image"]
    if not isinstance(image_name, str) or not image_name.strip():
        raise MapError(f"{where}: key 'image' must be a file name, got {image_name!r}")
    resolution = _finite_number(meta["resolution"], "resolution", where)
    if resolution <= 0.0:
        raise MapError(f"{where}: resolution must be > 0 m/px, got {resolution:g}; the bundled maps use 0.05")
    origin = meta["origin"]
    if not isinstance(origin, list) or len(origin) not in (2, 3):
        raise MapError(f"{where}: key 'origin' must be a list [x, y, yaw], got {origin!r}")
    origin_vals = [_finite_number(v, "origin", where) for v in origin]
    origin_x, origin_y = origin_vals[0], origin_vals[1]
    origin_yaw = origin_vals[2] if len(origin_vals) == 3 else 0.0
    negate_raw = meta.get("negate", 0)
    if negate_raw is None:
        negate_raw = 0
    if isinstance(negate_raw, bool):
        negate = negate_raw
    elif isinstance(negate_raw, int) and negate_raw in (0, 1):
        negate = bool(negate_raw)
    else:
        raise MapError(f"{where}: key 'negate' must be 0 or 1, got {negate_raw!r}")
    occ_raw = meta.get("occupied_thresh", DEFAULT_OCCUPIED_THRESH)
    free_raw = meta.get("free_thresh", DEFAULT_FREE_THRESH)
    occ = _finite_number(DEFAULT_OCCUPIED_THRESH if occ_raw is None else occ_raw, "occupied_thresh", where)
    free = _finite_number(DEFAULT_FREE_THRESH if free_raw is None else free_raw, "free_thresh", where)
    _check_thresholds(occ, free, where)
    mode = meta.get("mode", "trinary")
    if mode not in (None, "trinary", "scale"):
        raise MapError(f"{where}: mode {mode!r} is not supported; use 'trinary' (the default)")

    folder = os.path.dirname(os.path.abspath(path))
    image_path = image_name if os.path.isabs(image_name) else os.path.join(folder, image_name)
    if not os.path.isfile(image_path):
        raise MapError(
            f"{where}: image '{image_name}' not found next to it (looked in {os.path.dirname(os.path.abspath(image_path))}); "
            "fix the 'image' key or put the image there"
        )
    gray = _read_image_gray(image_path, where, max_pixels)
    return _map_image(
        gray, negate, occ, free, resolution, where, max_cells,
        origin_x=origin_x,
        origin_y=origin_y,
        origin_yaw=origin_yaw,
        name=name,
        source_path=os.path.abspath(path),
    )


# ---------------------------------------------------------------------------------------------
# saving


def _grid_fields(grid) -> tuple[np.ndarray, float, float, float]:
    """(int8 data[H, W] row 0 lowest y, resolution, origin_x, origin_y) of an OccupancyGrid or MapImage."""
    if isinstance(grid, MapImage):
        return grid.occupancy_data(), grid.resolution, grid.origin_x, grid.origin_y
    data = np.asarray(grid.data)
    if data.ndim == 1:
        data = data.reshape(int(grid.height), int(grid.width))
    return data, float(grid.resolution), float(grid.origin_x), float(grid.origin_y)


def occupancy_to_pgm_values(data: np.ndarray, occupied_pct: int = 65, free_pct: int = 25) -> np.ndarray:
    """int8 occupancy (-1, 0..100) -> uint8 pixel values as ROS map_saver writes them."""
    data = np.asarray(data).astype(np.int16)
    out = np.full(data.shape, PGM_UNKNOWN, dtype=np.uint8)
    out[(data >= 0) & (data <= free_pct)] = PGM_FREE
    out[data >= occupied_pct] = PGM_OCCUPIED
    return out


def write_map_yaml(yaml_path: str, image_name: str, resolution: float, origin_x: float, origin_y: float) -> None:
    """Write a map_server YAML next to an image."""
    with open(yaml_path, "w", encoding="utf-8") as handle:
        handle.write(
            f"image: {image_name}\n"
            f"resolution: {resolution:.6g}\n"
            f"origin: [{origin_x:.6g}, {origin_y:.6g}, 0.0]\n"
            "negate: 0\n"
            f"occupied_thresh: {DEFAULT_OCCUPIED_THRESH}\n"
            f"free_thresh: {DEFAULT_FREE_THRESH}\n"
        )


def save_map(path_without_ext: str, grid) -> tuple[str, str]:
    """Write ``grid`` (OccupancyGrid or MapImage) as ``PATH.pgm`` + ``PATH.yaml``.

    Occupied (>= 65 %) -> 0, free (<= 25 %) -> 254, unknown/in between -> 205, image flipped
    so its top row is the highest y. ``load_map(yaml_path)`` reads back the same
    occupied / free / unknown cells, resolution and origin. Returns (pgm_path, yaml_path).
    """
    import cv2

    path_without_ext = os.fspath(path_without_ext)
    root, ext = os.path.splitext(path_without_ext)
    if ext.lower() in YAML_EXTENSIONS + (".pgm",):
        path_without_ext = root
    data, resolution, origin_x, origin_y = _grid_fields(grid)
    pixels = np.flipud(occupancy_to_pgm_values(data))
    folder = os.path.dirname(os.path.abspath(path_without_ext))
    os.makedirs(folder, exist_ok=True)
    pgm_path = path_without_ext + ".pgm"
    yaml_path = path_without_ext + ".yaml"
    ok, buf = cv2.imencode(".pgm", np.ascontiguousarray(pixels))
    if not ok:
        raise MapError(f"map '{os.path.basename(pgm_path)}': could not encode the PGM image")
    with open(pgm_path, "wb") as handle:
        handle.write(buf.tobytes())
    write_map_yaml(yaml_path, os.path.basename(pgm_path), resolution, origin_x, origin_y)
    return pgm_path, yaml_path


# ---------------------------------------------------------------------------------------------
# bundled maps


def bundled_map_path(name: str) -> str:
    """Absolute path of ``maps/NAME.yaml`` for a bundled map name."""
    if name not in BUNDLED_MAPS:
        raise MapError(f"map '{name}': not a bundled map; choose one of {', '.join(BUNDLED_MAPS)} or give a file path")
    return os.path.join(MAPS_DIR, f"{name}.yaml")


def bundled_map_info(name: str) -> dict[str, tuple[float, ...]]:
    """``dict(start=(x, y, theta), goal=(x, y))`` for a bundled map (map frame, m / rad)."""
    if name not in _BUNDLED_INFO:
        raise MapError(f"map '{name}': not a bundled map; choose one of {', '.join(BUNDLED_MAPS)}")
    info = _BUNDLED_INFO[name]
    return {"start": tuple(info["start"]), "goal": tuple(info["goal"])}


def resolve_map_argument(value: str) -> str:
    """A ``--map`` value -> file path: a bundled name (``maze``) or any existing path."""
    if value in BUNDLED_MAPS and not os.path.exists(value):
        return bundled_map_path(value)
    return value
