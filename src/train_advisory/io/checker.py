"""The one input checker: every file the program reads goes through :func:`read_input`, and every
value through a :class:`Checker` (or a :class:`Section` of one), which raise
:class:`~train_advisory.errors.InputError` naming the file, the key path and the problem.

    data, check = read_input(path)                       # YAML, or JSON for *.json
    top = check.section(data, "", {"nodes", "grace_s"})  # unknown keys are errors
    grace = top.number("grace_s", 5.0, minimum=0.0)      # optional, with a default
    for node in top.sections("nodes", {"name", "command"}, nonempty=True):
        name = node.string("name")                       # required: "nodes[0].name: missing key"

Key paths are dotted, with list indices in brackets (``nodes[2].command``). A key given as
``null`` counts as absent. ``notes``, ``sources`` and ``description`` are accepted in every
mapping for documentation.

YAML is read as YAML 1.2 (ruamel.yaml's pure-Python safe loader, :func:`load_yaml_text`):
``8.8e6`` and ``1e3`` are numbers, only ``true``/``false`` are booleans (``yes``, ``no``, ``on``,
``off`` are strings), ``0o17`` is octal and ``017`` is 17, and a key given twice in one mapping is
an error naming the key and both lines. Values are plain Python types (dict, list, str, int, float,
bool, None; a date for an unquoted ``2024-01-01``). :func:`dump_yaml_text` writes YAML that a 1.2
and a 1.1 reader read back the same.

Bounded: a file is UTF-8 text of at most ``MAX_INPUT_BYTES``; YAML aliases (``*name``) are refused
(an alias bomb of a kilobyte expands to gigabytes; no input file needs them), and so is nesting
deeper than ``MAX_DEPTH``; a value shown in a message is cut to ``MAX_SHOWN`` characters, and the
whole message stays one line.
"""

from __future__ import annotations

import json
import math
import re
import reprlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any, NoReturn

import yaml
from ruamel.yaml import YAML
from ruamel.yaml.composer import Composer, ComposerError
from ruamel.yaml.constructor import SafeConstructor
from ruamel.yaml.error import MarkedYAMLError, YAMLError
from ruamel.yaml.events import AliasEvent
from ruamel.yaml.nodes import ScalarNode

from train_advisory.errors import InputError

DOC_KEYS = {"notes", "sources", "description"}
MAX_INPUT_BYTES = 32 * 1024 * 1024   # the largest bundled input is a few hundred kB
MAX_DEPTH = 64                       # nesting of mappings and lists
MAX_SHOWN = 200                      # characters of a value quoted in a message
MAX_KEY_SHOWN = 200                  # characters of a key path in a message
MAX_PROBLEM = 600                    # characters of a problem


class _Repr(reprlib.Repr):
    """``repr`` that stops early on big values (a long list is not formatted to be cut)."""

    def __init__(self):
        super().__init__()
        self.maxlevel, self.maxlist, self.maxtuple, self.maxdict, self.maxset = 3, 8, 8, 6, 6
        self.maxstring, self.maxlong, self.maxother = MAX_SHOWN, 60, MAX_SHOWN


_REPR = _Repr()


def shown(value: Any) -> str:
    """``repr(value)`` for a message: at most about ``MAX_SHOWN`` characters, on one line."""
    return _cut(_one_line(_REPR.repr(value)), MAX_SHOWN)


def _one_line(text: str) -> str:
    return text.replace("\r", " ").replace("\n", " ")


def _cut(text: str, limit: int) -> str:
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


