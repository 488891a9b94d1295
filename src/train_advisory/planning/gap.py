"""The optimiser's gap to the independent reference: one definition, and the reference's certificate.

**The gap** (:func:`gap_pct`, the only place it is computed: ``optimize --reference``, the tests
and ``benchmarks/bench_optimizer.py`` call it):

    gap_pct = 100 * (E_plan - E_ref(T_s)) / D_ref

``E_plan`` is the plan's net energy as the engine simulates it (as it stands: a plan that arrives
early pays for it); ``E_ref(T_s)`` is the reference's own net energy corrected to the exact
scheduled running time with its time price, ``E_ref + lambda (T_ref - T_s)``
(:attr:`~train_advisory.planning.reference.ReferenceSolution.energy_at_schedule_j`); ``D_ref`` is
the energy the reference's run *draws* from the supply (traction and auxiliaries, before anything
is fed back; the engine's run of its command, :attr:`Certificate.drawn_energy_j`). The difference
is in net energy, what the operator pays for; the scale is the drawn energy because the net
energy is no scale at all where braking feeds back most of what was drawn: on a descent the net
energy is near zero or negative (the TTOBench metro leg: -2.4 kWh net of 8.1 kWh drawn), and a
share of it is meaningless or of the wrong sign, while the drawn energy is positive on any
journey that moves the train, and is what a better plan saves a share of. On a journey without
regeneration the two are the same.

**Which reference.** A plan made under a driveability rule is measured against the reference
under the *same* rule (:func:`solve_reference` with ``rule``: a DP whose state carries the kind of
the current phase, a price per change of kind): that gap is the search's alone. Against the free
reference (no rule: it may chatter between power and coasting every segment) the gap mixes the
search with what driveability costs; :class:`References` carries both and :meth:`References.figures`
reports ``gap_pct`` (against the reference under the plan's rule, or the free one for a free plan)
and ``gap_free_pct`` (against the free one).

**The certificate** (:func:`certify`): the reference on a grid and on the next two coarser ones
(the last refinement step of the schedule-corrected energy, or half the step before if larger, is
its error estimate: :class:`~train_advisory.planning.reference.ReferenceWithError`), and its
command re-simulated by the engine on the plan's own problem — a run the plan's problem accepts,
so its energy is an upper bound of the optimum the plan searches for (under the rule: the engine's
run is judged by the rule too), whatever the reference's integrator does.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from train_advisory.planning.drive_rule import DriveabilityRule
from train_advisory.planning.phases import Driveability, assess, phases_of
from train_advisory.planning.problem import JourneyProblem, Residuals
from train_advisory.planning.reference import (
    GRIDS,
    GridSettings,
    ReferenceSolution,
    ReferenceWithError,
    solve_references,
    solve_with_error,
)
from train_advisory.units import J_PER_KWH

RESIMULATION_SLACK_S = 60.0   # the engine's re-simulation may run this long past the schedule (to be seen)


def _kwh(x: float | None, digits: int = 3) -> float | None:
    return None if x is None else round(x / J_PER_KWH, digits)


@dataclass(frozen=True)
class Certificate:
    """The reference (free, or under ``reference.rule``), its error estimate, and the engine's run
    of its command (with the rule's verdict on that run, under a rule)."""

    reference: ReferenceSolution
    coarser: ReferenceSolution
    coarsest: ReferenceSolution | None
    error_j: float                     # the refinement estimate (ReferenceWithError)
    engine_energy_j: float             # the engine on the reference's command
    engine_running_time_s: float
    engine_residuals: Residuals
    engine_driveability: Driveability | None = None   # under a rule: the engine's run of the command, judged
    # what the reference's run draws from the supply (the engine's run of its command): the gap's scale
    drawn_energy_j: float = float("nan")

    @property
    def engine_agreement_pct(self) -> float:
        """The engine's energy of the reference's command over the reference's own energy of the same
        run (both uncorrected: one command, two implementations of the model), in % of the drawn energy."""
        return 100.0 * (self.engine_energy_j - self.reference.energy_j) / self.drawn_energy_j

    @property
    def schedule_correction_j(self) -> float:
        """What the reference's energy is corrected by to the exact schedule (``lambda (T - T_s)``):
        first order, so it is to stay small (the DP's run is chosen the one closest to the schedule)."""
        return self.reference.energy_at_schedule_j - self.reference.energy_j

    @property
    def rule(self) -> DriveabilityRule | None:
        return self.reference.rule

    @property
    def energy_at_schedule_j(self) -> float:
        return self.reference.energy_at_schedule_j

    @property
    def engine_energy_at_schedule_j(self) -> float:
        """The engine's energy of the command, corrected to the schedule like the reference's."""
        lam = self.reference.time_multiplier_j_per_s
        return self.engine_energy_j + lam * (self.engine_running_time_s - self.reference.scheduled_running_time_s)

    def as_dict(self, prefix: str = "reference") -> dict:
        """The ``reference_*`` figures of ``plan.json`` (kWh, s); ``prefix`` names them."""
        ref = self.reference
        out = {
            "energy_kwh": round(ref.energy_at_schedule_j / J_PER_KWH, 3),
            "error_kwh": round(self.error_j / J_PER_KWH, 3),
            "run_energy_kwh": round(ref.energy_j / J_PER_KWH, 3),
            "running_time_s": round(ref.running_time_s, 3),
            "time_price_kwh_per_s": round(ref.time_multiplier_j_per_s / J_PER_KWH, 4),
            "coarser_energy_kwh": [round(r.energy_at_schedule_j / J_PER_KWH, 3)
                                   for r in (self.coarser, self.coarsest) if r is not None],
            "engine_energy_kwh": round(self.engine_energy_j / J_PER_KWH, 3),
            "engine_running_time_s": round(self.engine_running_time_s, 3),
            "engine_feasible": bool(self.engine_residuals.feasible),
            "drawn_energy_kwh": round(self.drawn_energy_j / J_PER_KWH, 3),
            "engine_agreement_pct": round(self.engine_agreement_pct, 5),
            "schedule_correction_kwh": round(self.schedule_correction_j / J_PER_KWH, 3),
            "grid": dataclasses.asdict(ref.grid),
            "wall_s": round(sum(r.wall_s for r in (ref, self.coarser, self.coarsest) if r is not None), 1),
        }
        check = ref.driveability(self.rule)
        out.update(changes_per_min=round(check.changes_per_min, 3), short_phase_share=round(check.short_share, 3),
                   n_phases=check.n_changes + 1)
        if self.rule is not None:
            out.update(rule=self.rule.as_dict(), driveable=bool(check.meets_rule),
                       change_price_kwh=_kwh(ref.change_price_j, 4),
                       lagrangian_bound_kwh=_kwh(ref.lagrangian_bound_j),
                       engine_driveable=bool(self.engine_driveability is not None
                                             and self.engine_driveability.meets_rule))
        return {f"{prefix}_{k}": v for k, v in out.items()}


def gap_pct(plan_energy_j: float, reference: Certificate) -> float:
    """The plan's net energy above the reference's schedule-corrected net energy, in % of the energy
    the reference's run draws (module docstring)."""
    if not isinstance(reference, Certificate):
        raise TypeError(f"gap_pct needs a Certificate (certify: the engine's run gives the drawn energy), "
                        f"got {type(reference).__name__}")
    return 100.0 * (float(plan_energy_j) - reference.energy_at_schedule_j) / reference.drawn_energy_j


def gap_error_pct(reference: Certificate) -> float:
    """The reference's error estimate as a share of its drawn energy, % (the gap's own uncertainty)."""
    return 100.0 * reference.error_j / reference.drawn_energy_j


def certify(problem: JourneyProblem, grid: GridSettings = GRIDS["medium"],
            rule: DriveabilityRule | None = None) -> Certificate:
    """Solve the reference (under ``rule`` if given) on ``grid`` and its two coarser grids, and
    re-simulate its command with the engine on ``problem``."""
    return _certificate(problem, solve_with_error(problem, grid, rule), rule)


def _certificate(problem: JourneyProblem, solved: ReferenceWithError, rule: DriveabilityRule | None) -> Certificate:
    """The engine's run of a solved reference's command, judged by ``rule`` if given."""
    traj = problem.simulate(solved.solution.u, time_limit_s=problem.arrival_time_s + RESIMULATION_SLACK_S)
    judged = assess(phases_of(problem, solved.solution.u, traj), rule) if rule is not None else None
    return Certificate(solved.solution, solved.coarser, solved.coarsest, solved.error_j, traj.net_energy_j,
                       traj.running_time_s, problem.trajectory_residuals(traj), judged, traj.consumed_total_j)


@dataclass(frozen=True)
class References:
    """The free reference and, for a plan made under a driveability rule, the reference under
    the same rule: what ``gap_pct`` is taken against (:attr:`for_gap`)."""

    free: Certificate
    under_rule: Certificate | None = None

    @property
    def for_gap(self) -> Certificate:
        """The reference the plan's ``gap_pct`` is taken against: under the plan's rule, if any."""
        return self.under_rule if self.under_rule is not None else self.free

    def figures(self, plan_energy_j: float) -> dict:
        """``gap_pct`` ± ``gap_error_pct`` against :attr:`for_gap` (its figures as ``reference_*``),
        and with a rule ``gap_free_pct`` ± ``gap_free_error_pct`` against the free reference (its
        figures as ``free_reference_*``)."""
        main = self.for_gap
        out = main.as_dict("reference")
        out.update(gap_pct=round(gap_pct(plan_energy_j, main), 3), gap_error_pct=round(gap_error_pct(main), 3))
        if self.under_rule is not None:
            out.update(self.free.as_dict("free_reference"))
            out.update(gap_free_pct=round(gap_pct(plan_energy_j, self.free), 3),
                       gap_free_error_pct=round(gap_error_pct(self.free), 3))
        return out


def certify_references(problem: JourneyProblem, grid: GridSettings = GRIDS["medium"],
                       rule: DriveabilityRule | None = None) -> References:
    """The free reference's certificate and, with a ``rule`` (the plan's), the one under it (both
    on the same transition tables: :func:`~train_advisory.planning.reference.solve_references`)."""
    if rule is None:
        return References(certify(problem, grid))
    free, under_rule = solve_references(problem, grid, rule)
    return References(_certificate(problem, free, None), _certificate(problem, under_rule, rule))
