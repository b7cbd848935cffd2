"""How ``lasernav slam`` starts and keeps its state: --load, --localize, autosave (no zenoh).

    lasernav slam --localize maps/mine.yaml   # fixed map, pose tracked, global relocalization
    lasernav slam --load mine                 # continue mapping maps/mine (same frame)
    lasernav slam                             # continues from its last autosave, if any
    lasernav slam --fresh                     # a new map (the autosave becomes the previous generation)

:func:`start` builds the :class:`Slam` and :class:`Localizer` the service runs, from the flags;
:class:`Autosaver` writes an autosave generation every ``--autosave-s`` seconds (from its own
thread; the Slam is only held to copy its state) and once more at a clean shutdown.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import re
import threading
import time
from dataclasses import dataclass

from .localizer import Localizer
from .options import SlamOptions
from .persistence import AutosaveStore, StateError, default_state_dir, load_map_state, merged_options
from .slam import Slam

log = logging.getLogger("lasernav.slam")
DEFAULT_AUTOSAVE_S = 3.0
DEFAULT_MAPS_DIR = "maps"
POSE_PERIOD_S = 0.5      # the small pose file is rewritten this often while tracking [s]


def add_arguments(g: argparse._ArgumentGroup) -> None:
    """The persistence / localization flags of ``lasernav slam``."""
    g.add_argument("--maps-dir", default=DEFAULT_MAPS_DIR,
                   help="where slam/save writes NAME.pgm/.yaml/.slam and --load/--localize look up a NAME "
                        f"(default {DEFAULT_MAPS_DIR})")
    g.add_argument("--load", default=None, metavar="NAME|PATH",
                   help="continue mapping a saved map in its frame (NAME in --maps-dir, or a .slam/.yaml path)")
    g.add_argument("--localize", default=None, metavar="NAME|PATH",
                   help="localization only on a fixed map (.yaml or .slam; no map growth), with global "
                        "relocalization at start and when lost")
    g.add_argument("--state-dir", default=None,
                   help="autosave directory (default $XDG_STATE_HOME/lasernav or ~/.local/state/lasernav; "
                        "one subdirectory per namespace)")
    g.add_argument("--autosave-s", type=float, default=DEFAULT_AUTOSAVE_S,
                   help=f"autosave period while mapping [s] (default {DEFAULT_AUTOSAVE_S:g}; 0 = off); a restarted "
                        "SLAM continues from its last autosave")
    g.add_argument("--fresh", action="store_true",
                   help="start a new map even if an autosave exists (it is kept as the previous generation)")


def autosave_dir(state_dir: str | None, namespace: str) -> str:
    """``STATE_DIR/NAMESPACE`` (namespace made file-name safe)."""
    ns = re.sub(r"[^A-Za-z0-9._-]+", "_", namespace or "robot").strip("._") or "robot"
    return os.path.join(os.path.expanduser(state_dir) if state_dir else default_state_dir(), ns)


@dataclass
class Startup:
    """What the service runs: the Slam, its Localizer, the autosave store (None = off), and a line
    saying where the state came from."""

    slam: Slam
    localizer: Localizer
    store: AutosaveStore | None
    source: str


def _explicit_pose(args: argparse.Namespace) -> tuple[float, float, float] | None:
    text = getattr(args, "initial_pose", None)
    if text is None:
        return None
    from .service import parse_pose  # noqa: PLC0415

    return parse_pose(text)


def start(args: argparse.Namespace, options: SlamOptions) -> Startup:
    """Slam + Localizer from the flags. Raises ValueError (one line) for a bad flag or file."""
    if args.load and args.localize:
        raise ValueError("--load and --localize exclude each other: --load continues mapping, --localize only tracks")
    if not (math.isfinite(args.autosave_s) and args.autosave_s >= 0):
        raise ValueError(f"--autosave-s must be >= 0 (0 = off), got {args.autosave_s}")
    hint = _explicit_pose(args)
    store = None
    if args.autosave_s > 0 and not args.localize:
        store = AutosaveStore(autosave_dir(args.state_dir, getattr(args, "namespace", "robot")))

    if args.localize or args.load:
        value = args.localize or args.load
        try:
            state, what = load_map_state(value, args.maps_dir, options)
        except StateError as exc:
            raise ValueError(f"--{'localize' if args.localize else 'load'}: {exc}") from exc
        if "problem" in state:
            log.error("%s; using the map image %s instead", state["problem"], what)
        if args.localize:
            options = options.with_changes(grow=False)
        slam = Slam(merged_options(options, state.get("options", {})))
        try:
            slam.import_state(state)
        except StateError as exc:
            raise ValueError(f"{what}: {exc}") from exc
        if args.localize:
            slam.grid.grow = False
            loc = Localizer(slam, "localizing", need_fix=True, hint=hint)
            return Startup(slam, loc, None, f"localizing on {what}")
        if hint is None and not state.get("from_image"):
            hint = slam.pose
        loc = Localizer(slam, "mapping", need_fix=True, hint=hint)
        if store is not None and args.fresh:
            store.discard()
        return Startup(slam, loc, store, f"continuing map {what}")

    if store is not None and not args.fresh:
        state, path, problems = store.load()
        for problem in problems:
            log.error("autosave: %s%s", problem, "; using the previous generation" if state is not None else "")
        if state is not None:
            try:
                slam = Slam(merged_options(options, state.get("options", {})))
                slam.import_state(state)
                age = time.time() - float(state.get("saved_at", time.time()))
                # where the robot was last: the pose file (written every 0.5 s) when it is newer than
                # the autosave, else the autosave's pose; it may have moved since (0.5 m/s for the
                # age): search that far around it first, then the whole map
                last = store.load_pose()
                guess, since = slam.pose, age
                if last is not None and last["saved_at"] >= float(state.get("saved_at", 0.0)) - 1.0:
                    guess, since = (last["x"], last["y"], last["theta"]), time.time() - last["saved_at"]
                reach = min(10.0, 1.0 + 0.5 * max(since, 0.0))
                loc = Localizer(slam, "mapping", need_fix=True, hint=hint or guess, hint_scans=5,
                                hint_window_m=reach)
                return Startup(slam, loc, store, f"resuming from autosave {path} (saved {age:.0f} s ago, "
                                                 f"pose {slam.pose[0]:.2f}, {slam.pose[1]:.2f}, {slam.pose[2]:.2f})")
            except StateError as exc:
                log.error("autosave %s: %s; starting a new map", path, exc)
    if store is not None and args.fresh:
        store.discard()
    slam = Slam(options)
    return Startup(slam, Localizer(slam, "mapping"), store, "new map")


class Autosaver:
    """Writes ``store`` every ``period_s`` from its own thread when the map or pose changed."""

    def __init__(self, store: AutosaveStore, slam_lock: threading.Lock, get_slam, period_s: float,
                 warn) -> None:
        self.store = store
        self.lock = slam_lock
        self.get_slam = get_slam        # () -> (Slam, Localizer): the service may swap them
        self.period_s = period_s
        self.warn = warn                # (key, message): the service's rate-limited logger
        self._last = None
        self._last_pose = None
        self._set_aside = False
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def _changed_state(self) -> dict | None:
        with self.lock:
            slam, loc = self.get_slam()
            if loc.gave_up and not self._set_aside:
                self._set_aside = True
                kept = self.store.set_aside()
                if kept:
                    log.warning("the resumed map did not fit the surroundings: kept it as %s", kept)
            if loc.state != "tracking" or slam.scans == 0:
                return None          # nothing new: the map is unchanged until the pose is known again
            mark = (id(slam), slam.seq, slam.grid.updates)
            if mark == self._last:
                return None
            state = slam.export_state()
        self._pending = mark
        return state

    def save_now(self) -> bool:
        """One generation now if anything changed; True when written."""
        state = self._changed_state()
        if state is None:
            return False
        try:
            self.store.save(state)
        except OSError as exc:
            self.warn("autosave:error", f"autosave to {self.store.directory} failed: {exc.strerror or exc}")
            return False
        self._last = self._pending
        return True

    def save_pose_now(self) -> None:
        """The latest tracked pose to the small pose file (when it changed)."""
        with self.lock:
            slam, loc = self.get_slam()
            if loc.state != "tracking" or slam.scans == 0 or slam.seq == self._last_pose:
                return
            pose, seq = slam.pose, slam.seq
            stamp = slam._last_stamp if slam._last_stamp is not None else 0.0
        try:
            self.store.save_pose(pose, stamp)
            self._last_pose = seq
        except OSError as exc:
            self.warn("autosave:error", f"pose file in {self.store.directory} not written: {exc.strerror or exc}")

    def _run(self) -> None:
        next_state = time.monotonic() + self.period_s
        while not self._stop.wait(min(POSE_PERIOD_S, self.period_s)):
            try:
                self.save_pose_now()
                if time.monotonic() >= next_state:
                    next_state = time.monotonic() + self.period_s
                    self.save_now()
            except Exception as exc:  # noqa: BLE001 - one line, keep saving
                self.warn("autosave:error", f"autosave failed: {type(exc).__name__}: {exc}")

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="slam-autosave", daemon=True)
        self._thread.start()

    def stop(self, final: bool = True) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        if final:
            self.save_pose_now()
            self.save_now()
