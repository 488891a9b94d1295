"""The replanner's session: what the onboard replanner knows and decides, without ROS.

A :class:`ReplanSession` holds the latest train sample, the journey target, the simulator (line,
train, wind forecast), the installed plan and its status. It validates every input (and counts
what it rejects, with the reason), decides when a replan is due, builds the problem of a replan,
installs a replan's result or keeps the last valid plan marked degraded, and gives the advice,
the plan and the diagnostics as named results (the value types it takes and gives are in
:mod:`~train_advisory.onboard.session_types`).

The current journey received again with other temporary speed restrictions is taken at once (a
restriction is obeyed whatever the schedule; the replan it triggers may be the fastest plan,
marked infeasible). A new journey is checked on receipt (finite numbers, on the line, destination ahead, the line and
train this session runs, arrival after departure and no earlier than the minimum running time
allows) and then only *pending*: the current journey and its plan stay (the plan marked degraded,
"new journey ... pending") until the new journey's own first plan is valid; then journey and plan
change together. A rejected journey (on receipt, or because its first plan failed) changes
nothing but the count of rejections and the journey notice of the diagnostics. A replan's result
is installed only for the journey it was made for. The replanner node only moves messages in and
out; it calls the session from several threads (input callbacks, timers, the replan worker), so
every method takes the session's lock, except the optimisation itself, which runs unlocked.

A session starts *preparing*: no replan is decided until :meth:`ReplanSession.prepare` has driven
every compiled variant a plan needs (:func:`~train_advisory.planning.warm_up.warm_up`, loaded from
numba's cache after the set-up, compiled otherwise), so no plan the schedule depends on is made
while code compiles. The diagnostics say "preparing" meanwhile, and the advice has no plan: the
simulated train waits at the origin, its clock stopped, until the first plan's advice.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass

from train_advisory.errors import InputError
from train_advisory.model.line import SpeedRestriction
from train_advisory.model.wind import WindProfile
from train_advisory.model.zones import LowAdhesion
from train_advisory.onboard import advice as advisor
from train_advisory.onboard.replan import PlanStatus, ReplanResult, replan
from train_advisory.onboard.session_types import (
    AdviceOutput,
    ClockJump,
    DiagnosticLevel,
    DiagnosticsSnapshot,
    InputKind,
    InputVerdict,
    JourneyTarget,
    OnTimeEstimate,
    PlanOutput,
    RejectionTally,
    ReplanDecision,
    ReplanOutcome,
    ReplanOutcomeKind,
    ReplanReason,
    ReplanRequest,
    SessionSettings,
    TrainSample,
)
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.on_time import plan_on_time_probability
from train_advisory.planning.plan import Plan
from train_advisory.planning.problem import JourneyProblem, Tolerances
from train_advisory.planning.warm_up import WarmUpReport, warm_up
from train_advisory.sim.simulator import Simulator

__all__ = ["ReplanSession", "first_plan_valid", "plan_acceptable", "replan_start_time_s"]


# -- the rules ------------------------------------------------------------------------------------
def replan_start_time_s(sample: TrainSample, journey: JourneyTarget, at_origin_within_m: float = 1.0) -> float:
    """The departure rule: a train standing at the origin is planned from the scheduled departure
    (or from now, once that has passed); otherwise from the sample's time."""
    standing_at_origin = sample.speed_mps == 0.0 and abs(sample.position_m - journey.origin_m) < at_origin_within_m
    return max(sample.time_s, journey.departure_s) if standing_at_origin else sample.time_s


def plan_acceptable(result: ReplanResult, have_plan: bool, tolerances: Tolerances = Tolerances()) -> bool:
    """The acceptance rule: a replan's plan is installed only when it has a finite energy and never
    exceeds the speed limit by more than the overspeed tolerance, and it is either OK, or the
    fastest plan of an infeasible schedule, or there is no plan yet (a degraded plan beats none;
    otherwise a degraded result keeps the last valid plan)."""
    if result.plan is None or not advisor.never_over_limit(result.plan, tolerances.overspeed_mps):
        return False
    return result.status in (PlanStatus.OK, PlanStatus.INFEASIBLE) or not have_plan


def first_plan_valid(result: ReplanResult, tolerances: Tolerances = Tolerances()) -> bool:
    """The rule for a new journey's first plan, which replaces the current journey and its plan:
    acceptable as a first plan (:func:`plan_acceptable` without a plan), and OK, or the fastest
    plan of an infeasible schedule, or degraded (over budget) but meeting every tolerance."""
    if not plan_acceptable(result, False, tolerances):
        return False
    return result.status in (PlanStatus.OK, PlanStatus.INFEASIBLE) or bool(result.plan.residuals.feasible)


@dataclass(frozen=True)
class _Pending:
    """A new journey waiting for its first plan, and the status the current plan had before."""

    journey: JourneyTarget
    token: int
    kept_status: PlanStatus
    kept_reason: str


