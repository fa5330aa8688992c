"""The wire codec: the messages of :mod:`server.messages` to and from JSON, by msgspec.

msgspec (what viser uses for its own messages) decodes a payload straight into the typed
``Struct`` and checks, on the way, every field's type and the bound its annotation declares
(``Annotated[float, msgspec.Meta(ge=..., le=...)]``), strictly: no string is read as a number, no
float as an integer, NaN and Infinity are not JSON, and a number beyond float range (``1e999``, a
400-digit integer) is out of range. Requests (:class:`Request`) refuse unknown fields; replies
ignore them, so a client reads a newer server's replies. A :class:`MessageError` names the field
by its dotted path and shows the value (``observers[0].y must be a finite number, got NaN``), so
an error reply can say exactly what was wrong. Encoding writes a non-finite float as ``null`` (JSON
has no NaN), and numpy scalars as the numbers they hold.

Only the payload's size is checked before parsing. Nesting needs no guard: a request's decoder
stops at the first value of the wrong type, so it never descends deeper than the schema does, and
where msgspec skips an unknown field of a reply it bounds its own recursion (``RecursionError``,
a :class:`MessageError` here).
"""

from __future__ import annotations

import ast
import functools
import inspect
import json
import re
import typing
from typing import Any, Self

import msgspec
import numpy as np

from terrains.errors import NoeError


class MessageError(NoeError):
    """A payload that does not match the schema; the message names the bad field."""


class PayloadTooLarge(MessageError):
    """A payload over the size limit, refused before it is read or parsed."""


def _builtin(value: Any) -> Any:
    """numpy scalars (what array arithmetic hands a reply's builder) as the Python numbers they hold."""
    if isinstance(value, np.generic):
        return value.item()
    raise NotImplementedError(f"{type(value).__name__} is not a wire type")


_ENCODER = msgspec.json.Encoder(enc_hook=_builtin)


class Message(msgspec.Struct, frozen=True):
    """Base of every message: JSON (de)serialisation validated by the field annotations."""

    def to_dict(self) -> dict[str, Any]:
        return msgspec.to_builtins(self, enc_hook=_builtin)

    def to_json(self) -> bytes:
        return _ENCODER.encode(self)

    @classmethod
    def from_dict(cls, raw: Any) -> Self:
        """Validate ``raw`` (parsed JSON, or a dict built in Python) into this message."""
        try:
            return msgspec.convert(raw, cls)
        except msgspec.ValidationError as exc:
            raise MessageError(_describe(exc, cls, raw)) from None
        except RecursionError:
            raise MessageError(f"{cls.__name__} nested too deeply") from None

    @classmethod
    def from_json(cls, payload: bytes | str | None, max_bytes: int | None = None) -> Self:
        """Parse and validate; ``max_bytes`` guards request payloads against oversized input."""
        if payload is None or len(payload) == 0:
            raise MessageError(f"empty payload: expected a JSON {cls.__name__}")
        if max_bytes is not None and len(payload) > max_bytes:
            raise PayloadTooLarge(f"payload of {len(payload)} bytes exceeds the limit of {max_bytes} bytes")
        try:
            return _decoder(cls).decode(payload)
        except msgspec.ValidationError as exc:
            raise MessageError(_describe(exc, cls, _parsed(payload))) from None
        except msgspec.DecodeError as exc:
            raise MessageError(_not_json(payload, cls, exc)) from None
        except RecursionError:
            raise MessageError(f"JSON nested too deeply for a {cls.__name__}") from None


class Request(Message, frozen=True, forbid_unknown_fields=True):
    """Base of the messages clients send: a field the schema does not know is an error."""


def check_bounds(message: Message) -> None:
    """``message``, built in Python, checked as decoding checks a payload (types and bounds);
    raises :class:`MessageError` naming the field."""
    type(message).from_dict(message.to_dict())


@functools.cache
def _decoder(cls: type[Message]) -> msgspec.json.Decoder:
    return msgspec.json.Decoder(cls)


# -- error messages -----------------------------------------------------------------------------

_AT = re.compile(r" - at `\$(?P<path>[^`]*)`$")
_STEP = re.compile(r"\.(\w+)|\[(\d+|\.\.\.)\]")
_WRONG_TYPE = re.compile(r"Expected `(?P<want>[^`]+)`, got `(?P<got>[^`]+)`$")
_KINDS = {"float": "a finite number", "int": "an integer", "str": "a string", "bool": "true or false",
          "object": "a JSON object", "array": "a list", "null": "null"}
