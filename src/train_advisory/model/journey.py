"""A journey: from one position of a line to a stop at another, in a scheduled running time."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from train_advisory.errors import InputError
from train_advisory.model.line import Line


@dataclass(frozen=True)
class Journey:
    journey_id: str
    line_id: str
    train_id: str
    origin: str                      # as written: a station name or a position in metres
    destination: str
    scheduled_running_time_s: float | None
    source: str = ""

    def positions_m(self, line: Line) -> tuple[float, float]:
        """(origin_m, destination_m) on ``line``; the destination must lie ahead of the origin."""
        if line.line_id != self.line_id:
            raise InputError(self.source, "line_id", f"journey is on {self.line_id!r}, not on {line.line_id!r}")
        o, d = line.resolve_position(self.origin), line.resolve_position(self.destination)
        if d <= o:
            raise InputError(self.source, "to", f"destination {d:g} m is not ahead of the origin {o:g} m")
        return o, d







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
