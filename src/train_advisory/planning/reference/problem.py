"""The plan's problem as the reference reads it: plain data (:class:`ReferenceProblem`), and the
grid it is solved on (:class:`GridSettings`; :data:`GRIDS`, each grid the next one's coarser)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from train_advisory.model.line import Line
from train_advisory.model.train import Train
from train_advisory.model.wind import WindProfile


@dataclass(frozen=True)
class GridSettings:
    """The DP's discretisation: speed grid step, control levels over [-1, 1], uniform position
    sub-steps per segment (the track's breakpoints add more)."""

    speed_step_mps: float = 0.5
    n_controls: int = 21
    substeps: int = 2

    def coarser(self) -> GridSettings:
        """Every resolution halved (speed step doubled, half the control intervals and sub-steps):
        the grid the error estimate compares with."""
        return GridSettings(2.0 * self.speed_step_mps, (self.n_controls - 1) // 2 + 1, max(1, self.substeps // 2))


GRIDS = {"coarse": GridSettings(1.0, 11, 1), "medium": GridSettings(0.5, 21, 2),
         "fine": GridSettings(0.25, 41, 4)}    # each is the next one's coarser()


@dataclass(frozen=True)
class ReferenceProblem:
    """The plan's problem as plain data: from a stop-or-moving start at ``bounds_m[0]`` to a stop
    at ``bounds_m[-1]`` in ``running_time_s``, one command per segment ``[bounds_m[k],
    bounds_m[k+1])``."""

    line: Line
    train: Train
    wind: WindProfile | None
    bounds_m: np.ndarray
    running_time_s: float
    start_speed_mps: float = 0.0
    start_time_s: float = 0.0

    @staticmethod
    def of(problem) -> ReferenceProblem:
        """From a :class:`~train_advisory.planning.problem.JourneyProblem` (read by its attributes:
        the reference imports nothing that reaches the engine)."""
        if getattr(problem, "timing_points", ()):
            raise ValueError("the reference handles no intermediate timing points")
        sim = problem.sim
        return ReferenceProblem(sim.line, sim.train, sim.wind, np.asarray(problem.segment_bounds_m(), dtype=float),
                                float(problem.running_time_s), float(problem.start_speed_mps),
                                float(problem.start_time_s))

