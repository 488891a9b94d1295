"""A plan: the optimised command with its predicted speed and passing times, as data, JSON and CSV.

The driving phase of a segment is read from its command alone (:func:`drive_rule.phase_of`): ``power`` at
``u >= FULL_POWER_U`` (0.95), ``coast`` at ``|u| <= COAST_BAND_U`` (0.02), ``brake`` below
``-COAST_BAND_U`` and ``hold`` (part power, as when holding a speed) in between. The onboard
advice names the same bands (:func:`train_advisory.onboard.advice.action_for`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from train_advisory.io.atomic import write_text
from train_advisory.io.csv_files import write_csv
from train_advisory.model.line import Chainage
from train_advisory.planning.drive_rule import phase_of
from train_advisory.planning.phases import DrivePhase, phases_of, with_neutral_sections
from train_advisory.planning.problem import JourneyProblem, Residuals
from train_advisory.sim.simulator import Trajectory
from train_advisory.units import J_PER_KWH

# plan.csv, one row per segment (see docs/usage.md)
PLAN_CSV_COLUMNS = ("leg", "start_m", "end_m", "u", "phase", "entry_speed_mps", "exit_speed_mps",
                    "entry_time_s", "exit_time_s", "net_energy_j")


@dataclass(frozen=True)
class Plan:
    """Per segment: bounds, command, and the planned speed and time at the segment's start and
    end (interpolated on the simulated trajectory); totals and constraint residuals."""

    line_id: str
    train_id: str
    origin_m: float
    destination_m: float
    start_time_s: float
    scheduled_arrival_s: float
    segment_length_m: float
    start_m: np.ndarray
    end_m: np.ndarray
    u: np.ndarray
    speed_mps: np.ndarray         # at each segment's start
    passing_time_s: np.ndarray    # at each segment's start
    exit_speed_mps: np.ndarray
    exit_time_s: np.ndarray
    energy_j: float
    running_time_s: float
    residuals: Residuals
    trajectory: Trajectory = field(repr=False, compare=False)
    # positions above are run positions on the line as travelled; this gives the line's chainage
    # (plan.json and plan.csv are written in chainage)
    chainage: Chainage = Chainage()
    # the driving phases the driver is shown: the command's (planning/phases.py) with a coasting
    # phase through each neutral section (``DrivePhase.note``)
    phases: tuple[DrivePhase, ...] = ()
    # the command's own phases, which the driveability rule judges (the same without neutral sections)
    command_phases: tuple[DrivePhase, ...] = ()

    @staticmethod
    def from_command(problem: JourneyProblem, u: np.ndarray, trajectory: Trajectory | None = None) -> Plan:
        traj = trajectory if trajectory is not None else problem.simulate(u)
        bounds = problem.segment_bounds_m()
        command_phases = tuple(phases_of(problem, np.asarray(u, dtype=float), traj))
        pos, order = np.unique(traj.position_m, return_index=True)
        t_at = np.interp(bounds, pos, traj.t_s[order])
        v_at = np.interp(bounds, pos, traj.speed_mps[order])
        return Plan(
            line_id=problem.sim.line.line_id, train_id=problem.sim.train.train_id, origin_m=problem.start_m,
            destination_m=problem.destination_m, start_time_s=problem.start_time_s,
            scheduled_arrival_s=problem.arrival_time_s, segment_length_m=problem.segment_length_m,
            start_m=bounds[:-1], end_m=bounds[1:], u=np.asarray(u, dtype=float).copy(), speed_mps=v_at[:-1],
            passing_time_s=t_at[:-1], exit_speed_mps=v_at[1:], exit_time_s=t_at[1:], energy_j=traj.net_energy_j,
            running_time_s=traj.running_time_s, residuals=problem.trajectory_residuals(traj), trajectory=traj,
            chainage=problem.sim.line.chainage,
            phases=tuple(with_neutral_sections(list(command_phases), problem, traj)), command_phases=command_phases)

    @property
    def energy_kwh(self) -> float:
        return self.energy_j / J_PER_KWH

    def next_phase_change(self, position_m: float) -> DrivePhase | None:
        """The phase the driver changes to next after ``position_m`` (None in the last one)."""
        for p in self.phases:
            if p.start_m > position_m + 1e-6:
                return p
        return None

    def phase_at(self, position_m: float) -> DrivePhase | None:
        """The phase holding ``position_m`` (None outside the plan)."""
        for p in self.phases:
            if p.start_m <= position_m < p.end_m:
                return p
        return None

    def u_at(self, position_m: float) -> float:
        k = int(np.clip(np.searchsorted(self.end_m, position_m, side="right"), 0, len(self.u) - 1))
        return float(self.u[k])

    @cached_property
    def _by_position(self) -> tuple[np.ndarray, np.ndarray]:
        """The trajectory's distinct positions and the index of each (sorted once: the advice
        asks for the plan's speed and time at every train state)."""
        return np.unique(self.trajectory.position_m, return_index=True)

    def speed_at(self, position_m: float) -> float:
        pos, order = self._by_position
        return float(np.interp(position_m, pos, self.trajectory.speed_mps[order]))

    def time_at(self, position_m: float) -> float:
        pos, order = self._by_position
        return float(np.interp(position_m, pos, self.trajectory.t_s[order]))

    def to_dict(self, **extra) -> dict:
        r = self.residuals
        km = self.chainage.chainage_m
        return {
            "line_id": self.line_id, "train_id": self.train_id, "direction": self.chainage.direction.label,
            "origin_m": km(self.origin_m), "destination_m": km(self.destination_m), "start_time_s": self.start_time_s,
            "scheduled_arrival_s": self.scheduled_arrival_s, "segment_length_m": self.segment_length_m,
            "totals": {
                "energy_kwh": round(self.energy_kwh, 3),
                "running_time_s": round(self.running_time_s, 3),
                "arrival_time_error_s": round(r.arrival_time_error_s, 3),
                "final_position_error_m": round(r.final_position_error_m, 3),
                "final_speed_mps": round(r.final_speed_mps, 4),
                "max_overspeed_mps": round(r.max_overspeed_mps, 4),
                "feasible": r.feasible,
                **extra,
            },
            "phases": [
                {"kind": p.kind, "start_m": round(float(km(p.start_m)), 3), "end_m": round(float(km(p.end_m)), 3),
                 "start_s": round(p.start_s, 3), "end_s": round(p.end_s, 3), "u": round(p.u, 5),
                 "target_speed_mps": round(p.target_speed_mps, 4), **({"note": p.note} if p.note else {})}
                for p in self.phases
            ],
            "segments": [
                {"start_m": round(float(km(a)), 3), "end_m": round(float(km(b)), 3), "u": round(float(u), 5),
                 "speed_mps": round(float(v), 4), "passing_time_s": round(float(t), 3),
                 "exit_speed_mps": round(float(v2), 4), "exit_time_s": round(float(t2), 3)}
                for a, b, u, v, t, v2, t2 in zip(self.start_m, self.end_m, self.u, self.speed_mps,
                                                 self.passing_time_s, self.exit_speed_mps, self.exit_time_s)
            ],
        }

    def write_json(self, path: str | Path, **extra) -> None:
        """``plan.json``, atomically: a write that fails half-way leaves the previous file."""
        write_text(path, json.dumps(self.to_dict(**extra), indent=1))

    def segment_energy_j(self) -> np.ndarray:
        """The net energy of each segment, J (+ drawn): the trajectory's cumulative net energy
        interpolated at the segment bounds, as the speeds and times are; NaN without a trajectory."""
        if self.trajectory is None:
            return np.full(len(self.u), np.nan)
        traj = self.trajectory
        pos, order = np.unique(traj.position_m, return_index=True)
        bounds = np.append(self.start_m, self.end_m[-1:])
        return np.diff(np.interp(bounds, pos, traj.net_energy_j_series[order]))

    def csv_rows(self, leg: int = 0) -> list[tuple]:
        """The rows of ``plan.csv`` (:data:`PLAN_CSV_COLUMNS`) for this plan, as leg ``leg``; full
        precision (plan.json rounds); positions are the line's chainage."""
        km = self.chainage.chainage_m
        return [(leg, float(km(a)), float(km(b)), float(u), phase_of(u), float(v), float(v2), float(t), float(t2),
                 float(e))
                for a, b, u, v, v2, t, t2, e in zip(self.start_m, self.end_m, self.u, self.speed_mps,
                                                    self.exit_speed_mps, self.passing_time_s, self.exit_time_s,
                                                    self.segment_energy_j())]


def write_plan_csv(path: str | Path, plans: list[Plan]) -> None:
    """``plan.csv``: one row per segment of each plan (a journey's legs in order; the ``leg``
    column is the plan's index), atomically."""
    write_csv(path, PLAN_CSV_COLUMNS, [row for i, plan in enumerate(plans) for row in plan.csv_rows(i)])
