"""The line (track) model: gradients, curves, speed limits, tunnels and stations, all in SI.

Positions are the curvilinear abscissa along the line from its origin, in metres, increasing in
the direction of travel. Every profile is a plain, immutable description; the per-car sums the
simulator needs are computed from it in :mod:`train_advisory.model.track_profile`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from train_advisory.errors import InputError

# Bounds on what a line may be, checked where lines come in (the file loaders, the simulator): the
# longest lines in service are some 2,000 km, a journey between two stops far less; every profile
# is tabulated along the line, so its length bounds the memory and time of a simulator.
MAX_LINE_LENGTH_M = 1_000_000.0


@dataclass(frozen=True)
class StepProfile:
    """A piecewise-constant function of position: ``values[i]`` holds from ``starts_m[i]`` on.

    ``starts_m[0]`` is 0; before it the first value holds, after the last start the last value.
    """

    starts_m: np.ndarray
    values: np.ndarray

    def __call__(self, position_m):
        idx = np.searchsorted(self.starts_m, position_m, side="right") - 1
        return self.values[np.clip(idx, 0, len(self.values) - 1)]


@dataclass(frozen=True)
class CurveSection:
    """A curve from ``start_m`` to ``end_m``; curvature (1/m, unsigned) varies linearly between
    its two ends (constant for a circular arc, linear for a clothoid transition)."""

    start_m: float
    end_m: float
    curvature_start_per_m: float
    curvature_end_per_m: float


@dataclass(frozen=True)
class Tunnel:
    start_m: float
    end_m: float
    cross_section_m2: float | None = None  # None: not given; no tunnel drag is modelled then


@dataclass(frozen=True)
class Station:
    name: str
    position_m: float


@dataclass(frozen=True)
class Line:
    """A railway line in the direction of travel.

    ``gradients`` holds the gradient as a ratio (rise per metre run, + uphill), ``speed_limits``
    the limit in m/s. ``start_altitude_m`` only anchors altitude plots.
    """

    line_id: str
    name: str
    length_m: float
    gradients: StepProfile
    speed_limits: StepProfile
    curves: tuple[CurveSection, ...] = ()
    tunnels: tuple[Tunnel, ...] = ()
    stations: tuple[Station, ...] = ()
    start_altitude_m: float = 0.0
    source: str = field(default="", compare=False)

    def curvature_per_m(self, position_m) -> np.ndarray:
        """Unsigned curvature 1/R at ``position_m`` (0 on straight track)."""
        s = np.asarray(position_m, dtype=float)
        out = np.zeros_like(s)
        for c in self.curves:
            inside = (s >= c.start_m) & (s < c.end_m)
            if not np.any(inside):
                continue
            frac = (s[inside] - c.start_m) / max(c.end_m - c.start_m, 1e-12)
            out[inside] += c.curvature_start_per_m + frac * (c.curvature_end_per_m - c.curvature_start_per_m)
        return out

    def altitude_m(self, position_m) -> np.ndarray:
        """Altitude from integrating the gradient (sin of the slope angle) along the line."""
        s = np.asarray(position_m, dtype=float)
        starts = self.gradients.starts_m
        ratio = self.gradients.values
        sin_theta = ratio / np.sqrt(1.0 + ratio**2)
        lengths = np.diff(np.append(starts, np.inf))
        cum = np.concatenate([[0.0], np.cumsum(sin_theta[:-1] * lengths[:-1])])
        idx = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(starts) - 1)
        return self.start_altitude_m + cum[idx] + sin_theta[idx] * (s - starts[idx])

    def station(self, name: str) -> Station:
        """The station called ``name`` (case-insensitive, exact)."""
        for st in self.stations:
            if st.name.casefold() == name.casefold():
                return st
        known = ", ".join(st.name for st in self.stations) or "none"
        raise InputError(self.source or self.line_id, "stations", f"no station named {name!r} (known: {known})")

    def resolve_position(self, where: str | float) -> float:
        """A position given as metres (number or numeric string) or as a station name."""
        if isinstance(where, (int, float)):
            position_m = float(where)
        else:
            try:
                position_m = float(where)
            except ValueError:
                return self.station(where).position_m
        if not (0.0 <= position_m <= self.length_m):
            raise InputError(self.source or self.line_id, "position",
                             f"{position_m} m is outside the line (0 to {self.length_m} m)")
        return position_m
