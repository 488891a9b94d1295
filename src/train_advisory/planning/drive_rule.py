"""The driveability rule as plain numbers: the kinds of driving, their command bands, the rule and
its verdict on a command and its passing times.

Shared by the product's phase search (:mod:`train_advisory.planning.phases`) and the independent
reference (:mod:`train_advisory.planning.reference`), so both judge a run by the same rule; it
imports nothing but numpy (the reference may reach it: ``tests/test_architecture.py``).

A segment's kind is read from its command alone: ``power`` at ``u >= FULL_POWER_U`` (0.95),
``coast`` at ``|u| <= COAST_BAND_U`` (0.02), ``brake`` below ``-COAST_BAND_U`` and ``hold`` (part
power, as when holding a speed) in between. A phase is a run of consecutive segments of one kind.
The bands as intervals of commands (:func:`kind_bands`) are the one table of them: the phase
search keeps every candidate's phases inside them, the reference DP chooses its commands in them,
and a merged phase takes its one level in them (:func:`merged_level_bands`, further inside).
The rule (:class:`DriveabilityRule`): at most ``max_changes_per_min`` changes of kind per minute of
running on average, and at most ``max_short_share`` of the phases shorter than ``min_phase_s``
(the final stop, a last phase of braking, exempt).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

KINDS = ("power", "hold", "coast", "brake")
POWER, HOLD, COAST, BRAKE = range(4)
FULL_POWER_U = 0.95    # u at or above: full power
COAST_BAND_U = 0.02    # |u| at or below: coasting (neither traction nor brake)
BAND_MARGIN_U = 1e-6   # how far inside an open band edge a command stays to keep its kind
# The one level a merged phase takes (phases.merge_short_phases) is what the driver is told for the
# whole phase, so it keeps clear of the neighbouring kinds by more than BAND_MARGIN_U: a hold or
# brake level at least MERGED_COAST_MARGIN_U from coasting and a hold at least
# MERGED_POWER_MARGIN_U under full power (a notch of traction or brake, not coasting or full power
# but for a millionth); power is full power (1) and coasting no traction (0).
MERGED_COAST_MARGIN_U = 0.01
MERGED_POWER_MARGIN_U = 0.005


def phase_of(u: float) -> str:
    """The driving phase of command ``u`` (-1 = full brake ... 1 = full power): ``power``
    (u >= 0.95), ``hold`` (0.02 < u < 0.95), ``coast`` (|u| <= 0.02) or ``brake`` (u < -0.02)."""
    u = float(u)
    if u < -COAST_BAND_U:
        return "brake"
    if u <= COAST_BAND_U:
        return "coast"
    return "power" if u >= FULL_POWER_U else "hold"


def kinds_of(u: np.ndarray) -> np.ndarray:
    """The kind of each segment's command, as an index into :data:`KINDS` (the bands of :func:`phase_of`)."""
    u = np.asarray(u, dtype=float)
    return np.select([u < -COAST_BAND_U, u <= COAST_BAND_U, u >= FULL_POWER_U], [BRAKE, COAST, POWER], default=HOLD)


def kind_bands(coast_margin_u: float = BAND_MARGIN_U, power_margin_u: float = BAND_MARGIN_U) -> np.ndarray:
    """Per kind (rows in :data:`KINDS` order) the closed interval of commands ``[lo, hi]`` that
    keep it: an open edge moved inside by ``coast_margin_u`` (the hold and brake bands' edges at
    coasting) and by ``power_margin_u`` (the hold band's edge at full power), ``BAND_MARGIN_U``
    unless given."""
    return np.array([[FULL_POWER_U, 1.0],
                     [COAST_BAND_U + coast_margin_u, FULL_POWER_U - power_margin_u],
                     [-COAST_BAND_U, COAST_BAND_U],
                     [-1.0, -COAST_BAND_U - coast_margin_u]])


def merged_level_bands() -> np.ndarray:
    """Per kind (rows in :data:`KINDS` order) the interval ``[lo, hi]`` of the one level a merged
    phase takes: power 1, coasting 0, hold and brake inside :func:`kind_bands` by the merged
    margins (``MERGED_COAST_MARGIN_U``, ``MERGED_POWER_MARGIN_U``; see there for why)."""
    bands = kind_bands(MERGED_COAST_MARGIN_U, MERGED_POWER_MARGIN_U)
    bands[POWER] = 1.0
    bands[COAST] = 0.0
    return bands


