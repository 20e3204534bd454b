"""Strict YAML -> frozen dataclass mapping.

Each configurable component has a frozen dataclass of parameters beside it. ``from_mapping``
builds one from a plain mapping (a parsed YAML section): an unknown key, a wrong type or a
value that the dataclass's own ``__post_init__`` rejects becomes a ``ConfigError`` that names
the source file and the dotted field path. The error also carries that path as ``key_path``
(relative to the mapping given) and the bare ``reason``, for callers that place it themselves
(a deployment file's line, ``services/supervisor/deployment.py``).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from raspectloc_common.errors import ConfigError

T = TypeVar("T")


def load_yaml(path: str | Path) -> Any:
    """Parse a YAML file; a missing file or a syntax error is a ``ConfigError`` naming it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror or err}") from err
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}:{where} invalid YAML: {err}") from err


KeyPath = tuple[str | int, ...]
"""Where a value sits in a parsed file: mapping keys and list indices."""


def dotted(path: KeyPath) -> str:
    """``('services', 'probe', 'after', 0)`` -> ``'services.probe.after[0]'`` (``''`` for ``()``)."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def key_error(path: KeyPath, reason: str) -> ConfigError:
    """A ``ConfigError`` ``path: reason`` about the value at ``path``.

    Raised in a ``__post_init__`` it names one of the dataclass's own fields (or an item of
    one): ``from_mapping`` puts the dataclass's own key path in front.
    """
    text = f"{dotted(path)}: {reason}" if path else reason
    return ConfigError(text, key_path=path, reason=reason)


def from_mapping(cls: type[T], data: Mapping[str, Any] | None, where: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; missing keys keep their defaults.

    ``where`` prefixes error messages (for example ``"preset.yaml: probe"``). The error's
    ``key_path`` and ``reason`` say which key of ``data`` failed and why (``ConfigError``).
    A class may name keys it no longer takes (``REMOVED_KEYS``: key -> what to do instead)
    and older names of its fields (``KEY_ALIASES``: older key -> field; not both at once).
    """
    return _from_mapping(cls, data, where, ())


def _from_mapping(cls: type[T], data: Any, where: str, path: KeyPath) -> T:
    here = where or cls.__name__
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise _error(here, path, f"expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    removed = sorted(set(data) & set(getattr(cls, "REMOVED_KEYS", {})), key=str)
    if removed:
        advice = cls.REMOVED_KEYS[removed[0]]  # type: ignore[attr-defined]
        raise ConfigError(
            f"{here}: key {removed[0]!r} is no longer supported: {advice}",
            key_path=(*path, removed[0]),
            reason=f"no longer supported: {advice}",
        )
    aliases: Mapping[str, str] = getattr(cls, "KEY_ALIASES", {})
    known = sorted({*fields, *aliases})
    unknown = sorted(set(data) - set(known), key=str)
    if unknown:
        reason = f"unknown key (known: {', '.join(known)})"
        raise ConfigError(
            f"{here}: unknown key {unknown[0]!r} (known: {', '.join(known)})",
            key_path=(*path, unknown[0]),
            reason=reason,
        )
    written = {aliases.get(key, key): key for key in data}  # field -> key as written
    for old in sorted(set(data) & set(aliases)):
        if aliases[old] in data:
            reason = f"give {aliases[old]!r} or its older name {old!r}, not both"
            raise _error(f"{where}.{old}" if where else old, (*path, old), reason)
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in data.items():
        name = aliases.get(key, key)
        field_where = f"{where}.{key}" if where else key
        kwargs[name] = _coerce(hints[name], value, field_where, (*path, key))
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as err:
        sub: KeyPath = getattr(err, "key_path", ())
        if sub and sub[0] in written:
            sub = (written[sub[0]], *sub[1:])  # the key as the file wrote it
        reason = getattr(err, "reason", str(err))
        if isinstance(err, ConfigError):
            text = f"{where}: {err}" if where else str(err)
        else:
            text = f"{here}: {err}"
        raise ConfigError(text, key_path=(*path, *sub), reason=reason) from err


def to_mapping(obj: Any) -> Any:
    """Plain-data (JSON/YAML-ready) form of a parameter dataclass, recursively."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_mapping(v) for k, v in obj.items()}
    return obj


def _error(where: str, path: KeyPath, reason: str) -> ConfigError:
    return ConfigError(f"{where}: {reason}", key_path=path, reason=reason)


def _coerce(hint: Any, value: Any, where: str, path: KeyPath) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors: list[ConfigError] = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(arg, value, where, path)
            except ConfigError as err:
                errors.append(err)
        if not errors:
            raise _error(where, path, f"invalid value {value!r}")
        raise max(errors, key=lambda e: len(e.key_path))  # the alternative that got furthest
    if origin is typing.Literal:
        if value not in args:
            raise _error(where, path, f"{value!r} is not one of {', '.join(map(repr, args))}")
        return value
    if dataclasses.is_dataclass(hint):
        return _from_mapping(hint, value, where, path)
    if origin in (dict, Mapping) and args and args != (str, Any):
        # Mapping[str, Any] is left to the dataclass (as before); typed entries are coerced.
        if not isinstance(value, Mapping):
            raise _error(where, path, f"expected a mapping, got {type(value).__name__}")
        return {
            _coerce(args[0], k, f"{where}.{k}", (*path, k)): _coerce(
                args[1], v, f"{where}.{k}", (*path, k)
            )
            for k, v in value.items()
        }
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise _error(where, path, f"expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(
                _coerce(args[0], v, f"{where}[{i}]", (*path, i)) for i, v in enumerate(value)
            )
        if len(value) != len(args):
            raise _error(where, path, f"expected {len(args)} values, got {len(value)}")
        return tuple(
            _coerce(a, v, f"{where}[{i}]", (*path, i))
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _error(where, path, f"expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _error(where, path, f"expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise _error(where, path, f"expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise _error(where, path, f"expected a string, got {value!r}")
        return value
    return value
