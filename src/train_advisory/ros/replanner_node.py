"""The replanner node: state, wind and journey in; plan, advice and diagnostics out.

The rules (input validation, when to replan, which plan to keep, the advice) are the
:class:`~train_advisory.onboard.session.ReplanSession`'s; this node translates messages to
session calls and the session's results to messages, and runs the timers and the worker.
The advice follows each train state it takes (a timer gives it only while no state comes, so that
it turns stale). Replans run in a worker thread (the numba kernel releases the GIL), so the input
callbacks are never blocked: periodically, and when the train drifts from the plan. With a
``calibration_file``, each installed plan's on-time probability is judged in the worker too
(``on_time_probability`` in the advice and ``/diagnostics``). A failed or over-budget
replan keeps the last valid plan, marked degraded; a plan over the speed limit is never
published; stale inputs are flagged. A journey on ``/journey`` is checked by the session: a bad
one is logged, counted in ``/diagnostics`` (``rejected_journeys``, ``journey_notice``, which the
driver display shows) and changes nothing else; a good one keeps the current journey's plan
(published degraded, "new journey ... pending") until its own first plan is valid.

A day of service: a journey the other way along the line is taken once the train has arrived
(standing within ``arriving_within_m`` of its destination): the node turns to a new
:class:`~train_advisory.onboard.session.ReplanSession` on the line as travelled that way (a
:class:`Leg`), ready at once (the compiled engine serves both directions); before the arrival such
a journey is rejected like any other bad journey.

Clock faults: a jump of the ROS clock back by more than ``clock_jump_back_s`` or forward by more
than ``clock_jump_forward_s`` (``/clock`` from a bag replayed in a loop, a restarted simulation)
and, without simulated time, a step of the system clock (NTP; measured against the steady clock)
are given to the session
(:meth:`~train_advisory.onboard.session.ReplanSession.clock_jumped`): nothing stamped on the old
clock is used, a replan follows the first state on the new one, and ``/diagnostics`` says
what happened (``clock_jumps``, ``last_clock_jump``). Without simulated time the advice timer runs
on the steady clock, so a step of the system clock never stops it.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numba
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType, JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.node import Node
from train_advisory_msgs.msg import Advice, AdvisoryPlan, EnergyMeter, Journey, TrainState, WindProfile

from train_advisory._jit import on_every_compilation
from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.model.journey import PASSING_MIN_SPEED_MPS, TimingWindow
from train_advisory.model.line import Chainage, Direction, SpeedRestriction
from train_advisory.model.zones import LowAdhesion
from train_advisory.onboard.advice import DriftThresholds
from train_advisory.onboard.replan import PlanStatus
from train_advisory.onboard.session import ReplanSession
from train_advisory.onboard.session_types import (
    ClockJump,
    DiagnosticLevel,
    InputKind,
    JourneyTarget,
    OnTimeCheck,
    ReplanOutcomeKind,
    ReplanRequest,
    SessionSettings,
)
from train_advisory.planning.optimizer import OptimizerSettings
from train_advisory.planning.uncertainty import ParameterUncertainty
from train_advisory.ros.common import (
    LATCHED,
    STREAM,
    TOPIC_ADVICE,
    TOPIC_CLOCK,
    TOPIC_DIAGNOSTICS,
    TOPIC_ENERGY,
    TOPIC_JOURNEY,
    TOPIC_PLAN,
    TOPIC_STATE,
    TOPIC_WIND,
    ParameterSpec,
    declare,
    spin_node,
    stamp_s,
    to_stamp,
)
from train_advisory.sim.driver import MAX_LEAD_S
from train_advisory.sim.simulator import Simulator
from train_advisory.units import j_to_kwh

PLAN_STATUS = {PlanStatus.OK: AdvisoryPlan.STATUS_OK, PlanStatus.DEGRADED: AdvisoryPlan.STATUS_DEGRADED,
               PlanStatus.STALE: AdvisoryPlan.STATUS_STALE, PlanStatus.INFEASIBLE: AdvisoryPlan.STATUS_INFEASIBLE,
               PlanStatus.NONE: AdvisoryPlan.STATUS_NONE}
ADVICE_STATUS = {PlanStatus.OK: Advice.STATUS_OK, PlanStatus.DEGRADED: Advice.STATUS_DEGRADED,
                 PlanStatus.STALE: Advice.STATUS_STALE, PlanStatus.INFEASIBLE: Advice.STATUS_INFEASIBLE,
                 PlanStatus.NONE: Advice.STATUS_NONE}
DIAGNOSTIC_LEVEL = {DiagnosticLevel.OK: DiagnosticStatus.OK, DiagnosticLevel.WARN: DiagnosticStatus.WARN}


def _file_exists(value):
    return None if not value or os.path.isfile(value) else f"no such file {value!r}"


PARAMS = {
    "journey_file": ParameterSpec("", "journey YAML (default: the bundled default journey)", check=_file_exists),
    "line_file": ParameterSpec("", "line YAML (default: the journey's line in config/)", check=_file_exists),
    "train_file": ParameterSpec("", "train YAML (default: the journey's train in config/)", check=_file_exists),
    "departure_time_s": ParameterSpec(0.0, "clock time of the departure from the journey's origin", low=0.0),
    "segment_length_m": ParameterSpec(200.0, "segment length of the command, m", low=20.0, high=5000.0),
    "initial_budget_s": ParameterSpec(20.0, "wall-clock budget of the first plan, s", low=0.1, high=600.0),
    "replan_budget_s": ParameterSpec(0.45, "wall-clock budget of a replan, s", low=0.01, high=60.0),
    "replan_period_s": ParameterSpec(30.0, "replan at least this often, clock s", low=0.1, high=3600.0),
    "drift_time_s": ParameterSpec(5.0, "replan when ahead/behind the plan by more, s", low=0.1),
    "drift_speed_mps": ParameterSpec(3.0, "replan when off the planned speed by more, m/s", low=0.01),
    "stale_after_s": ParameterSpec(3.0, "train state older than this (clock s) is stale", low=0.05),
    "time_reserve_s": ParameterSpec(3.0, "plans aim to arrive this early (at most 5 % of the running time left), s; "
                                         "under the arrival tolerance (5 s)", low=0.0, high=4.9),
    "advice_lead_s": ParameterSpec(1.0, "the advised command is the plan's where the train will be this long from "
                                        "now: a change is shown a driver's reaction time before its point, clock s "
                                        "(0: at once, for a controller)", low=0.0, high=MAX_LEAD_S),
    "advice_period_s": ParameterSpec(0.5, "replan decisions this often, and the advice when no train state comes "
                                          "(it follows each state), clock s", low=0.01, high=60.0),
    "settings_file": ParameterSpec("", "optimiser settings of the first plan (default config/optimizer.yaml)",
                                   check=_file_exists),
    "clock_jump_back_s": ParameterSpec(1.0, "the clock stepping back by more is a clock fault, s", low=0.01,
                                       high=3600.0),
    "clock_jump_forward_s": ParameterSpec(300.0, "the clock stepping forward by more is a clock fault, s (a "
                                                 "busy node skips /clock messages: steps of seconds are normal)",
                                          low=1.0, high=86400.0),
    "worker_threads": ParameterSpec(1, "numba threads for replans of a running train (leave cores to the rest of "
                                       "the stack; a first plan for a standing train takes them all)"),
    "calibration_file": ParameterSpec("", "calibrate's report.json: judge each plan's on-time probability against "
                                          "its parameter uncertainty (\"\": not judged; \"bundled\": the bundled "
                                          "report)", check=lambda v: None if v in ("", "bundled") else _file_exists(v)),
    "on_time_draws": ParameterSpec(500, "drawn trains per on-time judgement", low=10, high=100000),
    "on_time_period_s": ParameterSpec(60.0, "judge a plan's punctuality at most this often, clock s", low=0.0),
}


@dataclass(frozen=True)
class Leg:
    """The session of one direction of travel and its conversion to the line's chainage: swapped
    in one assignment when the train turns, so that a callback never pairs one leg's session with
    the other's chainage."""

    session: ReplanSession
    chainage: Chainage


