"""Strict configuration loading: defaults in code, TOML profiles as overrides, ``--set`` on top.

Every section is a frozen ``Section`` struct whose defaults are the single home of that default.
A profile may only name keys that exist; an unknown or mistyped key, or a value of the wrong type,
raises ``ConfigError`` naming the key and the file (or ``--set``) it came from.
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import msgspec

from core.errors import UserError

T = TypeVar("T")


class Section(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of every config section: immutable, keyword-only, unknown keys rejected."""


class ConfigError(UserError):
    """A configuration problem, with the offending key and its source in the message."""


def _deep_merge(base: dict[str, Any], top: Mapping[str, Any], origin: dict[str, str],
                source: str, prefix: str = "") -> None:
    for key, value in top.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            _deep_merge(base[key], value, origin, source, path + ".")
        elif isinstance(value, Mapping):
            base[key] = {}
            _deep_merge(base[key], value, origin, source, path + ".")
        else:
            base[key] = value
            origin[path] = source


def read_toml(path: Path) -> dict[str, Any]:
    """Parse one TOML file; a missing file or a syntax error becomes a ConfigError naming it."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``a.b.c=value``; the value is read as a TOML value, or else kept as a plain string."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {text!r}: expected KEY.PATH=VALUE")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def _nest(parts: list[str], value: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    node = out
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return out


def _error_key(exc: msgspec.ValidationError) -> str:
    """The dotted key a msgspec validation error points at (``$.sim.dt_s`` -> ``sim.dt_s``)."""
    msg = str(exc)
    path = msg.rsplit(" - at `", 1)[1].rstrip("`") if " - at `" in msg else "$"
    key = path.removeprefix("$").lstrip(".").replace("[", ".").replace("]", "")
    for lead in ("Object contains unknown field `", "Object missing required field `"):
        if msg.startswith(lead):
            field = msg.split("`", 2)[1]
            key = f"{key}.{field}" if key else field
    return key


def _source_of(key: str, origin: Mapping[str, str]) -> str:
    parts = key.split(".")
    for n in range(len(parts), 0, -1):
        hit = origin.get(".".join(parts[:n]))
        if hit:
            return hit
    matches = {src for k, src in origin.items() if k.startswith(key + ".") or not key}
    return ", ".join(sorted(matches)) or "defaults"


def load(schema: type[T], profiles: Iterable[str | Path] = (), overrides: Iterable[str] = ()) -> T:
    """Build ``schema`` from its defaults, then each TOML profile in order, then ``--set`` items."""
    merged: dict[str, Any] = {}
    origin: dict[str, str] = {}
    for profile in profiles:
        path = Path(profile)
        _deep_merge(merged, read_toml(path), origin, str(path))
    for item in overrides:
        parts, value = parse_override(item)
        _deep_merge(merged, _nest(parts, value), origin, f"--set {'.'.join(parts)}")
    try:
        return msgspec.convert(merged, schema, strict=False)
    except msgspec.ValidationError as exc:
        key = _error_key(exc)
        reason = str(exc).split(" - at `", 1)[0]
        raise ConfigError(f"{_source_of(key, origin)}: key '{key}': {reason}") from None
