"""Run-time parameters of a service: typed, validated, readable and settable over the bus.

A service declares its parameters as ``Param`` specs; ``ServiceConfig.apply(patch)``
validates a whole patch first (all or nothing), then stores it and calls ``on_change``.

Ranges and units live in the ``Param`` (in the spirit of ROS 2 parameter descriptors): the
same spec validates a command-line flag, a ``--config`` file entry, a ``LASERNAV_*``
environment variable (:func:`check_options`, called by the CLI for every service module
that declares ``OPTIONS``) and a bus patch (:meth:`ServiceConfig.apply`). A ``read_only``
parameter is a safety limit (speed limits, deadman, robot radius, stop distance): a bus
patch may not change it unless the service was started with ``--allow-limit-changes``.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, field, replace
from typing import Any, Callable


class ConfigError(ValueError):
    """A configuration value or patch is invalid."""


def _num(value: float) -> str:
    return str(value) if isinstance(value, int) else f"{value:g}"


@dataclass(frozen=True)
class Param:
    """One parameter: default value, type, optional choices or numeric bounds (inclusive), unit,
    help text, and whether it is a safety limit (``read_only`` over the bus)."""

    default: Any
    type: type = float
    choices: tuple[Any, ...] | None = None
    min: float | None = None
    max: float | None = None
    help: str = ""
    unit: str = ""
    read_only: bool = False

    def with_default(self, default: Any) -> "Param":
        """The same spec with another default (e.g. the value the service started with)."""
        return replace(self, default=default)

    def bounds_text(self, name: str) -> str:
        """``'0 <= max_vx_mps <= 2 m/s'`` (for error messages)."""
        unit = f" {self.unit}" if self.unit else ""
        if self.min is not None and self.max is not None:
            return f"{_num(self.min)} <= {name} <= {_num(self.max)}{unit}"
        if self.min is not None:
            return f"{name} >= {_num(self.min)}{unit}"
        return f"{name} <= {_num(self.max)}{unit}"

    def range_text(self) -> str:
        """``'0 .. 5 m/s'``, ``'one of omni, diff'`` or ``''`` (for help texts and UIs)."""
        if self.choices is not None:
            return "one of " + ", ".join(map(str, self.choices))
        if self.min is None and self.max is None:
            return self.unit
        lo = "-inf" if self.min is None else _num(self.min)
        hi = "inf" if self.max is None else _num(self.max)
        return f"{lo} .. {hi}" + (f" {self.unit}" if self.unit else "")

    def validate(self, name: str, value: Any) -> Any:
        """Return ``value`` coerced to the parameter type, or raise ConfigError naming ``name``."""
        if self.type is bool:
            if not isinstance(value, bool):
                raise ConfigError(f"config '{name}': must be true or false, got {value!r}")
            return value
        if self.type in (int, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"config '{name}': must be a number, got {value!r}")
            if isinstance(value, float) and not math.isfinite(value):  # before int(): int(inf) overflows
                raise ConfigError(f"config '{name}': must be finite, got {value!r}")
            if self.type is int and float(value) != int(value):
                raise ConfigError(f"config '{name}': must be a whole number, got {value!r}")
            value = self.type(value)
            if (self.min is not None and value < self.min) or (self.max is not None and value > self.max):
                raise ConfigError(f"config '{name}': {_num(value)} is out of range, must be {self.bounds_text(name)}")
        elif self.type is str:
            if not isinstance(value, str):
                raise ConfigError(f"config '{name}': must be a string, got {value!r}")
        if self.choices is not None and value not in self.choices:
            raise ConfigError(f"config '{name}': {value!r} is not one of {', '.join(map(str, self.choices))}")
        return value


@dataclass
class ServiceConfig:
    """Current parameter values of one service, safe to read and patch from any thread."""

    params: dict[str, Param]
    on_change: Callable[[dict[str, Any]], None] | None = None
    values: dict[str, Any] = field(default_factory=dict)
    allow_limit_changes: bool = False  # --allow-limit-changes: read_only params may be patched over the bus
    read_only_hint: str = ""  # how to change read-only parameters, for the error reply

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        merged = {name: p.default for name, p in self.params.items()}
        merged.update(self.values)
        self.values = {name: self.params[name].validate(name, v) for name, v in merged.items() if name in self.params}

    def get(self) -> dict[str, Any]:
        with self._lock:
            return dict(self.values)

    def __getitem__(self, name: str) -> Any:
        with self._lock:
            return self.values[name]

    def describe(self) -> dict[str, Any]:
        """Values plus each parameter's type, bounds, unit, choices, help and read_only (for UIs).

        ``read_only`` is the effective flag: a safety limit of a service started without
        ``--allow-limit-changes``."""
        out = {}
        with self._lock:
            for name, p in self.params.items():
                out[name] = {"value": self.values[name], "type": p.type.__name__, "help": p.help,
                             "min": p.min, "max": p.max, "unit": p.unit,
                             "read_only": p.read_only and not self.allow_limit_changes,
                             "choices": list(p.choices) if p.choices else None}
        return out

    def apply(self, patch: dict[str, Any], *, allow_read_only: bool = False) -> dict[str, Any]:
        """Validate every field of ``patch``, then apply all of them; returns the new values.

        Changing a ``read_only`` parameter (a safety limit) is refused unless
        ``allow_read_only`` (the service's own start-up: flags, --config file) or the service
        runs with ``--allow-limit-changes`` (``allow_limit_changes``). Bus patches use the default."""
        if not isinstance(patch, dict):
            raise ConfigError("config patch must be a map of parameter names to values")
        unknown = sorted(set(map(str, patch)) - set(self.params))
        if unknown:
            raise ConfigError(f"config: unknown parameter(s) {', '.join(unknown)} (known: {', '.join(sorted(self.params))})")
        if not (self.allow_limit_changes or allow_read_only):
            with self._lock:  # an unchanged value may be sent back (a whole form)
                locked = sorted(n for n, v in patch.items() if self.params[n].read_only and v != self.values[n])
            if locked:
                hint = self.read_only_hint or "restart the service with new flags, or with --allow-limit-changes"
                raise ConfigError(f"config: {', '.join(locked)} read-only over the bus "
                                  f"({'a safety limit' if len(locked) == 1 else 'safety limits'}: {hint})")
        checked = {name: self.params[name].validate(name, value) for name, value in patch.items()}
        with self._lock:
            new_values = dict(self.values)
            new_values.update(checked)
            if self.on_change is not None:
                self.on_change(dict(new_values))  # may raise ConfigError to refuse a combination
            self.values = new_values
            return dict(new_values)


def flag_name(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def check_options(options: dict[str, Param] | None, args: Any, command: str = "") -> None:
    """Validate the parsed options ``args`` (flags, config file and environment already merged
    into it by the CLI) against the service's ``OPTIONS`` specs; ConfigError names the flag,
    its environment variable and the allowed range. A None value (optional flag not given) passes."""
    for dest, spec in (options or {}).items():
        if not hasattr(args, dest):
            continue
        value = getattr(args, dest)
        if value is None:
            continue
        try:
            setattr(args, dest, spec.validate(dest, value))
        except ConfigError as exc:
            detail = str(exc).split(": ", 1)[-1]
            raise ConfigError(f"option {flag_name(dest)} (flag, LASERNAV_{dest.upper()} or config file key "
                              f"'{dest}'): {detail}") from None


def load_overrides(path: str | None) -> dict[str, Any]:
    """Read a service ``--config FILE`` (a JSON object of option names to values)."""
    if not path:
        return {}
    try:
        with open(path, encoding="utf-8") as handle:
            body = json.load(handle)
    except FileNotFoundError as exc:
        raise ConfigError(f"config file '{path}' not found") from exc
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file '{path}' is not a JSON object ({exc})") from exc
    if not isinstance(body, dict):
        raise ConfigError(f"config file '{path}' must hold a JSON object of option names to values")
    return body
