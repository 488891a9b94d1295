"""ROS 2 messages to and from the JSON objects of the rosbridge v2 protocol.

``rosidl_runtime_py`` (which has ``message_to_ordereddict``) has no wheel here, so this walks the
generated classes' ``get_fields_and_field_types()`` itself. Floats that are not finite become
``null`` (JSON has no NaN; roslibjs' ``JSON.parse`` rejects it); byte arrays become lists.
"""

from __future__ import annotations

import array
import importlib
import math

import numpy as np

PRIMITIVE_INT = {"byte", "octet", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64"}
PRIMITIVE_FLOAT = {"float", "double", "float32", "float64"}


class MessageFieldError(ValueError):
    """A JSON object that does not fit the message type; ``field`` is the dotted path."""

    def __init__(self, field: str, problem: str):
        self.field, self.problem = field, problem
        super().__init__(f"{field}: {problem}" if field else problem)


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


def _base(type_str: str) -> tuple[str, bool]:
    """('float64', is_sequence) from 'sequence<double>', 'double[3]', 'double'."""
    t = type_str
    if t.startswith("sequence<"):
        return t[len("sequence<"):].split(",")[0].rstrip(">"), True
    if "[" in t:
        return t.split("[")[0], True
    return t, False


def _convert_scalar(base: str, value, field: str):
    if base in PRIMITIVE_FLOAT:
        if value is None:
            return math.nan
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise MessageFieldError(field, f"must be a number, got {type(value).__name__}")
        return float(value)
    if base in PRIMITIVE_INT:
        if isinstance(value, bool) or not isinstance(value, int):
            raise MessageFieldError(field, f"must be an integer, got {type(value).__name__}")
        return value
    if base == "boolean":
        if not isinstance(value, bool):
            raise MessageFieldError(field, f"must be true or false, got {type(value).__name__}")
        return value
    if base.startswith("string") or base.startswith("wstring"):
        if not isinstance(value, str):
            raise MessageFieldError(field, f"must be a string, got {type(value).__name__}")
        return value
    return None  # a nested message


def from_json(cls, data, path: str = ""):
    """Build a message of class ``cls`` from a JSON object; missing fields keep their defaults,
    unknown fields and wrong types raise :class:`MessageFieldError`."""
    if not isinstance(data, dict):
        raise MessageFieldError(path, f"must be an object, got {type(data).__name__}")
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
                    raise MessageFieldError(full, f"must be a list, got {type(value).__name__}")
                if nested:
                    items = [from_json(nested_cls, v, f"{full}[{i}].") for i, v in enumerate(value)]
                else:
                    items = [_convert_scalar(base, v, f"{full}[{i}]") for i, v in enumerate(value)]
                setattr(msg, name, items)
            elif nested:
                setattr(msg, name, from_json(nested_cls, value, f"{full}."))
            else:
                setattr(msg, name, _convert_scalar(base, value, full))
        except MessageFieldError:
            raise
        except (AssertionError, TypeError, ValueError) as exc:  # the generated setters check ranges
            raise MessageFieldError(full, f"not accepted ({exc})") from exc
    return msg
