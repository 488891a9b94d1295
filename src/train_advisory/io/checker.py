"""The one input checker: typed access to parsed files, raising InputError with the file and key path."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from train_advisory.errors import InputError

DOC_KEYS = {"notes", "sources", "description"}


class Checker:
    """Typed access to a parsed YAML mapping that raises InputError with the full key path."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, problem: str):
        raise InputError(self.source, key, problem)

    def mapping(self, value: Any, key: str) -> dict:
        if not isinstance(value, dict):
            self.fail(key, f"must be a mapping, got {type(value).__name__}")
        return value

    def get(self, mapping: dict, key: str, path: str, required: bool = True):
        full = f"{path}.{key}" if path else key
        if key not in mapping or mapping[key] is None:
            if required:
                self.fail(full, "missing key")
            return None
        return mapping[key]

    def number(self, value: Any, key: str, *, minimum: float | None = None, exclusive: bool = False,
               maximum: float | None = None) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"must be a number, got {type(value).__name__} {value!r}")
        x = float(value)
        if not math.isfinite(x):
            self.fail(key, f"must be finite, got {value!r}")
        if minimum is not None and (x < minimum or (exclusive and x == minimum)):
            self.fail(key, f"must be {'>' if exclusive else '>='} {minimum:g}, got {x:g}")
        if maximum is not None and x > maximum:
            self.fail(key, f"must be <= {maximum:g}, got {x:g}")
        return x

    def string(self, value: Any, key: str) -> str:
        if not isinstance(value, str) or not value.strip():
            self.fail(key, f"must be a non-empty string, got {value!r}")
        return value

    def integer(self, value: Any, key: str, minimum: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"must be an integer, got {type(value).__name__} {value!r}")
        if value < minimum:
            self.fail(key, f"must be >= {minimum}, got {value}")
        return value

    def rows(self, value: Any, key: str, widths: tuple[int, ...], required_nonempty: bool) -> list[list]:
        if not isinstance(value, list):
            self.fail(key, f"must be a list of rows, got {type(value).__name__}")
        if required_nonempty and not value:
            self.fail(key, "must have at least one row")
        for i, row in enumerate(value):
            if not isinstance(row, list) or len(row) not in widths:
                want = " or ".join(str(w) for w in widths)
                self.fail(f"{key}[{i}]", f"must be a list of {want} values, got {row!r}")
        return value

    def no_unknown_keys(self, mapping: dict, allowed: set[str], path: str):
        unknown = sorted(set(mapping) - allowed - DOC_KEYS)
        if unknown:
            where = path or "top level"
            self.fail(f"{path + '.' if path else ''}{unknown[0]}",
                      f"unknown key at {where} (allowed: {', '.join(sorted(allowed))})")


def read_yaml(path: Path) -> tuple[dict, Checker]:
    source = str(path)
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise InputError(source, None, f"cannot read file: {exc.strerror or exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(source, None, f"not valid YAML: {exc}") from exc
    check = Checker(source)
    if data is None:
        check.fail("top level", "file is empty")
    check.mapping(data, "top level")
    return data, check
