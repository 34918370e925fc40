"""How a config section is declared and read: `fld` (a field with its doc and allowed range or
choices), `build` (a section from a nested dict, every key checked: a bad one is one line naming
it and what is allowed) and the dict helpers the loader shares."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import field
from typing import Any, get_type_hints

from common.errors import ConfigError


def fld(default: Any, doc: str = "", lo: float | None = None, hi: float | None = None,
        choices: tuple[str, ...] | None = None, lo_open: bool = False):
    """A config field with its documentation and allowed range or choices."""
    meta = {"doc": doc, "lo": lo, "hi": hi, "choices": choices, "lo_open": lo_open}
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


def is_section(tp: Any) -> bool:
    return dataclasses.is_dataclass(tp)


def coerce(key: str, value: Any, tp: Any, meta: dict) -> Any:
    """Convert a TOML or CLI value to the field's type and check its range."""
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"config key {key!r}: expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (
                isinstance(value, float) and not value.is_integer()):
            raise ConfigError(f"config key {key!r}: expected an integer, got {value!r}")
        value = int(value)
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key {key!r}: expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"config key {key!r}: expected a finite number, got {value!r}")
    elif tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key {key!r}: expected a string, got {value!r}")
    elif getattr(tp, "__origin__", None) is list:
        if not isinstance(value, list):
            raise ConfigError(f"config key {key!r}: expected a list, got {value!r}")
        return list(value)
    choices = meta.get("choices")
    if choices and value not in choices:
        raise ConfigError(f"config key {key!r}: {value!r} is not one of {', '.join(choices)}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        op = ">" if meta.get("lo_open") else "≥"
        raise ConfigError(f"config key {key!r}: {value!r} is out of range (must be {op} {lo})")
    if hi is not None and value > hi:
        raise ConfigError(f"config key {key!r}: {value!r} is out of range (must be ≤ {hi})")
    return value


def build(cls: type, data: dict, prefix: str) -> Any:
    """Build dataclass `cls` from a nested dict, rejecting unknown keys (a key the section's
    `MOVED` table names is one line saying where it went); `prefix` names the section in every
    message (``can``, ``joint[2].can``)."""
    if not isinstance(data, dict):
        raise ConfigError(f"config key {prefix!r}: expected a table, got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        moved = getattr(cls, "MOVED", {})               # keys a section gave to another
        where = f"{prefix}." if prefix else ""
        for k in unknown:
            if k in moved:
                raise ConfigError(f"config key '{where}{k}' moved to '{where}{moved[k]}'")
        allowed = ", ".join(sorted(fields))
        where = f"in [{prefix}]" if prefix else "at top level"
        raise ConfigError(f"unknown config key {unknown[0]!r} {where}; allowed: {allowed}")
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name in data:
            tp = hints[name]
            if is_section(tp):
                kwargs[name] = build(tp, data[name], key)
            else:
                kwargs[name] = coerce(key, data[name], tp, dict(f.metadata))
    return cls(**kwargs)


def to_dict(obj: Any) -> dict:
    """The configuration as a nested dict of plain values."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        out[f.name] = to_dict(v) if dataclasses.is_dataclass(v) else v
    return out


def parse_value(text: str) -> Any:
    """A CLI value: a TOML literal where it parses as one, else the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def set_nested(data: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"config key {key!r}: {p!r} is a value, not a table")
        node = nxt
    node[parts[-1]] = value


def flatten_keys(d: dict, prefix: str = "") -> dict[str, Any]:
    """A nested dict as dotted keys (``{"plant": {"mass": 1}}`` → ``{"plant.mass": 1}``)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten_keys(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def deep_copy(d: dict) -> dict:
    return {k: (deep_copy(v) if isinstance(v, dict) else (list(v) if isinstance(v, list) else v))
            for k, v in d.items()}
