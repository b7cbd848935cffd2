"""``lasernav map save|show|info``: map tools (ROS ``map_saver_cli``, a picture for a README or a bug report).

    lasernav map save maps/office                    # the live {ns}/map -> maps/office.pgm + .yaml
    lasernav map show maps/office.yaml -o office.png --trajectory maps/office.trajectory.csv
    lasernav map show run.mcap -o run.png            # a log's last map, its poses, truth and last path
    lasernav map info maps/office.yaml               # size, resolution, origin, known area

FILE is a map (YAML, PGM or PNG, services/maps/map_io.py) or an MCAP log (its last ``map``, else
``sim/map``). Overlays (``--trajectory``, ``--reference``, ``--path``) come from a trajectory CSV
(``stamp,x,y,...`` as ``slam --replay`` writes, or any CSV whose header names x and y) or an
MCAP log (``pose``; ``sim/truth`` / ``reference/pose``; the last ``path``). With an MCAP FILE
and no overlay flags, its own poses, reference and last path are drawn. Colours: trajectory
blue, reference green, path red; a filled dot marks the start, a ring the end.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

EXIT_USAGE = 2


class MapToolError(ValueError):
    """A map tool input cannot be used (one sentence: what and how to fix)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    s = sub.add_parser("save", help="save the live map from the bus as NAME.pgm + NAME.yaml (map_saver_cli)")
    s.add_argument("name", metavar="NAME", help="output path without extension, e.g. maps/office")
    s.add_argument("--key", default="map", help="the latched OccupancyGrid key")
    s.add_argument("--timeout-s", type=float, default=5.0, help="how long to wait for the map [s]")
    from services.bus import add_bus_arguments

    add_bus_arguments(s)                     # only `save` talks to the bus
    sh = sub.add_parser("show", help="render a map (and overlays) to PNG")
    sh.add_argument("file", metavar="FILE", help="map YAML/PGM/PNG or an MCAP log")
    sh.add_argument("-o", "--output", required=True, metavar="MAP.png")
    sh.add_argument("--trajectory", metavar="CSV|MCAP", help="trajectory to draw (blue)")
    sh.add_argument("--reference", metavar="CSV|MCAP", help="reference / truth trajectory to draw (green)")
    sh.add_argument("--path", metavar="CSV|MCAP", help="planned path to draw (red)")
    sh.add_argument("--scale", type=int, default=0, help="integer upscale (0: automatic, ~1000 px)")
    i = sub.add_parser("info", help="size, resolution, origin, known / occupied area of a map")
    i.add_argument("file", metavar="FILE", help="map YAML/PGM/PNG or an MCAP log")
    i.add_argument("--json", action="store_true", help="one JSON object")


def _is_mcap(path: str) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(5) == b"\x89MCAP"
    except OSError:
        return False


def load_grid(path: str) -> tuple[np.ndarray, float, float, float, str]:
    """(int8 occupancy row 0 = lowest y, resolution, origin x, origin y, description) of FILE."""
    if not os.path.exists(path):
        raise MapToolError(f"'{path}': no such file (give a map .yaml/.pgm/.png or an MCAP log)")
    if _is_mcap(path):
        from services.logs.mcap_io import iter_log

        last = {}
        for m in iter_log(path, keys=("map", "sim/map")):
            last[m.key] = m
        m = last.get("map") or last.get("sim/map")
        if m is None:
            raise MapToolError(f"'{path}': the log has no map (key 'map' or 'sim/map')")
        grid = m.decode()
        return grid.data, grid.resolution, grid.origin_x, grid.origin_y, f"{path} (last '{m.key}')"
    from services.maps.map_io import MapError, load_map

    try:
        img = load_map(path)
    except MapError as exc:
        raise MapToolError(str(exc)) from exc
    return img.occupancy_data(), img.resolution, img.origin_x, img.origin_y, path


def load_points(path: str, role: str) -> np.ndarray:
    """(N, 2) map-frame points of an overlay file; role: trajectory | reference | path."""
    if not os.path.exists(path):
        raise MapToolError(f"'{path}': no such file (give a trajectory CSV or an MCAP log)")
    if _is_mcap(path):
        from services.logs.mcap_io import iter_log

        keys = {"trajectory": ("pose",), "reference": ("sim/truth", "reference/pose"), "path": ("path",)}[role]
        pts: dict[str, list] = {k: [] for k in keys}
        last_path = None
        for m in iter_log(path, keys=keys):
            msg = m.decode()
            if role == "path":
                last_path = msg.points
            else:
                pts[m.key].append((msg.x, msg.y))
        if role == "path":
            return np.zeros((0, 2)) if last_path is None else np.asarray(last_path, np.float64)
        for k in keys:
            if pts[k]:
                return np.array(pts[k], np.float64)
        return np.zeros((0, 2))
    try:
        with open(path) as f:
            header = f.readline().strip().lower().split(",")
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        raise MapToolError(f"'{path}': not a CSV of numbers with a header line ({exc})") from exc
    if "x" in header and "y" in header:
        return data[:, [header.index("x"), header.index("y")]]
    if data.shape[1] >= 2:
        return data[:, :2]
    raise MapToolError(f"'{path}': needs x and y columns")