class _BoundedComposer(Composer):
    """ruamel.yaml's composer without aliases, with a nesting limit, and refusing a key given twice
    in one mapping (naming its key path and both lines)."""

    def compose_node(self, parent, index):
        if self.parser.check_event(AliasEvent):
            event = self.parser.peek_event()
            raise ComposerError(None, None,
                                f"aliases are not accepted (*{_cut(str(event.anchor), 40)}): write the value out",
                                event.start_mark)
        if not hasattr(self, "_path"):
            self._path = []
        # index: the key node of a mapping value, the position of a list item, None for a key
        self._path.append(f"[{index}]" if isinstance(index, int) else
                          str(index.value) if isinstance(index, ScalarNode) else "?" if index is not None else None)
        try:
            if len(self._path) > MAX_DEPTH:
                raise ComposerError(None, None, f"nested deeper than {MAX_DEPTH} levels",
                                    self.parser.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._path.pop()

    def compose_mapping_node(self, anchor):
        node = super().compose_mapping_node(anchor)
        seen = {}
        for key_node, _ in node.value:
            if isinstance(key_node, ScalarNode):
                first = seen.setdefault((key_node.tag, key_node.value), key_node)
                if first is not key_node:
                    raise _DuplicateKey(_key_path([*self._path, key_node.value]),
                                        first.start_mark.line + 1, key_node.start_mark.line + 1)
        return node


def _key_path(pieces) -> str:
    """``["nodes", "[2]", "name"]`` as ``nodes[2].name`` (keys of keys, None, are left out)."""
    out = ""
    for piece in pieces:
        if piece is not None:
            out += piece if piece.startswith("[") or not out else f".{piece}"
    return out


class _DuplicateKey(YAMLError):
    def __init__(self, path: str, first_line: int, line: int):
        super().__init__(path)
        self.path, self.first_line, self.line = path, first_line, line


class _StrictConstructor(SafeConstructor):
    """The safe constructor (plain dict, list, str, int, float, bool, None), refusing keys that are
    equal only once constructed (``1`` and ``0x1``); the composer refuses the same key written twice."""

    def check_mapping_key(self, node, key_node, mapping, key, value):
        if key in mapping:
            raise MarkedYAMLError("while constructing a mapping", node.start_mark,
                                  f"duplicate key {shown(key)}: give each key once", key_node.start_mark)
        return True


def _yaml12() -> YAML:
    y = YAML(typ="safe", pure=True)   # pure: the C (libyaml) parser would be YAML 1.1
    y.Composer, y.Constructor = _BoundedComposer, _StrictConstructor
    y.allow_duplicate_keys = False
    return y


def _depth_ok(value: Any, limit: int = MAX_DEPTH) -> bool:
    """JSON nesting within ``limit`` (iteratively: no recursion on a hostile file)."""
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, (dict, list)):
            if depth > limit:
                return False
            stack.extend((v, depth + 1) for v in (item.values() if isinstance(item, dict) else item))
    return True


def load_yaml_text(text: str, source: str = "<text>"):
    """YAML text as read for an input file: YAML 1.2, safe (plain Python types), no aliases,
    bounded nesting, no duplicate keys. The one YAML reader of the program (:func:`read_input`
    calls it). Raises ``InputError(source, None, "not valid YAML: ...")``."""
    try:
        return _yaml12().load(text)
    except _DuplicateKey as exc:
        lines = f"twice on line {exc.line}" if exc.first_line == exc.line else \
            f"on line {exc.first_line} and again on line {exc.line}"
        raise InputError(source, _cut(_one_line(exc.path), MAX_KEY_SHOWN) or None,
                         f"duplicate key: given {lines} (give each key once)") from exc
    except YAMLError as exc:
        raise InputError(source, None, f"not valid YAML: {_yaml_problem(exc)}") from exc
    except (RecursionError, MemoryError) as exc:
        raise InputError(source, None, "not valid YAML: nested too deeply or too large") from exc


class _Dumper(yaml.SafeDumper):
    """PyYAML's safe dumper that also quotes strings a YAML 1.2 reader would take for numbers
    (``"1e3"``, ``"8.8e6"``, ``"0o17"``): what it writes reads back the same with 1.1 and 1.2."""


_Dumper.add_implicit_resolver("tag:yaml.org,2002:float",
                              re.compile(r"^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?$"),
                              list("-+.0123456789"))
_Dumper.add_implicit_resolver("tag:yaml.org,2002:int", re.compile(r"^0o[0-7]+$"), ["0"])


def dump_yaml_text(data, **options) -> str:
    """``data`` (plain types) as YAML text (PyYAML's ``safe_dump`` options, ``sort_keys=False``
    by default) that reads back unchanged through :func:`load_yaml_text`."""
    options.setdefault("sort_keys", False)
    return yaml.dump(data, Dumper=_Dumper, **options)


