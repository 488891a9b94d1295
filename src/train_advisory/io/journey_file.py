"""Journey files (``config/journeys/*.yaml``): one origin, one stop, a scheduled running time."""

from __future__ import annotations

from pathlib import Path

from train_advisory.io.checker import read_input
from train_advisory.model.journey import MAX_PASSING_WINDOWS, MAX_RUNNING_TIME_S, Journey, PassingWindow
from train_advisory.model.line import MAX_LINE_LENGTH_M, MAX_RESTRICTION_MPS, MIN_RESTRICTION_MPS, SpeedRestriction
from train_advisory.model.zones import MAX_ADHESION, MAX_ZONES, LowAdhesion
from train_advisory.units import kmh_to_mps, mps_to_kmh

JOURNEY_KEYS = {"journey_id", "line_id", "train_id", "from", "to", "scheduled_running_time_s",
                "temporary_speed_restrictions", "low_adhesion", "passing_windows"}
RESTRICTION_KEYS = {"start_m", "end_m", "limit_kmh"}
ADHESION_KEYS = {"start_m", "end_m", "adhesion"}
WINDOW_KEYS = {"position_m", "earliest_s", "latest_s"}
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
    adhesion = []
    for r in top.sections("low_adhesion", ADHESION_KEYS, None, what="low-adhesion stretches"):
        start = r.number("start_m", minimum=0.0, maximum=MAX_LINE_LENGTH_M)
        end = r.number("end_m", minimum=0.0, maximum=MAX_LINE_LENGTH_M)
        if end <= start:
            check.fail(r.key("end_m"), f"must be greater than start_m {start:g} (the line's chainage)")
        if adhesion and start < adhesion[-1].end_m:
            check.fail(r.key("start_m"), f"overlaps or is not sorted after the previous stretch (ends at "
                                         f"{adhesion[-1].end_m:g} m)")
        value = r.number("adhesion", minimum=0.0, exclusive=True, maximum=MAX_ADHESION)
        adhesion.append(LowAdhesion(start, end, value))
    if len(adhesion) > MAX_ZONES:
        check.fail("low_adhesion", f"{len(adhesion)} stretches: at most {MAX_ZONES}")
    windows = []
    for r in top.sections("passing_windows", WINDOW_KEYS, None, what="passing windows"):
        position = r.number("position_m", minimum=0.0, maximum=MAX_LINE_LENGTH_M)
        earliest = r.number("earliest_s", None, minimum=0.0, maximum=MAX_RUNNING_TIME_S)
        latest = r.number("latest_s", None, minimum=0.0, maximum=MAX_RUNNING_TIME_S)
        if earliest is None and latest is None:
            check.fail(r.key("latest_s"), "give earliest_s, latest_s or both (seconds after departure)")
        if earliest is not None and latest is not None and latest < earliest:
            check.fail(r.key("latest_s"), f"{latest:g} s is before earliest_s {earliest:g} s")
        windows.append(PassingWindow(position, earliest, latest))
    if len(windows) > MAX_PASSING_WINDOWS:
        check.fail("passing_windows", f"{len(windows)} windows: at most {MAX_PASSING_WINDOWS}")
    return Journey(
        journey_id=top.string("journey_id"), line_id=top.string("line_id"), train_id=top.string("train_id"),
        origin=place("from"), destination=place("to"),
        scheduled_running_time_s=top.number("scheduled_running_time_s", None, minimum=0.0, exclusive=True,
                                            maximum=MAX_RUNNING_TIME_S),
        source=str(path), restrictions=tuple(restrictions), low_adhesion=tuple(adhesion),
        passing_windows=tuple(windows),
    )