"""What a field of each JSON type must be, in an error message."""
_GOT = {"float": "a float", "int": "an integer", "str": "a string", "bool": "a boolean", "object": "an object",
        "array": "a list", "null": "null"}
"""What a value of each JSON type was, in an error message."""


class _Token(str):
    """A NaN or Infinity token, as Python's JSON parser reads it for :func:`_not_json`."""


def _describe(exc: msgspec.ValidationError, cls: type[Message], raw: Any = None) -> str:
    """msgspec's error as one line that starts with the field's dotted path (``observers[0].y``);
    ``raw``: the parsed payload (``None``: unknown), to show the value the error is about."""
    text = str(exc)
    at = _AT.search(text)
    path = at["path"] if at else ""
    text = text[: at.start()] if at else text
    where = path.lstrip(".") or cls.__name__
    field = _type_at(cls, path)
    value = _value_at(raw, path)
    if text.startswith("Object missing required field"):
        return f"missing field {(path.lstrip('.') + '.' if path else '') + text.split('`')[1]!r}"
    if text.startswith("Object contains unknown field"):
        known = ", ".join(sorted(f.encode_name for f in field.fields)) if hasattr(field, "fields") else "?"
        return f"{where}: unknown field {_clip(repr(text.split('`', 1)[1][:-1]), 40)} (expected {known})"
    wrong = _WRONG_TYPE.match(text)
    got = _shown(value) if value is not _NOTHING else _GOT.get(wrong["got"], "?") if wrong else "?"
    if isinstance(field, msgspec.inspect.LiteralType):
        return f"{where} must be one of {', '.join(map(repr, field.values))}, got {got}"
    if wrong:
        want = [_KINDS.get(w, w) for w in wrong["want"].split(" | ") if w != "null"] or ["null"]
        return f"{where} must be {' or '.join(want)}, got {got}"
    if text == "Number out of range":
        interval = _interval(field)
        return f"{where} must be a finite number" + (f" in {interval}" if interval else "")
    bound = _bound(field)
    if not bound:
        return f"{where}: {_clip(text[0].lower() + text[1:], 120)}"
    sized = isinstance(value, (list, str)) and getattr(field, "pattern", None) is None
    return f"{where} must {bound}" + ("" if value is _NOTHING else f", got {len(value) if sized else got}")


def _shown(value: Any) -> str:
    """A bad value as an error message shows it: short, whatever it is (a NaN token as itself)."""
    return str(value) if isinstance(value, _Token) else _clip(repr(value), 40)


def _bound(field: Any) -> str:
    """The bound a field declares, as what it "must" do (``be in (0, 600]``); empty if none."""
    if isinstance(field, msgspec.inspect.StrType) and field.pattern is not None:
        return f"match {field.pattern}"
    if isinstance(field, msgspec.inspect.StrType) and field.max_length is not None:
        return f"have at most {field.max_length} characters"
    if isinstance(field, msgspec.inspect.ListType) and field.max_length is not None:
        return f"have at most {field.max_length} items"
    interval = _interval(field)
    return f"be in {interval}" if interval else ""


def _interval(field: Any) -> str:
    """A number field's bounds as ``[lo, hi]`` (``(`` where the bound itself is refused); empty if none."""
    if not isinstance(field, (msgspec.inspect.FloatType, msgspec.inspect.IntType)):
        return ""
    low = field.gt if field.gt is not None else field.ge
    high = field.lt if field.lt is not None else field.le
    if low is None and high is None:
        return ""
    return (f"{'(' if field.gt is not None else '['}{_number(low, '-inf')}, "
            f"{_number(high, 'inf')}{')' if field.lt is not None else ']'}")


def _number(value: float | None, unbounded: str) -> str:
    return unbounded if value is None else f"{value:.12g}"


def _type_at(cls: type[Message], path: str) -> Any:
    """The msgspec type of the field at ``path`` (``.observers[0].y``), ``Optional`` unwrapped; ``None``
    where the path leads nowhere."""
    node: Any = _type_info(cls)
    for name, index in [(m[1], m[2]) for m in _STEP.finditer(path)]:
        node = _unwrap(node)
        if name and isinstance(node, msgspec.inspect.StructType):
            node = next((f.type for f in node.fields if f.encode_name == name), None)
        elif index and isinstance(node, (msgspec.inspect.ListType, msgspec.inspect.DictType)):
            node = node.item_type if isinstance(node, msgspec.inspect.ListType) else node.value_type
        else:
            return None
    return _unwrap(node)


