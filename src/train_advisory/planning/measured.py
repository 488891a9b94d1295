"""The journey of a measured run, and the run itself as a trajectory: what ``optimize --against``
plans and compares with (the paper's Fig. 7: the optimised plan against the measured driving on
the same running time).

The run's journey: from its RunInfo departure to its arrival (on the line as the run travelled
it), on its running time as recorded — from the last standstill before the train first moves to
the first standstill within ``AT_STOP_M`` of the arrival — with its declared mass and its wind
forecast. The measured energy is the meter's net energy over that interval.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from train_advisory.errors import InputError
from train_advisory.io import topics
from train_advisory.io.measured_run import MeasuredRun
from train_advisory.sim.simulator import Trajectory

MOVING_MPS = 0.3       # faster than this the train is moving
AT_STOP_M = 25.0       # a standstill this close to the arrival is the arrival


@dataclass(frozen=True)
class MeasuredJourney:
    """What a measured run drove: positions are run positions on ``run.line`` (as travelled)."""

    run: MeasuredRun
    origin_m: float
    destination_m: float
    departure_s: float         # run time (s from the first sample) of the departure
    arrival_s: float
    measured_energy_j: float   # the meter's net energy from departure to arrival
    trajectory: Trajectory     # the measured kinematics and meter over that interval

    @property
    def running_time_s(self) -> float:
        return self.arrival_s - self.departure_s


def measured_journey(run: MeasuredRun) -> MeasuredJourney:
    """The journey ``run`` drove (see the module docstring); InputError naming the bag when the
    train never moves or never stops at its arrival."""
    t, s, v = run.state_t_s, run.position_m, run.speed_mps
    moving = np.flatnonzero(v > MOVING_MPS)
    if len(moving) == 0:
        raise InputError(str(run.bag), f"{topics.STATE.name}.speed_mps", "the train never moves: no journey to plan")
    i0 = max(int(moving[0]) - 1, 0)
    stopped = np.flatnonzero((np.arange(len(t)) > moving[0]) & (v <= MOVING_MPS)
                             & (np.abs(s - run.arrival_m) <= AT_STOP_M))
    if len(stopped) == 0:
        arrival = run.line.chainage.chainage_m(run.arrival_m)
        raise InputError(str(run.bag), f"{topics.STATE.name}.position_m",
                         f"the train never stops within {AT_STOP_M:g} m of its arrival {arrival:g} m (its RunInfo): "
                         "no journey to compare with")
    i1 = int(stopped[0])
    t0, t1 = float(t[i0]), float(t[i1])
    net = np.interp(t[i0:i1 + 1], run.meter_t_s, run.net_j)
    cons = np.interp(t[i0:i1 + 1], run.meter_t_s, run.consumed_j)
    regen = np.interp(t[i0:i1 + 1], run.meter_t_s, run.regenerated_j)
    tt = t[i0:i1 + 1]
    nan = np.full(len(tt), np.nan)
    traj = Trajectory(t_s=tt - t0, position_m=s[i0:i1 + 1].copy(), speed_mps=v[i0:i1 + 1].copy(),
                      accel_mps2=np.gradient(v[i0:i1 + 1], tt) if len(tt) > 1 else nan, u=nan,
                      power_w=np.gradient(net, tt) if len(tt) > 1 else nan, consumed_j=cons - cons[0],
                      regenerated_j=regen - regen[0], status="measured", max_overspeed_mps=np.nan,
                      overspeed_integral_m=np.nan, traction_work_j=np.nan, electric_brake_work_j=np.nan,
                      pneumatic_brake_work_j=np.nan, resistance_work_j=np.nan, weight_work_j=np.nan)
    return MeasuredJourney(run, float(run.departure_m), float(run.arrival_m), t0, t1, float(net[-1] - net[0]), traj)
