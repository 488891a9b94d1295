"""The onboard advisor's logic, without ROS: advice from a plan, and when to replan.

The replanner node only moves messages in and out of these functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from train_advisory.planning.drive_rule import COAST_BAND_U, FULL_POWER_U
from train_advisory.planning.plan import Plan

ACTIONS = ("accelerate", "hold", "coast", "brake", "none")


# the driver-facing action of each phase kind (planning/phases.py)
PHASE_ACTIONS = {"power": "accelerate", "hold": "hold", "coast": "coast", "brake": "brake"}


@dataclass(frozen=True)
class Advice:
    action: str
    u: float
    target_speed_mps: float
    time_ahead_s: float   # + ahead of the plan's schedule, - behind
    next_action: str = "none"          # the plan's next phase ("none": the train is in the last one)
    next_change_m: float = math.nan    # where it begins (run position)
    next_target_speed_mps: float = math.nan
    predicted_arrival_error_s: float = math.nan   # the plan's arrival less the schedule, less time_ahead_s
    # what the line imposes on the current or next phase ("coast through the neutral section at km 70.0")
    notice: str = ""


def action_for(u: float, speed_mps: float, target_speed_mps: float) -> str:
    """The driver-facing name of a command: full or rising power = accelerate, part power near
    the target = hold, zero = coast, negative = brake (the bands of ``planning.drive_rule.phase_of``)."""
    if u < -COAST_BAND_U:
        return "brake"
    if u <= COAST_BAND_U:
        return "coast"
    if u >= FULL_POWER_U or speed_mps < target_speed_mps - 2.0:
        return "accelerate"
    return "hold"


def advice(plan: Plan | None, position_m: float, speed_mps: float, time_s: float, lead_s: float = 0.0) -> Advice:
    """What the driver is advised at a train state: the plan's command and action where the train
    will be in ``lead_s`` at its speed (a change of phase is shown that long before its point, so a
    person's reaction falls on it; 0: at the train's position), and the next change after that;
    the planned speed, the time ahead of the plan and the predicted arrival at the train's position."""
    if plan is None:
        return Advice("none", 0.0, 0.0, 0.0)
    shown_m = position_m + max(speed_mps, 0.0) * max(lead_s, 0.0)
    u = plan.u_at(shown_m)
    target = plan.speed_at(position_m)
    ahead = plan.time_at(position_m) - time_s
    # the train arrives as late as the plan does, and as much later as it is behind the plan (a
    # train waiting at the origin for the plan's departure is not ahead of it)
    waiting = speed_mps == 0.0 and abs(position_m - plan.origin_m) < 1.0 and time_s <= plan.start_time_s
    late = plan.residuals.arrival_time_error_s - (0.0 if waiting else ahead)
    nxt = plan.next_phase_change(shown_m)
    here = plan.phase_at(shown_m)
    notice = here.note if here is not None and here.note else (nxt.note if nxt is not None else "")
    if here is not None and here.note:
        u = 0.0          # no power at the pantograph (a neutral section): whatever the command, coast
    action = action_for(u, speed_mps, target)
    if nxt is None:
        return Advice(action, u, target, ahead, predicted_arrival_error_s=late, notice=notice)
    return Advice(action, u, target, ahead, PHASE_ACTIONS[nxt.kind], nxt.start_m, nxt.target_speed_mps, late,
                  notice=notice)


@dataclass(frozen=True)
class DriftThresholds:
    time_s: float = 5.0       # replan when the train is this far ahead or behind the plan
    speed_mps: float = 3.0    # or this far off the planned speed


def drifted(plan: Plan, position_m: float, speed_mps: float, time_s: float,
            thresholds: DriftThresholds = DriftThresholds()) -> bool:
    a = advice(plan, position_m, speed_mps, time_s)
    return abs(a.time_ahead_s) > thresholds.time_s or abs(speed_mps - a.target_speed_mps) > thresholds.speed_mps


def never_over_limit(plan: Plan, tolerance_mps: float) -> bool:
    """The last check before a plan leaves the replanner."""
    return bool(np.isfinite(plan.energy_j)) and plan.residuals.max_overspeed_mps <= tolerance_mps


def remaining_energy_j(plan: Plan, position_m: float) -> float:
    """The net energy the plan still predicts from ``position_m`` to its destination."""
    rest = plan.trajectory
    return float(rest.net_energy_j - np.interp(position_m, rest.position_m, rest.net_energy_j_series))
