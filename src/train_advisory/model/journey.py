"""A journey: from one position of a line to a stop at another, in a scheduled running time."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from train_advisory.errors import InputError
from train_advisory.model.line import Direction, Line, SpeedRestriction

MAX_RUNNING_TIME_S = 24 * 3600.0   # a scheduled running time (the files, the command line)


@dataclass(frozen=True)
class Route:
    """A run over a line between two places: the line as travelled (:meth:`Line.in_direction`)
    and the origin and destination as run positions on it (``origin_m < destination_m``). Its
    ``line.chainage`` converts run positions back to the line's chainage."""

    line: Line
    origin_m: float
    destination_m: float

    @property
    def direction(self) -> Direction:
        return self.line.direction

    @property
    def origin_chainage_m(self) -> float:
        return float(self.line.chainage.chainage_m(self.origin_m))

    @property
    def destination_chainage_m(self) -> float:
        return float(self.line.chainage.chainage_m(self.destination_m))


def route_between(line: Line, origin: str | float, destination: str | float, source: str = "journey",
                  field: str | None = "to", restrictions: tuple[SpeedRestriction, ...] = (),
                  restrictions_field: str = "temporary_speed_restrictions") -> Route:
    """The route from ``origin`` to ``destination`` (stations or chainages in metres) on ``line``,
    in whichever direction they lie: towards decreasing chainage the line is mirrored. The
    temporary speed ``restrictions`` (chainage) lower the line's limits first."""
    to_chainage = line.chainage.chainage_m
    o, d = float(to_chainage(line.resolve_position(origin))), float(to_chainage(line.resolve_position(destination)))
    if d == o:
        raise InputError(source, field, f"destination {d:g} m is the origin: a journey needs two places")
    base = line.in_direction(Direction.INCREASING)
    for i, r in enumerate(restrictions):
        if not (0.0 <= r.start_m < r.end_m <= base.length_m):
            raise InputError(source, f"{restrictions_field}[{i}]",
                             f"{r.start_m:g} to {r.end_m:g} m is not a stretch of the line (0 to {base.length_m:g} m, "
                             "start_m < end_m)")
    travelled = base.with_restrictions(tuple(restrictions)).in_direction(Direction.of(o, d))
    return Route(travelled, float(travelled.chainage.position_m(o)), float(travelled.chainage.position_m(d)))


@dataclass(frozen=True)
class Journey:
    journey_id: str
    line_id: str
    train_id: str
    origin: str                      # as written: a station name or a position in metres
    destination: str
    scheduled_running_time_s: float | None
    source: str = ""
    # temporary speed restrictions on the way, in the line's chainage
    restrictions: tuple[SpeedRestriction, ...] = ()

    def route(self, line: Line) -> Route:
        """The journey's route on ``line``: towards increasing or decreasing chainage, whichever
        way its destination lies."""
        if line.line_id != self.line_id:
            raise InputError(self.source, "line_id", f"journey is on {self.line_id!r}, not on {line.line_id!r}")
        return route_between(line, self.origin, self.destination, self.source or "journey", "to", self.restrictions)

@dataclass(frozen=True)
class TimingWindow:
    """Pass ``position_m`` between ``earliest_s`` and ``latest_s`` (either may be None), at a speed
    within [``min_speed_mps``, ``max_speed_mps``] (either may be None)."""

    position_m: float
    earliest_s: float | None = None
    latest_s: float | None = None
    min_speed_mps: float | None = None
    max_speed_mps: float | None = None

    def violation(self, time_s: float, speed_mps: float) -> tuple[float, float]:
        """(seconds outside the time window, m/s outside the speed window); 0 when inside."""
        if not np.isfinite(time_s):
            return np.inf, np.inf
        dt = max((self.earliest_s - time_s) if self.earliest_s is not None else 0.0,
                 (time_s - self.latest_s) if self.latest_s is not None else 0.0, 0.0)
        dv = max((self.min_speed_mps - speed_mps) if self.min_speed_mps is not None else 0.0,
                 (speed_mps - self.max_speed_mps) if self.max_speed_mps is not None else 0.0, 0.0)
        return float(dt), float(dv)


@dataclass(frozen=True)
class Leg:
    origin_m: float
    destination_m: float
    earliest_departure_s: float
    arrival_earliest_s: float | None
    arrival_latest_s: float | None
    timing_points: tuple[TimingWindow, ...] = ()
    next_departure_earliest_s: float | None = None  # the departure window at the destination stop
    next_departure_latest_s: float | None = None

    def with_next_departure(self, earliest, latest) -> Leg:
        return dataclasses.replace(self, next_departure_earliest_s=earliest, next_departure_latest_s=latest)


@dataclass(frozen=True)
class MultiStopJourney:
    journey_id: str
    track_id: str
    legs: tuple[Leg, ...]
    source: str = ""
