"""Segment-command files: ``{start_m, segment_length_m, u}`` or a ``plan.json``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from train_advisory.errors import InputError
from train_advisory.io.checker import Checker, Section, read_input
from train_advisory.model.command import SegmentCommand
from train_advisory.model.line import MAX_LINE_LENGTH_M, Chainage, Direction

COMMAND_KEYS = {"start_m", "segment_length_m", "u"}
# what `train-advisory optimize` writes to plan.json (one journey or its legs); only the segments are read
PLAN_KEYS = {"journey_id", "line_id", "train_id", "direction", "origin_m", "destination_m", "start_time_s",
             "scheduled_arrival_s", "segment_length_m", "totals", "legs", "phases", "segments"}
PLAN_SEGMENT_KEYS = {"start_m", "end_m", "u", "speed_mps", "passing_time_s", "exit_speed_mps", "exit_time_s", "leg"}
SEGMENT_HINT = "each segment needs numeric start_m, end_m and u"
LENGTH_TOLERANCE_M = 2e-3   # plan.json rounds positions to the millimetre


def load_command_file(path: str | Path, chainage: Chainage = Chainage()):
    """A segment command: YAML/JSON ``{start_m, segment_length_m, u: [...]}``, or a ``plan.json``
    with ``segments: [{start_m, end_m, u}, ...]``: contiguous, of equal lengths (the last may be
    shorter). Positions are the line's chainage; the segments follow one another in the
    direction of travel that ``chainage`` gives (a plan.json says its own ``direction``: it must
    be the same). The command returned is in run positions."""
    data, check = read_input(Path(path))
    if "segments" in data:
        top = check.section(data, "", PLAN_KEYS)
        label = top.choice("direction", [d.label for d in Direction], Direction.INCREASING.label)
        if Direction.from_label(label) is not chainage.direction:
            check.fail("direction", f"the plan runs towards {label} chainage, the journey towards "
                                    f"{chainage.direction.label} chainage")
        start, length, u = _plan_segments(check, top, chainage.direction)
    else:
        top = check.section(data, "", COMMAND_KEYS)
        start = top.number("start_m", minimum=0.0, maximum=MAX_LINE_LENGTH_M)
        length = top.number("segment_length_m", minimum=0.0, exclusive=True, maximum=MAX_LINE_LENGTH_M)
        u = top.numbers("u", nonempty=True)
    for i, x in enumerate(u):
        if abs(x) > 1.0:
            check.fail(f"u[{i}]" if "segments" not in data else f"segments[{i}].u",
                       f"must be a non-empty list of finite values within [-1, 1], got {x:g}")
    return SegmentCommand(float(chainage.position_m(start)), length, np.asarray(u, dtype=float))


def _plan_segments(check: Checker, top: Section, direction: Direction) -> tuple[float, float, list[float]]:
    top.section("totals", None, required=False)
    top.list("legs", None)
    try:
        segs = top.sections("segments", PLAN_SEGMENT_KEYS, nonempty=True, what="segments")
        rows = [(s.number("start_m", minimum=0.0, maximum=MAX_LINE_LENGTH_M),
                 s.number("end_m", minimum=0.0, maximum=MAX_LINE_LENGTH_M), s.number("u")) for s in segs]
    except InputError as exc:
        if exc.field == "segments":
            raise
        raise InputError(exc.source, exc.field, f"{exc.problem} ({SEGMENT_HINT})") from exc
    sign = float(direction)   # segments run towards decreasing chainage: end_m < start_m
    start = rows[0][0]
    length = sign * (rows[0][1] - start)
    for i, (a, b, _) in enumerate(rows):
        if sign * (b - a) <= 0:
            check.fail(f"segments[{i}]", f"end_m {b:g} must be {'greater' if sign > 0 else 'less'} than start_m "
                                         f"{a:g} (direction: {direction.label})")
        if i and abs(a - rows[i - 1][1]) > LENGTH_TOLERANCE_M:
            check.fail(f"segments[{i}].start_m",
                       f"segments must be contiguous: starts at {a:g} m, the previous one ends at {rows[i - 1][1]:g} m")
        last = i == len(rows) - 1
        run_m = sign * (b - a)
        if (run_m > length + LENGTH_TOLERANCE_M) or (not last and run_m < length - LENGTH_TOLERANCE_M):
            check.fail(f"segments[{i}]", f"is {run_m:g} m long, the first {length:g} m: a segment command has "
                                         "equal segments (only the last may be shorter)")
    return start, length, [r[2] for r in rows]
