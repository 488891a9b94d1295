"""Journeys with several stops and timing windows: planned leg by leg (stop to stop).

A leg departs at its earliest departure (or when the train arrived, if later), must arrive within
its stop's window and pass its intermediate timing points within theirs. Each leg is optimised as
a :class:`~train_advisory.planning.problem.JourneyProblem` whose scheduled arrival is the latest allowed
one (less a margin) unless the timing points need an earlier one; the next leg departs at the
later of its earliest departure and this leg's arrival.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from train_advisory.errors import InputError
from train_advisory.model.journey import Leg, MultiStopJourney
from train_advisory.planning.feasible_start import feasible_start
from train_advisory.planning.optimizer import OptimizationResult, OptimizerSettings, optimize
from train_advisory.planning.plan import Plan
from train_advisory.planning.problem import JourneyProblem
from train_advisory.planning.timetable import timetable_run
from train_advisory.sim.simulator import Simulator, Trajectory

ARRIVAL_MARGIN_S = 1.0  # aim this far inside the latest arrival






@dataclass
class LegResult:
    leg: Leg
    problem: JourneyProblem
    result: OptimizationResult
    departure_s: float

    @property
    def arrival_s(self) -> float:
        return self.result.trajectory.arrival_time_s


def _leg_problem(sim, leg, departure, arrival, segment_length_m):
    return JourneyProblem(sim, leg.origin_m, leg.destination_m, arrival, start_time_s=departure,
                          segment_length_m=segment_length_m, segment_origin_m=leg.origin_m,
                          timing_points=leg.timing_points)


def check_feasible(sim: Simulator, leg: Leg, departure_s: float, source: str = "journey") -> None:
    """Refuse a leg whose windows cannot all be met, with the numbers that show it."""
    from train_advisory.planning.minimum_time import minimum_time_run

    name = f"leg {leg.origin_m:g} -> {leg.destination_m:g} m"
    fastest = minimum_time_run(sim, leg.origin_m, leg.destination_m).trajectory
    earliest_arrival = departure_s + fastest.running_time_s
    if leg.arrival_latest_s is not None and earliest_arrival > leg.arrival_latest_s:
        raise InputError(source, "timing points", f"{name}: departing at {departure_s:g} s the train arrives at "
                                                  f"{earliest_arrival:.1f} s at best, after the latest "
                                                  f"arrival {leg.arrival_latest_s:g} s")
    for w in leg.timing_points:
        t_fast = departure_s + float(np.interp(w.position_m, fastest.position_m, fastest.t_s))
        if w.latest_s is not None and t_fast > w.latest_s:
            raise InputError(source, "timing points", f"{name}: the train passes {w.position_m:g} m at "
                                                      f"{t_fast:.1f} s at best, after its latest {w.latest_s:g} s")
        if w.earliest_s is not None and leg.arrival_latest_s is not None:
            rest = minimum_time_run(sim, w.position_m, leg.destination_m).running_time_s
            # an upper bound of the time it saves: passing at the ceiling speed instead of from rest
            v_pass = float(np.interp(w.position_m, fastest.position_m, fastest.speed_mps))
            saved = v_pass / max(sim.train.traction.max_force_n / (sim.train.mass_kg *
                                                                   sim.train.rotating_mass_factor), 0.1)
            if w.earliest_s + rest - saved > leg.arrival_latest_s:
                raise InputError(source, "timing points",
                                 f"{name}: passing {w.position_m:g} m no earlier than {w.earliest_s:g} s, the train "
                                 f"needs at least {rest - saved:.0f} s more to the stop, so it cannot arrive by "
                                 f"{leg.arrival_latest_s:g} s")


def choose_arrival(sim: Simulator, leg: Leg, departure_s: float, segment_length_m: float = 200.0) -> float:
    """The latest scheduled arrival (inside the window) whose feasible start meets every timing
    point; the latest allowed arrival when none does (the optimiser then works on the windows)."""
    latest = leg.arrival_latest_s if leg.arrival_latest_s is not None else departure_s + 3600.0
    earliest = leg.arrival_earliest_s if leg.arrival_earliest_s is not None else departure_s
    hi = latest - ARRIVAL_MARGIN_S
    lo = max(earliest + 3.0, departure_s + 1.0)
    if hi <= departure_s:
        raise InputError("journey", "timing points", f"leg {leg.origin_m:g} -> {leg.destination_m:g} m: the "
                                                     f"arrival window ends before the departure at {departure_s:g} s")
    if not leg.timing_points:
        return hi
    for arrival in np.linspace(hi, max(lo, departure_s + 1.0), 12):
        try:
            start = feasible_start(_leg_problem(sim, leg, departure_s, float(arrival), segment_length_m))
        except InputError:
            break  # too early to be possible: earlier ones are impossible too
        if start.residuals.feasible:
            return float(arrival)
    return hi


def plan_legs(sim: Simulator, journey: MultiStopJourney, settings: OptimizerSettings, *, executor=None,
              segment_length_m: float = 200.0, progress=None) -> list[LegResult]:
    out = []
    arrival = None
    for i, leg in enumerate(journey.legs):
        departure = leg.earliest_departure_s if arrival is None else max(leg.earliest_departure_s, arrival)
        check_feasible(sim, leg, departure, journey.source or journey.journey_id)
        target = choose_arrival(sim, leg, departure, segment_length_m)
        problem = _leg_problem(sim, leg, departure, target, segment_length_m)
        result = optimize(problem, settings, executor=executor,
                          progress=(lambda rec, i=i: progress(i, rec)) if progress else None)
        out.append(LegResult(leg, problem, result, departure))
        arrival = result.trajectory.arrival_time_s
    return out


@dataclass(frozen=True)
class LegPlan:
    """One planned leg with the baseline it is judged against."""

    leg_result: LegResult
    plan: Plan
    baseline: Trajectory


@dataclass(frozen=True)
class JourneyTotals:
    energy_j: float
    baseline_energy_j: float
    running_time_s: float
    arrival_time_error_s: float    # the worst leg's (largest magnitude)
    final_position_error_m: float
    final_speed_mps: float
    max_overspeed_mps: float
    feasible: bool

    @property
    def saving_pct(self) -> float:
        return 100.0 * (1.0 - self.energy_j / self.baseline_energy_j)


@dataclass(frozen=True)
class MultiStopPlan:
    legs: tuple[LegPlan, ...]
    totals: JourneyTotals


def fair_baseline(sim: Simulator, lr: LegResult) -> Trajectory:
    """The driving a leg's plan is compared with: timetable driving on the same running time, or,
    when the leg has timing points, the start profile (timetable driving ignores timing points;
    the start profile is that driving made to meet them)."""
    if lr.problem.timing_points and lr.result.start is not None:
        return lr.result.start.trajectory
    return timetable_run(sim, lr.leg.origin_m, lr.leg.destination_m, lr.problem.running_time_s).trajectory


def assemble(sim: Simulator, legs: list[LegResult]) -> MultiStopPlan:
    """The plans of the legs, their baselines and the journey's totals."""
    planned = tuple(LegPlan(lr, Plan.from_command(lr.problem, lr.result.u, lr.result.trajectory),
                            fair_baseline(sim, lr)) for lr in legs)
    plans = [lp.plan for lp in planned]
    totals = JourneyTotals(
        energy_j=sum(p.energy_j for p in plans),
        baseline_energy_j=sum(lp.baseline.net_energy_j for lp in planned),
        running_time_s=plans[-1].trajectory.arrival_time_s - plans[0].start_time_s,
        arrival_time_error_s=max((p.residuals.arrival_time_error_s for p in plans), key=abs),
        final_position_error_m=max((p.residuals.final_position_error_m for p in plans), key=abs),
        final_speed_mps=max(p.residuals.final_speed_mps for p in plans),
        max_overspeed_mps=max(p.residuals.max_overspeed_mps for p in plans),
        feasible=all(p.residuals.feasible for p in plans))
    return MultiStopPlan(planned, totals)
