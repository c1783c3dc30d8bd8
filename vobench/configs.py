"""Config dataclasses of every method: named presets, JSON files, overrides, comparison.

A method's config is a (frozen) dataclass; presets are instances of the same class. A config is
selected by a preset name, a JSON file (``{"base": "default", "lstm_hidden": 512, ...}``: the
optional ``base`` preset is filled in first) or an instance, and stored as JSON with its results
and checkpoints. JSON has no tuples: fields annotated as tuples are restored on reading.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from pathlib import Path

from vobench.errors import ConfigError

__all__ = [
    "config_to_dict",
    "config_to_json",
    "config_from_dict",
    "config_from_json",
    "load_config",
    "config_differences",
]


def config_to_dict(config, default=None) -> dict:
    """Plain JSON-ready dict of a config dataclass (tuples become lists); ``default`` converts
    values JSON does not know (as in :func:`json.dumps`)."""
    return json.loads(json.dumps(dataclasses.asdict(config), default=default))


def config_to_json(config) -> str:
    return json.dumps(config_to_dict(config), sort_keys=True)


def _coerce(value, hint):
    # JSON has no tuples: restore them for fields annotated as tuples (so configs compare equal).
    text = str(hint)
    if isinstance(value, list) and "tuple" in text:
        return tuple(tuple(v) if isinstance(v, list) else v for v in value)
    return value


def config_from_dict(config_class, values: dict, source: str = "config"):
    """Build ``config_class`` from a dict; unknown keys raise :class:`ConfigError` naming ``source``."""
    fields = {f.name: f for f in dataclasses.fields(config_class)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"{source}: unknown field(s) {', '.join(unknown)} for {config_class.__name__}; "
                          f"known: {', '.join(sorted(fields))}")
    hints = typing.get_type_hints(config_class)
    try:
        return config_class(**{k: _coerce(v, hints.get(k, fields[k].type)) for k, v in values.items()})
    except TypeError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def config_from_json(config_class, text: str, source: str = "config"):
    try:
        values = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{source}: not valid JSON ({exc})") from None
    if not isinstance(values, dict):
        raise ConfigError(f"{source}: expected a JSON object of config fields")
    return config_from_dict(config_class, values, source)


def parse_field_values(items) -> dict:
    """``FIELD=VALUE`` strings (``--set``) -> ``{field: value}``, VALUE parsed as JSON, else kept
    as a string; raises :class:`ConfigError` for an item without ``=``."""
    out = {}
    for item in items or ():
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected FIELD=VALUE")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def load_config(config_class, presets: dict, spec=None, overrides: dict | None = None):
    """Resolve a config from a preset name, a JSON file path, or a config instance.

    Args:
        config_class: the method's config dataclass.
        presets: name -> config instance (must contain ``"default"``).
        spec: None (``default``), a preset name, a path to a JSON file (``.json`` or an existing
            file; its optional ``"base"`` key names the preset it starts from), or an instance.
        overrides: field -> value applied last.
    """
    if isinstance(spec, config_class):
        config = spec
    elif spec is None or (isinstance(spec, str) and spec in presets):
        config = presets["default" if spec is None else spec]
    else:
        path = Path(spec)
        if not (path.suffix == ".json" or path.is_file()):
            raise ConfigError(f"unknown config {spec!r}: not a preset ({', '.join(presets)}) nor a JSON file")
        if not path.is_file():
            raise ConfigError(f"{path}: config file not found")
        try:
            values = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: not valid JSON ({exc})") from None
        if not isinstance(values, dict):
            raise ConfigError(f"{path}: expected a JSON object of config fields")
        base = values.pop("base", "default")
        if base not in presets:
            raise ConfigError(f"{path}: base preset {base!r} unknown; presets: {', '.join(presets)}")
        named = {"name": path.stem} if "name" in {f.name for f in dataclasses.fields(config_class)} else {}
        merged = {**config_to_dict(presets[base]), **named, **values}
        config = config_from_dict(config_class, merged, str(path))
    if overrides:
        config = config_from_dict(config_class, {**config_to_dict(config), **overrides}, "overrides")
    return config


def config_differences(a, b, fields=None) -> list[str]:
    """Names of the fields (all, or ``fields``) whose values differ between two configs."""
    da, db = config_to_dict(a), config_to_dict(b)
    names = fields if fields is not None else sorted(set(da) | set(db))
    return [n for n in names if da.get(n) != db.get(n)]