def _save(args: argparse.Namespace) -> int:
    from schemas import OccupancyGrid
    from services.maps.map_io import MapError, save_map
    from services.tools.common import open_tool_bus

    with open_tool_bus(args, "map-save") as bus:
        grid = bus.get_latest(args.key, OccupancyGrid, timeout_s=args.timeout_s)
    if grid is None:
        sys.stderr.write(f"lasernav map save: no map on '{args.namespace}/{args.key}' within {args.timeout_s:g} s "
                         f"(is slam running? see `lasernav status`)\n")
        return 1
    try:
        pgm, yaml_path = save_map(args.name, grid)
    except (MapError, OSError) as exc:
        sys.stderr.write(f"lasernav map save: cannot write '{args.name}': {exc}\n")
        return 1
    print(f"saved {pgm} and {yaml_path}: {grid.width} x {grid.height} cells at {grid.resolution:g} m, "
          f"origin ({grid.origin_x:.3f}, {grid.origin_y:.3f})")
    return 0


def _show(args: argparse.Namespace) -> int:
    import cv2

    from services.maps.render import Overlay, auto_scale, render_map

    data, res, ox, oy, what = load_grid(args.file)
    sources = {"reference": args.reference, "trajectory": args.trajectory, "path": args.path}
    if _is_mcap(args.file) and not any(sources.values()):
        sources = {k: args.file for k in sources}
    colours = {"reference": (60, 170, 40), "trajectory": (200, 90, 20), "path": (40, 40, 220)}
    overlays, notes = [], []
    for role, src in sources.items():
        if src:
            pts = load_points(src, role)
            if len(pts):
                overlays.append(Overlay(pts, colours[role], 4 if role == "reference" else 2, True, role))
                notes.append(f"{role} {len(pts)} points")
    scale = args.scale if args.scale > 0 else auto_scale(data.shape[1], data.shape[0])
    img = render_map(data, res, ox, oy, overlays, scale)
    folder = os.path.dirname(os.path.abspath(args.output))
    if not os.path.isdir(folder):
        raise MapToolError(f"'{args.output}': folder '{folder}' does not exist")
    ext = os.path.splitext(args.output)[1].lower() or ".png"
    ok, buf = cv2.imencode(ext, img)
    if not ok:
        raise MapToolError(f"'{args.output}': cannot encode a '{ext}' image (use .png)")
    with open(args.output, "wb") as f:
        f.write(buf.tobytes())
    print(f"wrote {args.output}: {img.shape[1]} x {img.shape[0]} px from {what}"
          + (f"; {', '.join(notes)}" if notes else ""))
    return 0


def _info(args: argparse.Namespace) -> int:
    from services.maps.render import map_stats

    data, res, ox, oy, what = load_grid(args.file)
    h, w = data.shape
    info = {"file": what, "width_cells": int(w), "height_cells": int(h), "resolution_m": res,
            "width_m": round(w * res, 3), "height_m": round(h * res, 3), "origin_x_m": ox, "origin_y_m": oy,
            **map_stats(data, res)}
    if args.json:
        print(json.dumps(info))
        return 0
    print(f"map:        {what}\nsize:       {w} x {h} cells = {w * res:.2f} x {h * res:.2f} m at {res:g} m/cell\n"
          f"origin:     ({ox:.3f}, {oy:.3f}) m (outer corner of cell (0, 0), map frame)\n"
          f"occupied:   {info['occupied_cells']} cells ({info['occupied_m2']:.2f} m2)\n"
          f"free:       {info['free_cells']} cells ({info['free_m2']:.2f} m2)\n"
          f"unknown:    {info['unknown_cells']} cells\n"
          f"known bbox: {info['known_bbox_cells']} (col0, row0, col1, row1; row 0 = lowest y)")
    return 0


def run(args: argparse.Namespace) -> int:
    from services.logs.mcap_io import LogError

    try:
        return {"save": _save, "show": _show, "info": _info}[args.action](args)
    except (MapToolError, LogError) as exc:
        sys.stderr.write(f"lasernav map {args.action}: {exc}\n")
        return 1