# -- the session ----------------------------------------------------------------------------------
class ReplanSession:
    """The replanner's state and rules (see the module docstring). Thread-safe."""

    def __init__(self, sim: Simulator, journey: JourneyTarget, settings: SessionSettings = SessionSettings(), *,
                 source: str = "journey", monotonic: Callable[[], float] = time.monotonic,
                 prepared: WarmUpReport | None = None):
        """``prepared``: the warm-up another session of this process has done already (the same
        compiled variants serve every line and direction): this session is ready at once."""
        self.settings = settings
        self._monotonic = monotonic
        self._lock = threading.Lock()
        # minimum running time per (restrictions, origin, destination), for the current wind
        self._min_time_s: dict[tuple[tuple[SpeedRestriction, ...], float, float], float] = {}
        self._sim = sim          # the line as travelled without restrictions, the train, the latest wind
        self._restricted: dict[tuple[SpeedRestriction, ...], Simulator] = {}   # per journey restrictions
        # the stack's own journey may leave line_id and train_id empty; a received one may not
        why = self._journey_problem(journey, sim, require_ids=False)
        if why:
            raise InputError(source, "journey", why)
        self._journey = journey
        self._journey_generation = 0     # the token of the current journey (a request carries its journey's)
        self._last_token = 0
        self._pending: _Pending | None = None
        self._journey_notice = ""        # why the latest journey received was rejected ("" once one is taken)
        self._sample: TrainSample | None = None
        self._energy_j = 0.0
        self._plan: Plan | None = None
        self._plan_id = ""
        self._status, self._reason = PlanStatus.NONE, ("no plan yet" if prepared is not None
                                                       else "preparing: loading or compiling the engine")
        self._ready: WarmUpReport | None = prepared   # set by prepare(): then replans may be decided
        self._last_replan_clock_s = -math.inf
        self._last_replan_wall_s = 0.0
        self._replans = {PlanStatus.OK: 0, PlanStatus.DEGRADED: 0, PlanStatus.INFEASIBLE: 0}
        self._rejections = {kind: RejectionTally() for kind in InputKind}
        self._clock_epoch = 0            # +1 at each clock jump: a replan decided before one is dropped
        self._clock_jumps = 0
        self._last_clock_jump: ClockJump | None = None
        self._fresh_plan_due = False     # after a clock jump until a plan on the new clock is installed
        self._on_time: OnTimeEstimate | None = None   # the latest plan judged (settings.on_time)

    # -- start-up -------------------------------------------------------------------------------
    def prepare(self) -> WarmUpReport:
        """Load (or compile) every variant of the engine a plan of this session needs, then take
        replans (blocking, without the lock held; call it before the first :meth:`next_replan`
        can matter, e.g. as the replan worker's first job). Idempotent."""
        with self._lock:
            if self._ready is not None:
                return self._ready
            sim, origin = self._sim, self._journey.origin_m
        report = warm_up(sim, origin)
        with self._lock:
            self._ready = report
            if self._plan is None and self._status is PlanStatus.NONE:
                self._reason = "no plan yet"
        return report

    @property
    def warm_up(self) -> WarmUpReport | None:
        """What :meth:`prepare` did (None until it is done)."""
        with self._lock:
            return self._ready

    def arrived(self) -> bool:
        """Whether the train stands (speed 0) within ``arriving_within_m`` of the destination."""
        with self._lock:
            sample = self._sample
            return (sample is not None and sample.speed_mps == 0.0
                    and abs(sample.position_m - self._journey.destination_m) <= self.settings.arriving_within_m)

    @property
    def ready(self) -> bool:
        """Whether :meth:`prepare` has finished (replans are decided only then)."""
        with self._lock:
            return self._ready is not None

    # -- read-only views ------------------------------------------------------------------------
    @property
    def sim(self) -> Simulator:
        """The simulator of the current journey (its restrictions on the line, the latest wind)."""
        with self._lock:
            return self._sim_for_journey_locked(self._journey)

    def _sim_for_journey_locked(self, journey: JourneyTarget) -> Simulator:
        """:meth:`_sim_for_locked` for ``journey``'s restrictions and low-adhesion stretches."""
        return self._sim_for_locked(journey.restrictions, journey.low_adhesion)

    def _sim_for_locked(self, restrictions: tuple[SpeedRestriction, ...],
                        low_adhesion: tuple[LowAdhesion, ...] = ()) -> Simulator:
        """The simulator a journey is planned on: the line with the journey's temporary speed
        ``restrictions`` and ``low_adhesion`` stretches (one per set of them, built once per wind
        forecast). The caller holds the lock; building one tabulates a track profile (tens of
        milliseconds)."""
        if not restrictions and not low_adhesion:
            return self._sim
        key = (restrictions, low_adhesion)
        sim = self._restricted.get(key)
        if sim is None:
            base = self._sim
            sim = Simulator(base.line.with_restrictions(restrictions).with_low_adhesion(low_adhesion), base.train,
                            base.wind, dt_s=base.dt_s, grid_step_m=base.profile.step_m)
            self._restricted[key] = sim
        return sim

    @property
    def journey(self) -> JourneyTarget:
        """The current journey: the one the plan is for (a new one is pending until its first plan)."""
        with self._lock:
            return self._journey

    @property
    def pending_journey(self) -> JourneyTarget | None:
        """A new journey waiting for its first plan; None when there is none."""
        with self._lock:
            return self._pending.journey if self._pending is not None else None

    @property
    def journey_notice(self) -> str:
        """Why the latest journey received was rejected; "" when it was taken (or none came)."""
        with self._lock:
            return self._journey_notice

    @property
    def sample(self) -> TrainSample | None:
        with self._lock:
            return self._sample

    @property
    def plan(self) -> Plan | None:
        with self._lock:
            return self._plan

    @property
    def has_plan(self) -> bool:
        return self.plan is not None

    @property
    def plan_id(self) -> str:
        with self._lock:
            return self._plan_id

    @property
    def status(self) -> PlanStatus:
        with self._lock:
            return self._status

    @property
    def reason(self) -> str:
        with self._lock:
            return self._reason

    @property
    def consumed_energy_j(self) -> float:
        with self._lock:
            return self._energy_j

    @property
    def last_replan_wall_s(self) -> float:
        """How long the latest replan took (wall-clock s; 0 before the first)."""
        with self._lock:
            return self._last_replan_wall_s

    def replan_count(self, status: PlanStatus) -> int:
        """Replans that returned ``status`` (whether their plan was installed or not)."""
        with self._lock:
            return self._replans.get(status, 0)

    def rejections(self, kind: InputKind) -> RejectionTally:
        with self._lock:
            return self._rejections[kind]

    # -- inputs ---------------------------------------------------------------------------------
    def reject(self, kind: InputKind, why: str) -> InputVerdict:
        """Reject an input the caller found wrong before it reached the session (e.g. a journey
        the other way along the line): counted and reported like the session's own rejections
        (a journey's ``why`` is also the journey notice of the diagnostics)."""
        with self._lock:
            if kind is InputKind.JOURNEY:
                self._journey_notice = why
            return self._reject(kind, why)

    def _reject(self, kind: InputKind, why: str) -> InputVerdict:
        """Count a rejection; the caller holds the lock."""
        self._rejections[kind] = RejectionTally(self._rejections[kind].count + 1, why)
        return InputVerdict(False, why)

    def receive_state(self, position_m: float, speed_mps: float, time_s: float,
                      received_monotonic_s: float | None = None, *, clock_s: float | None = None) -> InputVerdict:
        """A train state: finite, not moving backwards, on the line, not back in time, not jumping
        back by more than ``max_position_jump_back_m``. With ``clock_s`` (the clock now): not stamped
        more than ``max_stamp_lead_s`` ahead of it (a busy node's clock lags the states' stamps by
        seconds, so the margin is wide); and when the last sample is ahead of the clock by more than
        ``stale_after_s`` (stamped before a jump back of the clock, or bogus), a state on the clock
        replaces it even though it goes back: one odd sample must not hold off every later one."""
        s, v, t = float(position_m), float(speed_mps), float(time_s)
        with self._lock:
            length = self._sim.line.length_m
            if not (math.isfinite(s) and math.isfinite(v)):
                return self._reject(InputKind.STATE, "position_m or speed_mps is not finite")
            if not math.isfinite(t):
                return self._reject(InputKind.STATE, "the time stamp is not finite")
            if clock_s is not None and t > clock_s + self.settings.max_stamp_lead_s:
                return self._reject(InputKind.STATE, f"header.stamp {t:.3f} s is {t - clock_s:.1f} s ahead of the "
                                                     f"clock ({clock_s:.3f} s)")
            if v < 0.0:
                return self._reject(InputKind.STATE, f"speed_mps {v:g} is negative")
            if not 0.0 <= s <= length:
                return self._reject(InputKind.STATE, f"position_m {s:g} is outside the line (0 to {length:g})")
            last = self._sample
            lead = self.settings.stale_after_s
            if last is not None and clock_s is not None and last.time_s > clock_s + lead >= t:
                last = None   # the last sample is the odd one: from before a clock jump back
            if last is not None:
                if t < last.time_s:
                    return self._reject(InputKind.STATE,
                                        f"header.stamp {t:.3f} s goes back from {last.time_s:.3f} s")
                if s < last.position_m - self.settings.max_position_jump_back_m:
                    return self._reject(InputKind.STATE,
                                        f"position_m jumped back from {last.position_m:.1f} to {s:.1f} m")
            received = self._monotonic() if received_monotonic_s is None else float(received_monotonic_s)
            self._sample = TrainSample(s, v, t, received)
        return InputVerdict(True)

    def clock_jumped(self, jump: ClockJump) -> None:
        """The clock jumped (:class:`ClockJump`): what was stamped on the old clock no longer
        counts. The train sample is dropped (the next state on the new clock is taken), a replan
        decided before the jump is dropped when it ends, the plan is kept but marked degraded, and
        a replan is due with the first state on the new clock (warm-started from the plan's command,
        which is by position; its times are the old clock's). Counted and said in the diagnostics."""
        with self._lock:
            self._clock_epoch += 1
            self._clock_jumps += 1
            self._last_clock_jump = jump
            self._sample = None
            self._last_replan_clock_s = -math.inf
            self._fresh_plan_due = True
            if self._plan is not None:
                self._set_plan_status(PlanStatus.DEGRADED, f"{jump.describe()}: replanning on the new clock; "
                                                           "the plan shown was made before")

    def receive_energy(self, consumed_j: float, regenerated_j: float) -> InputVerdict:
        with self._lock:
            if not (math.isfinite(consumed_j) and math.isfinite(regenerated_j)):
                return self._reject(InputKind.ENERGY, "consumed_j or regenerated_j is not finite")
            self._energy_j = float(consumed_j) - float(regenerated_j)
        return InputVerdict(True)

    def receive_wind(self, position_m, along_track_mps, source: str = "wind forecast") -> InputVerdict:
        """A new wind forecast: the simulator is rebuilt with it and a replan is due at once."""
        try:
            wind = WindProfile.from_arrays(position_m, along_track_mps, source)
        except InputError as exc:
            with self._lock:
                return self._reject(InputKind.WIND, str(exc))
        with self._lock:
            current = self._sim
        sim = Simulator(current.line, current.train, wind, dt_s=current.dt_s, grid_step_m=current.profile.step_m)
        with self._lock:   # built outside the lock: tabulating the profile takes a while
            self._sim = sim
            self._restricted.clear()      # rebuilt with the new wind when next needed
            self._min_time_s.clear()      # the fastest run depends on the wind
            self._last_replan_clock_s = -math.inf
        return InputVerdict(True)

    def minimum_running_time_s(self, origin_m: float, destination_m: float,
                               restrictions: tuple[SpeedRestriction, ...] = (),
                               low_adhesion: tuple[LowAdhesion, ...] = ()) -> float:
        """The minimum-time run's running time from a standstill at ``origin_m`` to a stop at
        ``destination_m`` under ``restrictions`` and ``low_adhesion`` (cached until the wind
        forecast changes). Raises :class:`InputError` when there is no such run."""
        key = (tuple(restrictions), tuple(low_adhesion), float(origin_m), float(destination_m))
        with self._lock:
            cached = self._min_time_s.get(key)
            base = self._sim
            sim = self._sim_for_locked(key[0], key[1])
        if cached is not None:
            return cached
        t_min = minimum_time_run(sim, key[2], key[3]).running_time_s   # outside the lock: a simulation
        with self._lock:
            if base is self._sim:
                self._min_time_s[key] = t_min
        return t_min

    def _journey_problem(self, journey: JourneyTarget, sim: Simulator, *, require_ids: bool) -> str | None:
        """Why ``journey`` cannot be planned on ``sim`` (None when it can): the target's own
        checks, the line and train ids, and a scheduled running time no shorter than the
        minimum-time run's (less the arrival tolerance, within which that run counts as on time)."""
        why = journey.invalid_reason(sim.line.length_m)
        if why:
            return why
        for name, what, runs in (("line_id", "line", sim.line.line_id), ("train_id", "train", sim.train.train_id)):
            given = getattr(journey, name)
            if not given and require_ids:
                return f"{name} is empty (this stack runs {what} {runs!r})"
            if given and given != runs:
                return f"{name} {given!r} is not the {what} this stack runs ({runs!r})"
        try:
            t_min = self.minimum_running_time_s(journey.origin_m, journey.destination_m, journey.restrictions,
                                                journey.low_adhesion)
        except InputError as exc:
            return f"no run from {journey.origin_m:g} to {journey.destination_m:g} m: {exc.problem}"
        running = journey.arrival_s - journey.departure_s
        if running < t_min - self.settings.tolerances.arrival_time_s:
            return (f"scheduled running time {running:.1f} s (departure_s {journey.departure_s:g} to arrival_s "
                    f"{journey.arrival_s:g}) is under the minimum running time {t_min:.1f} s from "
                    f"{journey.origin_m:g} to {journey.destination_m:g} m")
        return None

    def receive_journey(self, journey: JourneyTarget) -> InputVerdict:
        """A new journey target. Checked (see :meth:`_journey_problem`, and the train must not be
        at or past its destination already); a rejected one is counted and changes nothing else.
        A valid one is *pending*: the current journey and its plan (marked degraded) stay until
        its first plan is valid (:meth:`install`). The current or pending journey again is a no-op
        (the current one again cancels a pending one)."""
        with self._lock:
            sim, sample, current, pending = self._sim, self._sample, self._journey, self._pending
            if journey == current:
                if pending is not None:
                    self._pending = None
                    self._set_visible_status(pending.kept_status, pending.kept_reason)
                return InputVerdict(True, "already the current journey")
            if pending is not None and journey == pending.journey:
                return InputVerdict(True, "already pending")
        if dataclasses.replace(journey, restrictions=current.restrictions, low_adhesion=current.low_adhesion,
                               timing_points=current.timing_points) == current:
            return self._change_restrictions(journey, sim)
        why = self._journey_problem(journey, sim, require_ids=True)   # unlocked: may simulate a minimum-time run
        if not why and sample is not None:
            why = self._past_destination(sample, journey)
        with self._lock:
            if why:
                self._journey_notice = self._notice(journey, why)
                return self._reject(InputKind.JOURNEY, why)
            self._last_token += 1
            kept = (self._pending.kept_status, self._pending.kept_reason) if self._pending is not None \
                else (self._status, self._reason)
            self._pending = _Pending(journey, self._last_token, *kept)
            self._journey_notice = ""
            if self._plan is not None:
                self._status, self._reason = PlanStatus.DEGRADED, (
                    f"new journey {journey.journey_id} pending: the plan of {self._journey.journey_id} is kept "
                    f"until the new journey's first plan is valid")
            else:
                self._reason = f"new journey {journey.journey_id} pending"
        return InputVerdict(True)

    def _change_restrictions(self, journey: JourneyTarget, sim: Simulator) -> InputVerdict:
        """The current journey with other temporary speed restrictions (or low-adhesion stretches,
        or passing windows): taken at once, never
        pending nor refused for its schedule (a restriction is to be obeyed, whether the
        timetable can still be kept or not: the replan then gives the fastest plan, marked
        infeasible). The plan made before is kept, marked degraded, until the replan, which is due
        at once; a replan still running for the old restrictions is dropped."""
        why = journey.invalid_reason(sim.line.length_m)
        with self._lock:
            if why:
                self._journey_notice = self._notice(journey, why)
                return self._reject(InputKind.JOURNEY, why)
            before = self._journey
            self._last_token += 1
            self._journey, self._journey_generation = journey, self._last_token
            self._journey_notice = ""
            self._last_replan_clock_s = -math.inf
            changed = [f"{what} changed ({len(now)} in force)" for what, now, then in (
                ("temporary speed restrictions", journey.restrictions, before.restrictions),
                ("low-adhesion stretches", journey.low_adhesion, before.low_adhesion),
                ("passing windows", journey.timing_points, before.timing_points)) if now != then]
            reason = f"{', '.join(changed)}: replanning; the plan shown was made before"
            if self._plan is not None:
                self._status, self._reason = PlanStatus.DEGRADED, reason
        return InputVerdict(True, reason)

    def _past_destination(self, sample: TrainSample, journey: JourneyTarget) -> str | None:
        """Why ``journey`` cannot be planned from ``sample``: the train is (within
        ``arriving_within_m``) at or past its destination. None otherwise."""
        if sample.position_m >= journey.destination_m - self.settings.arriving_within_m:
            return (f"the train at {sample.position_m:.0f} m is already at or past destination_m "
                    f"{journey.destination_m:g}")
        return None

    def _notice(self, journey: JourneyTarget, why: str) -> str:
        """The journey notice of a rejection; the caller holds the lock."""
        return f"journey {journey.journey_id!r} rejected: {why}; journey {self._journey.journey_id!r} kept"

    def _set_visible_status(self, status: PlanStatus, reason: str) -> None:
        self._status, self._reason = status, reason

    def _set_plan_status(self, status: PlanStatus, reason: str) -> None:
        """The current plan's status; while a journey is pending, the one to restore if it fails
        (the visible status says "pending" meanwhile). The caller holds the lock."""
        if self._pending is not None:
            self._pending = dataclasses.replace(self._pending, kept_status=status, kept_reason=reason)
        else:
            self._status, self._reason = status, reason

    def _reject_pending(self, why: str) -> None:
        """The pending journey is rejected: counted, noticed, the current plan's status back.
        The caller holds the lock."""
        pending = self._pending
        assert pending is not None
        self._pending = None
        self._status, self._reason = pending.kept_status, pending.kept_reason
        self._journey_notice = self._notice(pending.journey, why)
        self._reject(InputKind.JOURNEY, f"journey {pending.journey.journey_id!r}: {why}")

    # -- replanning -----------------------------------------------------------------------------
    def next_replan(self, now_s: float, *, busy: bool = False) -> ReplanDecision:
        """Whether to start a replan at clock time ``now_s``; ``busy``: a replan is still running.
        A pending journey's first plan comes before anything else. A decision to replan is taken
        as started: the period counts from ``now_s``."""
        with self._lock:
            sample, plan, pending = self._sample, self._plan, self._pending
            if self._ready is None:
                return ReplanDecision(ReplanReason.PREPARING)
            if sample is None:
                return ReplanDecision(ReplanReason.NO_STATE)
            if pending is not None:
                past = self._past_destination(sample, pending.journey)
                if past:
                    self._reject_pending(past)
                else:
                    if busy:
                        return ReplanDecision(ReplanReason.BUSY)
                    self._last_replan_clock_s = now_s
                    return ReplanDecision(ReplanReason.NO_PLAN, ReplanRequest(
                        ReplanReason.NO_PLAN, sample, None, pending.journey,
                        self._sim_for_journey_locked(pending.journey), pending.token, self._clock_epoch))
            if sample.position_m >= self._journey.destination_m - self.settings.arriving_within_m:
                return ReplanDecision(ReplanReason.ARRIVING)
            if plan is None:
                reason = ReplanReason.NO_PLAN
            elif self._fresh_plan_due:
                # the plan's command by position still holds; its times are on the old clock: a
                # warm replan from the state on the new clock (in the replan budget: the clock runs)
                reason = ReplanReason.CLOCK
            elif now_s - self._last_replan_clock_s >= self.settings.replan_period_s:
                reason = ReplanReason.PERIOD
            elif replan_start_time_s(sample, self._journey, self.settings.at_origin_within_m) > sample.time_s:
                # the plan starts at the departure: a train waiting for it is not behind the plan
                return ReplanDecision(ReplanReason.WAITING)
            elif advisor.drifted(plan, sample.position_m, sample.speed_mps, sample.time_s, self.settings.drift):
                reason = ReplanReason.DRIFT
            else:
                return ReplanDecision(ReplanReason.NOT_DUE)
            if busy:
                return ReplanDecision(ReplanReason.BUSY)
            self._last_replan_clock_s = now_s
            return ReplanDecision(reason, ReplanRequest(reason, sample, plan, self._journey,
                                                        self._sim_for_journey_locked(self._journey),
                                                        self._journey_generation, self._clock_epoch))

    def problem_for(self, request: ReplanRequest) -> JourneyProblem:
        """The rest of the journey from the request's sample, on the journey's segment grid. A
        train already past its scheduled arrival (held, or its clock jumped) is planned to arrive as
        soon as it can: the schedule is then infeasible and the replan gives the fastest plan."""
        j, sample = request.journey, request.sample
        start_s = replan_start_time_s(sample, j, self.settings.at_origin_within_m)
        return JourneyProblem(request.sim, sample.position_m, j.destination_m, max(j.arrival_s, start_s + 1.0),
                              time_reserve_s=self.time_reserve_s(j, start_s), start_speed_mps=sample.speed_mps,
                              start_time_s=start_s,
                              segment_length_m=self.settings.segment_length_m, segment_origin_m=j.origin_m,
                              tolerances=self.settings.tolerances,
                              timing_points=tuple(w for w in j.timing_points if w.position_m > sample.position_m + 1.0))

    def time_reserve_s(self, journey: JourneyTarget, start_s: float) -> float:
        """The time reserve of a plan from ``start_s``: ``time_reserve_s``, at most
        ``time_reserve_fraction`` of the running time left to the scheduled arrival."""
        left = max(journey.arrival_s - start_s, 0.0)
        return min(self.settings.time_reserve_s, self.settings.time_reserve_fraction * left)

    def run_replan(self, request: ReplanRequest, *, executor=None) -> ReplanOutcome:
        """Replan (blocking, without the lock held) and install the result. Never raises: a failed
        replan degrades the session instead (or rejects the pending journey it was for)."""
        try:
            problem = self.problem_for(request)
            first = request.previous is None
            budget = self.settings.initial_budget_s if first else self.settings.replan_budget_s
            settings = self.settings.first_plan_settings if first else None
            result = replan(problem, request.previous, budget_s=budget, executor=executor,
                            **({"settings": settings} if settings is not None else {}))
        except Exception as exc:  # noqa: BLE001 - a replan must never take the replanner down
            return self.fail(request, f"replan failed: {exc}")
        outcome = self.install(request, result)
        if outcome.installed:
            self._judge_on_time(problem, result.plan, outcome.plan_id)
        return outcome

    def _judge_on_time(self, problem: JourneyProblem, plan: Plan, plan_id: str) -> None:
        """The installed plan's on-time probability (settings.on_time; blocking, without the lock
        held: 500 draws take about 0.5-1.5 s from the origin of the default journey), unless the
        latest estimate is younger than its period. A failure keeps the last estimate."""
        check = self.settings.on_time
        with self._lock:
            last = self._on_time
        if check is None or (last is not None and problem.start_time_s - last.time_s < check.period_s):
            return
        try:
            mc = plan_on_time_probability(problem, plan, check.uncertainty, draws=check.draws, seed=check.seed,
                                          driver=check.driver)
        except Exception:  # noqa: BLE001 - the estimate is advisory: without one the advice says NaN
            return
        q = mc.arrival_error_quantiles_s
        with self._lock:
            self._on_time = OnTimeEstimate(plan_id, problem.start_time_s, mc.on_time_probability, mc.draws,
                                           q.p05, q.p95, mc.wall_s)

    @property
    def on_time(self) -> OnTimeEstimate | None:
        """The latest on-time estimate (None without settings.on_time, or before the first)."""
        with self._lock:
            return self._on_time

    def install(self, request: ReplanRequest, result: ReplanResult) -> ReplanOutcome:
        """Install a replan's result, for the journey it was made for only:

        - the pending journey's first plan: if :func:`first_plan_valid`, journey and plan change
          together; else the journey is rejected and the current one and its plan kept;
        - the current journey's: installed if :func:`plan_acceptable`, else the last plan is kept,
          degraded;
        - any other journey's (replaced meanwhile): dropped."""
        with self._lock:
            self._last_replan_wall_s = result.wall_s
            self._replans[result.status] = self._replans.get(result.status, 0) + 1
            if request.clock_epoch != self._clock_epoch:
                return self._dropped(request)   # made from a state on the clock before a jump
            pending = self._pending
            if pending is not None and request.journey_generation == pending.token:
                if first_plan_valid(result, self.settings.tolerances):
                    self._pending = None
                    self._journey, self._journey_generation = pending.journey, pending.token
                    self._journey_notice = ""
                    self._on_time = None   # the old journey's estimate says nothing of the new one
                    return self._install_locked(result)
                why = f"its first plan is not valid ({result.status}: {result.reason or 'no plan'})"
                self._reject_pending(why)
                return ReplanOutcome(ReplanOutcomeKind.JOURNEY_REJECTED, self._status, why, self._plan_id)
            if request.journey_generation != self._journey_generation:
                return self._dropped(request)
            if plan_acceptable(result, self._plan is not None, self.settings.tolerances):
                return self._install_locked(result)
            return self._degrade_locked(result.reason or "replan gave no valid plan")

    def _install_locked(self, result: ReplanResult) -> ReplanOutcome:
        self._plan, self._plan_id = result.plan, uuid.uuid4().hex[:12]
        self._fresh_plan_due = False
        status = result.status if result.status in (PlanStatus.OK, PlanStatus.INFEASIBLE) else PlanStatus.DEGRADED
        self._set_plan_status(status, result.reason)
        return ReplanOutcome(ReplanOutcomeKind.INSTALLED, status, result.reason, self._plan_id)

    def _dropped(self, request: ReplanRequest) -> ReplanOutcome:
        what = "the clock jumped" if request.clock_epoch != self._clock_epoch else "the journey changed"
        return ReplanOutcome(ReplanOutcomeKind.DROPPED, self._status,
                             f"{what} during the replan for {request.journey.journey_id}", self._plan_id)

    def _degrade_locked(self, why: str) -> ReplanOutcome:
        if self._plan is not None:
            self._set_plan_status(PlanStatus.DEGRADED, why)
        return ReplanOutcome(ReplanOutcomeKind.DEGRADED, self._status, why, self._plan_id)

    def fail(self, request: ReplanRequest, why: str) -> ReplanOutcome:
        """A replan for ``request`` failed (raised): the pending journey it was for is rejected;
        for the current journey, the last plan is kept, degraded; for another one, nothing."""
        with self._lock:
            if request.clock_epoch != self._clock_epoch:
                return self._dropped(request)
            pending = self._pending
            if pending is not None and request.journey_generation == pending.token:
                self._reject_pending(f"its first plan failed ({why})")
                return ReplanOutcome(ReplanOutcomeKind.JOURNEY_REJECTED, self._status, why, self._plan_id)
            if request.journey_generation != self._journey_generation:
                return self._dropped(request)
            return self._degrade_locked(why)

    def degrade(self, why: str) -> ReplanOutcome:
        """Keep the last valid plan, marked degraded for ``why`` (no change without a plan)."""
        with self._lock:
            return self._degrade_locked(why)

    # -- outputs --------------------------------------------------------------------------------
    def advice(self, now_s: float) -> AdviceOutput:
        """The advice for the latest sample at clock time ``now_s``."""
        with self._lock:
            sample, plan, status, plan_id = self._sample, self._plan, self._status, self._plan_id
            energy_j, on_time, journey = self._energy_j, self._on_time, self._journey
        if sample is None:
            return AdviceOutput(plan_id, PlanStatus.STALE if plan is not None else PlanStatus.NONE, "none", 0.0,
                                0.0, 0.0, 0.0, 0.0, energy_j, None)
        s, v = sample.position_m, sample.speed_mps
        a = advisor.advice(plan, s, v, sample.time_s, self.settings.advice_lead_s)
        stale = now_s - sample.time_s > self.settings.stale_after_s
        window = next((w for w in journey.timing_points if w.position_m > s), None)
        planned = plan.time_at(window.position_m) if (window is not None and plan is not None) else math.nan
        return AdviceOutput(plan_id, PlanStatus.STALE if stale else status, a.action, a.u, s, v,
                            a.target_speed_mps, a.time_ahead_s, energy_j,
                            advisor.remaining_energy_j(plan, s) if plan is not None else None,
                            a.next_action, a.next_change_m, a.next_target_speed_mps, a.predicted_arrival_error_s,
                            on_time.probability if on_time is not None else math.nan, a.notice, window, planned)

    def plan_output(self) -> PlanOutput:
        with self._lock:
            plan, sim = self._plan, self._sim_for_journey_locked(self._journey)
            out = PlanOutput(plan, self._plan_id, self._journey, self._status, self._reason,
                             self._last_replan_wall_s)
        if plan is None:
            return out
        limits = sim.profile.lowest_limit_mps(plan.start_m, plan.end_m)
        return PlanOutput(out.plan, out.plan_id, out.journey, out.status, out.reason, out.replan_wall_s, limits)

    def diagnostics(self, now_s: float) -> DiagnosticsSnapshot:
        """WARN while there is no OK plan, the train sample is stale (or missing), or the latest
        journey received was rejected (the message then says why); else OK."""
        with self._lock:
            sample, status, reason = self._sample, self._status, self._reason
            wall_s, replans, rejections = self._last_replan_wall_s, dict(self._replans), dict(self._rejections)
            journey, pending, notice = self._journey, self._pending, self._journey_notice
            ready = self._ready
            jumps, jump, fresh_due = self._clock_jumps, self._last_clock_jump, self._fresh_plan_due
            on_time = self._on_time
        age = (now_s - sample.time_s) if sample is not None else math.inf
        level, message = DiagnosticLevel.OK, f"plan {status}"
        if status in (PlanStatus.DEGRADED, PlanStatus.INFEASIBLE, PlanStatus.NONE):
            level = DiagnosticLevel.WARN
        if ready is None:
            level, message = DiagnosticLevel.WARN, "preparing: loading or compiling the engine"
        if age > self.settings.stale_after_s:
            level, message = DiagnosticLevel.WARN, f"train state stale ({age:.1f} s old); plan {status}"
        if fresh_due and jump is not None:
            level, message = DiagnosticLevel.WARN, f"{jump.describe()}: replanning on the new clock; {message}"
        if notice:
            level, message = DiagnosticLevel.WARN, f"{message}; {notice}"
        values = {
            "plan_status": str(status), "plan_reason": reason, "replan_wall_s": f"{wall_s:.3f}",
            "state_age_s": f"{age:.2f}", "replans_ok": str(replans.get(PlanStatus.OK, 0)),
            "replans_degraded": str(replans.get(PlanStatus.DEGRADED, 0)),
            "replans_infeasible": str(replans.get(PlanStatus.INFEASIBLE, 0)),
            "rejected_inputs": str(rejections[InputKind.STATE].count),
            "last_rejection": rejections[InputKind.STATE].last_reason,
            "rejected_journeys": str(rejections[InputKind.JOURNEY].count),
            "rejected_wind_forecasts": str(rejections[InputKind.WIND].count),
            "rejected_energy": str(rejections[InputKind.ENERGY].count),
            "journey_id": journey.journey_id,
            "pending_journey": pending.journey.journey_id if pending is not None else "",
            "last_journey_rejection": rejections[InputKind.JOURNEY].last_reason,
            "journey_notice": notice,
            "ready": "true" if ready is not None else "false",
            "warm_up_s": f"{ready.seconds:.2f}" if ready is not None else "",
            "compiled_at_start": str(ready.compiled) if ready is not None else "",
            "clock_jumps": str(jumps),
            "last_clock_jump": jump.describe() if jump is not None else "",
            # the latest plan judged for punctuality (settings.on_time); "" without one
            "on_time_probability": f"{on_time.probability:.3f}" if on_time is not None else "",
            "on_time_plan_id": on_time.plan_id if on_time is not None else "",
            "on_time_draws": str(on_time.draws) if on_time is not None else "",
            "on_time_arrival_error_s": (f"{on_time.arrival_error_p05_s:+.1f}..{on_time.arrival_error_p95_s:+.1f}"
                                        if on_time is not None else ""),
        }
        return DiagnosticsSnapshot(level, message, values)
