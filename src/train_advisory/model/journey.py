"""A journey: from one position of a line to a stop at another, in a scheduled running time."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from train_advisory.errors import InputError
from train_advisory.model.line import Direction, Line, SpeedRestriction
from train_advisory.model.zones import LowAdhesion, check_low_adhesion

MAX_RUNNING_TIME_S = 24 * 3600.0   # a scheduled running time (the files, the command line)
# a passing window is passed without stopping: at least this speed at its position (10 km/h)
PASSING_MIN_SPEED_MPS = 10.0 / 3.6
MAX_PASSING_WINDOWS = 100


@dataclass(frozen=True)
class PassingWindow:
    """Pass ``position_m`` (the line's chainage) between ``earliest_s`` and ``latest_s`` after
    departure (either may be None), without stopping: a train ahead, a junction slot."""

    position_m: float
    earliest_s: float | None = None
    latest_s: float | None = None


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
                  restrictions_field: str = "temporary_speed_restrictions",
                  low_adhesion: tuple[LowAdhesion, ...] = ()) -> Route:
    """The route from ``origin`` to ``destination`` (stations or chainages in metres) on ``line``,
    in whichever direction they lie: towards decreasing chainage the line is mirrored. The
    temporary speed ``restrictions`` (chainage) lower the line's limits first; the
    ``low_adhesion`` stretches (chainage) join the line's zones."""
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
    problem = check_low_adhesion(sorted(low_adhesion, key=lambda z: z.start_m), base.length_m)
    if problem is not None:
        raise InputError(source, "low_adhesion", problem)
    travelled = base.with_restrictions(tuple(restrictions)).with_low_adhesion(tuple(low_adhesion)) \
        .in_direction(Direction.of(o, d))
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
    # low-adhesion stretches (leaf fall; chainage) and passing windows (chainage, times after departure)
    low_adhesion: tuple[LowAdhesion, ...] = ()
    passing_windows: tuple[PassingWindow, ...] = ()

    def route(self, line: Line) -> Route:
        """The journey's route on ``line``: towards increasing or decreasing chainage, whichever
        way its destination lies."""
        if line.line_id != self.line_id:
            raise InputError(self.source, "line_id", f"journey is on {self.line_id!r}, not on {line.line_id!r}")
        return route_between(line, self.origin, self.destination, self.source or "journey", "to", self.restrictions,
                             low_adhesion=self.low_adhesion)

    def timing_windows(self, route: Route, departure_s: float = 0.0) -> tuple[TimingWindow, ...]:
        """The passing windows as timing windows of the route (run positions, clock times from
        ``departure_s``), sorted by position, passed at :data:`PASSING_MIN_SPEED_MPS` or more; each
        must lie strictly between origin and destination (an InputError naming
        ``passing_windows[i]`` for one off the route or with its times reversed)."""
        source, field = self.source or "journey", "passing_windows"
        out = []
        for i, w in enumerate(self.passing_windows):
            times = [x for x in (w.earliest_s, w.latest_s) if x is not None]
            if not all(np.isfinite(x) and x >= 0.0 for x in times + [w.position_m]):
                raise InputError(source, f"{field}[{i}]", "position and times must be finite and >= 0")
            if w.earliest_s is not None and w.latest_s is not None and w.latest_s < w.earliest_s:
                raise InputError(source, f"{field}[{i}]",
                                 f"latest_s {w.latest_s:g} is before earliest_s {w.earliest_s:g}")
            if not times:
                raise InputError(source, f"{field}[{i}]", "gives neither earliest_s nor latest_s")
            run_m = float(route.line.chainage.position_m(w.position_m))
            if not route.origin_m < run_m < route.destination_m:
                raise InputError(source, f"{field}[{i}].position_m",
                                 f"{w.position_m:g} m is not between the origin ({route.origin_chainage_m:g} m) and "
                                 f"the destination ({route.destination_chainage_m:g} m)")
            out.append(TimingWindow(run_m, None if w.earliest_s is None else departure_s + w.earliest_s,
                                    None if w.latest_s is None else departure_s + w.latest_s,
                                    min_speed_mps=PASSING_MIN_SPEED_MPS))
        out.sort(key=lambda w: w.position_m)
        for a, b in zip(out, out[1:]):
            if b.position_m - a.position_m < 1.0:
                where = route.line.chainage.chainage_m(a.position_m)
                raise InputError(source, field, f"two windows at the same place ({where:g} m)")
        return tuple(out)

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
