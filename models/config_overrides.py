"""One way to change a configuration: tables of values, typed by the frozen dataclasses they land in.

    noe train --data D --method ours --out ours.pt --set train.dz_des_m=3 --set train.epochs=40
    noe reproduce --out runs/x --config recipe.toml --set data.trajectories=300

A table is what ``tomllib`` reads from a file: ``{"train": {"dz_des_m": 3.0}}``. :func:`updated`
puts it into a dataclass (sub-tables into nested dataclasses, ``train.loss_weights.terrain``), each
value checked against the field's annotation (int, float, bool, str, ``Literal``, ``tuple``,
``X | None``) and the result validated by the dataclass's own ``__post_init__``, so an unknown
field, a value of the wrong type and an out-of-range value are each one :class:`NoeError` naming
the field. The presets (``models/presets/*.toml``), ``--config FILE.toml`` and ``--set
section.field=value`` all go through it, in that order, later ones winning; so do the
configurations stored in checkpoints and datasets (``NoeConfig.from_dict``).

A ``--set`` value is read as a TOML value where it is one (``3``, ``true``, ``[16, 32, 64, 128]``)
and as text otherwise, so strings need no quotes (``--set train.precision=bfloat16``), a tuple may
be written ``16,32,64,128`` and ``none`` clears an optional field.
"""

from __future__ import annotations

import argparse
import math
import types
from collections.abc import Callable, Collection, Iterable, Mapping
from dataclasses import fields, is_dataclass, replace
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import tomllib

from terrains.errors import NoeError

T = TypeVar("T")
Table = dict[str, Any]
"""Nested ``{name: value or sub-table}``, as ``tomllib`` reads a file."""
NONE_WORDS = ("none", "null")
"""How an optional field is cleared, in a ``--set`` value or a TOML string."""


class Text(str):
    """A ``--set`` value as typed on the command line, read by the field's type when it lands."""


def updated(obj: T, table: Mapping[str, Any], where: str = "") -> T:
    """``obj`` (a frozen dataclass) with ``table``'s values put in, each typed by its field."""
    names = [f.name for f in fields(obj)]  # type: ignore[arg-type]  # a dataclass instance (docstring)
    hints = get_type_hints(type(obj))
    changes: dict[str, Any] = {}
    for key, value in table.items():
        name = f"{where}.{key}" if where else key
        if key not in names:
            raise NoeError(f"unknown configuration field {name}: {type(obj).__name__} has {', '.join(names)}")
        kind = hints[key]
        if is_dataclass(kind):
            if not isinstance(value, Mapping):
                raise NoeError(f"{name} is a section: give its fields ({name}.FIELD=VALUE), got {value!r}")
            changes[key] = updated(getattr(obj, key), value, name)
        else:
            changes[key] = typed(value, kind, name)
    return replace(obj, **changes) if changes else obj  # type: ignore[type-var]  # likewise


def typed(value: Any, kind: Any, name: str) -> Any:
    """``value`` as the annotation ``kind`` wants it, or a one-line error naming ``name``."""
    if isinstance(value, Text):
        value = _from_text(value, kind)
    origin, args = get_origin(kind), get_args(kind)
    if origin in (Union, types.UnionType) and type(None) in args:
        if value is None or (isinstance(value, str) and value.lower() in NONE_WORDS):
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _whole(lambda: typed(value, inner, name), value, kind, name)
    if origin is Literal:
        if value in args:
            return value
    elif origin is tuple:
        if isinstance(value, list | tuple):
            kinds = [args[0]] * len(value) if args[-1:] == (Ellipsis,) else list(args)
            if len(kinds) == len(value):
                return _whole(lambda: tuple(typed(v, k, name) for v, k in zip(value, kinds, strict=True)),
                              value, kind, name)
    elif kind is bool:
        if isinstance(value, bool):
            return value
    elif kind is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif kind is float:
        if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
    elif kind is str:
        if isinstance(value, str):
            return value
    else:
        raise NoeError(f"{name} cannot be set ({kind!r} is not a type the configuration layer reads)")
    raise NoeError(f"{name} expects {describe(kind)}, got {value!r}")


