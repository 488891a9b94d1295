"""Segment-command files: ``{start_m, segment_length_m, u}`` or a ``plan.json``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

from train_advisory.errors import InputError


def load_command_file(path: str):
    """A segment command: YAML/JSON ``{start_m, segment_length_m, u: [...]}``, or a ``plan.json``
    with ``segments: [{start_m, end_m, u}, ...]`` of equal lengths (the last may be shorter)."""
    from train_advisory.sim.simulator import SegmentCommand
    src = str(path)
    try:
        text = Path(path).read_text()
        data = json.loads(text) if src.endswith(".json") else yaml.safe_load(text)
    except OSError as exc:
        raise InputError(src, None, f"cannot read file: {exc.strerror or exc}") from exc
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise InputError(src, None, f"cannot parse: {exc}") from exc
    if not isinstance(data, dict):
        raise InputError(src, "top level", "must be a mapping")
    if "segments" in data:
        segs = data["segments"]
        if not isinstance(segs, list) or not segs:
            raise InputError(src, "segments", "must be a non-empty list")
        try:
            start = float(segs[0]["start_m"])
            length = float(segs[0]["end_m"]) - start
            u = [float(s["u"]) for s in segs]
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(src, "segments", f"each segment needs numeric start_m, end_m and u ({exc})") from exc
    else:
        for key in ("start_m", "segment_length_m", "u"):
            if key not in data:
                raise InputError(src, key, "missing key")
        start, length = data["start_m"], data["segment_length_m"]
        u = data["u"]
        if not isinstance(u, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in u):
            raise InputError(src, "u", "must be a list of numbers")
    u = np.asarray(u, dtype=float)
    if len(u) == 0 or not np.all(np.isfinite(u)) or np.any(np.abs(u) > 1):
        raise InputError(src, "u", "must be a non-empty list of finite values within [-1, 1]")
    if not (isinstance(length, (int, float)) and length > 0):
        raise InputError(src, "segment_length_m", f"must be > 0, got {length!r}")
    return SegmentCommand(float(start), float(length), u)
