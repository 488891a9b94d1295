"""ROS 2 messages to and from the JSON objects of the rosbridge v2 protocol.

``rosidl_runtime_py`` (which has ``message_to_ordereddict``) has no wheel here, so this walks the
generated classes' ``get_fields_and_field_types()`` itself. Floats that are not finite become
``null`` (JSON has no NaN; roslibjs' ``JSON.parse`` rejects it); byte arrays become lists.

The other way (:func:`from_json`, what a client publishes) is strict, as the messages come from
outside the stack and Jazzy's generated setters check nothing by default (a wrong value only fails
deep inside ``publish``): numbers must be finite (``null``, NaN and Infinity are refused), integers
must fit their type, strings must be valid Unicode and within their bound, a
``builtin_interfaces/Time`` needs ``0 <= sec`` and ``nanosec < 10**9``. :func:`loads_strict` parses
a request: no NaN/Infinity constants, no lone surrogates, a bounded nesting depth.

:func:`to_cbor_values` is the message for rosbridge's ``compression: cbor`` (``cbor2`` encodes it).
"""

from __future__ import annotations

import array
import importlib
import json
import math

import numpy as np

PRIMITIVE_INT = {"byte", "octet", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64"}
PRIMITIVE_FLOAT = {"float", "double", "float32", "float64"}
INT_RANGE = {"byte": (0, 255), "octet": (0, 255), "char": (0, 255), "uint8": (0, 255), "int8": (-2**7, 2**7 - 1),
             "int16": (-2**15, 2**15 - 1), "uint16": (0, 2**16 - 1), "int32": (-2**31, 2**31 - 1),
             "uint32": (0, 2**32 - 1), "int64": (-2**63, 2**63 - 1), "uint64": (0, 2**64 - 1)}
FLOAT32_MAX = 3.4028234663852886e38
MAX_DEPTH = 32   # nesting of a request: the contract's messages need 6 (DiagnosticArray in a publish)
# builtin_interfaces stamps: (field, low, high) checked on top of the integer types
_STAMP_BOUNDS = {"Time": (("sec", 0, 2**31 - 1), ("nanosec", 0, 10**9 - 1)),
                 "Duration": (("sec", -2**31, 2**31 - 1), ("nanosec", 0, 10**9 - 1))}


class MessageFieldError(ValueError):
    """A JSON object that does not fit the message type; ``field`` is the dotted path."""

    def __init__(self, field: str, problem: str):
        self.field, self.problem = field, problem
        super().__init__(f"{field}: {problem}" if field else problem)


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number (numbers must be finite)")


def _unicode_problem(text: str) -> str | None:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as exc:
        return f"not valid Unicode (a lone surrogate {text[exc.start]!r} at {exc.start})"
    return None


def loads_strict(raw: str | bytes, max_depth: int = MAX_DEPTH):
    """``json.loads`` for requests from outside: ``ValueError`` (with a reason) for NaN, Infinity
    or a number too large for a float (``1e999``), a lone surrogate (``"\\ud800"``) in a string or
    key, or objects and arrays nested deeper than ``max_depth`` (never a ``RecursionError``)."""
    try:
        value = json.loads(raw, parse_constant=_no_constant)
    except RecursionError:
        raise ValueError(f"nested deeper than {max_depth} levels") from None
    stack = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, (dict, list)):
            if depth >= max_depth:
                raise ValueError(f"nested deeper than {max_depth} levels")
            if isinstance(item, dict):
                for key in item:
                    problem = _unicode_problem(key)
                    if problem:
                        raise ValueError(f"a key is {problem}")
                stack.extend((v, depth + 1) for v in item.values())
            else:
                stack.extend((v, depth + 1) for v in item)
        elif isinstance(item, str):
            problem = _unicode_problem(item)
            if problem:
                raise ValueError(f"a string is {problem}")
        elif isinstance(item, float) and not math.isfinite(item):
            raise ValueError("a number is too large for a float (numbers must be finite)")
    return value


