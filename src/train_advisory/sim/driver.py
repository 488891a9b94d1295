"""A driver following the advice: what the simulated train does with each advised command.

A person acts on an advised command ``reaction_delay_s`` after it is shown, and holds a speed
within a band rather than to the decimal: the advised command ``u`` is applied a reaction time
late, corrected towards the advised speed *now on the display* (the latest shown: the speedometer
and the target are read continuously; a target a second old would be a second of acceleration off,
and the correction would fight every change of phase) by ``speed_gain_per_mps`` only for the part
of the speed error outside ``speed_band_mps``. The demo's driver is such a person (config/nodes.yaml:
1 s, 0.5 m/s); with no delay and no band it is a controller (``benchmarks/bench_closed_loop.py``
runs both).

The display shows the plan ahead as well as the advice: when the advice is late (the advisor
busy), a driver keeps to the plan shown at the train's position (:class:`ShownPlan`) rather than
stop driving. Like the advice, the display shows a change of phase ``lead_s`` before its point
(the replanner's ``advice_lead_s``, carried in ``Advice.lead_s``), so that a person's reaction
falls on the point; and it shows the planned speed with its square linear between the plan's
points, not the speed (a chord under the curve wherever the train accelerates or brakes, which held
the driver back: 5 s late on the default journey).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class ShownAdvice:
    """An advice as the driver saw it: when (clock s), the command and the speed advised."""

    time_s: float
    u: float
    target_speed_mps: float


class AdviceFollower:
    """The advised commands in the order shown, and the command the driver applies at a time."""

    def __init__(self, reaction_delay_s: float = 1.0, speed_band_mps: float = 0.5, speed_gain_per_mps: float = 0.1):
        for name, value in (("reaction_delay_s", reaction_delay_s), ("speed_band_mps", speed_band_mps),
                            ("speed_gain_per_mps", speed_gain_per_mps)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        self.reaction_delay_s = reaction_delay_s
        self.speed_band_mps = speed_band_mps
        self.speed_gain_per_mps = speed_gain_per_mps
        self._shown: deque[ShownAdvice] = deque()

    def show(self, time_s: float, u: float, target_speed_mps: float) -> None:
        """An advice shown at clock ``time_s`` (later than the ones before; an earlier one replaces
        what was shown after it: the clock went back)."""
        while self._shown and self._shown[-1].time_s > time_s:
            self._shown.pop()
        self._shown.append(ShownAdvice(time_s, u, target_speed_mps))

    def acted_on(self, time_s: float) -> ShownAdvice | None:
        """The advice the driver acts on at ``time_s``: the last one shown at least
        ``reaction_delay_s`` before (None before the first has been taken in)."""
        due = time_s - self.reaction_delay_s
        while len(self._shown) > 1 and self._shown[1].time_s <= due:
            self._shown.popleft()
        if not self._shown or self._shown[0].time_s > due:
            return None
        return self._shown[0]

    def command(self, time_s: float, speed_mps: float) -> float | None:
        """The command the driver applies at ``time_s`` at ``speed_mps``, in [-1, 1]; None when no
        advice has been taken in yet."""
        advice = self.acted_on(time_s)
        if advice is None:
            return None
        error = self._shown[-1].target_speed_mps - speed_mps   # against the target shown now
        outside = math.copysign(max(abs(error) - self.speed_band_mps, 0.0), error)
        return min(max(advice.u + self.speed_gain_per_mps * outside, -1.0), 1.0)

    def clear(self) -> None:
        """Forget every advice shown (a new journey)."""
        self._shown.clear()


MAX_LEAD_S = 10.0   # the replanner's advice_lead_s is at most this


def shown_lead_s(lead_s: float) -> float:
    """How far ahead (s at the train's speed) the display shows the plan's command, from an
    advice's ``lead_s``: a value that is not a number in [0, MAX_LEAD_S] (a hostile or broken
    message) counts as 0, the change shown at its point."""
    try:
        value = float(lead_s)
    except (TypeError, ValueError):
        return 0.0
    return value if math.isfinite(value) and 0.0 <= value <= MAX_LEAD_S else 0.0


@dataclass(frozen=True)
class ShownPlan:
    """The plan on the display, in run positions: each segment's start and end, its command and
    the planned speed at its start, and the speed at the last segment's end (as ``/advisory/plan``
    carries them: ``final_speed_mps``; None: the last start's speed)."""

    start_m: np.ndarray
    end_m: np.ndarray
    u: np.ndarray
    speed_mps: np.ndarray
    end_speed_mps: float | None = None

    def __post_init__(self):
        n = len(self.u)
        if n == 0 or any(len(a) != n for a in (self.start_m, self.end_m, self.speed_mps)):
            raise ValueError(f"a shown plan needs as many segment starts, ends and speeds as commands ({n} > 0)")
        if self.end_speed_mps is not None and not (math.isfinite(self.end_speed_mps) and self.end_speed_mps >= 0.0):
            raise ValueError(f"a shown plan's end speed must be a finite number >= 0, got {self.end_speed_mps!r}")

    @cached_property
    def _speed_points(self) -> tuple[np.ndarray, np.ndarray]:
        end = self.speed_mps[-1] if self.end_speed_mps is None else self.end_speed_mps
        return np.append(self.start_m, self.end_m[-1]), np.append(self.speed_mps, end) ** 2

    def speed_at(self, position_m: float) -> float:
        """The planned speed at ``position_m``: its square linear between the points the plan gives
        (exact under a constant force, where the kinetic energy changes linearly with distance).
        Linear in speed, the chord lies under the planned curve wherever the train accelerates or
        brakes, and a driver holding to it is held back: 5 s late in a journey of the default train."""
        at_m, v2 = self._speed_points
        return float(math.sqrt(max(float(np.interp(position_m, at_m, v2)), 0.0)))

    def advice_at(self, time_s: float, position_m: float, lead_m: float = 0.0) -> ShownAdvice:
        """What the plan advises at ``position_m``, as shown at ``time_s``: the command of the
        segment the train will be in ``lead_m`` ahead (a change is shown that far before its point,
        for the driver's reaction) and the planned speed here (:meth:`speed_at`)."""
        ahead = position_m + max(lead_m, 0.0)
        k = int(np.clip(np.searchsorted(self.end_m, ahead, side="right"), 0, len(self.u) - 1))
        return ShownAdvice(time_s, float(np.clip(self.u[k], -1.0, 1.0)), self.speed_at(position_m))
