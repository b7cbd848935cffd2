"""Maps that survive: SLAM state files, safe map saves, autosave generations (pure, no zenoh).

Files (all written atomically: a temporary file in the same directory, fsync, ``os.replace``,
fsync of the directory - a reader, or a process killed mid-save, sees the old file or the new
one, never a mix):

- ``NAME.pgm`` + ``NAME.yaml``: the ROS map_server pair (``lasernav sim --map``, ``--localize``);
- ``NAME.slam``: the state needed to continue mapping in the same frame (``Slam.export_state``:
  options, the grid's log-odds / observed mask / sub-cell return offsets cropped to the observed
  cells, pose, motion model, trajectory, and the pose graph when the back end adds it).

State file layout: ``b"LNAVSLAM"``, u32 format version, u32 CRC-32 of the body, u64 body
length (little-endian), then the body: msgpack of the state dict, numpy arrays as
``{"__nd__": dtype, "shape": [...], "z": zlib(bytes)}``. A truncated or corrupted file fails
the length / CRC check and raises :class:`StateError` (one line, naming the file).

A save request names a map, not a path: :func:`map_base_path` accepts ``[A-Za-z0-9][A-Za-z0-9._-]*``
(an extension .yaml/.pgm/.slam is dropped), refuses ``..``, directories, absolute paths and
home paths, and puts it in the service's maps directory; an existing map is replaced only when
asked (:func:`save_map_files` ``overwrite``).

Autosave (:class:`AutosaveStore`): ``DIR/autosave.slam`` plus the previous generation
``DIR/autosave.prev.slam``; loading falls back to the previous generation when the newest is
missing or damaged.
"""

from __future__ import annotations

import math
import os
import re
import struct
import tempfile
import time
import zlib
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

MAGIC = b"LNAVSLAM"
FORMAT_VERSION = 1
STATE_EXT = ".slam"
_HEADER = struct.Struct("<8sIIQ")
MAP_EXTS = (".yaml", ".yml", ".pgm", STATE_EXT)
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")
# options that define the grid's shape and cell semantics: taken from the saved state on resume
GRID_OPTION_FIELDS = ("resolution_m", "grid_update", "w", "hit_prob", "miss_prob", "logodds_clamp")


class StateError(Exception):
    """A state file (or dict) could not be used; the message is one line naming the file."""


class SaveError(ValueError):
    """A save request was refused (unsafe or taken name, unwritable directory); one line."""