def normalise_type(type_name: str) -> str:
    """``pkg/Name`` or ``pkg/msg/Name`` -> ``pkg/msg/Name``."""
    parts = type_name.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and parts[1] == "msg":
        return type_name.strip()
    raise ValueError(f"not a message type name: {type_name!r}")


def message_class(type_name: str):
    """``pkg/msg/Name`` (or ``pkg/Name``) -> the generated Python message class; the one lookup
    the bridge, the recorder and the bag player use."""
    pkg, _, name = normalise_type(type_name).split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _scalar_to_json(value):
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, bytes):
        return list(value)
    return value


def to_json(msg) -> dict:
    """A message as a JSON-ready dict (nested messages as dicts, arrays as lists)."""
    out = {}
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, "get_fields_and_field_types"):
            out[name] = to_json(value)
        elif isinstance(value, (list, tuple, array.array, np.ndarray)):
            out[name] = [to_json(v) if hasattr(v, "get_fields_and_field_types") else _scalar_to_json(v)
                         for v in value]
        else:
            out[name] = _scalar_to_json(value)
    return out


# CBOR (rosbridge's ``compression: cbor``): numeric arrays as RFC 8746 typed arrays, little-endian,
# with the tags rosbridge_library's cbor_conversion uses and roslibjs decodes into typed arrays;
# uint8/char/byte arrays as a byte string.
CBOR_TYPED_ARRAYS = {"uint16": (69, "<u2"), "uint32": (70, "<u4"), "uint64": (71, "<u8"), "int8": (72, "i1"),
                     "int16": (77, "<i2"), "int32": (78, "<i4"), "int64": (79, "<i8"), "float": (85, "<f4"),
                     "float32": (85, "<f4"), "double": (86, "<f8"), "float64": (86, "<f8")}
CBOR_BYTE_STRINGS = {"uint8", "char", "octet", "byte"}


def to_cbor_values(msg) -> dict:
    """A message as CBOR-ready values, as rosbridge's CBOR compression sends it: the same object as
    :func:`to_json` except that numeric arrays are typed arrays (``cbor2.CBORTag``), byte arrays
    byte strings, and floats stay floats when not finite (CBOR has NaN and Infinity)."""
    from cbor2 import CBORTag

    out = {}
    for name, type_str in msg.get_fields_and_field_types().items():
        value = getattr(msg, name)
        base, seq = _base(type_str)
        if hasattr(value, "get_fields_and_field_types"):
            out[name] = to_cbor_values(value)
        elif seq and base in CBOR_BYTE_STRINGS:
            out[name] = bytes(value) if not isinstance(value, list) else b"".join(
                v if isinstance(v, bytes) else bytes([v]) for v in value)
        elif seq and base in CBOR_TYPED_ARRAYS:
            tag, dtype = CBOR_TYPED_ARRAYS[base]
            out[name] = CBORTag(tag, np.asarray(value, dtype=dtype).tobytes())
        elif seq:
            out[name] = [to_cbor_values(v) if hasattr(v, "get_fields_and_field_types") else _scalar_to_cbor(v)
                         for v in value]
        else:
            out[name] = _scalar_to_cbor(value)
    return out


def _scalar_to_cbor(value):
    if isinstance(value, (float, np.floating)):
        return float(value)
    return _scalar_to_json(value)


def _base(type_str: str) -> tuple[str, bool]:
    """('float64', is_sequence) from 'sequence<double>', 'double[3]', 'double'."""
    t = type_str
    if t.startswith("sequence<"):
        return t[len("sequence<"):].split(",")[0].rstrip(">"), True
    if "[" in t:
        return t.split("[")[0], True
    return t, False


def _length_bound(type_str: str) -> tuple[int | None, bool]:
    """(bound, exact) of a sequence or array type: 'sequence<double, 5>' -> (5, False),
    'double[3]' -> (3, True), 'double[<=4]' -> (4, False), unbounded -> (None, False)."""
    if type_str.startswith("sequence<") and "," in type_str:
        return int(type_str.rsplit(",", 1)[1].strip(" >")), False
    if type_str.endswith("]") and "[" in type_str:
        inside = type_str[type_str.rindex("[") + 1:-1]
        if inside.startswith("<="):
            return int(inside[2:]), False
        if inside:
            return int(inside), True
    return None, False


