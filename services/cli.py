"""The ``lasernav`` command: one subcommand per service, plus ``up``, ``bench`` and bus tools.

Only the module of the command asked for is imported, so ``lasernav a1m8`` on a Raspberry
Pi never loads OpenCV or Textual. Each command module defines ``add_arguments(parser)``
and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import logging
import os
import re
import sys
from typing import Any

# command -> (module, one-line help, takes the shared bus flags)
COMMANDS: dict[str, tuple[str, str, bool]] = {
    "up": ("services.launch.up", "start router + sim + safety + slam + planner on loopback, TUI in front", False),
    "router": ("services.router.service", "run a Zenoh router", True),
    "sim": ("services.sim.service", "simulate an omnidirectional/differential robot with an A1M8 on a map", True),
    "slam": ("services.slam.service", "lidar-only SLAM: scans in, pose and occupancy map out", True),
    "planner": ("services.planner.service", "cell decomposition + A* + path following to a goal", True),
    "safety": ("services.safety.service", "twist mux + velocity smoother + collision monitor: the only cmd_vel", True),
    "explore": ("services.explore.service", "autonomous mapping: frontier exploration (verbs: start, stop, status)",
                True),
    "tui": ("tui.app", "terminal UI: map, teleop with the arrow keys, goals", True),
    "a1m8": ("services.a1m8.service", "driver for a real Slamtec RPLIDAR A1M8 on a serial port", True),
    "a1m8-emulator": ("services.a1m8.emulator", "emulate an A1M8 on a pseudo-terminal or TCP port", True),
    "status": ("services.tools.status", "alive services, and each key's rate and last-message age", True),
    "echo": ("services.tools.echo", "print messages on a key as JSON lines", True),
    "hz": ("services.tools.hz", "measure the publishing rate of a key", True),
    "pub": ("services.tools.pub", "publish a message on any key: pub KEY JSON (like ros2 topic pub)", True),
    "teleop": ("services.tools.teleop", "drive from the keyboard (teleop_twist_keyboard's keys) in any terminal",
               True),
    "goal": ("services.tools.goal", "send a navigation goal (x y in the map frame, metres)", True),
    "cancel": ("services.tools.cancel", "cancel the current navigation goal", True),
    "record": ("services.logs.record", "record bus keys into an MCAP log (ros2 bag record)", True),
    "play": ("services.logs.play", "republish an MCAP log on the bus (ros2 bag play)", True),
    "info": ("services.logs.info", "duration, keys, counts and rates of an MCAP log (ros2 bag info)", False),
    "import": ("services.logs.importer", "convert a CARMEN log or a ROS 1/2 bag into an MCAP log", False),
    "export": ("services.logs.export", "convert an MCAP log for other tools: export foxglove", False),
    "foxglove": ("services.logs.foxglove_live", "serve the live bus to Foxglove over its WebSocket protocol", True),
    "map": ("services.maps.tools", "map tools: map save NAME (live), map show FILE -o map.png, map info FILE", False),
    "secure": ("services.secure.service", "secure init DIR: credentials per role and an access-controlled router", False),
}

BENCHES: dict[str, str] = {
    "sim": "services.sim.bench",
    "slam": "services.slam.bench",
    "localize": "services.slam.bench_localize",
    "planner": "services.planner.bench",
    "safety": "services.safety.bench",
    "a1m8": "services.a1m8.bench",
    "explore": "services.explore.bench",
    "tui": "tui.bench",
    "bus": "services.tools.bus_bench",
    "logs": "services.logs.bench",
    "flood": "services.secure.flood_bench",
}

EXIT_USAGE = 2


def version() -> str:
    """The installed distribution's version, else pyproject.toml's (a source checkout)."""
    try:
        from importlib.metadata import version as dist_version

        return dist_version("lasernav")
    except Exception:  # not installed: read it from the checkout
        path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "pyproject.toml")
        try:
            with open(path) as handle:
                found = re.search(r'^version\s*=\s*"([^"]+)"', handle.read(), re.M)
            return found.group(1) if found else "unknown"
        except OSError:
            return "unknown"


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults appended once (not when the help already names its default) and floats shown
    short (``15``, not ``14.999999999999998``)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
            return text  # an on/off flag: "(default: False)" says nothing
        if re.search(r"\bdefault\b", text.replace("%(default)s", "")) and "%(default)" not in text:
            return text
        return super()._get_help_string(action)

    def _expand_help(self, action: argparse.Action) -> str:
        if isinstance(action.default, float):
            action = copy.copy(action)
            action.default = f"{action.default:.12g}"
        return super()._expand_help(action)


BENCH_HELP: dict[str, str] = {
    "sim": "A1M8 scan model and physics sub-step speed",
    "slam": "SLAM update time, trajectory error and map quality on the bundled maps",
    "planner": "closed-loop navigation (thesis table 4.2), raw A* against peers, random goals",
    "a1m8": "protocol decoding speed (clean and faulty streams) and driver memory",
    "tui": "grid rendering time and key press -> Twist latency",
}


def _bench_help() -> str:
    lines = [f"usage: lasernav bench {{{','.join(BENCHES)}}} [options]", "",
             "Benchmarks print a table, then one JSON line of figures as the last line.", "", "benchmarks:"]
    lines += [f"  {name:<10} {BENCH_HELP.get(name, '')}" for name in BENCHES]
    lines += ["", "Run `lasernav bench NAME --help` for a benchmark's options."]
    return "\n".join(lines) + "\n"


def _root_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lasernav", description="lasernav: a low-cost autonomous indoor lidar robot stack over Zenoh.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="commands:\n" + "\n".join(f"  {name:<14} {help_}" for name, (_m, help_, _b) in COMMANDS.items())
        + f"\n  {'bench':<14} benchmarks: bench {{{','.join(BENCHES)}}}\n\n"
          "Run `lasernav COMMAND --help` for a command's options.")
    parser.add_argument("command", nargs="?", help="one of the commands below")
    parser.add_argument("-V", "--version", action="version", version=f"lasernav {version()}")
    return parser


def _env_name(dest: str) -> str:
    return "LASERNAV_" + dest.upper()


def _coerce(action: argparse.Action, raw: Any) -> Any:
    """A value from the environment or a config file, converted like the flag would be."""
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        if isinstance(raw, bool):
            return raw
        return str(raw).strip().lower() in ("1", "true", "yes", "on")
    if isinstance(action, argparse._AppendAction):
        items = raw if isinstance(raw, list) else [x.strip() for x in str(raw).split(",") if x.strip()]
        return [action.type(x) if action.type and isinstance(x, str) else x for x in items]
    if isinstance(raw, str) and action.type is not None:
        return action.type(raw)
    return raw


def _explicit_dests(parser: argparse.ArgumentParser, argv: list[str]) -> set[str]:
    """Destinations given on the command line itself (not defaults)."""
    saved = {a.dest: a.default for a in parser._actions}
    for action in parser._actions:
        action.default = argparse.SUPPRESS
    try:
        given, _ = parser.parse_known_args(argv)
    finally:
        for action in parser._actions:
            action.default = saved[action.dest]
    return set(vars(given))


def _apply_env_and_config(parser: argparse.ArgumentParser, args: argparse.Namespace, argv: list[str],
                          command: str) -> None:
    """Precedence: defaults < config file (--config) < LASERNAV_* environment < command-line flags."""
    from services.config import ConfigError, load_overrides

    explicit = _explicit_dests(parser, argv)
    actions = {a.dest: a for a in parser._actions if a.option_strings and a.dest != "help"}
    try:
        overrides = load_overrides(getattr(args, "config", None))
    except ConfigError as exc:
        parser.exit(EXIT_USAGE, f"lasernav {command}: {exc}\n")
    args.config_overrides = {}
    for name, value in overrides.items():
        dest = name.replace("-", "_")
        if dest in actions and dest not in explicit:
            try:
                setattr(args, dest, _coerce(actions[dest], value))
            except (TypeError, ValueError, argparse.ArgumentTypeError) as exc:
                parser.exit(EXIT_USAGE, f"lasernav {command}: config file option '{name}': {exc}\n")
        elif dest not in actions:
            args.config_overrides[name] = value
    bus_dests = {"mode", "connect", "listen", "namespace", "config", "zenoh_config", "no_multicast_scouting",
                 "connect_wait_s", "log_level"}
    for dest, action in actions.items():
        env = os.environ.get(_env_name(dest))
        if env is None or dest in explicit or dest in bus_dests:
            continue
        try:
            setattr(args, dest, _coerce(action, env))
        except (TypeError, ValueError, argparse.ArgumentTypeError) as exc:
            parser.exit(EXIT_USAGE, f"lasernav {command}: environment {_env_name(dest)}={env!r}: {exc}\n")
    if hasattr(args, "connect") and args.connect is None:
        args.connect = [x.strip() for x in os.environ.get("LASERNAV_CONNECT", "").split(",") if x.strip()] or None
    if hasattr(args, "listen") and args.listen is None:
        args.listen = [x.strip() for x in os.environ.get("LASERNAV_LISTEN", "").split(",") if x.strip()] or None


# import name -> PyPI distribution, for the one-line "what to install" message
DISTRIBUTIONS = {"cv2": "opencv-python-headless", "textual": "textual", "numba": "numba", "yaml": "pyyaml",
                 "zenoh": "eclipse-zenoh", "serial": "pyserial", "msgpack": "msgpack", "numpy": "numpy"}


def missing_dependency_message(command: str, module: str) -> str:
    """One line: which package ``command`` needs, pinned as in requirements.txt when it is there."""
    top = (module or "?").split(".")[0]
    dist = DISTRIBUTIONS.get(top, top)
    pin = dist
    for folder in (os.path.dirname(os.path.dirname(os.path.abspath(__file__))), os.getcwd()):  # checkout, clone dir
        try:
            with open(os.path.join(folder, "requirements.txt")) as handle:
                for line in handle:
                    name = re.split(r"[=<>!~ ]", line.strip(), maxsplit=1)[0]
                    if name.lower() == dist.lower():
                        pin = line.split("#", 1)[0].strip()
            break
        except OSError:
            continue
    pi = (" (the Raspberry Pi install, requirements-pi.txt, leaves it out: it runs only the a1m8 driver)"
          if top in ("cv2", "textual", "numba") else "")
    return (f"lasernav {command}: needs the Python package '{top}'{pi}; install it with `pip install {pin}` "
            f"or everything with `pip install -r requirements.txt`")


def _load(module_name: str, command: str) -> Any:
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and (module_name == exc.name or module_name.startswith(exc.name + ".")):
            sys.stderr.write(f"lasernav: '{command}' is not available in this installation ({module_name} missing)\n")
            raise SystemExit(EXIT_USAGE) from exc
        sys.stderr.write(missing_dependency_message(command, exc.name or "?") + "\n")
        raise SystemExit(EXIT_USAGE) from exc


def build_parser(command: str) -> tuple[argparse.ArgumentParser, Any]:
    """The parser of one command and its module (used by main and by tests)."""
    if command == "bench":
        raise ValueError("use build_bench_parser")
    module_name, help_, bus_flags = COMMANDS[command]
    module = _load(module_name, command)
    parser = argparse.ArgumentParser(prog=f"lasernav {command}", description=help_,
                                     formatter_class=HelpFormatter)
    module.add_arguments(parser)
    if bus_flags:
        from services.bus import add_bus_arguments

        add_bus_arguments(parser)
    _annotate_ranges(parser, getattr(module, "OPTIONS", None))
    return parser, module


def _annotate_ranges(parser: argparse.ArgumentParser, options: Any) -> None:
    """Append each declared option's range and unit (services/config.py Param) to its --help line."""
    for action in parser._actions:
        spec = (options or {}).get(action.dest)
        if spec is not None and action.help and spec.choices is None and (spec.min is not None or spec.max is not None):
            action.help += f" {{range {spec.range_text().replace('%', '%%')}{', read-only over the bus' if spec.read_only else ''}}}"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    root = _root_parser()
    if not argv or argv[0] in ("-h", "--help"):
        root.print_help()
        return 0 if argv else EXIT_USAGE
    if argv[0] in ("-V", "--version"):
        print(f"lasernav {version()}")
        return 0
    command, rest = argv[0], argv[1:]
    if command == "bench":
        if not rest or rest[0] in ("-h", "--help") or rest[0] not in BENCHES:
            out = sys.stdout if rest and rest[0] in ("-h", "--help") else sys.stderr
            out.write(_bench_help())
            if rest and rest[0] not in ("-h", "--help"):
                sys.stderr.write(f"lasernav bench: unknown benchmark '{rest[0]}'\n")
            return 0 if out is sys.stdout else EXIT_USAGE
        module = _load(BENCHES[rest[0]], f"bench {rest[0]}")
        parser = argparse.ArgumentParser(prog=f"lasernav bench {rest[0]}", description=BENCH_HELP.get(rest[0]),
                                         formatter_class=HelpFormatter)
        module.add_arguments(parser)
        args = parser.parse_args(rest[1:])
        from services import jit
        from services.runtime import setup_logging

        jit.warm_inline = True      # results independent of when a background compile finished
        setup_logging(getattr(args, "log_level", "WARNING"))
        return int(module.run(args) or 0)
    if command not in COMMANDS:
        root.print_usage(sys.stderr)
        sys.stderr.write(f"lasernav: unknown command '{command}' (see `lasernav --help`)\n")
        return EXIT_USAGE
    parser, module = build_parser(command)
    args = parser.parse_args(rest)
    _apply_env_and_config(parser, args, rest, command)
    from services.config import ConfigError, check_options
    from services.runtime import setup_logging

    setup_logging(getattr(args, "log_level", "INFO"))
    try:  # the declared ranges (services/<name>/params.py), for flags, config file and environment alike
        check_options(getattr(module, "OPTIONS", None), args)
    except ConfigError as exc:
        logging.getLogger(f"lasernav.{command}").error("%s", exc)
        return EXIT_USAGE
    args.command = command
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except ModuleNotFoundError as exc:  # a lazily imported dependency (cv2 in sim / a1m8-emulator on a Pi)
        if exc.name and exc.name.split(".")[0] in DISTRIBUTIONS:
            sys.stderr.write(missing_dependency_message(command, exc.name) + "\n")
            return EXIT_USAGE
        raise
    except Exception as exc:
        # Known user-facing errors carry a one-line message; anything else is a bug worth a traceback.
        from services.bus import BusError

        if isinstance(exc, BusError):
            logging.getLogger(f"lasernav.{command}").error("%s", exc)
            return EXIT_USAGE
        raise


if __name__ == "__main__":
    sys.exit(main())
