"""A simulated train that drives by the advice (closed loop), in accelerated simulated time.

It integrates the model (the same RK4 step as the simulator) with the advised ``u`` held over
each step — applied a reaction time late and corrected, as a driver would, towards the advised
speed when off it by more than a band (``sim/driver.py``) — and publishes ``/clock``,
``/train/state`` and ``/train/energy``. The advice is rendered as a display with the train's own
position renders it: from the plan it names (``/advisory/plan``) at the position the train is at
now, not the one the replanner advised for (at x10 a busy computer's 100 ms are a second of
driving); when the advice stops for ``advice_timeout_s``, from the plan shown last (the steps are
counted in the summary: ``late_advice_steps``). It waits at the origin, clock stopped, until the first
plan's advice arrives; when it has come to a stand at the destination it writes a JSON summary
(if asked) and exits. Over the last ``stop_zone_m`` it stops at the platform by sight.

A day of service (``service_journeys`` N > 1): at each arrival but the last the train turns, the
next journey (``return_journey_file`` and ``journey_file`` in turn) departing ``turnaround_s``
after the arrival; the node publishes it on ``/journey`` (it plays the timetable too), waits,
clock stopped, for a plan of that journey (``/advisory/plan``), stands at the platform until the
departure, then drives by that plan's advice. The summary file is rewritten at each arrival
(atomically): the last journey's figures, and ``journeys`` with one summary per journey so far.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from train_advisory_msgs.msg import Advice, AdvisoryPlan, EnergyMeter, Journey, TrainState

from train_advisory.io import resources as bundled
from train_advisory.io.wind_file import load_wind
from train_advisory.planning.warm_up import warm_up_stepper
from train_advisory.ros.common import (
    LATCHED,
    STREAM,
    TOPIC_ADVICE,
    TOPIC_ENERGY,
    TOPIC_JOURNEY,
    TOPIC_PLAN,
    TOPIC_STATE,
    ParameterSpec,
    declare,
    spin_node,
    to_stamp,
)
from train_advisory.sim import kernel
from train_advisory.sim.driver import AdviceFollower, ShownPlan, shown_lead_s
from train_advisory.sim.simulator import Simulator
from train_advisory.units import j_to_kwh

PARAMS = {
    "journey_file": ParameterSpec("", "journey YAML (default: the bundled default journey)"),
    "line_file": ParameterSpec("", "line YAML (default: the journey's line)"),
    "train_file": ParameterSpec("", "train YAML (default: the journey's train)"),
    "wind_file": ParameterSpec("", "true wind the simulated train meets (default calm)"),
    "mass_kg": ParameterSpec(0.0, "actual mass; 0 = the train file's", low=0.0),
    "rate": ParameterSpec(10.0, "simulated seconds per wall second", low=0.1, high=1000.0),
    "dt_s": ParameterSpec(0.5, "integration step, simulated s", low=0.01, high=2.0),
    "state_every_steps": ParameterSpec(1, "publish /train/state every N steps"),
    "energy_period_s": ParameterSpec(1.0, "publish /train/energy every this many simulated s", low=0.1),
    "advice_timeout_s": ParameterSpec(1.5, "drive by the plan shown (or coast, without one) when the last advice is "
                                           "older (simulated s)", low=0.1),
    "speed_gain_per_mps": ParameterSpec(0.1, "driver: u = advised u + gain (target speed - speed, outside the "
                                             "band)", low=0.0, high=10.0),
    "reaction_delay_s": ParameterSpec(1.0, "driver: acts on an advice this long after it is shown, simulated s "
                                           "(a person: about 1; 0: a controller)", low=0.0, high=10.0),
    "speed_band_mps": ParameterSpec(0.5, "driver: corrects the speed only when off the advised one by more, m/s "
                                         "(a person: about 0.5; 0: a controller)", low=0.0, high=5.0),
    # a service braking no gentler than the plans' own last braking (about 0.9 m/s^2 on the bundled
    # train): else the stop by sight begins hundreds of metres before the plan's and costs seconds
    "stop_decel_mps2": ParameterSpec(1.0, "driver's stopping deceleration at the platform, m/s^2",
                                     low=0.05, high=1.5),
    "stop_zone_m": ParameterSpec(150.0, "driver stops by sight over this last distance, m", low=0.0),
    "summary_file": ParameterSpec("", "write a JSON summary here on arrival"),
    "exit_on_arrival": ParameterSpec(True, "exit once stopped at the destination (of the last journey)"),
    "service_journeys": ParameterSpec(1, "journeys in the day of service: journey_file, return_journey_file, ..."),
    "return_journey_file": ParameterSpec("", "the journey back (service_journeys > 1)"),
    "turnaround_s": ParameterSpec(120.0, "from an arrival to the next departure, simulated s", low=0.0, high=86400.0),
}


class ServiceJourney:
    """One journey of the day as the simulated train runs it: the journey, its route and engine,
    and its departure on the clock."""

    def __init__(self, journey_file: str, line_file: str, train_file: str, mass_kg: float, wind, dt_s: float,
                 departure_s: float):
        journey, line, train = bundled.journey_setup(journey_file, line_file, train_file)
        if mass_kg > 0:
            train = train.with_mass(mass_kg)
        route = journey.route(line)   # either direction: the engine runs on the line as travelled
        self.journey, self.route = journey, route
        self.sim = Simulator(route.line, train, wind, dt_s=dt_s)
        self.chainage = route.line.chainage   # messages and the summary carry the line's chainage
        self.origin_m, self.destination_m = route.origin_m, route.destination_m
        self.departure_s = departure_s
        self.scheduled_arrival_s = departure_s + (journey.scheduled_running_time_s or 0.0)

    def message(self, line_id: str, train_id: str) -> Journey:
        """The journey for ``/journey``: the line's chainage, clock times; the journey file's
        temporary speed restrictions, low-adhesion stretches and passing windows with it."""
        j = self.journey
        windows = j.timing_windows(self.route, self.departure_s)
        return Journey(journey_id=j.journey_id, line_id=line_id, train_id=train_id,
                       origin_m=float(self.chainage.chainage_m(self.origin_m)),
                       destination_m=float(self.chainage.chainage_m(self.destination_m)),
                       departure_time_s=self.departure_s, scheduled_arrival_time_s=self.scheduled_arrival_s,
                       timing_point_position_m=[float(self.chainage.chainage_m(w.position_m)) for w in windows],
                       timing_point_earliest_s=[math.nan if w.earliest_s is None else w.earliest_s for w in windows],
                       timing_point_latest_s=[math.nan if w.latest_s is None else w.latest_s for w in windows],
                       restriction_start_m=[r.start_m for r in j.restrictions],
                       restriction_end_m=[r.end_m for r in j.restrictions],
                       restriction_limit_mps=[r.limit_mps for r in j.restrictions],
                       low_adhesion_start_m=[z.start_m for z in j.low_adhesion],
                       low_adhesion_end_m=[z.end_m for z in j.low_adhesion],
                       low_adhesion_coefficient=[z.adhesion for z in j.low_adhesion])


class SimulatedTrainNode(Node):
    def __init__(self):
        super().__init__("simulated_train")
        self.p = declare(self, PARAMS)
        self.wind = load_wind(self.p["wind_file"]) if self.p["wind_file"] else None
        self.journey_files = [self.p["journey_file"], self.p["return_journey_file"]]
        if self.p["service_journeys"] < 1:
            raise ValueError(f"parameter simulated_train.service_journeys: {self.p['service_journeys']} is not "
                             "at least 1")
        if self.p["service_journeys"] > 1 and not self.p["return_journey_file"]:
            raise ValueError("parameter simulated_train.return_journey_file: needed for service_journeys > 1")
        self.summaries: list[dict] = []
        self.leg = self.service_journey(0, 0.0)
        # the engine's stepper and the stopping driver's capacities, loaded (or compiled) before the
        # clock can start: a compilation must never hold up a step of a running train
        warm_up_stepper(self.sim, self.origin_m)
        self.t = 0.0
        self.steps = 0
        self.done = False
        self.plan_journeys: dict[str, str] = {}   # plan_id -> journey_id, from /advisory/plan
        self.driver = AdviceFollower(self.p["reaction_delay_s"], self.p["speed_band_mps"],
                                     self.p["speed_gain_per_mps"])
        self.begin_journey()
        self.pub_clock = self.create_publisher(ClockMsg, "/clock", 10)
        self.pub_state = self.create_publisher(TrainState, TOPIC_STATE, STREAM)
        self.pub_energy = self.create_publisher(EnergyMeter, TOPIC_ENERGY, STREAM)
        self.pub_journey = self.create_publisher(Journey, TOPIC_JOURNEY, LATCHED)
        self.create_subscription(Advice, TOPIC_ADVICE, self.on_advice, STREAM)
        self.create_subscription(AdvisoryPlan, TOPIC_PLAN, self.on_plan, LATCHED)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.p["dt_s"] / self.p["rate"], self.step, clock=wall)
        self.get_logger().info(f"simulated train at {self.chainage.chainage_m(self.origin_m):g} m "
                               f"({self.chainage.direction.label} chainage), waiting for advice; x{self.p['rate']:g}")

    # -- the day's journeys ----------------------------------------------------------------------
    def service_journey(self, k: int, departure_s: float) -> ServiceJourney:
        return ServiceJourney(self.journey_files[k % 2], self.p["line_file"], self.p["train_file"], self.p["mass_kg"],
                              self.wind, self.p["dt_s"], departure_s)

    # the current journey's engine and places (the node's names before the day of service)
    sim = property(lambda self: self.leg.sim)
    chainage = property(lambda self: self.leg.chainage)
    origin_m = property(lambda self: self.leg.origin_m)
    destination_m = property(lambda self: self.leg.destination_m)

    def begin_journey(self):
        """At the platform of the current journey: a fresh state (its meters at 0), waiting for a
        plan of this journey."""
        self.x = self.sim.new_state(self.origin_m)
        self.x[kernel.I_T] = self.t
        self.driver.clear()
        self.advice_t = -math.inf
        self.started = False      # advice of this journey's plan received (the clock runs)
        self.moved = False
        self.next_energy_t = self.t
        self.max_over = 0.0
        self.planned_energy_j = math.nan
        self.start_wall = time.monotonic()
        self.shown_plan: ShownPlan | None = None   # the latest plan of this journey (/advisory/plan)
        self.shown_plan_id = ""
        self.advice_plan_id = ""     # the plan the latest advice was given from
        self.advice_lead_s = 0.0     # and how far ahead its command was the plan's (Advice.lead_s, clock s)
        self.late_advice_steps = 0   # steps driven by the plan shown, the advice being late
        self.coasted_steps = 0       # steps coasted with neither a recent advice nor a plan

    def on_plan(self, msg: AdvisoryPlan):
        self.plan_journeys[msg.plan_id] = msg.journey_id
        if msg.journey_id != self.leg.journey.journey_id or not msg.u:
            return
        try:   # the display's profile ahead, in run positions, for when the advice is late
            pos = self.chainage.position_m
            self.shown_plan_id = msg.plan_id
            self.shown_plan = ShownPlan(np.asarray(pos(np.asarray(msg.segment_start_m, dtype=float)), dtype=float),
                                        np.asarray(pos(np.asarray(msg.segment_end_m, dtype=float)), dtype=float),
                                        np.asarray(msg.u, dtype=float), np.asarray(msg.planned_speed_mps, dtype=float),
                                        end_speed_mps=float(msg.final_speed_mps)
                                        if math.isfinite(msg.final_speed_mps) and msg.final_speed_mps >= 0.0 else None)
        except ValueError as exc:
            self.get_logger().warning(f"{TOPIC_PLAN} {msg.plan_id!r} not shown: {exc}", throttle_duration_sec=5.0)

    def on_advice(self, msg: Advice):
        if msg.status in (Advice.STATUS_NONE,) or not math.isfinite(msg.u):
            return
        if self.plan_journeys.get(msg.plan_id, self.leg.journey.journey_id) != self.leg.journey.journey_id:
            return   # advice of the journey before (the replanner has not turned yet)
        if not self.started:
            self.get_logger().info("first advice received: departing" if self.t >= self.leg.departure_s else
                                   f"first advice received: departing at {self.leg.departure_s:.1f} s")
            self.start_wall = time.monotonic()
            # what the first plan promised to the stop, against which the run is judged
            self.planned_energy_j = float(msg.predicted_energy_j)
        self.driver.show(self.t, float(np.clip(msg.u, -1.0, 1.0)),
                         float(msg.target_speed_mps) if math.isfinite(msg.target_speed_mps) else 0.0)
        self.advice_t = self.t
        self.advice_plan_id = msg.plan_id
        # the display shows the plan's command this long ahead, as the advice does
        self.advice_lead_s = shown_lead_s(msg.lead_s)
        self.started = True

    def publish(self):
        stamp = to_stamp(self.t)
        self.pub_clock.publish(ClockMsg(clock=stamp))
        if self.steps % max(int(self.p["state_every_steps"]), 1) == 0:
            st = TrainState(position_m=float(self.chainage.chainage_m(float(self.x[kernel.I_S]))),
                            speed_mps=float(self.x[kernel.I_V]))
            st.header.stamp, st.header.frame_id = stamp, "line"
            self.pub_state.publish(st)
        if self.t >= self.next_energy_t:
            en = EnergyMeter(consumed_j=float(self.x[kernel.I_E_CONS]), regenerated_j=float(self.x[kernel.I_E_REGEN]))
            en.header.stamp = stamp
            self.pub_energy.publish(en)
            self.next_energy_t = self.t + self.p["energy_period_s"]

    def step(self):
        if self.done:
            return
        if not self.started:
            self.publish()  # clock stays at 0 until the first plan
            return
        if self.t < self.leg.departure_s:   # standing at the platform until the departure, brakes on
            self.sim.advance(self.x, -1.0, min(self.sim.dt_s, self.leg.departure_s - self.t))
            self.t = float(self.x[kernel.I_T])
            self.steps += 1
            self.publish()
            return
        # a driver follows the advised command a reaction time late, correcting towards the advised
        # speed when off it by more than the band. The display renders the advice of the plan it
        # shows at the train's own position (as an onboard unit does: an advice message is for a
        # position the train has left since, by seconds at x10 on a busy computer); when the advice
        # stops, the plan shown last; with neither, the driver coasts
        u = 0.0
        fresh = self.t - self.advice_t <= self.p["advice_timeout_s"]
        if self.shown_plan is not None and (not fresh or self.shown_plan_id == self.advice_plan_id):
            a = self.shown_plan.advice_at(self.t, float(self.x[kernel.I_S]),
                                          lead_m=float(self.x[kernel.I_V]) * self.advice_lead_s)
            self.driver.show(a.time_s, a.u, a.target_speed_mps)
        if not fresh:
            if self.shown_plan is not None:
                self.late_advice_steps += 1
            else:
                self.coasted_steps += 1
        if fresh or self.shown_plan is not None:
            u = self.driver.command(self.t, float(self.x[kernel.I_V])) or 0.0
        stopping = self.stopping_command()
        if stopping is not None:
            u = stopping
        # the engine's one stepper, u held for the control period (event-aware inside it)
        sample = self.sim.advance(self.x, u, self.sim.dt_s)
        self.t = float(self.x[kernel.I_T])
        self.steps += 1
        self.moved = self.moved or self.x[kernel.I_V] > 0.5
        self.max_over = max(self.max_over, sample.max_speed_mps - sample.lowest_limit_mps)
        self.publish()
        if self.moved and self.x[kernel.I_V] == 0.0:
            self.arrive()

    def stopping_command(self) -> float | None:
        """A driver stops at the platform by sight. Within ``stop_zone_m`` of the destination, or
        whenever the train is faster than the speed from which a ``stop_decel_mps2`` braking stops
        it there, the command tracks that stopping speed one step ahead (braking harder or
        releasing the brake, whatever the advice); ``None`` elsewhere."""
        s, v = self.x[kernel.I_S], self.x[kernel.I_V]
        dt = self.sim.dt_s
        gap = self.destination_m - s
        ahead = max(gap - v * dt, 0.0)
        allowed = math.sqrt(2.0 * self.p["stop_decel_mps2"] * ahead)
        if gap > self.p["stop_zone_m"] and v <= allowed:
            return None
        if allowed < kernel.STOP_OVERSHOOT_MPS:
            allowed -= kernel.STOP_OVERSHOOT_MPS  # aim below zero: else the stop is only approached
        p = self.sim.params
        inertia = p.mass_kg * p.rotating_mass_factor
        force = (allowed - v) / dt * inertia + p.davis_a_n  # resistance at creeping speed: A
        cells = self.sim.profile.cells
        if force >= 0.0:
            capacity = kernel.traction_capacity_at(p, self.sim.effects, cells, float(s), max(v, 0.1))
        else:
            capacity = kernel.brake_capacity_at(p, cells, float(s), max(v, 0.1))
        if capacity <= 0.0:       # no traction here (a neutral section): coast
            return 0.0
        return float(np.clip(force / capacity, -1.0, 1.0))

    def arrive(self):
        self.next_energy_t = self.t
        self.publish()
        summary = {
            "journey_id": self.leg.journey.journey_id, "departure_time_s": self.leg.departure_s,
            "arrival_time_s": self.t, "scheduled_arrival_time_s": self.leg.scheduled_arrival_s,
            "arrival_time_error_s": self.t - self.leg.scheduled_arrival_s,
            "final_position_m": float(self.chainage.chainage_m(float(self.x[kernel.I_S]))),
            "destination_m": float(self.chainage.chainage_m(self.destination_m)),
            "final_position_error_m": float(self.x[kernel.I_S] - self.destination_m),
            "max_overspeed_mps": max(self.max_over, 0.0),
            "consumed_j": float(self.x[kernel.I_E_CONS]), "regenerated_j": float(self.x[kernel.I_E_REGEN]),
            "net_energy_j": float(self.x[kernel.I_E_CONS] - self.x[kernel.I_E_REGEN]),
            "planned_energy_j": self.planned_energy_j if math.isfinite(self.planned_energy_j) else None,
            "driver": {"reaction_delay_s": self.driver.reaction_delay_s, "speed_band_mps": self.driver.speed_band_mps,
                       "speed_gain_per_mps": self.driver.speed_gain_per_mps},
            "advice_lead_s": self.advice_lead_s,   # how long before its point the advice showed a change
            # control steps (dt_s each) driven by the plan shown because the advice was late, and
            # coasted with neither advice nor plan: the closed loop's losses to a late advisor
            "late_advice_steps": self.late_advice_steps, "coasted_steps": self.coasted_steps,
        }
        wall = time.monotonic() - self.start_wall
        summary["wall_s"] = wall
        self.summaries.append(summary)
        self.get_logger().info(f"arrived at {self.t:.1f} s, {summary['final_position_m']:.1f} m, "
                               f"{j_to_kwh(summary['net_energy_j']):.1f} kWh, {wall:.1f} s wall "
                               f"(x{(self.t - self.leg.departure_s) / max(wall, 1e-9):.1f}); journey "
                               f"{len(self.summaries)} of {self.p['service_journeys']}")
        if self.p["summary_file"]:   # atomically: a reader never sees half a summary
            from train_advisory.io.atomic import write_text
            write_text(self.p["summary_file"], json.dumps({**summary, "journeys": self.summaries}, indent=2))
        if len(self.summaries) < self.p["service_journeys"]:
            self.turn()
            return
        self.done = True
        if self.p["exit_on_arrival"]:
            self.context.try_shutdown()

    def turn(self):
        """The next journey of the day, from this platform: published on /journey; the train
        waits (clock stopped) for its plan."""
        nxt = self.service_journey(len(self.summaries), self.t + self.p["turnaround_s"])
        here = float(self.chainage.chainage_m(float(self.x[kernel.I_S])))
        origin = float(nxt.chainage.chainage_m(nxt.origin_m))
        if abs(here - origin) > self.p["stop_zone_m"]:
            self.get_logger().error(f"journey {nxt.journey.journey_id} departs from {origin:g} m, the train is at "
                                    f"{here:.1f} m: the day of service ends here")
            self.done = True
            self.context.try_shutdown()
            return
        self.leg = nxt
        self.begin_journey()
        self.pub_journey.publish(nxt.message(nxt.sim.line.line_id, nxt.sim.train.train_id))
        self.get_logger().info(f"turning: journey {nxt.journey.journey_id} departs at {nxt.departure_s:.1f} s, "
                               f"scheduled at {nxt.scheduled_arrival_s:.1f} s; waiting for its plan")


def main() -> int:
    return spin_node(SimulatedTrainNode, threads=1)