def _whole(convert: Callable[[], Any], value: Any, kind: Any, name: str) -> Any:
    """``convert()``, whose error names the whole annotation (not the part that failed)."""
    try:
        return convert()
    except NoeError:
        raise NoeError(f"{name} expects {describe(kind)}, got {value!r}") from None


def describe(kind: Any) -> str:
    """The annotation ``kind`` in words, for an error message."""
    origin, args = get_origin(kind), get_args(kind)
    if origin in (Union, types.UnionType) and type(None) in args:
        return " or ".join(describe(a) for a in args if a is not type(None)) + " or none"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin is tuple:
        count = "any number of" if args[-1:] == (Ellipsis,) else str(len(args))
        return f"{count} comma-separated values, each {describe(args[0])}"
    return {bool: "true or false", int: "an integer", float: "a finite number", str: "a string"}.get(kind, repr(kind))


def _from_text(text: str, kind: Any) -> Any:
    """A command-line value as TOML where it parses (numbers, booleans, lists), else as the text;
    text for a tuple is split at commas."""
    value = _toml_or_text(text)
    wanted = [a for a in get_args(kind) if a is not type(None)] if get_origin(kind) in (Union, types.UnionType) \
        else [kind]
    if isinstance(value, str) and any(get_origin(a) is tuple for a in wanted) and value.lower() not in NONE_WORDS:
        return [_toml_or_text(part.strip()) for part in value.strip("()[]").split(",")]
    if any(a is str or get_origin(a) is Literal for a in wanted) and not isinstance(value, str):
        return str(text)  # a string field given something TOML reads as a number
    return value


def _toml_or_text(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return str(text)


def merged(tables: Iterable[Mapping[str, Any]]) -> Table:
    """One table of several, later values winning, sub-tables merged key by key."""
    out: Table = {}
    for table in tables:
        for key, value in table.items():
            if isinstance(value, Mapping) and isinstance(out.get(key), dict):
                out[key] = merged([out[key], value])
            else:
                out[key] = dict(value) if isinstance(value, Mapping) else value
    return out


def read_table(path: str | Path) -> Table:
    """A TOML file's tables, or a one-line error."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise NoeError(f"cannot read configuration {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise NoeError(f"configuration {path} is not valid TOML: {exc}") from None


def set_table(assignment: str) -> Table:
    """``section.field=value`` (``--set``) as a nested table holding the value as :class:`Text`."""
    key, sep, value = assignment.partition("=")
    path = [part.strip() for part in key.split(".")]
    if not sep or len(path) < 2 or not all(path):
        raise NoeError(f"--set wants SECTION.FIELD=VALUE, got {assignment!r}")
    table: Table = {path[-1]: Text(value.strip())}
    for part in reversed(path[:-1]):
        table = {part: table}
    return table


def add_config_arguments(parser: argparse.ArgumentParser, sections: Collection[str]) -> None:
    """``--config FILE.toml`` and ``--set SECTION.FIELD=VALUE`` for a command that takes ``sections``."""
    listed = ", ".join(sections)
    parser.add_argument("--config", action="append", default=[], type=Path, metavar="FILE.toml",
                        help=f"configuration tables ([{listed.replace(', ', '], [')}]) over the preset's; "
                             "repeatable, later files winning")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE", dest="sets",
                        help=f"one configuration value over the preset's and --config's (repeatable; sections "
                             f"{listed}; e.g. --set train.dz_des_m=3)")


def overrides(args: argparse.Namespace, sections: Collection[str], command: str) -> Table:
    """The ``--config`` files, then the ``--set`` values, as one table; a section the command does not
    take is refused."""
    table = merged([*(read_table(path) for path in args.config), *(set_table(text) for text in args.sets)])
    other = sorted(set(table) - set(sections))
    if other:
        raise NoeError(f"noe {command} takes the configuration sections {', '.join(sections)}, "
                       f"not {', '.join(other)}")
    return table
