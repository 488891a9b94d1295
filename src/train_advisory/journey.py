"""A journey: from one position of a line to a stop at another, in a scheduled running time."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .config_files import _read_yaml
from .errors import InputError
from .line import Line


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


JOURNEY_KEYS = {"journey_id", "line_id", "train_id", "from", "to", "scheduled_running_time_s"}


def load_journey(path: str | Path) -> Journey:
    """Load ``config/journeys/<journey_id>.yaml``."""
    data, check = _read_yaml(Path(path))
    check.no_unknown_keys(data, JOURNEY_KEYS, "")
    rt = data.get("scheduled_running_time_s")
    if rt is not None:
        rt = check.number(rt, "scheduled_running_time_s", minimum=0.0, exclusive=True)

    def place(key):
        value = check.get(data, key, "")
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            check.fail(key, f"must be a station name or a position in metres, got {value!r}")
        return str(value)

    return Journey(
        journey_id=check.string(check.get(data, "journey_id", ""), "journey_id"),
        line_id=check.string(check.get(data, "line_id", ""), "line_id"),
        train_id=check.string(check.get(data, "train_id", ""), "train_id"),
        origin=place("from"), destination=place("to"), scheduled_running_time_s=rt, source=str(path),
    )


__all__ = ["Journey", "load_journey"]
