"""Run-time parameters of a service: typed, validated, readable and settable over the bus.

A service declares its parameters as ``Param`` specs; ``ServiceConfig.apply(patch)``
validates a whole patch first (all or nothing), then stores it and calls ``on_change``.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, field
from typing import Any, Callable


class ConfigError(ValueError):
    """A configuration value or patch is invalid."""


@dataclass(frozen=True)
class Param:
    """One parameter: default value, type, optional choices or numeric bounds, help text with units."""

    default: Any
    type: type = float
    choices: tuple[Any, ...] | None = None
    min: float | None = None
    max: float | None = None
    help: str = ""
    read_only: bool = False  # set at start (flag, --config file); refused in patches over the bus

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
            if self.min is not None and value < self.min:
                raise ConfigError(f"config '{name}': must be >= {self.min}, got {value}")
            if self.max is not None and value > self.max:
                raise ConfigError(f"config '{name}': must be <= {self.max}, got {value}")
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
        """Values plus each parameter's type, bounds, choices and help (for UIs)."""
        out = {}
        with self._lock:
            for name, p in self.params.items():
                out[name] = {"value": self.values[name], "type": p.type.__name__, "help": p.help,
                             "min": p.min, "max": p.max, "choices": list(p.choices) if p.choices else None,
                             "read_only": p.read_only}
        return out

    def apply(self, patch: dict[str, Any], *, allow_read_only: bool = False) -> dict[str, Any]:
        """Validate every field of ``patch``, then apply all of them; returns the new values.
        Read-only parameters are refused unless ``allow_read_only`` (the service's own start-up)."""
        if not isinstance(patch, dict):
            raise ConfigError("config patch must be a map of parameter names to values")
        unknown = sorted(set(patch) - set(self.params))
        if unknown:
            raise ConfigError(f"config: unknown parameter(s) {', '.join(unknown)} (known: {', '.join(sorted(self.params))})")
        locked = sorted(name for name in patch if self.params[name].read_only)
        if locked and not allow_read_only:
            raise ConfigError(f"config: {', '.join(locked)} read-only over the bus "
                              f"({self.read_only_hint or 'set at start-up'})")
        checked = {name: self.params[name].validate(name, value) for name, value in patch.items()}
        with self._lock:
            new_values = dict(self.values)
            new_values.update(checked)
            if self.on_change is not None:
                self.on_change(dict(new_values))  # may raise ConfigError to refuse a combination
            self.values = new_values
            return dict(new_values)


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
