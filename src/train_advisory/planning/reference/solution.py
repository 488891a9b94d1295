"""The reference's answer (:class:`ReferenceSolution`) and its error estimate by refinement
(:class:`ReferenceWithError`).

**What its energy is.** A feasible run of the plan's problem (under the limit, stopped at the
destination, on time), so with an exact integrator its energy is an *upper bound* on the
optimum the plan searches for; ``energy_at_schedule_j`` corrects it to the exact scheduled time
to first order (``E + lambda (T - T_s)``; the run is the DP's nearest the schedule, a little early
or, under a rule where no run in time is near, a little late: :func:`~.solve._finish`). How far above the
optimum it is, is measured by refinement (:func:`~.solve.solve_with_error`: the same problem on the
next two coarser grids, :class:`ReferenceWithError`), and the engine re-simulates the command
(:mod:`train_advisory.planning.gap`).

**Under the driveability rule** the run minimises ``E + lambda T + mu N`` (``N`` changes of kind)
over the DP's runs (:mod:`.rule_dp`), so any such run with ``N' <= N`` changes in the same time uses
at least as much energy (``E' >= E + mu (N - N')``), up to the grid error — no run as driveable is
cheaper; and since ``N`` may lie below the rule's ``N_max``, weak duality gives a lower bound
``E(T_s) - mu (N_max - N)`` for any run with at most ``N_max`` changes
(:attr:`ReferenceSolution.lagrangian_bound_j`, from the DP's own run even where the answer is
another run nearer the schedule; equal to the energy where ``mu`` = 0 and the run is on time). The error
estimate is the free DP's: the same problem, under the same rule, on the next two coarser grids
(each grid its own ``mu`` and ``lambda``, the coarser answer starting the finer's searches).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from train_advisory.planning.drive_rule import DriveabilityRule, RuleCheck, check_rule
from train_advisory.planning.reference.problem import GridSettings
from train_advisory.units import J_PER_KWH


@dataclass(frozen=True)
class ReferenceSolution:
    """The DP's answer: per-segment command; speed, time and net energy at each boundary, as its
    own integrator gives them; its time price. Under a driveability rule (``rule`` not None) also
    its price per change of kind ``change_price_j`` (mu) and the rule's verdict on its run."""

    u: np.ndarray
    bounds_m: np.ndarray
    speed_mps: np.ndarray
    time_s: np.ndarray
    energy_j: float
    running_time_s: float
    time_multiplier_j_per_s: float
    grid: GridSettings
    iterations: int
    scheduled_running_time_s: float
    wall_s: float = 0.0
    rule: DriveabilityRule | None = None
    change_price_j: float = 0.0
    min_phase_segments: int = 1     # the longest run of segments the rule state had to count
    # Under a rule: a lower bound, on this grid and within the DP's class of runs (phases certainly
    # no shorter than min_phase_s), of the least energy of a run meeting the schedule with at most
    # the rule's changes of kind: the DP's own run minimises E + lambda T + mu N, so a run with
    # N' <= N_max changes in T_s uses at least E(T_s) - mu (N_max - N) (weak duality; taken from the
    # DP's run even where the answer is another run nearer the schedule: solve._finish). None
    # without a rule.
    lagrangian_bound_j: float | None = None

    @property
    def energy_at_schedule_j(self) -> float:
        """The energy corrected to the exact scheduled running time to first order: the multiplier
        is -dE/dT at the optimum, so E(T_s) ~ E(T) + lambda (T - T_s)."""
        return self.energy_j + self.time_multiplier_j_per_s * (self.running_time_s - self.scheduled_running_time_s)

    @property
    def energy_kwh(self) -> float:
        """The schedule-corrected energy in kWh (the one the gap is taken from)."""
        return self.energy_at_schedule_j / J_PER_KWH

    def driveability(self, rule: DriveabilityRule | None = None) -> RuleCheck:
        """The rule's verdict on this run (``rule``: its own by default, else the default rule)."""
        rule = rule or self.rule or DriveabilityRule()
        return check_rule(self.u, self.time_s, rule)


@dataclass(frozen=True)
class ReferenceWithError:
    """A solution and the same problem on the next two coarser grids. The error estimate of the
    solution is its last refinement step, or half the step before it if that is larger (the error
    taken to fall at least linearly with the grid: one step alone can be small by chance)."""

    solution: ReferenceSolution
    coarser: ReferenceSolution
    coarsest: ReferenceSolution | None = None     # None: no feasible run on that grid
    error_j: float = field(init=False)

    def __post_init__(self):
        e = [r.energy_at_schedule_j for r in (self.solution, self.coarser, self.coarsest) if r is not None]
        steps = np.abs(np.diff(e))
        error = float(steps[0]) if len(steps) < 2 else float(max(steps[0], 0.5 * steps[1]))
        object.__setattr__(self, "error_j", error)



class ReferencesWithError(NamedTuple):
    """The free reference and the one under a driveability rule, each with its error estimate
    (either None where it was not asked for)."""

    free: ReferenceWithError | None
    under_rule: ReferenceWithError | None
