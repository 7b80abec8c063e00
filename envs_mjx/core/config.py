"""Typed-dataclass configs: validated overrides with one-line errors naming the bad field.

Every config in the project is a frozen dataclass whose fields carry a `doc` in their
metadata (that text becomes `--help`). `apply_overrides` is the single place where user
values meet a config, so every bad value fails the same way: `ConfigError: <field>: <why>`.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any


class ConfigError(ValueError):
    """A bad configuration value. The message starts with the offending field's name."""


def field(default: Any = dataclasses.MISSING, *, doc: str, choices: tuple | None = None,
          low: float | None = None, high: float | None = None, default_factory: Any = dataclasses.MISSING):
    """A dataclass field with help text and optional validation bounds."""
    meta = {"doc": doc, "choices": choices, "low": low, "high": high}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _coerce(name: str, tp: Any, value: Any) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        last = None
        for a in args:
            try:
                return _coerce(name, a, value)
            except ConfigError as e:  # try the next member of the union
                last = e
        raise last or ConfigError(f"{name}: cannot interpret {value!r}")
    if origin is tuple:
        if isinstance(value, str):
            value = [v for v in value.replace("[", "").replace("]", "").split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{name}: expected a sequence, got {value!r}")
        args = typing.get_args(tp)
        elt = args[0] if args else Any
        return tuple(_coerce(name, elt, v) for v in value)
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("1", "true", "yes", "on"):
            return True
        if isinstance(value, str) and value.lower() in ("0", "false", "no", "off"):
            return False
        if isinstance(value, int) and value in (0, 1):
            return bool(value)
        raise ConfigError(f"{name}: expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, bool):
            raise ConfigError(f"{name}: expected an integer, got {value!r}")
        try:
            f = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{name}: expected an integer, got {value!r}") from None
        if f != int(f):
            raise ConfigError(f"{name}: expected an integer, got {value!r}")
        return int(f)
    if tp is float:
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{name}: expected a number, got {value!r}") from None
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected a string, got {value!r}")
        return value
    return value


def validate(cfg: Any) -> Any:
    """Checks every field's type, choices and bounds; returns `cfg` or raises ConfigError."""
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        v = _coerce(f.name, hints[f.name], v)
        meta = f.metadata
        if meta.get("choices") is not None and v not in meta["choices"]:
            raise ConfigError(f"{f.name}: must be one of {list(meta['choices'])}, got {v!r}")
        vals = v if isinstance(v, tuple) else (v,)
        for x in vals:
            if isinstance(x, (int, float)) and not isinstance(x, bool):
                if meta.get("low") is not None and x < meta["low"]:
                    raise ConfigError(f"{f.name}: must be >= {meta['low']}, got {v!r}")
                if meta.get("high") is not None and x > meta["high"]:
                    raise ConfigError(f"{f.name}: must be <= {meta['high']}, got {v!r}")
        if dataclasses.is_dataclass(v):
            validate(v)
    return cfg


def apply_overrides(cfg: Any, overrides: dict[str, Any] | None = None) -> Any:
    """Returns `cfg` with `overrides` applied (dotted names reach nested configs), validated."""
    overrides = dict(overrides or {})
    names = {f.name for f in dataclasses.fields(cfg)}
    hints = typing.get_type_hints(type(cfg))
    direct, nested = {}, {}
    for k, v in overrides.items():
        head, _, rest = k.replace("-", "_").partition(".")
        if head not in names:
            raise ConfigError(f"{k}: unknown field of {type(cfg).__name__} (known: {sorted(names)})")
        if rest:
            nested.setdefault(head, {})[rest] = v
        else:
            direct[head] = _coerce(head, hints[head], v)
    for head, sub in nested.items():
        direct[head] = apply_overrides(getattr(cfg, head), sub)
    return validate(dataclasses.replace(cfg, **direct))


def parse_assignments(items: list[str], flag: str = "--set") -> dict[str, str]:
    """`["FIELD=VALUE", ...]` (a repeated command-line flag) as {FIELD: VALUE} for
    `apply_overrides`; an item without '=' is a one-line `ConfigError` naming the flag."""
    out = {}
    for kv in items:
        k, sep, v = kv.partition("=")
        if not sep or not k:
            raise ConfigError(f"{flag}: expected FIELD=VALUE, got {kv!r}")
        out[k] = v
    return out


def to_dict(cfg: Any) -> dict:
    """JSON-ready dict of a (nested) config."""
    return dataclasses.asdict(cfg)


def from_dict(cls: type, d: dict) -> Any:
    """Rebuilds a config of type `cls` from `to_dict` output (unknown keys are an error)."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    names = {f.name for f in dataclasses.fields(cls)}
    for k, v in d.items():
        if k not in names:
            raise ConfigError(f"{k}: unknown field of {cls.__name__}")
        tp = hints[k]
        if dataclasses.is_dataclass(tp) and isinstance(v, dict):
            kwargs[k] = from_dict(tp, v)
        else:
            kwargs[k] = _coerce(k, tp, v)
    return validate(cls(**kwargs))


def help_lines(cls: type, prefix: str = "") -> list[tuple[str, str, Any]]:
    """(flag name, doc, default) for every field, for CLI help."""
    out = []
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        if dataclasses.is_dataclass(default):
            out += help_lines(type(default), prefix + f.name + ".")
        else:
            out.append((prefix + f.name, f.metadata.get("doc", ""), default))
    return out
