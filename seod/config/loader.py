"""The generic loader: YAML read with errors that name the file, the key and what was expected, and
parsed YAML turned into a frozen dataclass (`build`), checking types, ranges (`meta(check=...)`) and
unknown keys. Relative paths resolve against the directory of the file that names them.

Nothing here knows the sections of seod's config (`seod.config.schema`).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

import yaml

T = TypeVar("T")

Check = Callable[[Any], "str | None"]  # None when fine, else what was expected


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type, out of range or unknown."""

    def __init__(self, file: Path | str, key: str, expected: str, got: Any = dataclasses.MISSING) -> None:
        self.file = str(file)
        self.key = key or "<top level>"
        self.expected = expected
        tail = "" if got is dataclasses.MISSING else f", got {_show(got)}"
        super().__init__(f"{self.file}: {self.key}: expected {expected}{tail}")

    def __reduce__(self) -> tuple[Any, ...]:
        # Picklable, so that it crosses a process pool (seo-eval's workers): the default pickles only
        # the message and then calls __init__ with it alone, which fails in the parent (issue 20).
        return (_rebuild_config_error, (type(self), self.file, self.key, self.expected, str(self)))


def _rebuild_config_error(cls: type[ConfigError], file: str, key: str, expected: str, text: str) -> ConfigError:
    error = cls.__new__(cls)
    error.file, error.key, error.expected = file, key, expected
    ValueError.__init__(error, text)
    return error


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def meta(*, check: Check | None = None, doc: str = "", derived: bool = False) -> dict[str, Any]:
    """Field metadata: a range check, a one-line description; `derived`: filled at load, never read
    from YAML (a key of that name in a file is unknown)."""
    return {"check": check, "doc": doc, "derived": derived}


def yaml_fields(cls: type) -> dict[str, dataclasses.Field[Any]]:
    """The fields of dataclass `cls` a YAML file may set, by name."""
    return {f.name: f for f in dataclasses.fields(cls) if f.init and not f.metadata.get("derived", False)}


MAX_FLOW_DEPTH = 64  # a config's lists and mappings in brackets nest a few levels deep


def flow_depth(text: str) -> int:
    """The deepest nesting of `[`/`{` in `text`, counted over every character (quoted or not): an
    upper bound of the YAML flow nesting, since a bracket in a string can only add to it."""
    depth = deepest = 0
    for c in text:
        if c in "[{":
            depth += 1
            if depth > deepest:
                deepest = depth
        elif c in "]}" and depth > 0:
            depth -= 1
    return deepest


def load_yaml(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(path, "", "a readable YAML file", exc.strerror) from None
    except UnicodeDecodeError as exc:  # found by make fuzz: a traceback, not a config error
        raise ConfigError(path, "", "UTF-8 text", f"a byte that is not UTF-8 at offset {exc.start}") from None
    # Before PyYAML, whose scanner is quadratic in the nesting (2.5 s for 3000 levels here).
    if text.count("[") + text.count("{") > MAX_FLOW_DEPTH and (depth := flow_depth(text)) > MAX_FLOW_DEPTH:
        raise ConfigError(path, "", "valid YAML", f"brackets nested {depth} deep (at most {MAX_FLOW_DEPTH})")
    try:
        return yaml.safe_load(text)
    except RecursionError:  # found by make fuzz: YAML nested thousands deep
        raise ConfigError(path, "", "valid YAML", "nesting too deep") from None
    except ValueError as exc:  # an integer of more than 4300 digits (int_max_str_digits)
        raise ConfigError(path, "", "valid YAML", str(exc)[:100]) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "?"
        raise ConfigError(
            path, f"<syntax at {where}>", "valid YAML", getattr(exc, "problem", str(exc))
        ) from None


def build(cls: type[T], data: Any, *, file: Path, key: str = "") -> T:
    """Build dataclass `cls` from parsed YAML `data`; `key` is the path of `data` inside `file`."""
    return typing.cast(T, _convert(cls, data, file, key))


def _join(key: str, name: str | int) -> str:
    if isinstance(name, int):
        return f"{key}[{name}]"
    return f"{key}.{name}" if key else name


def _type_name(tp: Any) -> str:
    if tp is type(None):
        return "null"
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if origin is list or origin is tuple:
        return f"a list of {_type_name(get_args(tp)[0])}"
    if origin is dict:
        return f"a mapping of {_type_name(get_args(tp)[1])}"
    if dataclasses.is_dataclass(tp):
        return f"a mapping ({getattr(tp, '__name__', tp)})"
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false", Path: "a path"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


def _convert(tp: Any, value: Any, file: Path, key: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _build_dataclass(tp, value, file, key)
    if origin in (types.UnionType, typing.Union):
        options = get_args(tp)
        if value is None and type(None) in options:
            return None
        for option in options:
            if option is type(None):
                continue
            try:
                return _convert(option, value, file, key)
            except ConfigError:
                if len([o for o in options if o is not type(None)]) == 1:
                    raise
        raise ConfigError(file, key, _type_name(tp), value)
    if origin is Literal:
        if value in get_args(tp):
            return value
        raise ConfigError(file, key, _type_name(tp), value)
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise ConfigError(file, key, _type_name(tp), value)
        items = [_convert(get_args(tp)[0], v, file, _join(key, i)) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(file, key, _type_name(tp), value)
        value_type = get_args(tp)[1]
        out: dict[str, Any] = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ConfigError(file, _join(key, str(k)), "a string key", k)
            out[k] = _convert(value_type, v, file, _join(key, k))
        return out
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(file, key, "true or false", value)
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(file, key, "an integer", value)
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            try:
                number = float(value)
            except OverflowError:  # found by make fuzz: an integer beyond a float's range
                raise ConfigError(file, key, "a number in a float's range", "an integer too large") from None
            if math.isnan(number):
                raise ConfigError(file, key, "a number", value)
            return number
        raise ConfigError(file, key, "a number", value)
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(file, key, "a string", value)
    if tp is Path:
        if isinstance(value, str) and value:
            path = Path(value).expanduser()
            return path if path.is_absolute() else (file.parent / path).resolve()
        raise ConfigError(file, key, "a path", value)
    raise TypeError(f"config type {tp!r} is not supported")  # a programming error, not a user's


def _build_dataclass(cls: type, value: Any, file: Path, key: str) -> Any:
    if value is None:
        value = {}
    if not isinstance(value, dict):
        raise ConfigError(file, key, _type_name(cls), value)
    hints = typing.get_type_hints(cls)
    fields = yaml_fields(cls)
    unknown = sorted(set(value) - set(fields), key=str)
    if unknown:
        raise ConfigError(
            file, _join(key, str(unknown[0])), "one of the keys " + ", ".join(fields), "an unknown key"
        )
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        sub = _join(key, name)
        if name not in value:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(file, sub, f"{_type_name(hints[name])} (the key is missing)")
            continue
        converted = _convert(hints[name], value[name], file, sub)
        check: Check | None = f.metadata.get("check")
        if check is not None and converted is not None:
            problem = check(converted)
            if problem is not None:
                raise ConfigError(file, sub, problem, value[name])
        kwargs[name] = converted
    return cls(**kwargs)