class ReplannerNode(Node):
    def __init__(self):
        super().__init__("replanner")
        self.p = declare(self, PARAMS)
        journey, line, train = bundled.journey_setup(self.p["journey_file"], self.p["line_file"],
                                                     self.p["train_file"])
        route = journey.route(line)   # the session runs on the line as travelled, in run positions;
        chainage = route.line.chainage   # messages carry the line's chainage (converted here)
        self.line, self.train = line, train   # as given: a turn builds the line the other way from it
        # the session applies each journey's own restrictions: its line has none
        line, origin, destination = line.in_direction(route.direction), route.origin_m, route.destination_m
        if journey.scheduled_running_time_s is None:
            raise InputError(journey.source, "scheduled_running_time_s", "the replanner needs a scheduled time")
        departure_s = self.p["departure_time_s"]
        target = JourneyTarget(journey_id=journey.journey_id, origin_m=origin, destination_m=destination,
                               departure_s=departure_s, arrival_s=departure_s + journey.scheduled_running_time_s,
                               line_id=line.line_id, train_id=train.train_id,
                               restrictions=tuple(chainage.restriction(r) for r in journey.restrictions),
                               low_adhesion=tuple(sorted((LowAdhesion(*chainage.interval_m(z.start_m, z.end_m),
                                                                      z.adhesion) for z in journey.low_adhesion),
                                                         key=lambda z: z.start_m)),
                               timing_points=journey.timing_windows(route, departure_s))
        self.settings = settings = SessionSettings(
            segment_length_m=self.p["segment_length_m"], initial_budget_s=self.p["initial_budget_s"],
            replan_budget_s=self.p["replan_budget_s"], replan_period_s=self.p["replan_period_s"],
            drift=DriftThresholds(self.p["drift_time_s"], self.p["drift_speed_mps"]),
            stale_after_s=self.p["stale_after_s"], max_stamp_lead_s=self.p["clock_jump_forward_s"],
            time_reserve_s=self.p["time_reserve_s"], on_time=self.on_time_check(),
            advice_lead_s=self.p["advice_lead_s"],
            first_plan_settings=OptimizerSettings.load(self.p["settings_file"]
                                                       or bundled.config_dir() / "optimizer.yaml"))
        sim = Simulator(line, train)
        self.simulators = {route.direction: sim}   # per direction of travel (the other one built when ready)
        self.leg = Leg(ReplanSession(sim, target, settings, source=journey.source), chainage)
        self.worker_threads = max(1, min(int(self.p["worker_threads"]), numba.config.NUMBA_NUM_THREADS))
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="replan",
                                       initializer=numba.set_num_threads, initargs=(self.worker_threads,))
        self.job: Future | None = None   # the job in flight (touched from the executor's one thread only)
        self.late_compilations = 0      # functions numba compiled after prepare() (0: the warm-up covers all)
        self.stop_watching = lambda: None
        self.publishing = threading.Lock()   # a plan is taken and published in one go: the latched
        # topic's last message is the session's latest plan, never an older snapshot

        inputs = MutuallyExclusiveCallbackGroup()
        timers = MutuallyExclusiveCallbackGroup()
        self.create_subscription(TrainState, TOPIC_STATE, self.on_state, STREAM, callback_group=inputs)
        self.create_subscription(EnergyMeter, TOPIC_ENERGY, self.on_energy, STREAM, callback_group=inputs)
        self.create_subscription(WindProfile, TOPIC_WIND, self.on_wind, LATCHED, callback_group=inputs)
        self.create_subscription(Journey, TOPIC_JOURNEY, self.on_journey, LATCHED, callback_group=inputs)
        self.pub_plan = self.create_publisher(AdvisoryPlan, TOPIC_PLAN, LATCHED)
        self.pub_advice = self.create_publisher(Advice, TOPIC_ADVICE, STREAM)
        self.pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, STREAM)
        # simulated time: the advice follows it; else the steady clock, which no step of the system
        # clock can stop (a timer on a system clock stepped back by an hour would wait that hour)
        sim_time = self.get_parameter("use_sim_time").value
        self.create_timer(self.p["advice_period_s"], self.tick, callback_group=timers,
                          clock=None if sim_time else Clock(clock_type=ClockType.STEADY_TIME))
        self.jumps_to_report: deque[ClockJump] = deque()
        self.clock_watch = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=Duration(seconds=self.p["clock_jump_forward_s"]),
                          min_backward=Duration(seconds=-self.p["clock_jump_back_s"]), on_clock_change=False),
            post_callback=self.on_clock_jump)
        self.system_offset_s = time.time() - time.monotonic()   # the system clock's step detector
        # wall-clock timers: the first plan must be made while simulated time still stands (the
        # simulated train waits for it), and diagnostics must flow even when the clock stops
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.5, self.tick_until_planned, callback_group=timers, clock=wall)
        self.create_timer(1.0, self.publish_diagnostics, callback_group=timers, clock=wall)
        self.turns = 0
        self.last_wind: WindProfile | None = None
        self.advised_on_state = False   # an advice followed a state since the last tick
        self.turn_waiting: Journey | None = None   # a journey the other way, taken once the train has arrived
        self.get_logger().info(f"replanning {journey.journey_id}: {route.origin_chainage_m:g} -> "
                               f"{route.destination_chainage_m:g} m, arrival at {target.arrival_s:g} s")
        # the worker's first job, once the node is whole: load (or compile) the engine; until it is
        # done the session decides no replan (the timers find it busy, then not ready)
        self.job = self.pool.submit(self.prepare)

    def on_time_check(self) -> OnTimeCheck | None:
        """The on-time judgement of the plans, from ``calibration_file`` (None without one)."""
        path = self.p["calibration_file"]
        if not path:
            return None
        report = bundled.calibration_report_path() if path == "bundled" else path
        return OnTimeCheck(ParameterUncertainty.load(report), draws=int(self.p["on_time_draws"]),
                           period_s=self.p["on_time_period_s"])

    @property
    def session(self) -> ReplanSession:
        return self.leg.session

    @property
    def chainage(self) -> Chainage:
        return self.leg.chainage

    # -- inputs -----------------------------------------------------------------------------------
    def on_state(self, msg: TrainState):
        leg = self.leg
        position_m = float(leg.chainage.position_m(float(msg.position_m)))   # chainage -> run position
        verdict = leg.session.receive_state(position_m, msg.speed_mps, stamp_s(msg.header.stamp), time.monotonic(),
                                             clock_s=self.now_s())
        if not verdict.accepted:
            self.get_logger().warning(f"rejected {TOPIC_STATE}: {verdict.reason}", throttle_duration_sec=2.0)
            return
        # the advice follows each state (no timer between them); the tick advises only when states stop
        self.publish_advice(self.now_s())
        self.advised_on_state = True
        self.first_plan_now()
        waiting = self.turn_waiting
        if waiting is not None and leg is self.leg and leg.session.arrived():
            self.turn_waiting = None
            self.turn(waiting)

    def on_energy(self, msg: EnergyMeter):
        self.session.receive_energy(msg.consumed_j, msg.regenerated_j)

    def on_wind(self, msg: WindProfile):
        verdict = self.session.receive_wind(list(msg.position_m), list(msg.along_track_mps), TOPIC_WIND)
        if not verdict.accepted:
            self.get_logger().warning(f"rejected {verdict.reason}")
            return
        self.last_wind = msg   # given again to the session of the next leg when the train turns
        self.get_logger().info(f"wind forecast received ({len(msg.position_m)} points)")

    def on_journey(self, msg: Journey):
        if wrong_direction(msg, self.chainage) and self.session.arrived():
            self.turn_waiting = None
            self.turn(msg)
            return
        before = self.session.pending_journey
        why = wrong_direction(msg, self.chainage)
        # a journey the other way is taken once the train has arrived: its last states may still
        # be on their way (the simulated train publishes the next journey as it stops)
        self.turn_waiting = msg if why else None
        try:
            target = None if why else journey_target(msg, self.chainage)
        except InputError as exc:
            why = f"{exc.field}: {exc.problem}"
        verdict = self.session.reject(InputKind.JOURNEY, why) if why else self.session.receive_journey(target)
        if not verdict.accepted:
            self.get_logger().warning(f"rejected {TOPIC_JOURNEY} {msg.journey_id!r}: {verdict.reason}; keeping "
                                      f"journey {self.session.journey.journey_id!r} and its plan")
            self.publish_diagnostics()
            return
        pending = self.session.pending_journey
        if pending is None or pending == before:
            if verdict.reason:
                self.get_logger().info(f"{TOPIC_JOURNEY} {msg.journey_id!r}: {verdict.reason}")
            self.publish_plan()
            return
        self.get_logger().info(f"new journey {msg.journey_id}: {msg.origin_m:g} -> {msg.destination_m:g} m by "
                               f"{msg.scheduled_arrival_time_s:g} s; journey {self.session.journey.journey_id} "
                               f"and its plan kept until its first plan is valid")
        self.publish_plan()
        self.first_plan_now()

    def on_clock_jump(self, jump: TimeJump):
        """rcl's jump callback (inside the clock's update: quick, no logging or publishing here)."""
        delta_s = jump.delta.nanoseconds * 1e-9
        now = self.now_s()
        if now - delta_s == 0.0:
            return   # the first /clock: simulated time starts, nothing was stamped before it
        self.clock_jumped(ClockJump(delta_s, now, TOPIC_CLOCK))

    def check_system_clock(self):
        """Without simulated time, a step of the system clock against the steady one is a jump."""
        offset = time.time() - time.monotonic()
        step = offset - self.system_offset_s
        self.system_offset_s = offset
        if abs(step) > self.p["clock_jump_back_s"] and not self.get_clock().ros_time_is_active:
            if step < 0 or step > self.p["clock_jump_forward_s"]:
                self.clock_jumped(ClockJump(step, self.now_s(), "the system clock"))

    def clock_jumped(self, jump: ClockJump):
        self.session.clock_jumped(jump)
        self.jumps_to_report.append(jump)   # logged and published by the next tick

    def report_clock_jumps(self):
        while self.jumps_to_report:
            jump = self.jumps_to_report.popleft()
            self.get_logger().warning(f"{jump.describe()}: states and replans from before it are dropped; "
                                      "replanning from the first state on the new clock")
            self.publish_plan()
            self.publish_diagnostics()

    def turn(self, msg: Journey):
        """The train has arrived and a journey the other way comes: a new leg, on the line as
        travelled that way (its first plan as any first plan). A journey the new session refuses
        is rejected on the current leg, which is kept."""
        direction = Direction.of(float(msg.origin_m), float(msg.destination_m))
        line = self.line.in_direction(direction)
        old = self.leg
        try:
            target = journey_target(msg, line.chainage)
            sim = self.simulators.get(direction) or self.simulators.setdefault(direction, Simulator(line, self.train))
            session = ReplanSession(sim, target, self.settings, source=TOPIC_JOURNEY, prepared=old.session.warm_up)
        except InputError as exc:
            why = f"{exc.field}: {exc.problem}" if exc.field else exc.problem
            old.session.reject(InputKind.JOURNEY, f"journey {msg.journey_id!r} rejected: {why}; journey "
                                                  f"{old.session.journey.journey_id!r} kept")
            self.get_logger().warning(f"rejected {TOPIC_JOURNEY} {msg.journey_id!r}: {why}")
            self.publish_diagnostics()
            return
        if self.last_wind is not None:   # the forecast along the line holds for either direction
            session.receive_wind(list(self.last_wind.position_m), list(self.last_wind.along_track_mps), TOPIC_WIND)
        if session.warm_up is None:   # the first leg is still preparing: this one prepares too
            self.pool.submit(session.prepare)
        self.leg = Leg(session, line.chainage)
        self.turns += 1
        self.get_logger().info(f"turned: journey {msg.journey_id} {msg.origin_m:g} -> {msg.destination_m:g} m "
                               f"({direction.label} chainage) by {msg.scheduled_arrival_time_s:g} s; journey "
                               f"{old.session.journey.journey_id} ended")
        self.publish_plan()
        self.publish_diagnostics()
        self.first_plan_now()

    # -- replanning -------------------------------------------------------------------------------
    def prepare(self):
        self.get_logger().info("preparing: loading or compiling the engine (no plan until ready)")
        try:
            report = self.session.prepare()
        except Exception as exc:  # noqa: BLE001 - reported, and the replanner stays up (not ready)
            self.get_logger().error(f"preparing the engine failed: {exc}")
            return
        how = "all loaded from the cache" if report.compiled == 0 else f"{report.compiled} functions compiled"
        self.get_logger().info(f"ready in {report.seconds:.1f} s ({how})")
        for direction in Direction:   # the line the other way, for the train's turn at the terminus
            if direction not in self.simulators:
                self.simulators[direction] = Simulator(self.line.in_direction(direction), self.train)
        # from now on a compilation is a variant the warm-up missed: a replan that paid for it
        self.stop_watching = on_every_compilation(self.compiled_after_ready)
        self.publish_diagnostics()

    def compiled_after_ready(self, name: str):
        self.late_compilations += 1
        self.get_logger().warning(f"compiled {name} after ready: planning/warm_up.py misses this variant")

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def tick(self):
        self.check_system_clock()
        self.report_clock_jumps()
        now = self.now_s()
        self.replan_if_due(now)
        if not self.advised_on_state:   # no state since the last tick: the advice says how old it is
            self.publish_advice(now)
        self.advised_on_state = False

    def replan_if_due(self, now: float):
        leg = self.leg
        decision = leg.session.next_replan(now, busy=self.job is not None and not self.job.done())
        if decision.request is not None:
            # with the meter now, the log says what the journey will have cost in all
            self.job = self.pool.submit(self.replan_job, leg, decision.request, leg.session.consumed_energy_j)

    def waiting_for_first_plan(self) -> bool:
        """No plan yet, or a new journey waiting for its first plan."""
        return not self.session.has_plan or self.session.pending_journey is not None

    def first_plan_now(self):
        """A first plan due (a new journey, a new leg, the first state) starts at once, not at the
        next tick: a train standing at the origin waits for it."""
        if self.waiting_for_first_plan():
            self.replan_if_due(self.now_s())

    def tick_until_planned(self):
        # on the wall clock while waiting for a first plan: a simulated clock may stand still meanwhile
        if self.waiting_for_first_plan():
            self.tick()

    def replan_job(self, leg: Leg, request: ReplanRequest, used_j: float = 0.0):
        # a first plan for a train standing still (at the origin, waiting for it) takes every core;
        # replans of a running train leave the others to the rest of the stack
        standing_first = request.previous is None and request.sample.speed_mps == 0.0
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS if standing_first else self.worker_threads)
        try:
            outcome = leg.session.run_replan(request)
        finally:
            numba.set_num_threads(self.worker_threads)
        if leg is not self.leg:
            return   # the train turned meanwhile: that leg's plans are no longer published
        if outcome.kind is ReplanOutcomeKind.INSTALLED:
            plan = leg.session.plan
            if plan is not None:   # one line per installed plan: why, from where, what it predicts
                why = f": {outcome.reason}" if outcome.reason else ""
                self.get_logger().info(
                    f"plan {outcome.plan_id} ({request.reason}, {outcome.status}{why}): from "
                    f"{leg.chainage.chainage_m(plan.origin_m):.0f} m at {plan.start_time_s:.1f} s, "
                    f"{j_to_kwh(plan.energy_j):.1f} kWh to the stop (about {j_to_kwh(used_j + plan.energy_j):.1f} "
                    f"kWh the journey), in {leg.session.last_replan_wall_s:.2f} s")
            self.publish_plan()
            self.publish_advice(self.now_s())
        elif outcome.kind is ReplanOutcomeKind.DEGRADED:   # no more often than the installed plans' lines
            self.get_logger().warning(f"replan ({request.reason}) not installed: {outcome.reason}; plan "
                                      f"{outcome.plan_id} kept ({outcome.status})")
            self.publish_plan()
        elif outcome.kind is ReplanOutcomeKind.JOURNEY_REJECTED:
            self.get_logger().warning(leg.session.journey_notice)
            self.publish_plan()
            self.publish_diagnostics()
        else:
            self.get_logger().info(outcome.reason)

    # -- outputs ----------------------------------------------------------------------------------
    def publish_plan(self):
        with self.publishing:
            self._publish_plan()

    def _publish_plan(self):
        leg = self.leg
        out = leg.session.plan_output()   # plan and journey together: a plan goes out under its own journey
        msg = AdvisoryPlan()
        msg.header.stamp = to_stamp(self.now_s())
        msg.header.frame_id = "line"
        msg.plan_id, msg.journey_id = out.plan_id, out.journey.journey_id
        msg.status, msg.status_reason = PLAN_STATUS[out.status], out.reason
        km = leg.chainage.chainage_m
        msg.destination_m = float(km(out.journey.destination_m))
        msg.scheduled_arrival_time_s = out.journey.arrival_s
        msg.replan_wall_s = out.replan_wall_s
        plan = out.plan
        if plan is not None:
            r = plan.residuals
            msg.planned_from_position_m, msg.planned_from_time_s = float(km(plan.origin_m)), plan.start_time_s
            msg.segment_start_m = km(plan.start_m).tolist()
            msg.segment_end_m = km(plan.end_m).tolist()
            msg.u = plan.u.tolist()
            msg.planned_speed_mps = plan.speed_mps.tolist()
            msg.passing_time_s = plan.passing_time_s.tolist()
            msg.speed_limit_mps = out.segment_limit_mps.tolist()
            msg.predicted_energy_j = plan.energy_j
            msg.arrival_time_error_s, msg.final_position_error_m = r.arrival_time_error_s, r.final_position_error_m
            msg.final_speed_mps, msg.max_overspeed_mps = r.final_speed_mps, r.max_overspeed_mps
        shown = [leg.chainage.restriction(r) for r in out.journey.restrictions]   # back to chainage
        msg.restriction_start_m = [r.start_m for r in shown]
        msg.restriction_end_m = [r.end_m for r in shown]
        msg.restriction_limit_mps = [r.limit_mps for r in shown]
        self.pub_plan.publish(msg)

    def publish_advice(self, now: float):
        leg = self.leg
        a = leg.session.advice(now)
        msg = Advice()
        msg.header.stamp = to_stamp(now)
        msg.plan_id = a.plan_id
        msg.consumed_energy_j = a.consumed_energy_j
        msg.status, msg.action, msg.u = ADVICE_STATUS[a.status], a.action, a.u
        msg.position_m, msg.speed_mps = float(leg.chainage.chainage_m(a.position_m)), a.speed_mps
        msg.target_speed_mps, msg.time_ahead_s = a.target_speed_mps, a.time_ahead_s
        if a.predicted_energy_j is not None:
            msg.predicted_energy_j = a.predicted_energy_j
        msg.next_action = a.next_action
        msg.next_action_position_m = float(leg.chainage.chainage_m(a.next_change_m))
        msg.next_action_distance_m = a.next_change_m - a.position_m
        msg.next_target_speed_mps = a.next_target_speed_mps
        msg.predicted_arrival_error_s, msg.on_time_probability = a.predicted_arrival_error_s, a.on_time_probability
        msg.lead_s = self.settings.advice_lead_s
        msg.notice = a.notice
        w = a.next_window
        if w is not None:
            msg.next_window_position_m = float(leg.chainage.chainage_m(w.position_m))
            msg.next_window_earliest_s = math.nan if w.earliest_s is None else w.earliest_s
            msg.next_window_latest_s = math.nan if w.latest_s is None else w.latest_s
            msg.next_window_planned_s = a.next_window_planned_s
        else:
            msg.next_window_position_m = msg.next_window_earliest_s = math.nan
            msg.next_window_latest_s = msg.next_window_planned_s = math.nan
        self.pub_advice.publish(msg)

    def publish_diagnostics(self):
        now = self.now_s()
        snap = self.session.diagnostics(now)
        d = DiagnosticStatus(level=DIAGNOSTIC_LEVEL[snap.level], name="train_advisory/replanner",
                             message=snap.message, hardware_id="das")
        d.values = [KeyValue(key=k, value=v) for k, v in snap.values.items()]
        d.values.append(KeyValue(key="compiled_after_ready", value=str(self.late_compilations)))
        d.values.append(KeyValue(key="turns", value=str(self.turns)))
        arr = DiagnosticArray()
        arr.header.stamp = to_stamp(now)
        arr.status = [d]
        self.pub_diag.publish(arr)

    def destroy_node(self):
        self.stop_watching()
        self.pool.shutdown(wait=False, cancel_futures=True)
        return super().destroy_node()


