"""A driver following the advice: what the simulated train does with each advised command.

A person acts on an advised command ``reaction_delay_s`` after it is shown, and holds a speed
within a band rather than to the decimal: the advised command ``u`` is applied a reaction time
late, corrected towards the advised speed *now on the display* (the latest shown: the speedometer
and the target are read continuously; a target a second old would be a second of acceleration off,
and the correction would fight every change of phase) by ``speed_gain_per_mps`` only for the part
of the speed error outside ``speed_band_mps``. With no delay and no band it is the controller the
demo is judged with by default (config/nodes.yaml); ``benchmarks/bench_closed_loop.py`` runs the
closed loop with a person's values too (1 s, 0.5 m/s), against which the plans do not yet keep
their promise (docs/node-stack.md).

The display shows the plan ahead as well as the advice: when the advice is late (the advisor
busy), a driver keeps to the plan shown at the train's position (:class:`ShownPlan`) rather than
stop driving.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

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


@dataclass(frozen=True)
class ShownPlan:
    """The plan on the display, in run positions: each segment's start and end, its command and
    the planned speed at its start (as ``/advisory/plan`` carries them)."""

    start_m: np.ndarray
    end_m: np.ndarray
    u: np.ndarray
    speed_mps: np.ndarray

    def __post_init__(self):
        n = len(self.u)
        if n == 0 or any(len(a) != n for a in (self.start_m, self.end_m, self.speed_mps)):
            raise ValueError(f"a shown plan needs as many segment starts, ends and speeds as commands ({n} > 0)")

    def advice_at(self, time_s: float, position_m: float) -> ShownAdvice:
        """What the plan advises at ``position_m``: the command of the segment the train is in and
        the planned speed there (linear between the segments' starts), as shown at ``time_s``."""
        k = int(np.clip(np.searchsorted(self.end_m, position_m, side="right"), 0, len(self.u) - 1))
        target = float(np.interp(position_m, self.start_m, self.speed_mps))
        return ShownAdvice(time_s, float(np.clip(self.u[k], -1.0, 1.0)), target)
