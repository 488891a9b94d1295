"""The replanner node: state, wind and journey in; plan, advice and diagnostics out.

Replans run in a worker thread (the numba kernel releases the GIL), so the input callbacks are
never blocked: periodically, and when the train drifts from the plan. A failed or over-budget
replan keeps the last valid plan, marked degraded; a plan over the speed limit is never
published; stale inputs are flagged.
"""

from __future__ import annotations

import math
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from train_advisory_msgs.msg import Advice, AdvisoryPlan, EnergyMeter, Journey, TrainState, WindProfile

from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.model.track_profile import COL_SPEED_LIMIT
from train_advisory.model.wind import WindProfile as CoreWind
from train_advisory.onboard import advice as advisor
from train_advisory.onboard.replan import STATUS_INFEASIBLE, STATUS_OK, replan
from train_advisory.planning.optimizer import OptimizerSettings
from train_advisory.planning.plan import Plan
from train_advisory.planning.problem import JourneyProblem
from train_advisory.ros.common import (
    LATCHED,
    STREAM,
    TOPIC_ADVICE,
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
from train_advisory.sim.simulator import Simulator

STATUS = {"ok": AdvisoryPlan.STATUS_OK, "degraded": AdvisoryPlan.STATUS_DEGRADED, "stale": AdvisoryPlan.STATUS_STALE,
          "infeasible": AdvisoryPlan.STATUS_INFEASIBLE, "none": AdvisoryPlan.STATUS_NONE}
MAX_POSITION_JUMP_BACK_M = 5.0


def _file_exists(value):
    return None if not value or __import__("os").path.isfile(value) else f"no such file {value!r}"


PARAMS = {
    "journey_file": ParameterSpec("", "journey YAML (default: the bundled default journey)", check=_file_exists),
    "line_file": ParameterSpec("", "line YAML (default: the journey's line in config/)", check=_file_exists),
    "train_file": ParameterSpec("", "train YAML (default: the journey's train in config/)", check=_file_exists),
    "departure_time_s": ParameterSpec(0.0, "clock time of the departure from the journey's origin", low=0.0),
    "segment_length_m": ParameterSpec(200.0, "segment length of the command, m", low=20.0, high=5000.0),
    "initial_budget_s": ParameterSpec(20.0, "wall-clock budget of the first plan, s", low=0.1, high=600.0),
    "replan_budget_s": ParameterSpec(1.0, "wall-clock budget of a replan, s", low=0.01, high=60.0),
    "replan_period_s": ParameterSpec(30.0, "replan at least this often, clock s", low=0.1, high=3600.0),
    "drift_time_s": ParameterSpec(5.0, "replan when ahead/behind the plan by more, s", low=0.1),
    "drift_speed_mps": ParameterSpec(3.0, "replan when off the planned speed by more, m/s", low=0.01),
    "stale_after_s": ParameterSpec(3.0, "train state older than this (clock s) is stale", low=0.05),
    "advice_period_s": ParameterSpec(0.5, "advice publication period, clock s", low=0.01, high=60.0),
    "settings_file": ParameterSpec("", "optimiser settings of the first plan (default config/optimizer.yaml)",
                                   check=_file_exists),
    "worker_threads": ParameterSpec(1, "numba threads for replans (leave cores to the rest of the stack)"),
}


class ReplannerNode(Node):
    def __init__(self):
        super().__init__("replanner")
        self.p = declare(self, PARAMS)
        journey, line, train = bundled.journey_setup(self.p["journey_file"], self.p["line_file"],
                                                     self.p["train_file"])
        self.line, self.train = line, train
        self.sim = Simulator(line, train)
        origin, destination = journey.positions_m(line)
        if journey.scheduled_running_time_s is None:
            raise InputError(journey.source, "scheduled_running_time_s", "the replanner needs a scheduled time")
        self.journey = dict(journey_id=journey.journey_id, origin_m=origin, destination_m=destination,
                            departure_s=self.p["departure_time_s"],
                            arrival_s=self.p["departure_time_s"] + journey.scheduled_running_time_s)
        self.settings = OptimizerSettings.load(self.p["settings_file"] or bundled.config_dir() / "optimizer.yaml")
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="replan",
                                       initializer=numba.set_num_threads,
                                       initargs=(max(1, min(int(self.p["worker_threads"]),
                                                            numba.config.NUMBA_NUM_THREADS)),))
        self.lock = threading.Lock()
        self.state = None            # (position_m, speed_mps, time_s, received wall time)
        self.energy_j = 0.0
        self.plan: Plan | None = None
        self.plan_id = ""
        self.status, self.reason = "none", "no plan yet"
        self.last_replan_clock = -math.inf
        self.last_replan_wall_s = 0.0
        self.replans = {"ok": 0, "degraded": 0, "infeasible": 0}
        self.rejected = {"count": 0, "last": ""}
        self.job = None

        inputs = MutuallyExclusiveCallbackGroup()
        timers = MutuallyExclusiveCallbackGroup()
        self.create_subscription(TrainState, TOPIC_STATE, self.on_state, STREAM, callback_group=inputs)
        self.create_subscription(EnergyMeter, TOPIC_ENERGY, self.on_energy, STREAM, callback_group=inputs)
        self.create_subscription(WindProfile, TOPIC_WIND, self.on_wind, LATCHED, callback_group=inputs)
        self.create_subscription(Journey, TOPIC_JOURNEY, self.on_journey, LATCHED, callback_group=inputs)
        self.pub_plan = self.create_publisher(AdvisoryPlan, TOPIC_PLAN, LATCHED)
        self.pub_advice = self.create_publisher(Advice, TOPIC_ADVICE, STREAM)
        self.pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, STREAM)
        self.create_timer(self.p["advice_period_s"], self.tick, callback_group=timers)
        # wall-clock timers: the first plan must be made while simulated time still stands (the
        # simulated train waits for it), and diagnostics must flow even when the clock stops
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.5, self.tick_until_planned, callback_group=timers, clock=wall)
        self.create_timer(1.0, self.publish_diagnostics, callback_group=timers, clock=wall)
        self.get_logger().info(f"replanning {journey.journey_id}: {origin:g} -> {destination:g} m, arrival at "
                               f"{self.journey['arrival_s']:g} s")

    # -- inputs -----------------------------------------------------------------------------------
    def _reject(self, why: str):
        self.rejected["count"] += 1
        self.rejected["last"] = why
        self.get_logger().warning(f"rejected {TOPIC_STATE}: {why}", throttle_duration_sec=2.0)

    def on_state(self, msg: TrainState):
        s, v, t = msg.position_m, msg.speed_mps, stamp_s(msg.header.stamp)
        if not (math.isfinite(s) and math.isfinite(v)):
            return self._reject("position_m or speed_mps is not finite")
        if v < 0.0:
            return self._reject(f"speed_mps {v:g} is negative")
        if not 0.0 <= s <= self.line.length_m:
            return self._reject(f"position_m {s:g} is outside the line (0 to {self.line.length_m:g})")
        with self.lock:
            if self.state is not None:
                if t < self.state[2]:
                    return self._reject(f"header.stamp {t:.3f} s goes back from {self.state[2]:.3f} s")
                if s < self.state[0] - MAX_POSITION_JUMP_BACK_M:
                    return self._reject(f"position_m jumped back from {self.state[0]:.1f} to {s:.1f} m")
            self.state = (s, v, t, time.monotonic())

    def on_energy(self, msg: EnergyMeter):
        if math.isfinite(msg.consumed_j) and math.isfinite(msg.regenerated_j):
            self.energy_j = msg.consumed_j - msg.regenerated_j

    def on_wind(self, msg: WindProfile):
        try:
            wind = CoreWind.from_arrays(list(msg.position_m), list(msg.along_track_mps), TOPIC_WIND)
        except InputError as exc:
            self.get_logger().warning(f"rejected {exc}")
            return
        with self.lock:
            self.sim = Simulator(self.line, self.train, wind)
            self.last_replan_clock = -math.inf  # replan with the new forecast
        self.get_logger().info(f"wind forecast received ({len(msg.position_m)} points)")

    def on_journey(self, msg: Journey):
        if not (math.isfinite(msg.destination_m) and 0 < msg.destination_m <= self.line.length_m
                and msg.scheduled_arrival_time_s > msg.departure_time_s):
            self.get_logger().warning(f"rejected {TOPIC_JOURNEY}: destination_m or times out of range")
            return
        with self.lock:
            self.journey = dict(journey_id=msg.journey_id, origin_m=msg.origin_m, destination_m=msg.destination_m,
                                departure_s=msg.departure_time_s, arrival_s=msg.scheduled_arrival_time_s)
            self.plan, self.status, self.reason = None, "none", "new journey"
            self.last_replan_clock = -math.inf
        self.get_logger().info(f"new journey {msg.journey_id}: -> {msg.destination_m:g} m by "
                               f"{msg.scheduled_arrival_time_s:g} s")

    # -- replanning -------------------------------------------------------------------------------
    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def tick(self):
        with self.lock:
            state, plan = self.state, self.plan
        now = self.now_s()
        if state is None:
            self.publish_advice(None, now)
            return
        s, v, t, _ = state
        if s >= self.journey["destination_m"] - 50.0:
            self.publish_advice(state, now)
            return  # arriving: the plan's last segment brings it to the stop; nothing left to replan
        due = now - self.last_replan_clock >= self.p["replan_period_s"]
        drift = plan is not None and advisor.drifted(plan, s, v, t, advisor.DriftThresholds(
            self.p["drift_time_s"], self.p["drift_speed_mps"]))
        if (plan is None or due or drift) and (self.job is None or self.job.done()):
            self.last_replan_clock = now
            self.job = self.pool.submit(self.replan_job, state, plan)
        self.publish_advice(state, now)

    def tick_until_planned(self):
        if self.plan is None:
            self.tick()

    def replan_job(self, state, previous):
        s, v, t, _ = state
        j = self.journey
        try:
            start_t = max(t, j["departure_s"]) if v == 0.0 and abs(s - j["origin_m"]) < 1.0 else t
            problem = JourneyProblem(self.sim, s, j["destination_m"], j["arrival_s"], start_speed_mps=v,
                                     start_time_s=start_t, segment_length_m=self.p["segment_length_m"],
                                     segment_origin_m=j["origin_m"])
            budget = self.p["initial_budget_s"] if previous is None else self.p["replan_budget_s"]
            settings = self.settings if previous is None else None
            result = replan(problem, previous, budget_s=budget, **({"settings": settings} if settings else {}))
        except Exception as exc:  # noqa: BLE001 - a replan must never take the node down
            self._degrade(f"replan failed: {exc}")
            return
        self.last_replan_wall_s = result.wall_s
        self.replans[result.status] = self.replans.get(result.status, 0) + 1
        tol = 0.5 / 3.6
        if result.plan is not None and advisor.never_over_limit(result.plan, tol) and (
                result.status == STATUS_OK or self.plan is None or result.status == STATUS_INFEASIBLE):
            with self.lock:
                self.plan, self.plan_id = result.plan, uuid.uuid4().hex[:12]
                self.status = "ok" if result.status == STATUS_OK else (
                    "infeasible" if result.status == STATUS_INFEASIBLE else "degraded")
                self.reason = result.reason
            self.publish_plan()
            self.publish_advice(self.state, self.now_s())
        else:
            self._degrade(result.reason or "replan gave no valid plan")

    def _degrade(self, why: str):
        with self.lock:
            if self.plan is not None:
                self.status, self.reason = "degraded", why
        self.get_logger().warning(why, throttle_duration_sec=2.0)
        self.publish_plan()

    # -- outputs ----------------------------------------------------------------------------------
    def publish_plan(self):
        with self.lock:
            plan, status, reason, plan_id = self.plan, self.status, self.reason, self.plan_id
        msg = AdvisoryPlan()
        msg.header.stamp = to_stamp(self.now_s())
        msg.header.frame_id = "line"
        msg.plan_id, msg.journey_id = plan_id, self.journey["journey_id"]
        msg.status, msg.status_reason = STATUS[status], reason
        msg.destination_m = self.journey["destination_m"]
        msg.scheduled_arrival_time_s = self.journey["arrival_s"]
        msg.replan_wall_s = self.last_replan_wall_s
        if plan is not None:
            r = plan.residuals
            msg.planned_from_position_m, msg.planned_from_time_s = plan.origin_m, plan.start_time_s
            msg.segment_start_m = plan.start_m.tolist()
            msg.segment_end_m = plan.end_m.tolist()
            msg.u = plan.u.tolist()
            msg.planned_speed_mps = plan.speed_mps.tolist()
            msg.passing_time_s = plan.passing_time_s.tolist()
            msg.speed_limit_mps = self._segment_limits(plan.start_m, plan.end_m)
            msg.predicted_energy_j = plan.energy_j
            msg.arrival_time_error_s, msg.final_position_error_m = r.arrival_time_error_s, r.final_position_error_m
            msg.final_speed_mps, msg.max_overspeed_mps = r.final_speed_mps, r.max_overspeed_mps
        self.pub_plan.publish(msg)

    def _segment_limits(self, start_m, end_m) -> list[float]:
        prof = self.sim.profile
        limit = prof.table[:, COL_SPEED_LIMIT]
        lo = np.clip((np.asarray(start_m) / prof.step_m).astype(int), 0, len(limit) - 1)
        hi = np.clip(np.ceil(np.asarray(end_m) / prof.step_m).astype(int), 1, len(limit))
        return [float(limit[a:max(b, a + 1)].min()) for a, b in zip(lo, hi)]

    def publish_advice(self, state, now):
        with self.lock:
            plan, status, plan_id = self.plan, self.status, self.plan_id
        msg = Advice()
        msg.header.stamp = to_stamp(now)
        msg.plan_id = plan_id
        msg.consumed_energy_j = self.energy_j
        if state is None:
            msg.status, msg.action = Advice.STATUS_STALE if plan else Advice.STATUS_NONE, "none"
            self.pub_advice.publish(msg)
            return
        s, v, t, received = state
        a = advisor.advice(plan, s, v, t)
        stale = now - t > self.p["stale_after_s"]
        msg.status = Advice.STATUS_STALE if stale else STATUS[status]
        msg.action, msg.u = a.action, a.u
        msg.position_m, msg.speed_mps = s, v
        msg.target_speed_mps, msg.time_ahead_s = a.target_speed_mps, a.time_ahead_s
        if plan is not None:
            rest = plan.trajectory
            msg.predicted_energy_j = float(rest.net_energy_j - np.interp(s, rest.position_m, rest.net_energy_j_series))
        self.pub_advice.publish(msg)

    def publish_diagnostics(self):
        now = self.now_s()
        with self.lock:
            state, status, reason = self.state, self.status, self.reason
        age = (now - state[2]) if state else float("inf")
        level = DiagnosticStatus.OK
        message = f"plan {status}"
        if status in ("degraded", "infeasible", "none"):
            level = DiagnosticStatus.WARN
        if age > self.p["stale_after_s"]:
            level, message = DiagnosticStatus.WARN, f"train state stale ({age:.1f} s old); plan {status}"
        d = DiagnosticStatus(level=level, name="train_advisory/replanner", message=message, hardware_id="das")
        d.values = [KeyValue(key=k, value=str(val)) for k, val in (
            ("plan_status", status), ("plan_reason", reason), ("replan_wall_s", f"{self.last_replan_wall_s:.3f}"),
            ("state_age_s", f"{age:.2f}"), ("replans_ok", self.replans.get("ok", 0)),
            ("replans_degraded", self.replans.get("degraded", 0)),
            ("replans_infeasible", self.replans.get("infeasible", 0)),
            ("rejected_inputs", self.rejected["count"]), ("last_rejection", self.rejected["last"]))]
        arr = DiagnosticArray()
        arr.header.stamp = to_stamp(now)
        arr.status = [d]
        self.pub_diag.publish(arr)

    def destroy_node(self):
        self.pool.shutdown(wait=False, cancel_futures=True)
        return super().destroy_node()


def main() -> int:
    return spin_node(ReplannerNode)
