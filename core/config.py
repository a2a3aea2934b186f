"""Strict configuration loading: defaults in code, TOML profiles as overrides, ``--set`` on top.

Every section is a frozen ``Section`` struct whose defaults are the single home of that default
and whose field types carry the bounds (``Annotated[float, Meta(gt=0)]``), so one rule rejects a
bad value however it arrives: from a profile, from ``--set`` or from code that builds the section.
Every float must also be finite. Rules that tie several fields together go in ``Section.check``.
A profile may only name keys that exist; an unknown or mistyped key, or a value of the wrong type
or out of bounds, raises ``ConfigError`` naming the key and the file (or ``--set``) it came from.

The wording of those errors and the reading of TOML files live here once; other files a user
hands the stack (scenarios, calibrations) go through the same functions.
"""

from __future__ import annotations

import copy
import functools
import math
import re
import tomllib
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import msgspec

from core.errors import UserError

T = TypeVar("T")


class ConfigError(UserError):
    """A configuration problem, with the offending key and its source in the message."""


class KeyedError(ConfigError):
    """A bad value at ``key`` (dotted, relative to the section that raised it)."""

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(f"key '{key}': {reason}")
        self.key = key
        self.reason = reason


class Section(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of every config section: immutable, keyword-only, unknown keys rejected, bounds of
    the field types and finiteness of every float checked on every construction."""

    def __post_init__(self) -> None:
        for name, kind, finite in _checked_fields(type(self)):
            value = getattr(self, name)
            try:
                msgspec.convert(value, kind)
            except msgspec.ValidationError as exc:
                raise KeyedError(name, f"{_reason(exc)}, got {value!r}") from None
            bad = _non_finite(value, name) if finite else None
            if bad is not None:
                raise KeyedError(bad[0], f"must be finite, got {bad[1]!r}")
        self.check()

    def check(self) -> None:
        """Rules across fields; raise ``KeyedError(field, reason)``. Nothing by default."""


#: ``Meta`` of a float field that may be infinite (``Meta(gt=0, extra=ALLOW_INF)``: "none").
ALLOW_INF = {"allow_inf": True}


@functools.cache
def _checked_fields(cls: type) -> tuple[tuple[str, Any, bool], ...]:
    """(name, type, must be finite) of the fields of ``cls`` that are not sections themselves
    (those check their own fields when they are built)."""
    out = []
    for f in msgspec.structs.fields(cls):
        kind = f.type
        if isinstance(kind, type) and issubclass(kind, msgspec.Struct):
            continue
        metas = typing.get_args(kind)[1:] if typing.get_origin(kind) is Annotated else ()
        finite = not any(isinstance(m, msgspec.Meta) and (m.extra or {}).get("allow_inf")
                         for m in metas)
        out.append((f.name, kind, finite))
    return tuple(out)


def _non_finite(value: Any, key: str) -> tuple[str, float] | None:
    """(key, value) of the first NaN or infinity inside ``value`` (floats, arrays, tables)."""
    if isinstance(value, float):
        return None if math.isfinite(value) else (key, value)
    if isinstance(value, tuple | list):
        items: Iterable[tuple[str, Any]] = ((f"{key}[{i}]", v) for i, v in enumerate(value))
    elif isinstance(value, dict):
        items = ((f"{key}.{k}", v) for k, v in value.items())
    else:
        return None
    for sub_key, item in items:
        bad = _non_finite(item, sub_key)
        if bad is not None:
            return bad
    return None


def _reason(exc: msgspec.ValidationError) -> str:
    return str(exc).split(" - at `", 1)[0]


def validation_key(exc: msgspec.ValidationError) -> tuple[str, str]:
    """(dotted key, reason) of a msgspec validation error (``$.sim.dt_s`` -> ``sim.dt_s``,
    ``$.orders[2].x_m`` -> ``orders[2].x_m``).

    An error raised by a section's own checks (``KeyedError``) is reported at the section's
    path plus the key it names.
    """
    msg = str(exc)
    reason, _, where = msg.partition(" - at `")
    path = where.rstrip("`")
    if path.startswith("key` in `"):        # a dict key: the error is about the key itself
        path = path.removeprefix("key` in `")
        reason = f"bad table name: {reason}"
    key = path.removeprefix("$").lstrip(".")
    cause = exc.__cause__
    if isinstance(cause, KeyedError):
        return (f"{key}.{cause.key}" if key else cause.key), cause.reason
    for lead, word in (("Object contains unknown field `", "unknown key"),
                       ("Object missing required field `", "missing required key")):
        if reason.startswith(lead):
            field = reason.split("`", 2)[1]
            return (f"{key}.{field}" if key else field), word
    return key, reason


def read_toml(path: str | Path, error: type[UserError] = ConfigError) -> dict[str, Any]:
    """Parse one TOML file; a missing, unreadable or non-TOML file raises ``error`` naming it."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except IsADirectoryError:
        raise error(f"{path}: is a directory, not a TOML file") from None
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a TOML file (not UTF-8 text)") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: invalid TOML: {exc}") from None


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``a.b.c=value``; the value is read as a TOML value, or else kept as a plain string."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part.strip() for part in key.split(".")):
        raise ConfigError(f"--set {text!r}: expected KEY.PATH=VALUE")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return [part.strip() for part in key.split(".")], value


