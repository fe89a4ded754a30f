"""Plain data (a params file's YAML) -> typed dataclasses: unknown keys, missing keys and types are checked
against the annotations, recursing into dataclasses, lists, dicts, optionals and literals. Knows nothing of
the params' sections (vggtdp.config is the schema, vggtdp.params_rules the rules between sections)."""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, Literal

from vggtdp.checks import MISSING, ConfigError
from vggtdp.checks import check as _check

PROJECT_PARAMS = Path(__file__).resolve().parent.parent / "params.yaml"


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp)).replace("typing.", "")


def convert(tp: Any, value: Any, key: str, required: bool = False) -> Any:
    """Check `value` against the annotation `tp`, recursing into dataclasses, lists and dicts; with `required`
    every dataclass inside must give every field (see `build`)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(tp)
        if value is None:
            _check(type(None) in options, key, value, "must not be null")
            return None
        (inner,) = [o for o in options if o is not type(None)]
        return convert(inner, value, key, required)
    if origin is Literal:
        allowed = typing.get_args(tp)
        _check(value in allowed, key, value, f"must be one of {list(allowed)}")
        return value
    if dataclasses.is_dataclass(tp):
        if value is None:  # `section:` with nothing under it means all defaults
            value = {}
        _check(isinstance(value, dict), key, value, f"must be a mapping of {tp.__name__} fields")
        return build(tp, value, key, required)
    if origin is list:
        _check(isinstance(value, list), key, value, "must be a list")
        (inner,) = typing.get_args(tp)
        return [convert(inner, v, f"{key}[{i}]", required) for i, v in enumerate(value)]
    if origin is dict:
        _check(isinstance(value, dict), key, value, "must be a mapping")
        _, inner = typing.get_args(tp)
        return {str(k): convert(inner, v, f"{key}.{k}", required) for k, v in value.items()}
    _check(value is not None, key, value, f"must be a {_type_name(tp)}, not null")
    if tp is float:
        _check(isinstance(value, (int, float)) and not isinstance(value, bool), key, value, "must be a number")
        return float(value)
    if tp is int:
        _check(isinstance(value, int) and not isinstance(value, bool), key, value, "must be an integer")
        return value
    _check(isinstance(value, tp), key, value, f"must be a {_type_name(tp)}")
    return value


def build(cls: type, data: dict, prefix: str = "", required: bool = False) -> Any:
    """Build dataclass `cls` from a mapping, refusing unknown keys. With `required` (a params file) a missing key
    is an error naming every missing key, in this section and in every section inside it: a dataclass's own
    defaults are not params.yaml's, so falling back to them would change a run silently. A class whose fields
    are all optional overrides (`overrides_only = True`, e.g. a task's entry) may leave them out."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in data:
        _check(key in names, f"{prefix}.{key}".lstrip("."), data[key],
               f"unknown key; `{prefix or 'params'}` takes {names}")
    missing = [name for name in names if name not in data]
    if required and missing and not getattr(cls, "overrides_only", False):
        raise ConfigError(f"{prefix}.{missing[0]}".lstrip("."), MISSING,
                          f"the params file lacks {', '.join(missing)}; copy {'them' if len(missing) > 1 else 'it'} "
                          f"from the project's params.yaml ({PROJECT_PARAMS})")
    kwargs = {k: convert(hints[k], v, f"{prefix}.{k}".lstrip("."), required) for k, v in data.items()}
    return cls(**kwargs)
