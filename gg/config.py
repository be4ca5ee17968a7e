"""One config parser for the experiments: dataclass configs, named presets, dotted overrides.

An experiment holds its settings in one frozen dataclass (fields may be nested dataclasses) and
a dict of presets (partial field dicts, dotted keys allowed). Its command line is then

    python experiments/x.py [--preset NAME] [--set key=value ...] [--<alias> value ...]

- `--preset` picks the preset (default: the first);
- `--set a.b=v` overrides any field, nested ones by dotted path; `v` is parsed by the field's
  type: int, float, str, bool (true/false/1/0/yes/no), tuples (comma-separated, or a JSON
  list for tuples of tuples), `X | None` ("none" gives None);
- an alias is a named flag for a common field (`--out DIR` for `--set out=DIR`), declared by the
  script; its value is parsed the same way. An alias of a flat tuple field also takes several
  values (`--elevations 30 60 90` is `--set elevations=30,60,90`), and one of a bool field may be
  given bare (`--clearance-check` is `--set clearance_check=true`).

Later overrides win: preset, then each `--set` in order, then aliases. An unknown preset or
field, or a value that does not parse as its field's type, is a `GGError` naming the field and
the fix.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
from typing import Any, Mapping, Sequence

from gg.types import GGError

__all__ = ["parse_config", "apply_overrides", "parse_value", "config_dict"]

_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def parse_value(text: str, tp: Any, *, name: str = "value") -> Any:
    """`text` as a value of type `tp` (int, float, str, bool, tuple[...], X | None)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and text.strip().lower() in ("none", "null", ""):
            return None
        errors = []
        for a in (a for a in args if a is not type(None)):
            try:
                return parse_value(text, a, name=name)
            except GGError as e:
                errors.append(str(e))
        raise GGError(errors[0] if errors else f"{name}: cannot parse {text!r}")
    if tp is bool:
        t = text.strip().lower()
        if t in _TRUE or t in _FALSE:
            return t in _TRUE
        raise GGError(f"{name} must be true or false, got {text!r}")
    if tp in (int, float, str):
        try:
            return tp(text)
        except ValueError:
            raise GGError(f"{name} must be a{'n' if tp is int else ''} {tp.__name__}, got {text!r}") from None
    if origin is tuple:
        t = text.strip()
        if t.startswith("["):
            try:
                items = json.loads(t)
            except json.JSONDecodeError as e:
                raise GGError(f"{name}: {text!r} is not a JSON list ({e})") from None
            items = [json.dumps(x) if isinstance(x, (list, dict)) else str(x) for x in items]
        else:
            items = [s.strip() for s in t.split(",") if s.strip()]
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(parse_value(s, args[0], name=f"{name}[{i}]") for i, s in enumerate(items))
        if args and len(items) != len(args):
            raise GGError(f"{name} needs {len(args)} comma-separated values, got {len(items)} in {text!r}")
        return tuple(parse_value(s, a, name=f"{name}[{i}]") for i, (s, a) in enumerate(zip(items, args or
                                                                                                [str] * len(items))))
    raise GGError(f"{name}: fields of type {tp} cannot be set from the command line")


def _coerce(value: Any, tp: Any, name: str) -> Any:
    """A preset's Python value checked against (and lists turned into tuples for) the field type."""
    if isinstance(value, str) and tp is not str and not (typing.get_origin(tp) in (typing.Union, types.UnionType)
                                                         and str in typing.get_args(tp)):
        return parse_value(value, tp, name=name)
    if typing.get_origin(tp) is tuple and isinstance(value, list):
        return tuple(tuple(v) if isinstance(v, list) else v for v in value)
    return value


def apply_overrides(cfg, overrides: Mapping[str, Any]):
    """`cfg` (a dataclass instance) with dotted-path fields replaced: {"a.b": v, "c": w}."""
    for path, value in overrides.items():
        cfg = _replace(cfg, path.split("."), value, path)
    return cfg


def _replace(obj, parts: list[str], value, full: str):
    if not dataclasses.is_dataclass(obj):
        raise GGError(f"{full}: {'.'.join(parts)} is not a field of a nested config")
    names = [f.name for f in dataclasses.fields(obj)]
    head = parts[0]
    if head not in names:
        raise GGError(f"unknown config field {full!r} for {type(obj).__name__}; fields: {', '.join(names)}")
    if len(parts) == 1:
        tp = _hints(type(obj))[head]
        if dataclasses.is_dataclass(tp) and isinstance(value, Mapping):
            return dataclasses.replace(obj, **{head: apply_overrides(getattr(obj, head), value)})
        return dataclasses.replace(obj, **{head: _coerce(value, tp, full)})
    return dataclasses.replace(obj, **{head: _replace(getattr(obj, head), parts[1:], value, full)})


def _field_type(cls, path: str):
    tp = cls
    for part in path.split("."):
        if not dataclasses.is_dataclass(tp):
            raise GGError(f"{path}: {part} is not a field of a nested config")
        hints = _hints(tp)
        if part not in hints:
            names = ", ".join(f.name for f in dataclasses.fields(tp))
            raise GGError(f"unknown config field {path!r} for {tp.__name__}; fields: {names}")
        tp = hints[part]
    return tp


def config_dict(cfg) -> dict:
    """The config as plain JSON-ready data (tuples as lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def parse_config(cls, presets: Mapping[str, Mapping[str, Any]], argv: Sequence[str] | None = None, *,
                 description: str = "", aliases: Mapping[str, str] | None = None,
                 extra: typing.Callable[[argparse.ArgumentParser], None] | None = None):
    """Parse an experiment's command line into (config, argparse namespace).

    Args:
      cls: the config dataclass (its defaults are the base). presets: name -> overrides (the
        first is the default). argv: arguments (default sys.argv[1:]).
      aliases: flag name -> dotted field, e.g. {"out": "out", "weights-dir": "weights_dir"}.
      extra: adds flags that are not config fields (e.g. `--ship`).

    Raises:
      GGError: an unknown field or a value that does not parse (argparse itself exits with
        code 2 on an unknown flag or preset).
    """
    aliases = dict(aliases or {})
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--preset", choices=tuple(presets), default=next(iter(presets)))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field (dotted for nested ones), e.g. --set seed=1")
    for flag, path in aliases.items():
        tp = _field_type(cls, path)  # a typo in a script's alias fails at once
        kw: dict[str, Any] = {}
        if tp is bool:
            kw = {"nargs": "?", "const": "true"}
        elif typing.get_origin(tp) is tuple and not any(typing.get_origin(t) is tuple for t in typing.get_args(tp)):
            kw = {"nargs": "+"}
        p.add_argument(f"--{flag}", dest=f"alias:{path}", metavar=path.split(".")[-1].upper(),
                       help=f"the same as --set {path}=...", **kw)
    if extra is not None:
        extra(p)
    a = p.parse_args(argv)
    overrides: dict[str, Any] = dict(presets[a.preset])
    for item in a.set:
        if "=" not in item:
            raise GGError(f"--set needs KEY=VALUE, got {item!r}")
        key, text = item.split("=", 1)
        overrides[key.strip()] = parse_value(text, _field_type(cls, key.strip()), name=key.strip())
    for path in aliases.values():
        text = getattr(a, f"alias:{path}")
        if isinstance(text, list):
            text = ",".join(text)
        if text is not None:
            overrides[path] = parse_value(text, _field_type(cls, path), name=path)
    return apply_overrides(cls(), overrides), a