def merge(base: dict[str, Any], top: Mapping[str, Any], origin: dict[str, str] | None = None,
          source: str = "", prefix: str = "") -> dict[str, Any]:
    """Merge ``top`` into ``base`` in place, tables key by key; ``origin`` records the source of
    every leaf key written. Returns ``base``."""
    for key, value in top.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping):
            if not isinstance(base.get(key), dict):
                base[key] = {}
            merge(base[key], value, origin, source, path + ".")
        else:
            base[key] = copy.deepcopy(value)
            if origin is not None:
                origin[path] = source
    return base


def _nest(parts: list[str], value: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    node = out
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return out


def _source_of(key: str, origin: Mapping[str, str]) -> str:
    """Where the value at ``key`` came from: its own source, else the sources of the keys set
    within it, else (a rule across fields of a section) those set in the same section."""
    parts = re.sub(r"\[\d+\]", "", key).split(".")      # arrays are leaves of the merge
    key = ".".join(parts)
    for n in range(len(parts), 0, -1):
        hit = origin.get(".".join(parts[:n]))
        if hit:
            return hit
    for scope in (key, ".".join(parts[:-1])):
        matches = {src for k, src in origin.items() if not scope or k.startswith(scope + ".")}
        if matches:
            return ", ".join(sorted(matches))
    return "defaults"


def _value_at(data: Any, key: str) -> tuple[bool, Any]:
    """(True, value) at dotted ``key`` of nested tables and arrays, else (False, None)."""
    node = data
    for part in key.replace("[", ".[").split(".") if key else ():
        if isinstance(node, Mapping) and part in node:
            node = node[part]
        elif (isinstance(node, list) and part[:1] == "[" and part[1:-1].isdecimal()
              and int(part[1:-1]) < len(node)):
            node = node[int(part[1:-1])]
        elif part:
            return False, None
    return True, node


def _choices_at(schema: Any, key: str) -> tuple[Any, ...]:
    """The values a ``Literal`` field at dotted ``key`` of ``schema`` allows (empty if unknown)."""
    kind = schema
    for part in key.split("."):
        name = part.split("[", 1)[0]
        if not (isinstance(kind, type) and issubclass(kind, msgspec.Struct)):
            return ()
        hits = [f.type for f in msgspec.structs.fields(kind) if f.encode_name == name]
        if not hits:
            return ()
        kind = hits[0]
        while typing.get_origin(kind) is Annotated:
            kind = typing.get_args(kind)[0]
    return typing.get_args(kind) if typing.get_origin(kind) is Literal else ()


def build(schema: type[T], data: Mapping[str, Any], origin: Mapping[str, str] | None = None,
          where: str = "") -> T:
    """Convert ``data`` into ``schema``; a problem raises ``KeyedError`` naming the key (prefixed
    with ``where``), or with ``origin`` a ConfigError naming also the file or ``--set`` it came
    from."""
    try:
        return msgspec.convert(data, schema, strict=False)
    except msgspec.ValidationError as exc:
        key, reason = validation_key(exc)
        found, value = _value_at(data, key)
        if reason.startswith("Invalid enum value"):
            choices = _choices_at(schema, key)
            if choices:
                reason = f"must be one of {', '.join(map(repr, choices))}"
        if (found and reason.startswith(("Expected", "must be one of"))
                and not isinstance(value, Mapping | list)):
            reason = f"{re.sub(r', got `[^`]*`$', '', reason)}, got {value!r}"
        full = ".".join(p for p in (where, key) if p)
        if origin is None:
            raise KeyedError(full, reason) from None
        raise ConfigError(f"{_source_of(key, origin)}: key '{full}': {reason}") from None


def load(schema: type[T], profiles: Iterable[str | Path] = (), overrides: Iterable[str] = ()) -> T:
    """Build ``schema`` from its defaults, then each TOML profile in order, then ``--set`` items."""
    merged: dict[str, Any] = {}
    origin: dict[str, str] = {}
    for profile in profiles:
        path = Path(profile)
        merge(merged, read_toml(path), origin, str(path))
    for item in overrides:
        parts, value = parse_override(item)
        merge(merged, _nest(parts, value), origin, f"--set {'.'.join(parts)}")
    return build(schema, merged, origin)
