"""Configuration as frozen dataclasses: built from dicts, TOML files and ``section.field=value`` overrides.

Every module that has settings owns one frozen dataclass for them (``PlannerConfig``, ``PpoConfig``, ...)
with the design's values as defaults and a docstring line per field. This module only moves such
dataclasses to and from plain data, so a run's whole configuration can be read from one file, overridden
on the command line, checked once at start-up and stored beside every checkpoint.

Two field metadata keys shape a dataclass's plain form: ``key``, the name a field has in files when it is
not the field's own (EnvSpec's ``id`` is ``env_id``), and ``flatten``, a nested dataclass whose keys sit in
its parent's table rather than a table of its own (a config's EnvSpec: ``env_id`` and ``[env]``).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value or key is wrong; the message says which one and what is allowed."""


def to_dict(config: Any) -> dict[str, Any]:
    """Plain nested dict of a config dataclass (tuples become lists), fit for TOML, JSON or msgpack."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            table: dict[str, Any] = {}
            for field in dataclasses.fields(value):
                own = plain(getattr(value, field.name))
                table.update(own if field.metadata.get("flatten") else {_key(field): own})
            return table
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        if isinstance(value, Mapping):
            return {k: plain(v) for k, v in value.items()}
        return value

    return plain(config)


def from_dict(cls: type[T], data: Mapping[str, Any], *, where: str = "") -> T:
    """Build the dataclass ``cls`` from ``data``; missing fields keep their defaults.

    Unknown keys and values of the wrong type raise ConfigError naming the dotted path, so a typo in a
    config file is reported, not silently ignored.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where or cls.__name__}: expected a table of settings, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    owners = _owners(fields.values(), hints)
    unknown = sorted(set(data) - set(owners))
    if unknown:
        raise ConfigError(
            f"{where or cls.__name__}: unknown setting(s) {', '.join(unknown)}; "
            f"known: {', '.join(sorted(owners))}"
        )
    values, flat = {}, {}
    for key, value in data.items():
        name = owners[key]
        if not fields[name].metadata.get("flatten"):
            values[name] = _convert(hints[name], value, f"{where}.{key}" if where else key)
        elif isinstance(value, hints[name]):  # the nested value itself, already typed
            values[name] = value
        else:
            flat.setdefault(name, {})[key] = value
    for name, keys in flat.items():
        given = to_dict(values[name]) if name in values else {}
        values[name] = from_dict(hints[name], {**given, **keys}, where=where)
    try:
        return cls(**values)
    except (TypeError, ValueError) as error:
        if isinstance(error, ConfigError):
            raise
        raise ConfigError(f"{where or cls.__name__}: {error}") from error


def _key(field: dataclasses.Field) -> str:
    return field.metadata.get("key", field.name)


def _owners(fields: Any, hints: dict[str, Any]) -> dict[str, str]:
    """Key in the plain table -> the field it sets: a flattened field owns its dataclass's keys."""
    owners = {}
    for field in fields:
        if field.metadata.get("flatten"):
            owners.update({_key(inner): field.name for inner in dataclasses.fields(hints[field.name]) if inner.init})
        else:
            owners[_key(field)] = field.name
    return owners


def _convert(hint: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        if dataclasses.is_dataclass(value):
            return value
        return from_dict(hint, value, where=where)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, where)
            except ConfigError as error:
                errors.append(str(error))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{where}: {value!r} fits none of {hint}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: {value!r} is not one of {', '.join(map(repr, args))}")
        return value
    if origin in (tuple, list) or hint in (tuple, list):
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            items = [_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value)]
        elif origin is tuple and args:
            if len(args) != len(value):
                raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
            items = [_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value))]
        else:
            item_hint = args[0] if args else Any
            items = [_convert(item_hint, v, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if (origin or hint) is tuple else items
    if origin is dict or hint is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a table of settings, got {value!r}")
        return dict(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def differences(old: Any, new: Any, key: str = "") -> list[tuple[str, tuple[Any, Any]]]:
    """(dotted key, (old, new)) of every leaf in which two plain-data tables differ, in key order; a
    leaf only one of them has is None in the other."""
    if isinstance(old, Mapping) and isinstance(new, Mapping):
        found = []
        for name in sorted(set(old) | set(new)):
            found += differences(old.get(name), new.get(name), f"{key}.{name}" if key else name)
        return found
    return [] if old == new else [(key, (old, new))]


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Return ``data`` with each ``dotted.key=value`` applied; values are TOML literals, else strings."""
    result = _deep_copy(data)
    for override in overrides:
        key, sep, text = override.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {override!r}: expected the form section.field=value")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        node = result
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {override!r}: {part} is a value, not a section")
        node[parts[-1]] = value
    return result


def _deep_copy(data: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, Mapping) else v for k, v in data.items()}


def read_file(path: str | Path) -> dict[str, Any]:
    """The settings in a TOML file; ConfigError when it is missing or not valid TOML."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"config file {path}: {error}") from None


def load(cls: type[T], path: str | Path | None = None, overrides: Sequence[str] = ()) -> T:
    """Build ``cls`` from an optional TOML file and command-line overrides, checked once."""
    data = read_file(path) if path is not None else {}
    return from_dict(cls, apply_overrides(data, overrides))


def to_toml(data: Mapping[str, Any]) -> str:
    """``data`` (plain values, lists and nested tables, as ``to_dict`` gives) as a TOML document that
    ``read_file`` reads back equal. None has no TOML form: such a key is left out, so it reads back as its
    default (every field that may be None defaults to None)."""
    lines: list[str] = []

    def table(node: Mapping[str, Any], name: str) -> None:
        scalars = {k: v for k, v in node.items() if v is not None and not isinstance(v, Mapping)}
        tables = {k: v for k, v in node.items() if isinstance(v, Mapping)}
        if name and (scalars or not tables):
            lines.extend(["", f"[{name}]"])
        lines.extend(f"{_toml_key(k)} = {toml_value(v)}" for k, v in scalars.items())
        for key, value in tables.items():
            table(value, f"{name}.{_toml_key(key)}" if name else _toml_key(key))

    table(data, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def toml_value(value: Any) -> str:
    """One TOML literal: a string, number, boolean, list or inline table."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if value != value:
            return "nan"
        if value in (float("inf"), float("-inf")):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)  # JSON's escapes are TOML's basic-string escapes
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {toml_value(v)}" for k, v in value.items() if v is not None) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise ConfigError(f"{value!r} has no TOML form")


def _toml_key(key: str) -> str:
    return key if key and all(c.isalnum() or c in "_-" for c in key) and key.isascii() else json.dumps(key)
