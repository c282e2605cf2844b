"""Typed configs: frozen dataclasses loaded from TOML, unknown keys rejected.

Configs never execute code. A config is built from defaults, then a preset file, then a user
file, then command-line overrides, each a plain mapping merged by :func:`merge`. Field types are
checked and coerced (``int`` to ``float``, lists to tuples, tables to dicts; a ``float`` must be
finite: TOML's ``nan`` and ``inf`` are refused, naming the key); a dataclass may
validate its values in ``__post_init__`` by raising ``ValueError``, which becomes a
:class:`ConfigError` naming the source.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from store.errors import ConfigError

__all__ = ["config_diff", "deep_update", "from_mapping", "load_toml", "merge", "to_dict"]

T = TypeVar("T")


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file into a mapping; a missing, unreadable or malformed file is a
    :class:`ConfigError`."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except OSError as exc:  # a folder, no permission, an I/O error
        raise ConfigError(f"{path}: cannot read the config file ({exc.strerror or exc})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


def from_mapping(cls: type[T], data: Mapping[str, Any], source: str = "config") -> T:
    """Build the dataclass ``cls`` from ``data``; missing keys keep their defaults."""
    return _build(cls, data, source, prefix="")


def merge(cfg: T, overrides: Mapping[str, Any], source: str = "config") -> T:
    """Return ``cfg`` with the (possibly nested) ``overrides`` applied and re-validated."""
    return from_mapping(type(cfg), deep_update(to_dict(cfg), overrides), source)


def to_dict(cfg: Any) -> dict[str, Any]:
    """A plain, TOML/JSON-ready mapping of a config dataclass (tuples become lists, nested
    dataclasses and tables mappings)."""
    return {f.name: _plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return to_dict(value)
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def config_diff(expected: Mapping[str, Any], found: Mapping[str, Any],
                prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two nested config mappings."""
    keys = sorted(set(expected) | set(found))
    out: list[str] = []
    for key in keys:
        a, b = expected.get(key), found.get(key)
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += config_diff(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}")
    return out


def deep_update(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with the (possibly nested) ``overrides`` applied: tables merge key by key."""
    merged = dict(base)
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), dict):
            merged[key] = deep_update(merged[key], value)
        else:
            merged[key] = value
    return merged


def _build(cls: type[T], data: Mapping[str, Any], source: str, prefix: str) -> T:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: '{prefix.rstrip('.') or 'config'}' must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{source}: unknown key '{prefix}{unknown[0]}' (expected one of: {', '.join(fields)})"
        )
    kwargs = {
        name: _coerce(hints[name], value, source, f"{prefix}{name}")
        for name, value in data.items()
    }
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise ConfigError(f"{source}: {prefix.rstrip('.') or 'config'}: {exc}") from None


def _coerce(tp: Any, value: Any, source: str, key: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, source, prefix=f"{key}.")
    if origin is typing.Literal:
        if value not in typing.get_args(tp):
            allowed = ", ".join(repr(a) for a in typing.get_args(tp))
            raise ConfigError(f"{source}: '{key}' is {value!r}, expected one of {allowed}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return None if value is None else _coerce(args[0], value, source, key)
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{source}: '{key}' must be a table, got {value!r}")
        k_type, v_type = typing.get_args(tp)
        return {_coerce(k_type, k, source, key): _coerce(v_type, v, source, f"{key}.{k}")
                for k, v in value.items()}
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{source}: '{key}' must be a list, got {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, source, key) for v in value)
        if len(args) != len(value):
            raise ConfigError(f"{source}: '{key}' needs {len(args)} values, got {len(value)}")
        return tuple(_coerce(a, v, source, key) for a, v in zip(args, value, strict=True))
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp in (int, float, str, bool) and not (isinstance(value, tp) and (
        tp is bool or not isinstance(value, bool)
    )):
        raise ConfigError(f"{source}: '{key}' must be {tp.__name__}, got {value!r}")
    if tp is float and not math.isfinite(value):  # TOML's nan and inf pass every "x <= 0"
        raise ConfigError(f"{source}: '{key}' must be a finite number, got {value!r}")
    return value
