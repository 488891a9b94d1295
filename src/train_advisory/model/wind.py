"""Wind forecast projected on the track (the WindProfile message, as a core object)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from train_advisory.errors import InputError
from train_advisory.model.line import Chainage, Direction


@dataclass(frozen=True)
class WindProfile:
    """Along-track wind component (m/s) at positions (m) of the line's chainage, linearly
    interpolated between points and held constant beyond the first and last. The component is
    along increasing chainage: + is a tailwind for a train running towards increasing chainage,
    a headwind for one running back (:meth:`as_travelled` gives it as the train feels it)."""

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

    def as_travelled(self, chainage: Chainage) -> WindProfile:
        """The wind along the run of a line travelled as ``chainage`` says: run positions, +
        tailwind. Itself for a train running towards increasing chainage."""
        if chainage.direction is Direction.INCREASING:
            return self
        return WindProfile(np.ascontiguousarray(chainage.position_m(self.position_m)[::-1]),
                           np.ascontiguousarray(-self.along_track_mps[::-1]))

    def __call__(self, position_m):
        return np.interp(position_m, self.position_m, self.along_track_mps)


