"""TOML configuration loaded into frozen dataclasses, validated at start.

Every schema is a frozen dataclass whose fields are declared with :func:`param`
(units, bounds, description). :func:`load_config` reads one TOML file into one
schema and raises :class:`ConfigError` naming the file, the dotted field and
what is wrong for: a missing file, TOML syntax errors, unknown keys, missing
keys, wrong types, out-of-range values and unknown presets.

A TOML file may carry ``[presets.<name>]`` tables with the same layout as the
file itself; ``load_config(path, Schema, preset="name")`` applies that table on
top of the base values before validation.

The default config directory is ``$TANDEM_CONFIG_DIR`` if set, else the
``config/`` folder of the source tree this package lives in.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

T = TypeVar("T")

CONFIG_DIR_ENV = "TANDEM_CONFIG_DIR"


class ConfigError(ValueError):
    """A configuration file is missing or invalid; the message names file and field."""


def default_config_dir() -> Path:
    """The directory holding vehicle.toml, controller.toml, sim.toml, bus.toml."""
    env = os.environ.get(CONFIG_DIR_ENV)
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent / "config"


def resolve_config_dir(config_dir: str | os.PathLike | None) -> Path:
    """``config_dir`` as a Path; None or "" (no ``--config``): :func:`default_config_dir`."""
    if config_dir is None or config_dir == "":
        return default_config_dir()
    return Path(config_dir)


def config_path(config_dir: str | os.PathLike | None, file_name: str) -> Path:
    """The path of ``file_name`` in ``config_dir`` (see :func:`resolve_config_dir`)."""
    return resolve_config_dir(config_dir) / file_name


def load_file(
    config_dir: str | os.PathLike | None, file_name: str, schema: type[T], preset: str | None = None
) -> T:
    """``file_name`` of ``config_dir`` read into ``schema``: the one way a process loads a
    config file (errors as :func:`load_config`'s)."""
    return load_config(config_path(config_dir, file_name), schema, preset=preset)


def param(
    default: Any = dataclasses.MISSING,
    *,
    units: str = "",
    doc: str = "",
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
) -> Any:
    """A schema field with units, a description and optional numeric bounds.

    Bounds apply to a number, or to every element of a tuple of numbers.
    """
    meta = {"units": units, "doc": doc, "ge": ge, "gt": gt, "le": le, "lt": lt}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, list | dict):
        raise TypeError("use a tuple for sequence defaults")
    return dataclasses.field(default=default, metadata=meta)


def load_config(path: str | os.PathLike, schema: type[T], preset: str | None = None) -> T:
    """Read the TOML file at ``path`` into an instance of the frozen dataclass ``schema``."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: file not found")
    try:
        with path.open("rb") as fh:
            raw = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    presets = raw.pop("presets", {})
    if preset is not None:
        if not isinstance(presets, dict) or preset not in presets:
            known = ", ".join(sorted(presets)) if isinstance(presets, dict) else ""
            raise ConfigError(
                f"{path}: presets.{preset}: unknown preset (known: {known or 'none'})"
            )
        raw = _deep_merge(raw, presets[preset], f"presets.{preset}", path)
    return build(schema, raw, str(path))


def build(schema: type[T], raw: dict, where: str, prefix: str = "") -> T:
    """Build ``schema`` from a parsed TOML table; errors name ``where`` and the field."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: {prefix.rstrip('.') or '<root>'}: expected a table")
    hints = typing.get_type_hints(schema)
    fields = {f.name: f for f in dataclasses.fields(typing.cast(Any, schema))}
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        moved = getattr(schema, "MOVED_KEYS", {}).get(unknown[0])
        if moved is not None:
            raise ConfigError(f"{where}: {prefix}{unknown[0]}: this setting moved to {moved}")
        raise ConfigError(
            f"{where}: {prefix}{unknown[0]}: unknown key (allowed: {', '.join(sorted(fields))})"
        )
    values = {}
    for name, field in fields.items():
        dotted = prefix + name
        if name not in raw:
            if field.default is not dataclasses.MISSING:
                values[name] = field.default
                continue
            if field.default_factory is not dataclasses.MISSING:
                values[name] = field.default_factory()
                continue
            raise ConfigError(f"{where}: {dotted}: missing required key")
        values[name] = _convert(hints[name], raw[name], where, dotted, field.metadata)
    try:
        return schema(**values)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {prefix.rstrip('.') or '<root>'}: {exc}") from None


def _convert(tp: Any, value: Any, where: str, dotted: str, meta: Any) -> Any:
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return build(typing.cast(type, tp), value, where, dotted + ".")
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(f"{where}: {dotted}: {value!r} is not one of {list(choices)}")
        return value
    if origin in (types.UnionType, typing.Union):
        members = [a for a in get_args(tp) if a is not type(None)]
        return _convert(members[0], value, where, dotted, meta)
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: {dotted}: expected an array, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            items = [
                _convert(args[0], v, where, f"{dotted}[{i}]", meta) for i, v in enumerate(value)
            ]
        else:
            if len(value) != len(args):
                raise ConfigError(
                    f"{where}: {dotted}: expected {len(args)} elements, got {len(value)}"
                )
            items = [
                _convert(a, v, where, f"{dotted}[{i}]", meta)
                for i, (a, v) in enumerate(zip(args, value, strict=True))
            ]
        return tuple(items)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: {dotted}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: {dotted}: expected an integer, got {value!r}")
        _check_bounds(value, where, dotted, meta)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: {dotted}: expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where}: {dotted}: must be finite, got {value!r}")
        _check_bounds(value, where, dotted, meta)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: {dotted}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config field type {tp!r} for {dotted}")


def _check_bounds(value: float, where: str, dotted: str, meta: Any) -> None:
    units = f" {meta.get('units')}" if meta and meta.get("units") else ""
    checks = (
        ("ge", lambda b: value >= b, ">="),
        ("gt", lambda b: value > b, ">"),
        ("le", lambda b: value <= b, "<="),
        ("lt", lambda b: value < b, "<"),
    )
    for key, ok, sym in checks:
        bound = meta.get(key) if meta else None
        if bound is not None and not ok(bound):
            raise ConfigError(
                f"{where}: {dotted}: {value}{units} out of range (must be {sym} {bound})"
            )


def _deep_merge(base: dict, over: Any, name: str, path: Path) -> dict:
    if not isinstance(over, dict):
        raise ConfigError(f"{path}: {name}: expected a table")
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value, f"{name}.{key}", path)
        else:
            out[key] = value
    return out
