"""What the commands share: the journey arguments, the journey they name, summaries, a progress bar."""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from train_advisory.errors import InputError
from train_advisory.io import resources
from train_advisory.io.config_files import load_line, load_train
from train_advisory.io.formats import load_line_file, load_train_file
from train_advisory.io.journey_file import MAX_RESTRICTION_KMH, MIN_RESTRICTION_KMH, load_journey
from train_advisory.io.wind_file import load_wind
from train_advisory.model.journey import MAX_RUNNING_TIME_S, Route, TimingWindow, route_between
from train_advisory.model.line import MAX_LINE_LENGTH_M, Line, SpeedRestriction
from train_advisory.model.train import Train
from train_advisory.model.wind import WindProfile
from train_advisory.units import j_to_kwh, kmh_to_mps, mps_to_kmh


def add_journey_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--line", help="line file (YAML, or TTOBench track JSON); default: the journey's line")
    p.add_argument("--train", help="train file (YAML, or TTOBench train JSON); default: the journey's train")
    p.add_argument("--journey", help=f"journey file; default: config/journeys/{resources.DEFAULT_JOURNEY}.yaml")
    p.add_argument("--from", dest="origin", help="origin: station name or chainage in m")
    p.add_argument("--to", dest="destination", help="destination: station name or chainage in m (behind the "
                                                    "origin: the train runs towards decreasing chainage)")
    p.add_argument("--wind", help="wind file (YAML/JSON: position_m, along_track_mps)")
    p.add_argument("--running-time", type=float, help="scheduled running time, s (default: the journey's)")
    p.add_argument("--restriction", action="append", default=[], metavar="START_M:END_M:KMH",
                   help="a temporary speed restriction (chainage, km/h), on top of the journey's; repeatable")


@dataclass(frozen=True)
class JourneyRequest:
    """The journey the arguments name, resolved against the default journey: ``line`` as
    travelled, ``origin_m`` and ``destination_m`` run positions on it (``line.chainage`` gives
    the line's chainage back)."""

    line: Line
    train: Train
    wind: WindProfile | None
    origin_m: float
    destination_m: float
    running_time_s: float | None   # None: the arguments name no running time
    # the journey's passing windows (run positions, seconds after departure), when the arguments
    # keep its origin and destination
    timing_points: tuple[TimingWindow, ...] = ()

    @property
    def route(self) -> Route:
        return Route(self.line, self.origin_m, self.destination_m)


def journey_request(args) -> JourneyRequest:
    """Line, train, wind, origin, destination and running time from the arguments and the
    default journey."""
    journey = load_journey(args.journey or resources.journey_path())
    line = load_line_file(args.line) if args.line else load_line(resources.line_path(journey.line_id))
    train = load_train_file(args.train) if args.train else load_train(resources.train_path(journey.train_id))
    wind = load_wind(args.wind) if args.wind else None
    same_line = line.line_id == journey.line_id
    if args.origin is None and not same_line:
        origin = 0.0
    else:
        origin = args.origin if args.origin is not None else journey.origin
    if args.destination is None and not same_line:
        destination = line.length_m
    else:
        destination = args.destination if args.destination is not None else journey.destination
    extra = tuple(parse_restriction(text) for text in getattr(args, "restriction", []))
    for r in extra:
        if r.end_m > line.length_m:
            raise InputError("--restriction", None, f"{r.start_m:g} to {r.end_m:g} m is not a stretch of the line "
                                                    f"(0 to {line.length_m:g} m)")
    route = route_between(line, origin, destination, "--to" if args.destination is not None else
                          (journey.source or "journey"), None if args.destination is not None else "to",
                          (journey.restrictions if same_line else ()) + extra,
                          low_adhesion=journey.low_adhesion if same_line else ())
    running_time = args.running_time
    check_option("--running-time", running_time, 0.0, MAX_RUNNING_TIME_S, "s", low_open=True)
    if running_time is None and same_line and args.origin is None and args.destination is None:
        running_time = journey.scheduled_running_time_s
    keeps_places = same_line and args.origin is None and args.destination is None
    windows = journey.timing_windows(route) if keeps_places else ()
    return JourneyRequest(route.line, train, wind, route.origin_m, route.destination_m, running_time, windows)