# --- atomic files ---------------------------------------------------------------------------
def _fsync_dir(directory: str) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same dir + fsync + os.replace)."""
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=directory, prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_dir(directory)


# --- state encoding --------------------------------------------------------------------------
def _pack_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        return {"__nd__": a.dtype.str, "shape": list(a.shape), "z": zlib.compress(a.tobytes(), 1)}
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"cannot store {type(obj).__name__} in a state file")


def _unpack_hook(obj: dict) -> Any:
    if "__nd__" in obj:
        dtype = np.dtype(obj["__nd__"])
        shape = tuple(int(v) for v in obj["shape"])
        raw = zlib.decompress(obj["z"])
        if len(raw) != dtype.itemsize * int(np.prod(shape, dtype=np.int64)):
            raise ValueError(f"array of shape {shape} has {len(raw)} bytes")
        return np.frombuffer(raw, dtype).reshape(shape).copy()
    return obj


def encode_state(state: dict) -> bytes:
    """State dict -> file bytes (header + msgpack body)."""
    import msgpack  # noqa: PLC0415

    body = msgpack.packb(state, default=_pack_default, use_bin_type=True)
    return _HEADER.pack(MAGIC, FORMAT_VERSION, zlib.crc32(body) & 0xFFFFFFFF, len(body)) + body


def decode_state(data: bytes, where: str = "state file") -> dict:
    """File bytes -> state dict; StateError (one line) when truncated, corrupted or foreign."""
    import msgpack  # noqa: PLC0415

    if len(data) < _HEADER.size:
        raise StateError(f"{where}: truncated ({len(data)} bytes, not even a header); use an older save")
    magic, version, crc, length = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise StateError(f"{where}: not a lasernav SLAM state file (bad magic); give a .slam file from slam/save")
    if version > FORMAT_VERSION:
        raise StateError(f"{where}: format version {version} is newer than this lasernav ({FORMAT_VERSION}); upgrade")
    body = data[_HEADER.size:]
    if len(body) != length:
        raise StateError(f"{where}: truncated ({len(body)} of {length} body bytes); use an older save")
    if zlib.crc32(body) & 0xFFFFFFFF != crc:
        raise StateError(f"{where}: corrupted (checksum mismatch); use an older save")
    try:
        state = msgpack.unpackb(body, object_hook=_unpack_hook, raw=False, strict_map_key=False)
    except Exception as exc:  # noqa: BLE001 - any decoder failure is "corrupted"
        raise StateError(f"{where}: corrupted ({type(exc).__name__}: {exc})") from exc
    if not isinstance(state, dict):
        raise StateError(f"{where}: corrupted (body is not a map)")
    return state


def read_state(path: str) -> dict:
    """Read and decode a state file (StateError on any problem)."""
    where = f"state file '{path}'"
    try:
        with open(path, "rb") as handle:
            data = handle.read()
    except FileNotFoundError as exc:
        raise StateError(f"{where}: not found") from exc
    except OSError as exc:
        raise StateError(f"{where}: cannot read: {exc.strerror or exc}") from exc
    return decode_state(data, where)


# --- Slam <-> dict ---------------------------------------------------------------------------
def export_slam_state(slam) -> dict:
    """``Slam.export_state``: a dict of copies (safe to encode outside the Slam's lock)."""
    g = slam.grid
    bbox = g.known_bbox() or (0, 0, 0, 0)
    r0, r1, c0, c1 = (int(v) for v in bbox)
    crop = (slice(r0, r1), slice(c0, c1))
    traj = np.asarray(slam.trajectory, np.float64).reshape(-1, 4)
    return {
        "format": "lasernav-slam-state", "version": FORMAT_VERSION, "saved_at": time.time(),
        "options": slam.options.to_dict(),
        "grid": {"resolution": g.resolution, "origin_x": g.origin_x, "origin_y": g.origin_y,
                 "height": g.height, "width": g.width, "mode": g.mode, "grow": g.grow, "bbox": [r0, r1, c0, c1],
                 "value": g.value[crop].copy(), "known": g.known[crop].copy(), "hit_x": g.hit_x[crop].copy(),
                 "hit_y": g.hit_y[crop].copy(), "hit_n": g.hit_n[crop].copy(), "updates": int(g.updates)},
        "pose": [float(v) for v in slam.pose], "seq": int(slam.seq), "scans": int(slam.scans),
        "rejected": int(slam.rejected), "last_delta": [float(v) for v in slam._last_delta],
        "last_dt": float(slam._last_dt), "last_stamp": slam._last_stamp, "trajectory": traj,
    }


def _need(state: dict, key: str, kind, where: str):
    v = state.get(key)
    if not isinstance(v, kind) or isinstance(v, bool) and kind is not bool:
        raise StateError(f"{where}: field '{key}' missing or of the wrong type")
    return v


def _finite(values, key: str, where: str) -> list[float]:
    try:
        out = [float(v) for v in values]
    except (TypeError, ValueError) as exc:
        raise StateError(f"{where}: field '{key}' must be numbers") from exc
    if not all(math.isfinite(v) for v in out):
        raise StateError(f"{where}: field '{key}' must be finite")
    return out


def merged_options(current, saved: dict):
    """``current`` SlamOptions with the grid-defining fields taken from the saved options dict."""
    from .options import SlamOptions, SlamOptionsError  # noqa: PLC0415

    names = {f.name for f in fields(SlamOptions)}
    changes = {k: saved[k] for k in GRID_OPTION_FIELDS if k in saved and k in names}
    try:
        return current.with_changes(**changes)
    except (SlamOptionsError, TypeError) as exc:
        raise StateError(f"saved options do not validate: {exc}") from exc


def import_slam_state(slam, state: dict, where: str = "state") -> None:
    """``Slam.import_state``: restore grid, pose and motion model (StateError when it does not fit)."""
    from .occupancy_grid import GridMap  # noqa: PLC0415

    if state.get("format") != "lasernav-slam-state":
        raise StateError(f"{where}: not a SLAM state (format {state.get('format')!r})")
    version = state.get("version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise StateError(f"{where}: state version {version!r} not supported (this lasernav reads <= {FORMAT_VERSION})")
    saved_opts = _need(state, "options", dict, where)
    options = merged_options(slam.options, saved_opts)
    gd = _need(state, "grid", dict, where)
    res, ox, oy = _finite([gd.get("resolution"), gd.get("origin_x"), gd.get("origin_y")], "grid", where)
    h, w = int(_need(gd, "height", int, where)), int(_need(gd, "width", int, where))
    r0, r1, c0, c1 = (int(v) for v in _need(gd, "bbox", list, where))
    if not (0 <= r0 <= r1 <= h and 0 <= c0 <= c1 <= w and h >= 8 and w >= 8):
        raise StateError(f"{where}: grid bbox {[r0, r1, c0, c1]} outside its {h} x {w} allocation")
    if abs(res - options.resolution_m) > 1e-9 or gd.get("mode") != options.grid_update:
        raise StateError(f"{where}: grid resolution/mode disagree with its options")
    shape = (r1 - r0, c1 - c0)
    arrays = {}
    for name, dtype in (("value", np.float32), ("known", np.uint8), ("hit_x", np.float32), ("hit_y", np.float32),
                        ("hit_n", np.uint8)):
        a = gd.get(name)
        if not isinstance(a, np.ndarray) or a.shape != shape or a.dtype != dtype:
            raise StateError(f"{where}: grid array '{name}' missing or not {np.dtype(dtype).name}{list(shape)}")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise StateError(f"{where}: grid array '{name}' holds NaN/inf")
        arrays[name] = a
    pose = _finite(_need(state, "pose", list, where), "pose", where)
    delta = _finite(state.get("last_delta", [0.0, 0.0, 0.0]), "last_delta", where)
    if len(pose) != 3 or len(delta) != 3:
        raise StateError(f"{where}: pose and last_delta must have 3 values")
    traj = state.get("trajectory", np.zeros((0, 4)))
    if not isinstance(traj, np.ndarray) or traj.ndim != 2 or traj.shape[1] != 4:
        raise StateError(f"{where}: trajectory must be an (N, 4) array")

    grid = GridMap(res, 0.0, 0.0, 20 * res, mode=options.grid_update, w=options.w, hit_prob=options.hit_prob,
                   miss_prob=options.miss_prob, clamp=options.logodds_clamp, grow=options.grow,
                   grow_step_m=options.grow_step_m)
    grid.value = np.full((h, w), grid._unknown_value, np.float32)
    grid.known = np.zeros((h, w), np.uint8)
    grid.hit_x = np.full((h, w), 0.5, np.float32)
    grid.hit_y = np.full((h, w), 0.5, np.float32)
    grid.hit_n = np.zeros((h, w), np.uint8)
    crop = (slice(r0, r1), slice(c0, c1))
    for name, a in arrays.items():
        getattr(grid, name)[crop] = a
    grid.origin_x, grid.origin_y = ox, oy
    grid._bbox = [r0, r1, c0, c1] if r1 > r0 and c1 > c0 else None
    grid.updates = int(gd.get("updates", 0) or 0)

    slam.options = options
    slam.reset()
    slam.grid = grid
    slam.pose = (pose[0], pose[1], math.atan2(math.sin(pose[2]), math.cos(pose[2])))
    slam.seq = int(state.get("seq", 0) or 0)
    slam.scans = max(1, int(state.get("scans", 1) or 1))
    slam.rejected = int(state.get("rejected", 0) or 0)
    slam._last_delta = (0.0, 0.0, 0.0)     # the robot may have moved while we were down
    slam._last_dt = 0.0
    slam._last_stamp = None
    slam.trajectory = [tuple(float(v) for v in row) for row in traj]


def grid_state_from_map(image, options) -> dict:
    """A state dict (no pose history) whose grid is a loaded map image (load_map's MapImage):
    obstacle surfaces at the log-odds clamp (1.0 weighted), free at -clamp (0.0), unknown and
    obstacle interiors unknown.
    Used for ``--localize`` / ``--load`` of a map that has no ``.slam`` file next to it."""
    occ = np.asarray(image.occupied, bool)
    unk = np.asarray(image.unknown, bool)
    h, w = occ.shape
    # a lidar only ever sees the surface of an obstacle: occupied cells with a free 4-neighbour
    # stay occupied, the inside of thick walls becomes unknown (else the likelihood field's wall
    # lines, fitted over 5x5 neighbourhoods, are pulled into the wall)
    fr = np.pad(~occ & ~unk, 1)
    surface = occ & (fr[:-2, 1:-1] | fr[2:, 1:-1] | fr[1:-1, :-2] | fr[1:-1, 2:])
    unk = unk | (occ & ~surface)
    occ = surface
    if options.grid_update == "logodds":
        value = np.where(occ, options.logodds_clamp, np.where(unk, 0.0, -options.logodds_clamp))
    else:
        value = np.where(occ, 1.0, np.where(unk, 0.5, 0.0))
    # returns come from an obstacle's surface: place each occupied cell's mean return position on
    # its edge facing free space (0.5 +- 0.49 cells), so the likelihood field's walls sit where
    # the lidar sees them, not half a cell inside the obstacle
    free = np.pad(~occ & ~unk, 1).astype(np.float32)
    face_x = free[1:-1, 2:] - free[1:-1, :-2]
    face_y = free[2:, 1:-1] - free[:-2, 1:-1]
    hit_x = np.where(occ, 0.5 + 0.49 * face_x, 0.5).astype(np.float32)
    hit_y = np.where(occ, 0.5 + 0.49 * face_y, 0.5).astype(np.float32)
    opts = options.with_changes(resolution_m=float(image.resolution)).to_dict()
    pad = 8 if min(h, w) < 8 else 0
    full_h, full_w = h + 2 * pad, w + 2 * pad
    return {
        "format": "lasernav-slam-state", "version": FORMAT_VERSION, "saved_at": time.time(), "options": opts,
        "grid": {"resolution": float(image.resolution), "origin_x": float(image.origin_x) - pad * image.resolution,
                 "origin_y": float(image.origin_y) - pad * image.resolution, "height": full_h, "width": full_w,
                 "mode": options.grid_update, "grow": options.grow, "bbox": [pad, pad + h, pad, pad + w],
                 "value": value.astype(np.float32), "known": (~unk).astype(np.uint8),
                 "hit_x": hit_x, "hit_y": hit_y,
                 "hit_n": np.where(occ, 1, 0).astype(np.uint8), "updates": 0},
        "pose": [0.0, 0.0, 0.0], "seq": 0, "scans": 1, "trajectory": np.zeros((0, 4)),
        "from_image": True,
    }


# --- safe map saves --------------------------------------------------------------------------
def map_base_path(maps_dir: str, name: Any) -> str:
    """``maps_dir/NAME`` for a save request's map name (SaveError, one line, when unsafe)."""
    if not isinstance(name, str) or not name.strip():
        raise SaveError('slam/save: the payload must name a map, e.g. {"name": "mine"}')
    text = name.strip()
    if os.path.isabs(text) or text.startswith("~") or re.match(r"^[A-Za-z]:", text):
        raise SaveError(f"slam/save: '{name}' is an absolute path; give a map name (it is saved in the maps directory)")
    parts = re.split(r"[/\\]", text)
    if ".." in parts:
        raise SaveError(f"slam/save: '{name}' contains '..'; give a plain map name")
    if len(parts) > 1:
        raise SaveError(f"slam/save: '{name}' names a path; give a plain map name (no '/'), it lands in the maps directory")
    stem, ext = os.path.splitext(text)
    if ext.lower() in MAP_EXTS:
        text = stem
    if not NAME_RE.match(text):
        raise SaveError(f"slam/save: map name '{name}' may only use letters, digits, '.', '_' and '-' "
                        "(starting with a letter or digit)")
    return os.path.join(os.path.abspath(maps_dir), text)


@dataclass(frozen=True)
class SavedMap:
    """Paths written by :func:`save_map_files`; state is None when no state was given."""

    pgm: str
    yaml: str
    state: str | None
    width: int
    height: int


def map_yaml_text(image_name: str, resolution: float, origin_x: float, origin_y: float) -> str:
    """A map_server YAML for an image next to it (the same fields as maps.map_io.write_map_yaml)."""
    from services.maps.map_io import DEFAULT_FREE_THRESH, DEFAULT_OCCUPIED_THRESH  # noqa: PLC0415

    return (f"image: {image_name}\nresolution: {resolution:.6g}\norigin: [{origin_x:.6g}, {origin_y:.6g}, 0.0]\n"
            f"negate: 0\noccupied_thresh: {DEFAULT_OCCUPIED_THRESH}\nfree_thresh: {DEFAULT_FREE_THRESH}\n")


def save_map_files(maps_dir: str, name: Any, grid_msg, state: dict | None = None, *,
                   overwrite: bool = False) -> SavedMap:
    """Write NAME.slam (when ``state``), NAME.pgm, NAME.yaml in ``maps_dir``, each atomically.

    ``grid_msg``: schemas.OccupancyGrid. Refuses an unsafe name, and an existing map unless
    ``overwrite``. ``maps_dir`` itself is created if missing (never any other directory).
    """
    import cv2  # noqa: PLC0415

    from services.maps.map_io import occupancy_to_pgm_values  # noqa: PLC0415

    base = map_base_path(maps_dir, name)
    paths = [base + ".pgm", base + ".yaml"] + ([base + STATE_EXT] if state is not None else [])
    stem = os.path.basename(base)
    if not overwrite:
        taken = [p for p in (base + ".pgm", base + ".yaml", base + STATE_EXT) if os.path.lexists(p)]
        if taken:
            raise SaveError(f"slam/save: map '{stem}' already exists in {os.path.dirname(base)}; "
                            'send "overwrite": true to replace it, or choose another name')
    try:
        os.makedirs(os.path.abspath(maps_dir), exist_ok=True)
    except OSError as exc:
        raise SaveError(f"slam/save: cannot create the maps directory {maps_dir}: {exc.strerror or exc}") from exc
    data = np.asarray(grid_msg.data).reshape(int(grid_msg.height), int(grid_msg.width))
    ok, buf = cv2.imencode(".pgm", np.ascontiguousarray(np.flipud(occupancy_to_pgm_values(data))))
    if not ok:
        raise SaveError(f"slam/save: could not encode the PGM image of map '{stem}'")
    try:
        if state is not None:
            atomic_write(base + STATE_EXT, encode_state(state))
        atomic_write(base + ".pgm", buf.tobytes())
        atomic_write(base + ".yaml", map_yaml_text(stem + ".pgm", float(grid_msg.resolution),
                                                   float(grid_msg.origin_x), float(grid_msg.origin_y)).encode())
    except OSError as exc:
        raise SaveError(f"slam/save: could not write map '{stem}' in {os.path.dirname(base)}: "
                        f"{exc.strerror or exc}") from exc
    return SavedMap(paths[0], paths[1], paths[2] if state is not None else None, int(grid_msg.width),
                    int(grid_msg.height))


# --- loading a named map ---------------------------------------------------------------------
def resolve_map_source(value: str, maps_dir: str) -> tuple[str | None, str | None]:
    """``--load`` / ``--localize`` value (a map name in maps_dir, or a path to a .slam, .yaml or
    the common stem) -> (state path or None, map YAML/image path or None); StateError when
    nothing is there."""
    text = os.path.expanduser(str(value).strip())
    if not text:
        raise StateError("map: empty name; give a map name in the maps directory or a .yaml/.slam path")
    candidates = [text] if (os.sep in text or text.startswith(".")) else [os.path.join(maps_dir, text), text]
    for cand in candidates:
        stem, ext = os.path.splitext(cand)
        if ext.lower() not in MAP_EXTS + (".png",):
            stem = cand
        state = stem + STATE_EXT if os.path.isfile(stem + STATE_EXT) else None
        image = None
        if ext.lower() in (".yaml", ".yml", ".pgm", ".png") and os.path.isfile(cand):
            image = cand
        elif os.path.isfile(stem + ".yaml"):
            image = stem + ".yaml"
        if state or image:
            return state, image
    from services.maps.map_io import BUNDLED_MAPS, bundled_map_path  # noqa: PLC0415

    if text in BUNDLED_MAPS:
        return None, bundled_map_path(text)
    raise StateError(f"map '{value}': no {STATE_EXT} or .yaml found (looked for {', '.join(candidates)}); "
                     f"give a map name in {maps_dir} or a path to its .yaml/.slam")


def load_map_state(value: str, maps_dir: str, options) -> tuple[dict, str]:
    """The state to start from for ``--load``/``--localize``: the .slam file if there is one and it
    is intact, else the grid of the map image. Returns (state, what was loaded)."""
    from services.maps.map_io import MapError, load_map  # noqa: PLC0415

    state_path, image_path = resolve_map_source(value, maps_dir)
    problem = None
    if state_path:
        try:
            return read_state(state_path), state_path
        except StateError as exc:
            if image_path is None:
                raise
            problem = exc
    try:
        image = load_map(image_path)
    except MapError as exc:
        raise StateError(str(exc)) from exc
    state = grid_state_from_map(image, options)
    if problem is not None:
        state["problem"] = str(problem)
    return state, image_path


# --- autosave --------------------------------------------------------------------------------
def default_state_dir() -> str:
    """``$XDG_STATE_HOME/lasernav`` (default ``~/.local/state/lasernav``)."""
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return os.path.join(base, "lasernav")


class AutosaveStore:
    """``DIR/autosave.slam`` + the previous generation ``DIR/autosave.prev.slam``."""

    def __init__(self, directory: str) -> None:
        self.directory = os.path.abspath(directory)
        self.path = os.path.join(self.directory, "autosave" + STATE_EXT)
        self.prev_path = os.path.join(self.directory, "autosave.prev" + STATE_EXT)
        self.saves = 0

    def save(self, state: dict) -> int:
        """Encode and write a new generation (the current one becomes the previous); bytes written."""
        data = encode_state(state)
        os.makedirs(self.directory, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.directory, prefix=".autosave.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as handle:
                handle.write(data)
                handle.flush()
                os.fsync(handle.fileno())
            if os.path.exists(self.path):
                os.replace(self.path, self.prev_path)
            os.replace(tmp, self.path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise
        _fsync_dir(self.directory)
        self.saves += 1
        return len(data)

    def load(self) -> tuple[dict | None, str | None, list[str]]:
        """(state, path it came from, one line per damaged generation skipped); (None, None, [...])
        when there is no usable autosave."""
        problems: list[str] = []
        for path in (self.path, self.prev_path):
            if not os.path.exists(path):
                continue
            try:
                return read_state(path), path, problems
            except StateError as exc:
                problems.append(str(exc))
        return None, None, problems

    @property
    def pose_path(self) -> str:
        return os.path.join(self.directory, "pose.json")

    def save_pose(self, pose: tuple[float, float, float], stamp: float) -> None:
        """The latest pose (map frame) and its scan stamp, written atomically (small, frequent: a
        resumed SLAM looks for the robot around it rather than around the older autosave's pose)."""
        import json  # noqa: PLC0415

        os.makedirs(self.directory, exist_ok=True)
        atomic_write(self.pose_path, json.dumps({"x": pose[0], "y": pose[1], "theta": pose[2], "stamp": stamp,
                                                 "saved_at": time.time()}).encode())

    def load_pose(self) -> dict | None:
        """The pose file as a dict (x, y, theta, stamp, saved_at), None when missing or damaged."""
        import json  # noqa: PLC0415

        try:
            with open(self.pose_path, "rb") as handle:
                d = json.loads(handle.read())
            vals = [float(d[k]) for k in ("x", "y", "theta", "stamp", "saved_at")]
        except (OSError, ValueError, KeyError, TypeError):
            return None
        if not all(math.isfinite(v) for v in vals):
            return None
        return dict(zip(("x", "y", "theta", "stamp", "saved_at"), vals))

    def set_aside(self) -> str | None:
        """Keep the current autosave as ``autosave.abandoned.slam`` (a map that did not fit the
        surroundings) before a new map's autosaves replace it; returns its new path."""
        if not os.path.exists(self.path):
            return None
        target = os.path.join(self.directory, "autosave.abandoned" + STATE_EXT)
        os.replace(self.path, target)
        return target

    def discard(self) -> None:
        """Move the autosave aside (``--fresh``): it becomes the previous generation."""
        if os.path.exists(self.path):
            os.replace(self.path, self.prev_path)
