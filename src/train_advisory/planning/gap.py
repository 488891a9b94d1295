"""The optimiser's gap to the independent reference: one definition, and the reference's certificate.

**The gap** (:func:`gap_pct`, the only place it is computed: ``optimize --reference``, the tests
and ``benchmarks/bench_optimizer.py`` call it):

    gap_pct = 100 * (E_plan / E_ref(T_s) - 1)

``E_plan`` is the plan's net energy as the engine simulates it (as it stands: a plan that arrives
early pays for it); ``E_ref(T_s)`` is the reference's own energy corrected to the exact scheduled
running time with its time price, ``E_ref + lambda (T_ref - T_s)``
(:attr:`~train_advisory.planning.reference.ReferenceSolution.energy_at_schedule_j`).

**The certificate** (:func:`certify`): the reference on a grid and on the next two coarser ones
(the last refinement step of the schedule-corrected energy, or half the step before if larger, is
its error estimate: :class:`~train_advisory.planning.reference.ReferenceWithError`), and its
command re-simulated by the engine on the plan's own problem — a run the plan's problem accepts,
so its energy is an upper bound of the optimum the plan searches for, whatever the reference's
integrator does.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from train_advisory.planning.problem import JourneyProblem, Residuals
from train_advisory.planning.reference import GRIDS, GridSettings, ReferenceSolution, solve_with_error
from train_advisory.units import J_PER_KWH

RESIMULATION_SLACK_S = 60.0   # the engine's re-simulation may run this long past the schedule (to be seen)


@dataclass(frozen=True)
class Certificate:
    """The reference, its error estimate, and the engine's run of its command."""

    reference: ReferenceSolution
    coarser: ReferenceSolution
    coarsest: ReferenceSolution | None
    error_j: float                     # the refinement estimate (ReferenceWithError)
    engine_energy_j: float             # the engine on the reference's command
    engine_running_time_s: float
    engine_residuals: Residuals

    @property
    def energy_at_schedule_j(self) -> float:
        return self.reference.energy_at_schedule_j

    @property
    def engine_energy_at_schedule_j(self) -> float:
        """The engine's energy of the command, corrected to the schedule like the reference's."""
        lam = self.reference.time_multiplier_j_per_s
        return self.engine_energy_j + lam * (self.engine_running_time_s - self.reference.scheduled_running_time_s)

    def as_dict(self) -> dict:
        """The ``reference_*`` figures of ``plan.json`` (kWh, s)."""
        ref = self.reference
        return {
            "reference_energy_kwh": round(ref.energy_at_schedule_j / J_PER_KWH, 3),
            "reference_error_kwh": round(self.error_j / J_PER_KWH, 3),
            "reference_run_energy_kwh": round(ref.energy_j / J_PER_KWH, 3),
            "reference_running_time_s": round(ref.running_time_s, 3),
            "reference_time_price_kwh_per_s": round(ref.time_multiplier_j_per_s / J_PER_KWH, 4),
            "reference_coarser_energy_kwh": [round(r.energy_at_schedule_j / J_PER_KWH, 3)
                                             for r in (self.coarser, self.coarsest) if r is not None],
            "reference_engine_energy_kwh": round(self.engine_energy_j / J_PER_KWH, 3),
            "reference_engine_running_time_s": round(self.engine_running_time_s, 3),
            "reference_engine_feasible": bool(self.engine_residuals.feasible),
            "reference_grid": dataclasses.asdict(ref.grid),
            "reference_wall_s": round(sum(r.wall_s for r in (ref, self.coarser, self.coarsest) if r is not None), 1),
        }


def gap_pct(plan_energy_j: float, reference: ReferenceSolution | Certificate) -> float:
    """The plan's energy above the reference's schedule-corrected energy, in % (module docstring)."""
    ref = reference.reference if isinstance(reference, Certificate) else reference
    return 100.0 * (float(plan_energy_j) / ref.energy_at_schedule_j - 1.0)


def gap_error_pct(reference: Certificate) -> float:
    """The reference's error estimate as a share of its energy, % (the gap's own uncertainty)."""
    return 100.0 * reference.error_j / reference.energy_at_schedule_j


def certify(problem: JourneyProblem, grid: GridSettings = GRIDS["medium"]) -> Certificate:
    """Solve the reference on ``grid`` and its two coarser grids, and re-simulate its command with
    the engine on ``problem``."""
    solved = solve_with_error(problem, grid)
    traj = problem.simulate(solved.solution.u, time_limit_s=problem.arrival_time_s + RESIMULATION_SLACK_S)
    return Certificate(solved.solution, solved.coarser, solved.coarsest, solved.error_j, traj.net_energy_j,
                       traj.running_time_s, problem.trajectory_residuals(traj))