@dataclass(frozen=True)
class DriveabilityRule:
    """The rule (see the module docstring). A replan judges the rest of a journey under way
    (:meth:`continuing`): the phase in progress where it starts, of kind ``ongoing_kind`` and begun
    ``ongoing_elapsed_s`` earlier, counts with its whole length (a phase the driver is in is not
    short because little of it is left), and the running time with it; a first phase of another
    kind is one more change. ``ongoing_kind`` None: a plan from the start of the journey."""

    min_phase_s: float = 10.0            # a phase shorter than this is "short"
    max_short_share: float = 0.10        # at most this share of the phases may be short (final stop exempt)
    max_changes_per_min: float = 1.0     # changes of kind per minute of running, on average
    ongoing_kind: str | None = None      # the kind of the phase in progress at the start (a replan)
    ongoing_elapsed_s: float = 0.0       # how long that phase has been driven already

    def __post_init__(self):
        if self.ongoing_kind is not None and self.ongoing_kind not in KINDS:
            raise ValueError(f"ongoing_kind {self.ongoing_kind!r} is not one of {', '.join(KINDS)}")
        if not (np.isfinite(self.ongoing_elapsed_s) and self.ongoing_elapsed_s >= 0.0):
            raise ValueError(f"ongoing_elapsed_s {self.ongoing_elapsed_s!r} is not a finite time >= 0")

    def as_dict(self) -> dict:
        """The rule's settings (as in ``config/optimizer.yaml``), and the phase in progress when set."""
        out = {"min_phase_s": self.min_phase_s, "max_short_share": self.max_short_share,
               "max_changes_per_min": self.max_changes_per_min}
        if self.ongoing_kind is not None:
            out.update(ongoing_kind=self.ongoing_kind, ongoing_elapsed_s=self.ongoing_elapsed_s)
        return out

    def continuing(self, kind: str, elapsed_s: float) -> DriveabilityRule:
        """This rule for a plan that starts inside a phase of ``kind`` driven for ``elapsed_s``."""
        return replace(self, ongoing_kind=kind, ongoing_elapsed_s=max(float(elapsed_s), 0.0))

    def judged(self, first_kind: str, durations: np.ndarray, running_s: float, n_changes: int) -> JudgedRun:
        """Phase durations, running time and changes of a plan whose first phase is of
        ``first_kind``, with the phase in progress (if any) counted as :meth:`continuing` says."""
        if self.ongoing_kind is None:
            return JudgedRun(np.asarray(durations, dtype=float), running_s, n_changes)
        durations = np.array(durations, dtype=float)
        if first_kind == self.ongoing_kind:
            if len(durations):
                durations[0] += self.ongoing_elapsed_s
        else:
            n_changes += 1
        return JudgedRun(durations, running_s + self.ongoing_elapsed_s, n_changes)


class JudgedRun(NamedTuple):
    """What the rule judges of a run: its phases' durations (the final stop still in), its
    running time and its changes of kind, with the phase in progress counted."""

    durations_s: np.ndarray
    running_s: float
    n_changes: int


class RuleCheck(NamedTuple):
    """A command's figures under the rule: changes of kind, per minute of its running time, the
    short phases (final stop exempt) and their share, and the verdict."""

    n_changes: int
    changes_per_min: float
    n_short: int
    short_share: float
    shortest_phase_s: float    # the shortest judged phase (inf: none judged)
    meets_rule: bool


def check_rule(u: np.ndarray, t_at: np.ndarray, rule: DriveabilityRule) -> RuleCheck:
    """The rule's verdict on segment command ``u`` passing the segment bounds at times ``t_at``
    (``len(u) + 1`` of them): the one definition the phase search and the reference share."""
    u = np.asarray(u, dtype=float)
    t_at = np.asarray(t_at, dtype=float)
    if not np.all(np.isfinite(t_at)) or len(t_at) != len(u) + 1:
        return RuleCheck(0, float("inf"), 0, 1.0, 0.0, False)
    kinds = kinds_of(u)
    cut = np.flatnonzero(np.diff(kinds) != 0) + 1                  # first segment of each later phase
    starts = np.concatenate([[0], cut])
    ends = np.append(cut, len(u))
    durations, running_s, n_changes = rule.judged(KINDS[kinds[0]], t_at[ends] - t_at[starts],
                                                  float(t_at[-1] - t_at[0]), len(starts) - 1)
    if len(starts) > 1 and kinds[starts[-1]] == BRAKE:
        durations = durations[:-1]                                  # the final stop is exempt
    running_s = max(running_s, 1e-9)
    per_min = n_changes / (running_s / 60.0)
    n_short = int(np.sum(durations < rule.min_phase_s))
    share = n_short / len(durations) if len(durations) else 0.0
    ok = bool(per_min <= rule.max_changes_per_min + 1e-9 and share <= rule.max_short_share + 1e-9)
    shortest = float(durations.min()) if len(durations) else float("inf")
    return RuleCheck(n_changes, float(per_min), n_short, float(share), shortest, ok)
