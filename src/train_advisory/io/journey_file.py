"""Journey files (``config/journeys/*.yaml``): one origin, one stop, a scheduled running time."""

from __future__ import annotations

from pathlib import Path

from train_advisory.io.checker import read_input
from train_advisory.model.journey import Journey
from train_advisory.sim.simulator import MAX_RUNNING_TIME_S

JOURNEY_KEYS = {"journey_id", "line_id", "train_id", "from", "to", "scheduled_running_time_s"}


def load_journey(path: str | Path) -> Journey:
    """Load ``config/journeys/<journey_id>.yaml`` (format: ``config/README.md``)."""
    data, check = read_input(Path(path), "yaml")
    top = check.section(data, "", JOURNEY_KEYS)

    def place(key):
        value = top.raw(key)
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            check.fail(key, f"must be a station name or a position in metres, got {value!r}")
        if not isinstance(value, str):
            check.number(value, key, minimum=0.0)
        return str(value)

    return Journey(
        journey_id=top.string("journey_id"), line_id=top.string("line_id"), train_id=top.string("train_id"),
        origin=place("from"), destination=place("to"),
        scheduled_running_time_s=top.number("scheduled_running_time_s", None, minimum=0.0, exclusive=True,
                                            maximum=MAX_RUNNING_TIME_S),
        source=str(path),
    )
