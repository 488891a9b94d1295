"""Wind files: YAML or JSON with ``position_m`` and ``along_track_mps``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import yaml

from train_advisory.errors import InputError
from train_advisory.model.wind import WindProfile


def load_wind(path: str | Path) -> WindProfile:
    """Load a wind file: YAML or JSON with lists ``position_m`` and ``along_track_mps``."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(str(path), None, f"cannot read file: {exc.strerror or exc}") from exc
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise InputError(str(path), None, f"cannot parse: {exc}") from exc
    if not isinstance(data, dict):
        raise InputError(str(path), "top level", "must be a mapping with position_m and along_track_mps")
    for key in ("position_m", "along_track_mps"):
        if key not in data:
            raise InputError(str(path), key, "missing key")
        if not isinstance(data[key], list) or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in data[key]):
            raise InputError(str(path), key, "must be a list of numbers")
    if any(isinstance(x, float) and math.isnan(x) for x in data["position_m"]):
        raise InputError(str(path), "position_m", "must be finite (NaN value)")
    return WindProfile.from_arrays(data["position_m"], data["along_track_mps"], str(path))