def _type_name(value) -> str:
    return "null" if value is None else type(value).__name__


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:20]}...({len(text)} characters)"


def _convert_scalar(base: str, value, field: str):
    if base in PRIMITIVE_FLOAT:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise MessageFieldError(field, f"must be a number, got {_type_name(value)}")
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            raise MessageFieldError(field, f"must be a finite number, got {_short(value)}")
        if base in ("float", "float32") and abs(number) > FLOAT32_MAX:
            raise MessageFieldError(field, f"{_short(value)} is out of the range of a float32")
        return number
    if base in PRIMITIVE_INT:
        if isinstance(value, bool) or not isinstance(value, int):
            raise MessageFieldError(field, f"must be an integer, got {_type_name(value)}")
        low, high = INT_RANGE[base]
        if not low <= value <= high:
            raise MessageFieldError(field, f"{_short(value)} is out of the range of a {base} [{low}, {high}]")
        return bytes([value]) if base in ("byte", "octet") else value   # rclpy's byte and octet are bytes
    if base == "boolean":
        if not isinstance(value, bool):
            raise MessageFieldError(field, f"must be true or false, got {_type_name(value)}")
        return value
    if base.startswith("string") or base.startswith("wstring"):
        if not isinstance(value, str):
            raise MessageFieldError(field, f"must be a string, got {_type_name(value)}")
        problem = _unicode_problem(value)
        if problem:
            raise MessageFieldError(field, problem)
        if "<=" in base and len(value) > int(base.split("<=", 1)[1]):
            raise MessageFieldError(field, f"longer than {base.split('<=', 1)[1]} characters")
        return value
    return None  # a nested message


def from_json(cls, data, path: str = ""):
    """Build a message of class ``cls`` from a JSON object; missing fields keep their defaults,
    unknown fields, wrong types and values out of range raise :class:`MessageFieldError`."""
    if not isinstance(data, dict):
        raise MessageFieldError(path, f"must be an object, got {_type_name(data)}")
    msg = cls()
    fields = msg.get_fields_and_field_types()
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise MessageFieldError(f"{path}{unknown[0]}", f"unknown field of {cls.__name__}")
    for name, value in data.items():
        full = f"{path}{name}"
        base, seq = _base(fields[name])
        nested = "/" in base
        nested_cls = message_class(base) if nested else None
        try:
            if seq:
                if not isinstance(value, list):
                    raise MessageFieldError(full, f"must be a list, got {_type_name(value)}")
                bound, exact = _length_bound(fields[name])
                if bound is not None and (len(value) != bound if exact else len(value) > bound):
                    raise MessageFieldError(full, f"must have {'' if exact else 'at most '}{bound} items, "
                                                  f"got {len(value)}")
                if nested:
                    items = [from_json(nested_cls, v, f"{full}[{i}].") for i, v in enumerate(value)]
                else:
                    items = [_convert_scalar(base, v, f"{full}[{i}]") for i, v in enumerate(value)]
                    if base in ("byte", "octet"):
                        items = b"".join(items)
                setattr(msg, name, items)
            elif nested:
                setattr(msg, name, from_json(nested_cls, value, f"{full}."))
            else:
                setattr(msg, name, _convert_scalar(base, value, full))
        except MessageFieldError:
            raise
        except (AssertionError, TypeError, ValueError) as exc:  # the generated setters, where they check
            raise MessageFieldError(full, f"not accepted ({exc})") from exc
    if cls.__module__.startswith("builtin_interfaces.") and cls.__name__ in _STAMP_BOUNDS:
        for name, low, high in _STAMP_BOUNDS[cls.__name__]:
            value = getattr(msg, name)
            if not low <= value <= high:
                raise MessageFieldError(f"{path}{name}", f"must be in [{low}, {high}] for a "
                                                          f"builtin_interfaces/{cls.__name__}, got {value}")
    return msg