class _Required:
    def __repr__(self):
        return "REQUIRED"


REQUIRED: Any = _Required()   # the default of an accessor whose key must be given


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _kind(value: Any) -> str:
    return "null" if value is None else type(value).__name__


def read_input(path: str | Path, fmt: str | None = None) -> tuple[dict, Checker]:
    """Read an input file: JSON if ``fmt == "json"`` or (``fmt`` None) the name ends in ``.json``,
    YAML otherwise. Returns the top-level mapping and a :class:`Checker` for the file.

    Errors (``InputError``, source = the path): ``cannot read file: ...``, ``not valid YAML: ...``
    or ``not valid JSON: ...``, ``top level: file is empty``, ``top level: must be a mapping``."""
    source = str(path)
    fmt = fmt or ("json" if source.lower().endswith(".json") else "yaml")
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_INPUT_BYTES + 1)
    except OSError as exc:
        raise InputError(source, None, f"cannot read file: {exc.strerror or exc}") from exc
    if len(raw) > MAX_INPUT_BYTES:
        raise InputError(source, None, f"cannot read file: larger than {MAX_INPUT_BYTES // 2**20} MiB")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise InputError(source, None, f"cannot read file: not UTF-8 text (byte 0x{raw[exc.start]:02x} on line "
                                       f"{line}, offset {exc.start})") from exc
    check = Checker(source)
    if not text.strip():
        check.fail("top level", "file is empty")
    if fmt == "json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(source, None, f"not valid JSON: {_cut(str(exc), MAX_PROBLEM)}") from exc
        except (RecursionError, MemoryError) as exc:
            raise InputError(source, None, "not valid JSON: nested too deeply or too large") from exc
    else:
        data = load_yaml_text(text, source)
    if fmt == "json" and not _depth_ok(data):
        check.fail("top level", f"nested deeper than {MAX_DEPTH} levels")
    if data is None:
        check.fail("top level", "file is empty")
    check.mapping(data, "top level")
    return data, check


