"""Wind forecast projected on the track (the WindProfile message, as a core object)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .errors import InputError


@dataclass(frozen=True)
class WindProfile:
    """Along-track wind component (m/s, + = tailwind) at positions (m), linearly interpolated
    between points and held constant beyond the first and last."""

    position_m: np.ndarray
    along_track_mps: np.ndarray

    @staticmethod
    def calm() -> WindProfile:
        return WindProfile(np.array([0.0]), np.array([0.0]))

    @staticmethod
    def from_arrays(position_m, along_track_mps, source: str = "wind profile") -> WindProfile:
        pos = np.asarray(position_m, dtype=float)
        wind = np.asarray(along_track_mps, dtype=float)
        if pos.ndim != 1 or wind.ndim != 1 or len(pos) != len(wind):
            raise InputError(source, "along_track_mps",
                             f"must have one value per position ({len(np.atleast_1d(pos))} positions, "
                             f"{len(np.atleast_1d(wind))} values)")
        if len(pos) == 0:
            raise InputError(source, "position_m", "must hold at least one point")
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(wind))):
            raise InputError(source, "position_m" if not np.all(np.isfinite(pos)) else "along_track_mps",
                             "must be finite (NaN or infinite value)")
        if np.any(np.diff(pos) <= 0):
            i = int(np.argmax(np.diff(pos) <= 0)) + 1
            raise InputError(source, f"position_m[{i}]", "positions must be strictly increasing")
        if np.any(np.abs(wind) > 60.0):
            raise InputError(source, "along_track_mps", "a wind over 60 m/s along the track is not plausible")
        return WindProfile(pos, wind)

    def __call__(self, position_m):
        return np.interp(position_m, self.position_m, self.along_track_mps)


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
