"""The line (track) model: gradients, curves, speed limits, tunnels and stations, all in SI.

Positions are the curvilinear abscissa along the line from its origin, in metres, increasing in
the direction of travel. Every profile is a plain, immutable description; the per-car sums the
simulator needs are computed from it in :mod:`train_advisory.model.track_profile`.

Both directions: a line file describes the line in its own direction (its *chainage*, the
kilometre posts). A train running towards decreasing chainage sees the line mirrored:
:meth:`Line.in_direction` gives that line as travelled, where position ``x`` is chainage
``length_m - x``, gradients change sign, and curves, tunnels, limits and stations are mirrored.
The engine, the planners and the calibration only ever see a line as travelled (positions
increase along the run); :class:`Chainage` converts at the edges (files, messages, the display),
where positions are the line's chainage again.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import IntEnum

import numpy as np

from train_advisory.errors import InputError
from train_advisory.model.zones import LineZones, LowAdhesion

# Bounds on what a line may be, checked where lines come in (the file loaders, the simulator): the
# longest lines in service are some 2,000 km, a journey between two stops far less; every profile
# is tabulated along the line, so its length bounds the memory and time of a simulator.
MAX_LINE_LENGTH_M = 1_000_000.0
# A temporary speed restriction's limit: below walking pace (5 km/h) it is a closure, not a speed
# to plan for; 500 km/h is above any line's limit.
MIN_RESTRICTION_MPS = 5.0 / 3.6
MAX_RESTRICTION_MPS = 500.0 / 3.6


class Direction(IntEnum):
    """Which way a train runs on a line: towards increasing or decreasing chainage."""

    INCREASING = 1
    DECREASING = -1

    @staticmethod
    def of(origin_chainage_m: float, destination_chainage_m: float) -> Direction:
        """The direction from ``origin`` to ``destination`` (chainages, not equal)."""
        return Direction.INCREASING if destination_chainage_m > origin_chainage_m else Direction.DECREASING

    @property
    def label(self) -> str:
        """``increasing`` or ``decreasing``: the word files and messages use."""
        return self.name.lower()

    @staticmethod
    def from_label(text: str) -> Direction:
        return Direction[text.upper()]


@dataclass(frozen=True)
class Chainage:
    """Converts a position along the run (the engine's frame: 0 at the line end the train starts
    from, increasing along the run) to the line's chainage and back. The map is its own inverse:
    ``x`` or ``length_m - x``."""

    direction: Direction = Direction.INCREASING
    length_m: float = 0.0

    def chainage_m(self, position_m):
        """The line's chainage of run position(s) ``position_m`` (float or array)."""
        if self.direction is Direction.INCREASING:
            return position_m
        return self.length_m - position_m

    def position_m(self, chainage_m):
        """The run position of chainage(s) ``chainage_m``."""
        return self.chainage_m(chainage_m)

    def interval_m(self, start_m: float, end_m: float) -> tuple[float, float]:
        """A chainage interval ``[start_m, end_m]`` (either order) as run positions, low first."""
        a, b = self.position_m(float(start_m)), self.position_m(float(end_m))
        return (a, b) if a <= b else (b, a)

    def restriction(self, r: SpeedRestriction) -> SpeedRestriction:
        """A restriction given in chainage as one in run positions (and back: its own inverse)."""
        a, b = self.interval_m(r.start_m, r.end_m)
        return SpeedRestriction(a, b, r.limit_mps)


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

    def mirrored(self, length_m: float, sign: float = 1.0) -> StepProfile:
        """The profile seen from ``length_m`` backwards (position ``x`` -> ``length_m - x``), each
        value times ``sign``; values that start at or beyond ``length_m`` never apply and are dropped."""
        keep = self.starts_m < length_m
        starts, values = self.starts_m[keep], self.values[keep]
        ends = np.append(starts[1:], length_m)
        return StepProfile(np.ascontiguousarray((length_m - ends)[::-1]), np.ascontiguousarray(sign * values[::-1]))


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
class SpeedRestriction:
    """A temporary speed restriction (track works): at most ``limit_mps`` from ``start_m`` to
    ``end_m`` (positions of the line it is applied to, ``start_m < end_m``). The whole train obeys
    it, as every limit: the track profile keeps the train under it until its tail has left."""

    start_m: float
    end_m: float
    limit_mps: float

    def mirrored(self, length_m: float) -> SpeedRestriction:
        return SpeedRestriction(length_m - self.end_m, length_m - self.start_m, self.limit_mps)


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
    # as travelled: INCREASING when positions are the line's chainage (the line as its file
    # describes it), DECREASING when this is the line seen by a train running the other way
    direction: Direction = Direction.INCREASING
    # neutral sections, regeneration-off zones, power limits and low-adhesion stretches (run
    # positions of this line as travelled; model/zones.py)
    zones: LineZones = LineZones()

    @property
    def chainage(self) -> Chainage:
        """Run position <-> the line's chainage, for this line as travelled."""
        return Chainage(self.direction, self.length_m)

    def with_restrictions(self, restrictions: tuple[SpeedRestriction, ...] | list[SpeedRestriction]) -> Line:
        """This line with temporary speed restrictions (positions of this line): the limit is the
        lower of the line's and the restrictions' wherever one applies. Itself when there is none."""
        if not restrictions:
            return self
        cuts = [self.speed_limits.starts_m] + [np.array([r.start_m, r.end_m]) for r in restrictions]
        starts = np.unique(np.clip(np.concatenate(cuts), 0.0, self.length_m))
        starts = starts[(starts < self.length_m) | (starts == 0.0)]
        values = self.speed_limits(starts).astype(float)
        for r in restrictions:
            inside = (starts >= r.start_m) & (starts < r.end_m)
            values[inside] = np.minimum(values[inside], r.limit_mps)
        keep = np.concatenate([[True], np.diff(values) != 0.0])    # merge equal neighbours
        return replace(self, speed_limits=StepProfile(starts[keep], values[keep]))

    def with_low_adhesion(self, stretches: tuple[LowAdhesion, ...] | list[LowAdhesion]) -> Line:
        """This line with the journey's low-adhesion stretches (positions of this line; the line's
        own kept). Itself when there is none."""
        if not stretches:
            return self
        merged = tuple(sorted(self.zones.low_adhesion + tuple(stretches), key=lambda z: z.start_m))
        return replace(self, zones=replace(self.zones, low_adhesion=merged))

    def in_direction(self, direction: Direction) -> Line:
        """This line as travelled in ``direction`` (itself when it already is)."""
        if Direction(direction) is self.direction:
            return self
        L = self.length_m
        return replace(
            self,
            gradients=self.gradients.mirrored(L, -1.0),
            speed_limits=self.speed_limits.mirrored(L),
            curves=tuple(sorted((CurveSection(L - c.end_m, L - c.start_m, c.curvature_end_per_m,
                                              c.curvature_start_per_m)
                                 for c in self.curves), key=lambda c: c.start_m)),
            tunnels=tuple(sorted((Tunnel(L - t.end_m, L - t.start_m, t.cross_section_m2) for t in self.tunnels),
                                 key=lambda t: t.start_m)),
            stations=tuple(Station(st.name, L - st.position_m) for st in reversed(self.stations)),
            start_altitude_m=float(self.altitude_m(L)),
            direction=Direction(-self.direction),
            zones=self.zones.mirrored(L),
        )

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
        """A position given as metres of the line's chainage (number or numeric string) or as a
        station name, as a run position of this line as travelled."""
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
        return float(self.chainage.position_m(position_m))