def _yaml_problem(exc: YAMLError) -> str:
    """ruamel.yaml's multi-line message as one line: the problem and where (messages stay one line)."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None)
    if problem and mark is not None:
        context = getattr(exc, "context", None)
        text = f"{context}: {problem}" if context else problem
        return f"{_cut(' '.join(text.split()), MAX_PROBLEM)} (line {mark.line + 1}, column {mark.column + 1})"
    return _cut(" ".join(str(exc).split()), MAX_PROBLEM)


class Checker:
    """Typed checks of values read from one file (``source``); each raises InputError with the
    full key path. The ``key`` argument is that path (``"davis.a_n"``, ``"gradients[3][1]"``)."""

    def __init__(self, source: str):
        self.source = str(source)

    def fail(self, key: str | None, problem: str) -> NoReturn:
        """Raise the InputError; the key and the problem are cut to one bounded line."""
        key = None if key is None else _cut(_one_line(str(key)), MAX_KEY_SHOWN)
        raise InputError(self.source, key, _cut(_one_line(str(problem)), MAX_PROBLEM))

    # --- single values -------------------------------------------------------------------------
    def mapping(self, value: Any, key: str) -> dict:
        if not isinstance(value, dict):
            self.fail(key, f"must be a mapping, got {_kind(value)}")
        return value

    def get(self, mapping: dict, key: str, path: str, required: bool = True):
        """``mapping[key]``, or None when absent or null (``missing key`` if ``required``)."""
        if key not in mapping or mapping[key] is None:
            if required:
                self.fail(_join(path, key), "missing key")
            return None
        return mapping[key]

    def number(self, value: Any, key: str, *, minimum: float | None = None, exclusive: bool = False,
               maximum: float | None = None) -> float:
        """A finite int or float (not a bool) within ``[minimum, maximum]`` (``exclusive``: ``> minimum``)."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"must be a number, got {_kind(value)} {shown(value)}")
        x = float(value)
        if not math.isfinite(x):
            self.fail(key, f"must be finite, got {shown(value)}")
        if minimum is not None and (x < minimum or (exclusive and x == minimum)):
            self.fail(key, f"must be {'>' if exclusive else '>='} {minimum:g}, got {x:g}")
        if maximum is not None and x > maximum:
            self.fail(key, f"must be <= {maximum:g}, got {x:g}")
        return x

    def integer(self, value: Any, key: str, minimum: int | None = None, maximum: int | None = None) -> int:
        """An int (not a bool, not 2.0) within ``[minimum, maximum]``."""
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"must be an integer, got {_kind(value)} {shown(value)}")
        if minimum is not None and value < minimum:
            self.fail(key, f"must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            self.fail(key, f"must be <= {maximum}, got {value}")
        return value

    def boolean(self, value: Any, key: str) -> bool:
        """``true`` or ``false`` (not 0/1, not ``"yes"``)."""
        if not isinstance(value, bool):
            self.fail(key, f"must be true or false, got {_kind(value)} {shown(value)}")
        return value

    def string(self, value: Any, key: str) -> str:
        """A non-empty string."""
        if not isinstance(value, str) or not value.strip():
            self.fail(key, f"must be a non-empty string, got {shown(value)}")
        return value

    def choice(self, value: Any, key: str, choices: Iterable[str]) -> str:
        """One of ``choices`` (exact spelling)."""
        choices = tuple(choices)
        if not isinstance(value, str) or value not in choices:
            self.fail(key, f"must be one of {', '.join(choices)}, got {shown(value)}")
        return value

    # --- lists and mappings --------------------------------------------------------------------
    def list(self, value: Any, key: str, *, nonempty: bool = False, what: str = "values") -> list:
        """A list (``nonempty``: with at least one item); ``what`` names the items in the message."""
        if not isinstance(value, list) or (nonempty and not value):
            self.fail(key, f"must be a {'non-empty ' if nonempty else ''}list of {what}, got {shown(value)}")
        return value

    def numbers(self, value: Any, key: str, *, nonempty: bool = False, minimum: float | None = None,
                exclusive: bool = False, maximum: float | None = None) -> list[float]:
        """A list of finite numbers, each within the bounds."""
        items = self.list(value, key, nonempty=nonempty, what="numbers")
        out = []
        for i, x in enumerate(items):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                self.fail(f"{key}[{i}]", f"must be a list of numbers: item {i} is {_kind(x)} {shown(x)}")
            out.append(self.number(x, f"{key}[{i}]", minimum=minimum, exclusive=exclusive, maximum=maximum))
        return out

    def strings(self, value: Any, key: str, *, nonempty: bool = False) -> list[str]:
        """A list of strings (each may be empty: command-line arguments can be)."""
        items = self.list(value, key, nonempty=nonempty, what="strings")
        for i, x in enumerate(items):
            if not isinstance(x, str):
                self.fail(f"{key}[{i}]", f"must be a {'non-empty ' if nonempty else ''}list of strings: "
                                         f"item {i} is {_kind(x)} {shown(x)} (quote it)")
        return items

    def string_map(self, value: Any, key: str) -> dict[str, str]:
        """A mapping of strings to strings (``{ROS_DOMAIN_ID: "42"}``)."""
        m = self.mapping(value, key)
        for k, v in m.items():
            if not isinstance(k, str) or not k:
                self.fail(key, f"keys must be non-empty strings, got {shown(k)}")
            if not isinstance(v, str):
                self.fail(_join(key, k),
                          f"must be a string, got {_kind(v)} {shown(v)} (quote it: \"{_cut(str(v), 40)}\")")
        return m

    def rows(self, value: Any, key: str, widths: tuple[int, ...], required_nonempty: bool) -> list[list]:
        """A list of rows (lists) of one of the ``widths``."""
        if not isinstance(value, list):
            self.fail(key, f"must be a list of rows, got {_kind(value)}")
        if required_nonempty and not value:
            self.fail(key, "must have at least one row")
        for i, row in enumerate(value):
            if not isinstance(row, list) or len(row) not in widths:
                want = " or ".join(str(w) for w in widths)
                self.fail(f"{key}[{i}]", f"must be a list of {want} values, got {shown(row)}")
        return value

    def no_unknown_keys(self, mapping: dict, allowed: Iterable[str], path: str):
        """Fail on the first key (sorted) that is neither in ``allowed`` nor a documentation key."""
        allowed = set(allowed)
        unknown = sorted((k for k in mapping if k not in allowed and k not in DOC_KEYS), key=str)
        if unknown:
            where = path or "top level"
            self.fail(_join(path, str(unknown[0])),
                      f"unknown key at {where} (allowed: {', '.join(sorted(allowed))})")

    def section(self, value: Any, path: str, allowed: Iterable[str] | None) -> Section:
        """``value`` as a mapping whose keys are all in ``allowed`` (None: any key), for keyed access."""
        where = path or "top level"
        m = self.mapping(value, where)
        if allowed is not None:
            self.no_unknown_keys(m, allowed, path)
        return Section(self, m, path)


class Section:
    """One mapping of a file, at key path ``path``; its accessors take the key and a default.

    Without a default (``REQUIRED``) an absent or null key is ``<path>.<key>: missing key``; with
    one, an absent or null key gives the default as it is (``None`` included), unchecked."""

    def __init__(self, check: Checker, data: dict, path: str = ""):
        self.check, self.data, self.path = check, data, path

    def key(self, name: str) -> str:
        return _join(self.path, name)

    def has(self, name: str) -> bool:
        return self.data.get(name) is not None

    def raw(self, name: str, default: Any = REQUIRED) -> Any:
        if self.has(name):
            return self.data[name]
        if default is REQUIRED:
            self.check.fail(self.key(name), "missing key")
        return default

    def _get(self, name, default, convert):
        if not self.has(name):
            return self.raw(name, default)
        return convert(self.data[name], self.key(name))

    def number(self, name: str, default: Any = REQUIRED, **bounds) -> float:
        return self._get(name, default, lambda v, k: self.check.number(v, k, **bounds))

    def integer(self, name: str, default: Any = REQUIRED, minimum: int | None = None,
                maximum: int | None = None) -> int:
        return self._get(name, default, lambda v, k: self.check.integer(v, k, minimum, maximum))

    def boolean(self, name: str, default: Any = REQUIRED) -> bool:
        return self._get(name, default, self.check.boolean)

    def string(self, name: str, default: Any = REQUIRED) -> str:
        return self._get(name, default, self.check.string)

    def choice(self, name: str, choices: Iterable[str], default: Any = REQUIRED) -> str:
        return self._get(name, default, lambda v, k: self.check.choice(v, k, choices))

    def list(self, name: str, default: Any = REQUIRED, *, nonempty: bool = False, what: str = "values") -> list:
        return self._get(name, default, lambda v, k: self.check.list(v, k, nonempty=nonempty, what=what))

    def numbers(self, name: str, default: Any = REQUIRED, *, nonempty: bool = False, **bounds) -> list[float]:
        return self._get(name, default, lambda v, k: self.check.numbers(v, k, nonempty=nonempty, **bounds))

    def strings(self, name: str, default: Any = REQUIRED, *, nonempty: bool = False) -> list[str]:
        return self._get(name, default, lambda v, k: self.check.strings(v, k, nonempty=nonempty))

    def string_map(self, name: str, default: Any = REQUIRED) -> dict[str, str]:
        return self._get(name, default, self.check.string_map)

    def section(self, name: str, allowed: Iterable[str] | None, required: bool = True) -> Section:
        """The mapping under ``name`` (optional: an absent key gives an empty section)."""
        if not self.has(name):
            self.raw(name, REQUIRED if required else None)
            return Section(self.check, {}, self.key(name))
        return self.check.section(self.data[name], self.key(name), allowed)

    def sections(self, name: str, allowed: Iterable[str] | None, default: Any = REQUIRED, *,
                 nonempty: bool = False, what: str = "mappings") -> list[Section]:
        """The list of mappings under ``name``, as sections ``name[i]``."""
        items = self.list(name, default, nonempty=nonempty, what=what)
        if items is None:
            return []
        return [self.check.section(item, f"{self.key(name)}[{i}]", allowed) for i, item in enumerate(items)]

    def no_unknown_keys(self, allowed: Iterable[str]):
        self.check.no_unknown_keys(self.data, allowed, self.path)