@functools.cache
def _type_info(cls: type[Message]) -> msgspec.inspect.Type:
    return msgspec.inspect.type_info(cls)


def _unwrap(node: Any) -> Any:
    if isinstance(node, msgspec.inspect.UnionType):
        inner = [t for t in node.types if not isinstance(t, msgspec.inspect.NoneType)]
        return inner[0] if len(inner) == 1 else node
    return node


_NOTHING = object()
"""What :func:`_value_at` finds where the payload is unknown or has nothing at the path."""


def _value_at(raw: Any, path: str) -> Any:
    if raw is None:
        return _NOTHING
    for name, index in [(m[1], m[2]) for m in _STEP.finditer(path)]:
        try:
            raw = raw[name] if name else raw[int(index)]
        except (KeyError, IndexError, TypeError, ValueError):
            return _NOTHING
    return raw


def _parsed(payload: bytes | str) -> Any:
    """The payload as plain JSON values, to show a bad one in its error; ``None`` where it does not parse."""
    try:
        return msgspec.json.decode(payload)
    except (msgspec.MsgspecError, RecursionError):
        return None


def _not_json(payload: bytes | str, cls: type[Message], exc: msgspec.DecodeError) -> str:
    """The error for a payload that is not JSON. Python's parser reads NaN and Infinity, which
    JSON has not: where it parses the payload, the field holding such a token is named."""
    try:
        raw = json.loads(payload, parse_constant=_Token)
        msgspec.convert(raw, cls)
    except msgspec.ValidationError as err:
        return _describe(err, cls, raw)
    except (ValueError, RecursionError):  # not JSON to Python either (int digit limit included)
        pass
    text = str(exc).removeprefix("JSON is malformed: ")
    return f"malformed JSON: {_clip(text[0].lower() + text[1:], 160)}"


def _clip(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


# -- JSON Schema ----------------------------------------------------------------------------------


def json_schema(groups: dict[str, tuple[type[Message], ...]], **extra: Any) -> dict[str, Any]:
    """One JSON Schema document for every message in ``groups`` (``{"requests": (PlanRequest, ...)}``):
    each group maps a message's name to its ``$ref`` under ``$defs``; each field's docstring is its
    ``description``; ``extra`` goes in at the top (``api_version``)."""
    types = [cls for group in groups.values() for cls in group]
    refs, defs = msgspec.json.schema_components(types, ref_template="#/$defs/{name}")
    for cls in _with_nested(defs, types):
        properties = defs[cls.__name__].get("properties", {})
        for name, doc in _field_docs(cls).items():
            if name in properties:
                properties[name].setdefault("description", doc)
    ref_of = dict(zip(types, refs, strict=True))
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **extra,
            **{group: {cls.__name__: ref_of[cls] for cls in members} for group, members in groups.items()},
            "$defs": defs}


def _with_nested(defs: dict[str, Any], types: list[type[Message]]) -> list[type[Message]]:
    """Every message class that ``defs`` describes: those named and those inside them."""
    seen = {cls.__name__: cls for cls in types}
    todo = list(types)
    while todo:
        for field in msgspec.structs.fields(todo.pop()):
            for inner in _classes_in(field.type):
                if inner.__name__ in defs and inner.__name__ not in seen:
                    seen[inner.__name__] = inner
                    todo.append(inner)
    return list(seen.values())


def _classes_in(tp: Any) -> list[type]:
    if isinstance(tp, type) and issubclass(tp, msgspec.Struct):
        return [tp]
    return [c for arg in typing.get_args(tp) for c in _classes_in(arg)]


@functools.cache
def _field_docs(cls: type) -> dict[str, str]:
    """``{field: docstring}``: the string literal under each annotated field of ``cls``'s body (none
    where the source is not installed)."""
    try:
        body = ast.parse(inspect.cleandoc("\n" + inspect.getsource(cls))).body[0]
    except OSError:
        return {}
    docs = {}
    for stmt, after in zip(body.body, body.body[1:], strict=False):  # type: ignore[attr-defined]
        if (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name) and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)):
            docs[stmt.target.id] = " ".join(inspect.cleandoc(after.value.value).split())
    return docs
