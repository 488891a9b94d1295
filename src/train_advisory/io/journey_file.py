"""Journey files (``config/journeys/*.yaml``): one origin, one stop, a scheduled running time."""

from __future__ import annotations

from pathlib import Path

from train_advisory.io.checker import read_yaml
from train_advisory.model.journey import Journey

JOURNEY_KEYS = {"journey_id", "line_id", "train_id", "from", "to", "scheduled_running_time_s"}


def load_journey(path: str | Path) -> Journey:
    """Load ``config/journeys/<journey_id>.yaml``."""
    data, check = read_yaml(Path(path))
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
