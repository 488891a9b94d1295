"""Full message definitions (``ros2msg`` text) of the stack's topic types, for clients that decode
messages themselves: rosbridge's ``/rosapi/topics_and_raw_types`` (``typedefs_full_text``) and the
Foxglove WebSocket endpoint's channel schemas.

The form is the one rosapi, ``ros2 bag record`` (MCAP) and Foxglove use: the type's own ``.msg``
text, then each type it depends on (depth first, each once) after a separator line::

    <Advice.msg>
    ================================================================================
    MSG: std_msgs/Header
    <Header.msg>
    ================================================================================
    MSG: builtin_interfaces/Time
    <Time.msg>

The ``.msg`` text is read from where the interface is installed (``share/<pkg>/msg/<Name>.msg``
under this Python's prefix or an ``AMENT_PREFIX_PATH`` entry; the project's own from the bundled
``data/msg``); the dependencies come from the generated class (``get_fields_and_field_types``), so
they are exactly what rclpy serialises. A type with no ``.msg`` file installed (an ``.idl``-only
interface) gets a definition written from the class's fields, without comments or constants.
"""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path

from train_advisory.io import resources
from train_advisory.io.topics import MSG_PACKAGE
from train_advisory.ros.msg_json import message_class, normalise_type

SEPARATOR = "=" * 80
# rosidl's names of the primitive types (what get_fields_and_field_types says) -> .msg syntax
_IDL_TO_MSG = {"boolean": "bool", "octet": "byte", "double": "float64", "float": "float32", "char": "char",
               "int8": "int8", "uint8": "uint8", "int16": "int16", "uint16": "uint16", "int32": "int32",
               "uint32": "uint32", "int64": "int64", "uint64": "uint64", "string": "string", "wstring": "wstring"}


def _msg_file(type_name: str) -> Path | None:
    pkg, _, name = normalise_type(type_name).split("/")
    candidates = []
    if pkg == MSG_PACKAGE:
        candidates.append(resources.msg_dir() / f"{name}.msg")
    prefixes = [sys.prefix, *[p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]]
    candidates += [Path(p) / "share" / pkg / "msg" / f"{name}.msg" for p in prefixes]
    return next((c for c in candidates if c.is_file()), None)


def _element(type_str: str) -> tuple[str, str]:
    """('pkg/Name' or a primitive, the array suffix in .msg syntax) of a field type."""
    if type_str.startswith("sequence<"):
        inner = type_str[len("sequence<"):-1]
        base, _, bound = inner.partition(",")
        return base.strip(), f"[<={bound.strip()}]" if bound else "[]"
    if type_str.endswith("]") and "[" in type_str:
        base, _, size = type_str[:-1].partition("[")
        return base, f"[{size}]"
    return type_str, ""


def dependencies(type_name: str) -> list[str]:
    """The message types a type's fields use directly (``pkg/Name``), in field order, each once."""
    out = []
    for type_str in message_class(type_name).get_fields_and_field_types().values():
        base, _ = _element(type_str)
        if "/" in base and base not in out:
            out.append(base)
    return out


def _synthesised(type_name: str) -> str:
    lines = []
    for field, type_str in message_class(type_name).get_fields_and_field_types().items():
        base, suffix = _element(type_str)
        bound = ""
        if base.startswith(("string<", "wstring<")):
            base, bound = base.split("<", 1)[0], "<=" + base.split("<=", 1)[1].rstrip(">")
        lines.append(f"{_IDL_TO_MSG.get(base, base)}{bound}{suffix} {field}")
    return "\n".join(lines) + "\n"


@functools.cache
def definition(type_name: str) -> str:
    """One type's own definition: its installed ``.msg`` text (or one written from its fields)."""
    path = _msg_file(type_name)
    return path.read_text(encoding="utf-8") if path is not None else _synthesised(type_name)


@functools.cache
def full_text(type_name: str) -> str:
    """The type's definition with every type it depends on appended (the ``ros2msg`` schema)."""
    root = normalise_type(type_name)
    pkg, _, name = root.split("/")
    seen = {f"{pkg}/{name}"}
    text = definition(root)
    stack = list(reversed(dependencies(root)))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.add(dep)
        body = definition(dep)
        text = text.rstrip("\n") + f"\n{SEPARATOR}\nMSG: {dep}\n{body}"
        stack.extend(reversed(dependencies(dep)))
    return text
