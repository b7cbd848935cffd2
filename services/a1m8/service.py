"""`lasernav a1m8`: the RPLIDAR A1M8 driver on the bus.

Publishes ``{ns}/scan`` (schemas.Scan, one per revolution, ``source="a1m8"``) and
``{ns}/a1m8/status`` (schemas.DeviceStatus, latched, on change and at 1 Hz). Run-time config
(``{ns}/a1m8/config``): ``min_quality``, ``range_min_m``, ``range_max_m``.

Import closure: schemas, services.bus (zenoh, msgpack), numpy, pyserial - no OpenCV, no Textual,
so it runs on a Raspberry Pi with requirements-pi.txt.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
from dataclasses import replace

from schemas import keys

from .driver import BAUDRATE, Driver, DriverOptions, PortError, describe_open_error
from .params import A1M8_RANGE_MAX_M, A1M8_RANGE_MIN_M, LIVE, OPTIONS  # noqa: F401 - OPTIONS: ranges the CLI checks
from .stream import SCAN_MODES

log = logging.getLogger("lasernav.a1m8")
EXIT_USAGE = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", default="/dev/ttyUSB0",
                        help="serial device or pyserial URL: /dev/ttyUSB0, /dev/rplidar (udev rule), "
                             "socket://HOST:PORT (ser2net, the emulator's --tcp), rfc2217://HOST:PORT")
    parser.add_argument("--baudrate", type=int, default=BAUDRATE, help="serial speed [baud] (A1M8: 115200)")
    parser.add_argument("--scan-mode", choices=SCAN_MODES, default="express",
                        help="express (legacy capsules, ~4000 samples/s) or standard (5-byte nodes, ~2000 samples/s)")
    parser.add_argument("--motor-pwm", type=int, default=0, metavar="DUTY",
                        help="also send SET_MOTOR_PWM DUTY (1..1023) for an A2/A3; 0 = not sent (the A1 spins on DTR)")
    parser.add_argument("--min-quality", type=int, default=0,
                        help="samples with a lower quality byte (0..255) are published as no return")
    parser.add_argument("--range-min", type=float, default=A1M8_RANGE_MIN_M, metavar="M",
                        help=f"samples closer than this are published as no return [m] (the A1M8's {A1M8_RANGE_MIN_M})")
    parser.add_argument("--range-max", type=float, default=A1M8_RANGE_MAX_M, metavar="M",
                        help=f"samples farther than this are published as no return [m] (the A1M8's {A1M8_RANGE_MAX_M:g})")
    parser.add_argument("--data-timeout", type=float, default=2.0, metavar="S",
                        help="no valid scan data for S seconds restarts the scan [s]")
    parser.add_argument("--max-speed", type=float, default=1.0, metavar="M/S",
                        help="standard scan: fastest the lidar moves between two revolutions [m/s]; a return that "
                             "neither its neighbours nor the previous revolution (within that motion) vouch for is "
                             "held back")
    parser.add_argument("--max-turn", type=float, default=3.0, metavar="RAD/S",
                        help="standard scan: fastest the lidar turns, for the same check [rad/s]")
    parser.add_argument("--no-scene-check", dest="scene_check", action="store_false",
                        help="standard scan: publish returns that no neighbour or earlier revolution vouches for")
    parser.add_argument("--wait-for-port", action="store_true",
                        help="if the port does not exist (yet) at start, keep retrying instead of exiting with 2")


def options_from_args(args: argparse.Namespace) -> DriverOptions:
    return DriverOptions(port=args.port, baudrate=args.baudrate, scan_mode=args.scan_mode, motor_pwm=args.motor_pwm,
                         min_quality=args.min_quality, range_min_m=args.range_min, range_max_m=args.range_max,
                         data_timeout_s=args.data_timeout, wait_for_port=args.wait_for_port,
                         scene_check=getattr(args, "scene_check", True), max_speed_mps=args.max_speed,
                         max_turn_radps=args.max_turn)


def run(args: argparse.Namespace) -> int:
    from services.bus import Bus
    from services.config import ConfigError, ServiceConfig, check_options
    from services.runtime import stop_event

    overrides = dict(getattr(args, "config_overrides", {}) or {})
    for name in ("min_quality", "range_min_m", "range_max_m"):
        if name in overrides:  # config-file names of the run-time parameters
            setattr(args, {"range_min_m": "range_min", "range_max_m": "range_max"}.get(name, name), overrides.pop(name))
    try:
        check_options(OPTIONS, args)  # again: config-file names of the run-time parameters mapped above
        options = options_from_args(args)
    except ValueError as exc:
        sys.stderr.write(f"lasernav a1m8: {exc}\n")
        return EXIT_USAGE
    port = options.port
    if "://" not in port and not os.path.exists(port) and not options.wait_for_port:
        message, _ = describe_open_error(port, FileNotFoundError(2, "No such file or directory"))
        sys.stderr.write(f"lasernav a1m8: {message}\n")
        return EXIT_USAGE
    stop = stop_event()
    with Bus.open(args, "a1m8", stop, announce=False) as bus:
        status_pub = bus.latched(keys.A1M8_STATUS)
        driver = Driver(options, on_scan=lambda scan: bus.publish(keys.SCAN, scan), on_status=status_pub.put)

        def on_change(values: dict) -> None:
            try:
                driver.options = replace(driver.options, min_quality=int(values["min_quality"]),
                                         range_min_m=float(values["range_min_m"]),
                                         range_max_m=float(values["range_max_m"]))
            except ValueError as exc:
                raise ConfigError(f"config: {exc}") from exc

        max_range = options.range_max_m if math.isfinite(options.range_max_m) else LIVE["range_max_m"].max
        started = {"min_quality": options.min_quality, "range_min_m": options.range_min_m, "range_max_m": max_range}
        config = ServiceConfig({
            name: spec.with_default(started[name]) for name, spec in LIVE.items()
        }, on_change=on_change)
        bus.serve_config(config)
        bus.announce()
        log.info("a1m8 driver on %s (%s scan), publishing %s and %s", port, options.scan_mode,
                 bus.key(keys.SCAN), bus.key(keys.A1M8_STATUS))
        try:
            return driver.run(stop)
        except PortError as exc:
            sys.stderr.write(f"lasernav a1m8: {exc}\n")
            return EXIT_USAGE
