"""Journey files (``config/journeys/*.yaml``): one origin, one stop, a scheduled running time."""

from __future__ import annotations

from pathlib import Path

from train_advisory.io.checker import read_input
from train_advisory.model.journey import MAX_RUNNING_TIME_S, Journey
from train_advisory.model.line import MAX_LINE_LENGTH_M, MAX_RESTRICTION_MPS, MIN_RESTRICTION_MPS, SpeedRestriction
from train_advisory.units import kmh_to_mps, mps_to_kmh

JOURNEY_KEYS = {"journey_id", "line_id", "train_id", "from", "to", "scheduled_running_time_s",
                "temporary_speed_restrictions"}
RESTRICTION_KEYS = {"start_m", "end_m", "limit_kmh"}
MIN_RESTRICTION_KMH = mps_to_kmh(MIN_RESTRICTION_MPS)   # the bounds of model/line.py, in the file's unit
MAX_RESTRICTION_KMH = mps_to_kmh(MAX_RESTRICTION_MPS)


def load_journey(path: str | Path) -> Journey:
    """Load ``config/journeys/<journey_id>.yaml`` (format: ``config/README.md``); optional
    ``temporary_speed_restrictions: [{start_m, end_m, limit_kmh}]`` in the line's chainage."""
    data, check = read_input(Path(path), "yaml")
    top = check.section(data, "", JOURNEY_KEYS)

    def place(key):
        value = top.raw(key)
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            check.fail(key, f"must be a station name or a position in metres, got {value!r}")
        if not isinstance(value, str):
            check.number(value, key, minimum=0.0)
        return str(value)

    restrictions = []
    for r in top.sections("temporary_speed_restrictions", RESTRICTION_KEYS, None, what="restrictions"):
        start = r.number("start_m", minimum=0.0, maximum=MAX_LINE_LENGTH_M)
        end = r.number("end_m", minimum=0.0, maximum=MAX_LINE_LENGTH_M)
        if end <= start:
            check.fail(r.key("end_m"), f"must be greater than start_m {start:g} (positions are the line's chainage, "
                                       "whichever way the train runs)")
        limit = r.number("limit_kmh", minimum=MIN_RESTRICTION_KMH, maximum=MAX_RESTRICTION_KMH)
        restrictions.append(SpeedRestriction(start, end, kmh_to_mps(limit)))
    return Journey(
        journey_id=top.string("journey_id"), line_id=top.string("line_id"), train_id=top.string("train_id"),
        origin=place("from"), destination=place("to"),
        scheduled_running_time_s=top.number("scheduled_running_time_s", None, minimum=0.0, exclusive=True,
                                            maximum=MAX_RUNNING_TIME_S),
        source=str(path), restrictions=tuple(restrictions),
    )