def _parallel_arrays(msg: Journey, prefix: str, names: tuple[str, ...], each: str) -> list[list[float]]:
    """The arrays ``prefix + name`` of ``msg``, which must be as long as the first (an InputError
    naming the field otherwise: "one per ``each``")."""
    arrays = [list(getattr(msg, prefix + name)) for name in names]
    for name, values in zip(names[1:], arrays[1:]):
        if len(values) != len(arrays[0]):
            raise InputError(TOPIC_JOURNEY, prefix + name, f"has {len(values)} values for {len(arrays[0])} "
                                                           f"{prefix + names[0]}: one per {each}")
    return arrays


def journey_target(msg: Journey, chainage: Chainage) -> JourneyTarget:
    """A received journey (chainage) as the session's target: run positions on the line as the
    session travels it. Its restriction, low-adhesion and timing-point arrays must have one entry
    each per item (InputError naming the field otherwise); the session checks their values."""
    starts, ends, limits = _parallel_arrays(msg, "restriction_", ("start_m", "end_m", "limit_mps"), "restriction")
    restrictions = tuple(chainage.restriction(SpeedRestriction(float(a), float(b), float(v)))
                         if a < b else SpeedRestriction(float(a), float(b), float(v))   # (the session names it)
                         for a, b, v in zip(starts, ends, limits))
    stretches = []
    for a, b, mu in zip(*_parallel_arrays(msg, "low_adhesion_", ("start_m", "end_m", "coefficient"), "stretch")):
        lo, hi = chainage.interval_m(a, b) if a < b else (float(a), float(b))   # (the session names a reversed one)
        stretches.append(LowAdhesion(lo, hi, float(mu)))
    windows = [TimingWindow(float(chainage.position_m(float(x))), None if math.isnan(e) else float(e),
                            None if math.isnan(lt) else float(lt), min_speed_mps=PASSING_MIN_SPEED_MPS)
               for x, e, lt in zip(*_parallel_arrays(msg, "timing_point_", ("position_m", "earliest_s", "latest_s"),
                                                     "timing point"))]
    return JourneyTarget(journey_id=msg.journey_id, origin_m=float(chainage.position_m(float(msg.origin_m))),
                         destination_m=float(chainage.position_m(float(msg.destination_m))),
                         departure_s=msg.departure_time_s, arrival_s=msg.scheduled_arrival_time_s,
                         line_id=msg.line_id, train_id=msg.train_id, restrictions=restrictions,
                         low_adhesion=tuple(sorted(stretches, key=lambda z: z.start_m)),
                         timing_points=tuple(sorted(windows, key=lambda w: w.position_m)))


def wrong_direction(msg: Journey, chainage: Chainage) -> str | None:
    """Why a received journey cannot be run on the current leg: it goes the other way along the
    line (the engine runs on the line as travelled: turning round is a new leg, once the train has
    arrived). None when it goes the same way."""
    o, d = float(msg.origin_m), float(msg.destination_m)
    if not (math.isfinite(o) and math.isfinite(d)) or o == d or Direction.of(o, d) is chainage.direction:
        return None   # the session's own checks name what is wrong
    return (f"journey {msg.journey_id!r} runs towards {Direction.of(o, d).label} chainage ({o:g} -> {d:g} m), "
            f"the train towards {chainage.direction.label}: it is taken once the train has arrived")


def main() -> int:
    # one executor thread: the replans have their own worker, and every callback is short. rclpy's
    # multi-threaded executor spins at full speed while a ready callback's group is busy (a state
    # arriving while the last one is advised): measured in the demo, its loop took a whole core,
    # the advice reached the train 1.5 s (simulated) late a third of the time and most replans ran
    # over their budget; on one thread, no advice was late and no replan over budget
    return spin_node(ReplannerNode, threads=1)
