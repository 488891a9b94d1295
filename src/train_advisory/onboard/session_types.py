"""The replanner session's value types, without ROS: its inputs (a train sample, a journey target
and the checks a target must pass, the kinds of input and the verdict on one), its settings, what a
replan is decided from and what became of it, and its outputs (the advice, the plan for
publication, the diagnostics). :class:`~train_advisory.onboard.session.ReplanSession` takes and
gives these; the replanner node translates them to and from messages.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from train_advisory.model.journey import MAX_PASSING_WINDOWS, TimingWindow
from train_advisory.model.line import MAX_RESTRICTION_MPS, MIN_RESTRICTION_MPS, SpeedRestriction
from train_advisory.model.zones import LowAdhesion, check_low_adhesion
from train_advisory.onboard import advice as advisor
from train_advisory.onboard.replan import PlanStatus
from train_advisory.planning.optimizer import OptimizerSettings
from train_advisory.planning.plan import Plan
from train_advisory.planning.problem import Tolerances
from train_advisory.planning.uncertainty import DriverModel, ParameterUncertainty
from train_advisory.sim.simulator import Simulator

__all__ = [
    "MAX_RESTRICTIONS", "AdviceOutput", "ClockJump", "DiagnosticLevel", "DiagnosticsSnapshot", "InputKind",
    "InputVerdict", "JourneyTarget", "PlanOutput", "RejectionTally", "ReplanDecision", "ReplanOutcome",
    "ReplanOutcomeKind", "ReplanReason", "ReplanRequest", "SessionSettings", "TrainSample",
]


MAX_RESTRICTIONS = 200          # temporary speed restrictions on one journey (a message is bounded)


# -- inputs ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainSample:
    """One accepted train state: position along the line, speed, its time stamp (the clock the
    journey's times are on) and when it was received (``time.monotonic``)."""

    position_m: float
    speed_mps: float
    time_s: float
    received_monotonic_s: float


@dataclass(frozen=True)
class JourneyTarget:
    """Where and when the train is to go: from ``origin_m`` (the platform it departs from, not
    before ``departure_s``) to a stop at ``destination_m`` at ``arrival_s``; on line ``line_id``
    with train ``train_id`` ("" when not given: a received journey must give both), under the
    temporary speed ``restrictions``. Positions are run positions on the session's line as
    travelled (the node converts from the line's chainage)."""

    journey_id: str
    origin_m: float
    destination_m: float
    departure_s: float
    arrival_s: float
    line_id: str = ""
    train_id: str = ""
    restrictions: tuple[SpeedRestriction, ...] = ()
    # low-adhesion stretches (run positions) and passing windows (run positions, clock times; passed
    # at TimingWindow.min_speed_mps or more)
    low_adhesion: tuple[LowAdhesion, ...] = ()
    timing_points: tuple[TimingWindow, ...] = ()

    def invalid_reason(self, line_length_m: float) -> str | None:
        """Why this target cannot be planned on a line of ``line_length_m``; None when it can."""
        for name in ("origin_m", "destination_m", "departure_s", "arrival_s"):
            if not math.isfinite(getattr(self, name)):
                return f"{name} is not finite"
        if not 0.0 <= self.origin_m <= line_length_m:
            return f"origin_m {self.origin_m:g} is outside the line (0 to {line_length_m:g})"
        if not 0.0 < self.destination_m <= line_length_m:
            return f"destination_m {self.destination_m:g} is outside the line (0 to {line_length_m:g})"
        if not self.destination_m > self.origin_m:
            return f"destination_m {self.destination_m:g} is not ahead of origin_m {self.origin_m:g}"
        if not self.arrival_s > self.departure_s:
            return f"arrival_s {self.arrival_s:g} is not after departure_s {self.departure_s:g}"
        if len(self.restrictions) > MAX_RESTRICTIONS:
            return f"{len(self.restrictions)} temporary speed restrictions: at most {MAX_RESTRICTIONS}"
        for i, r in enumerate(self.restrictions):
            if not all(math.isfinite(x) for x in (r.start_m, r.end_m, r.limit_mps)):
                return f"restriction {i} is not finite"
            if not 0.0 <= r.start_m < r.end_m <= line_length_m:
                return (f"restriction {i} ({r.start_m:g} to {r.end_m:g} m) is not a stretch of the line "
                        f"(0 to {line_length_m:g}, start < end)")
            if not MIN_RESTRICTION_MPS <= r.limit_mps <= MAX_RESTRICTION_MPS:
                return (f"restriction {i}: limit {r.limit_mps:g} m/s is outside {MIN_RESTRICTION_MPS:.2f} to "
                        f"{MAX_RESTRICTION_MPS:.1f} m/s")
        if len(self.low_adhesion) > MAX_RESTRICTIONS:
            return f"{len(self.low_adhesion)} low-adhesion stretches: at most {MAX_RESTRICTIONS}"
        why = check_low_adhesion(self.low_adhesion, line_length_m)
        if why:
            return why
        if len(self.timing_points) > MAX_PASSING_WINDOWS:
            return f"{len(self.timing_points)} passing windows: at most {MAX_PASSING_WINDOWS}"
        previous = -math.inf
        for i, w in enumerate(self.timing_points):
            if not math.isfinite(w.position_m):
                return f"timing point {i}: position is not finite"
            if not self.origin_m < w.position_m < self.destination_m:
                return (f"timing point {i} ({w.position_m:g} m) is not between origin_m {self.origin_m:g} and "
                        f"destination_m {self.destination_m:g}")
            if w.position_m <= previous:
                return f"timing point {i} ({w.position_m:g} m) is not after the one before it ({previous:g} m)"
            previous = w.position_m
            bounds = [x for x in (w.earliest_s, w.latest_s) if x is not None]
            if not bounds or not all(math.isfinite(x) for x in bounds):
                return f"timing point {i}: give a finite earliest or latest time (NaN = unbounded, not both)"
            if w.earliest_s is not None and w.latest_s is not None and w.latest_s < w.earliest_s:
                return f"timing point {i}: latest {w.latest_s:g} s is before earliest {w.earliest_s:g} s"
        return None


class InputKind(StrEnum):
    STATE = "state"
    ENERGY = "energy"
    WIND = "wind"
    JOURNEY = "journey"


@dataclass(frozen=True)
class InputVerdict:
    """Whether an input was taken; if not, why."""

    accepted: bool
    reason: str = ""


@dataclass(frozen=True)
class RejectionTally:
    count: int = 0
    last_reason: str = ""


@dataclass(frozen=True)
class SessionSettings:
    segment_length_m: float = 200.0
    initial_budget_s: float = 20.0           # wall-clock budget of the first plan (no previous plan)
    replan_budget_s: float = 0.45            # p95 of the replan latency <= 0.5 s (the requirement)
    replan_period_s: float = 30.0            # replan at least this often (clock s)
    drift: advisor.DriftThresholds = advisor.DriftThresholds()
    stale_after_s: float = 3.0               # a train sample older than this (clock s) is stale
    first_plan_settings: OptimizerSettings | None = None  # None: the replan's own (short) settings
    tolerances: Tolerances = Tolerances()    # of the problems, and of the acceptance of their plans
    arriving_within_m: float = 50.0          # this close to the destination, nothing is left to replan
    max_position_jump_back_m: float = 5.0    # odometry may step back this much, not more
    max_stamp_lead_s: float = 300.0          # a state stamped further ahead of the clock is refused
    at_origin_within_m: float = 1.0          # standing this close to the origin = waiting to depart
    # the advised command is the plan's where the train will be this long from now (clock s): a
    # person acts on a change about a second after it is shown, and so on its point (0: at once)
    advice_lead_s: float = 0.0
    # plans aim to arrive this much before the scheduled arrival (at most ``time_reserve_fraction``
    # of the running time left; JourneyProblem.time_reserve_s): what the driver loses to the plan
    # (a late reaction, a gentler stop by sight at the platform, a replan that did not get through)
    # comes out of the reserve, not out of the punctuality. A plan that keeps the schedule but not
    # the reserve is still on time.
    time_reserve_s: float = 3.0
    time_reserve_fraction: float = 0.05
    # with a calibration's parameter uncertainty: the on-time probability of the installed plans
    on_time: OnTimeCheck | None = None


@dataclass(frozen=True)
class OnTimeCheck:
    """How the session judges its plans' punctuality: a Monte Carlo of each installed plan over
    ``draws`` trains drawn from ``uncertainty`` and a ``driver`` (planning/on_time.py), at most
    once every ``period_s`` clock seconds (the last estimate is shown meanwhile)."""

    uncertainty: ParameterUncertainty
    draws: int = 500
    driver: DriverModel = DriverModel()
    period_s: float = 60.0
    seed: int = 0


@dataclass(frozen=True)
class OnTimeEstimate:
    """The on-time probability of plan ``plan_id``, from a plan made at clock ``time_s``."""

    plan_id: str
    time_s: float
    probability: float
    draws: int
    arrival_error_p05_s: float
    arrival_error_p95_s: float
    wall_s: float


# -- replanning -----------------------------------------------------------------------------------
class ReplanReason(StrEnum):
    NO_PLAN = "no plan"        # due: there is no plan (first plan, or a new journey)
    PERIOD = "period"          # due: the replan period has passed (or the wind forecast changed)
    DRIFT = "drift"            # due: the train is off the plan's time or speed
    CLOCK = "clock jump"       # due: the clock jumped; a plan from the first state on the new clock
    PREPARING = "preparing"    # not due: the engine's compiled code is still being prepared
    NO_STATE = "no state"      # not due: no train sample yet
    ARRIVING = "arriving"      # not due: the plan's last segment brings the train to the stop
    WAITING = "waiting to depart"  # not due (but for the period): standing at the origin before the departure
    BUSY = "busy"              # due, but a replan is still running
    NOT_DUE = "not due"


@dataclass(frozen=True)
class ReplanRequest:
    """What a replan works from, captured when it was decided."""

    reason: ReplanReason
    sample: TrainSample
    previous: Plan | None
    journey: JourneyTarget
    sim: Simulator = field(repr=False)
    journey_generation: int = 0
    clock_epoch: int = 0       # the session's clock epoch when decided (a clock jump starts a new one)


@dataclass(frozen=True)
class ReplanDecision:
    reason: ReplanReason
    request: ReplanRequest | None = None   # set when a replan is to start now

    @property
    def due(self) -> bool:
        return self.request is not None


@dataclass(frozen=True)
class ClockJump:
    """The clock the journey's times are on moved by ``delta_s`` (+ forward, - back) in one step,
    to ``now_s``: a bag replayed in a loop, a simulation restarted, an NTP step of the system
    clock. ``clock`` names which clock."""

    delta_s: float
    now_s: float
    clock: str = "the clock"

    def describe(self) -> str:
        way = "forward" if self.delta_s > 0 else "back"
        return f"{self.clock} jumped {way} by {abs(self.delta_s):.1f} s (to {self.now_s:.1f} s)"


class ReplanOutcomeKind(StrEnum):
    INSTALLED = "installed"    # the result's plan is the session's plan now (with its journey)
    DEGRADED = "degraded"      # no plan installed; the last valid plan (if any) is kept, marked degraded
    DROPPED = "dropped"        # the journey or the clock changed while the replan ran; result discarded
    JOURNEY_REJECTED = "journey rejected"   # a pending journey's first plan failed: journey and plan kept


@dataclass(frozen=True)
class ReplanOutcome:
    kind: ReplanOutcomeKind
    status: PlanStatus         # the session's plan status afterwards
    reason: str                # why it was not installed (or the installed result's reason)
    plan_id: str

    @property
    def installed(self) -> bool:
        return self.kind is ReplanOutcomeKind.INSTALLED


# -- outputs --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AdviceOutput:
    """The advice to the driver now. Without a train sample, position, speed and the command are 0
    and the action ``none``; ``status`` is STALE when the sample is too old (or missing while there
    is a plan)."""

    plan_id: str
    status: PlanStatus
    action: str
    u: float
    position_m: float
    speed_mps: float
    target_speed_mps: float
    time_ahead_s: float        # + ahead of the plan's schedule, - behind
    consumed_energy_j: float   # the meter's net energy so far (consumed - regenerated)
    predicted_energy_j: float | None   # the plan's net energy from here to the destination; None without a plan
    next_action: str = "none"          # the plan's next phase and where it begins (run position)
    next_change_m: float = math.nan
    next_target_speed_mps: float = math.nan
    # the arrival the plan and the train's place on it predict, less the scheduled one (+ late); NaN without a plan
    predicted_arrival_error_s: float = math.nan
    on_time_probability: float = math.nan   # of the latest plan judged (OnTimeCheck); NaN without one
    notice: str = ""                         # what the line imposes on the current or next phase
    next_window: TimingWindow | None = None  # the next passing window ahead of the train (run position)
    next_window_planned_s: float = math.nan  # when the plan passes it


@dataclass(frozen=True)
class PlanOutput:
    """The installed plan (or None) with its status, for publication."""

    plan: Plan | None
    plan_id: str
    journey: JourneyTarget
    status: PlanStatus
    reason: str
    replan_wall_s: float
    segment_limit_mps: np.ndarray | None = field(default=None, repr=False)  # lowest limit on each segment


class DiagnosticLevel(StrEnum):
    OK = "ok"
    WARN = "warn"


@dataclass(frozen=True)
class DiagnosticsSnapshot:
    level: DiagnosticLevel
    message: str
    values: Mapping[str, str]