def parse_restriction(text: str) -> SpeedRestriction:
    """``--restriction START_M:END_M:KMH`` as a restriction (chainage; the limit in km/h)."""
    parts = text.split(":")
    try:
        start, end, kmh = (float(x) for x in parts)
    except ValueError:
        raise InputError("--restriction", None, f"must be START_M:END_M:KMH (three numbers), got {text!r}") from None
    check_option("--restriction", start, 0.0, MAX_LINE_LENGTH_M, "m")
    check_option("--restriction", end, 0.0, MAX_LINE_LENGTH_M, "m")
    check_option("--restriction", kmh, MIN_RESTRICTION_KMH, MAX_RESTRICTION_KMH, "km/h")
    if end <= start:
        raise InputError("--restriction", None, f"END_M {end:g} must be greater than START_M {start:g} (chainage)")
    return SpeedRestriction(start, end, kmh_to_mps(kmh))


def check_option(name: str, value: float | None, low: float, high: float, unit: str, *,
                 low_open: bool = False) -> None:
    """A numeric command-line option within ``[low, high]`` (``low_open``: ``(low, high]``), finite:
    otherwise an InputError naming the option (one line, exit 2)."""
    if value is None:
        return
    if not math.isfinite(value):
        raise InputError(name, None, f"must be a finite number, got {value:g}")
    if value < low or (low_open and value == low):
        raise InputError(name, None, f"must be {'>' if low_open else '>='} {low:g} {unit}, got {value:g}")
    if value > high:
        raise InputError(name, None, f"must be <= {high:g} {unit}, got {value:g}")


def check_output_file(name: str, path: str | None) -> None:
    """An output file named on the command line (``--csv FILE``) that can be created: its folder
    exists, and it is not itself a folder; otherwise an InputError naming the option and the path
    (one line, exit 2), before any work is done."""
    if path is None:
        return
    target = Path(path)
    folder = target.parent
    if not folder.is_dir():
        why = "is not a folder" if folder.exists() else "does not exist"
        raise InputError(name, None, f"cannot write {path}: the folder {folder} {why}")
    if target.is_dir():
        raise InputError(name, None, f"cannot write {path}: it is a folder")


def trajectory_summary(traj, destination_m: float) -> dict:
    return {
        "status": traj.status,
        "running_time_s": round(traj.running_time_s, 3),
        "net_energy_kwh": round(j_to_kwh(traj.net_energy_j), 3),
        "consumed_kwh": round(j_to_kwh(traj.consumed_total_j), 3),
        "regenerated_kwh": round(j_to_kwh(traj.regenerated_total_j), 3),
        "max_overspeed_kmh": round(mps_to_kmh(max(traj.max_overspeed_mps, 0.0)), 4),
        "final_position_error_m": round(traj.final_position_m - destination_m, 3),
        "final_speed_mps": round(traj.final_speed_mps, 4),
    }


class ProgressBar:
    """A one-line progress bar on stderr (only when stderr is a terminal, or forced)."""

    def __init__(self, total: int, label: str, enabled: bool | None = None, width: int = 30):
        self.total = max(total, 1)
        self.label = label
        self.width = width
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.done = 0

    def update(self, done: int, note: str = ""):
        previous = int(100 * self.done / self.total)
        self.done = min(done, self.total)
        if not self.enabled or (int(100 * self.done / self.total) == previous and self.done < self.total):
            return
        filled = int(self.width * self.done / self.total)
        sys.stderr.write(f"\r{self.label} [{'#' * filled}{'.' * (self.width - filled)}] "
                         f"{100 * self.done / self.total:5.1f}% {note}   ")
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()
