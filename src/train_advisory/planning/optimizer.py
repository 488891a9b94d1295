"""CMA-ES with an augmented Lagrangian on the segment command (paper §3.2).

The decision variable is a deviation ``Δu`` around a command that already meets punctuality (the
paper's perturbation method; the start comes from :mod:`feasible_start` or a previous plan):
``u = clip(u0 + E Δu, -1, 1)``, where ``E`` repeats each entry of ``Δu`` over a block of
segments. The search runs in phases from coarse blocks to single segments (each phase starts from
the previous one's best command); high-dimensional phases use the diagonal (separable) CMA-ES.
Constraints go through pycma's own :class:`cma.ConstrainedFitnessAL`, whose ``update`` is called
every iteration; a whole population is simulated in one batch call of the executor.

The returned command is the best *feasible* one evaluated (every constraint value <= 0, i.e.
within half the problem's tolerances); the start is feasible, so there always is one.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from train_advisory.io.checker import read_input
from train_advisory.planning.executors import KernelThreads
from train_advisory.planning.feasible_start import FeasibleStart, feasible_start
from train_advisory.planning.lagrangian import constrained_fitness
from train_advisory.planning.phases import Driveability, DriveabilityRule, driveable_command
from train_advisory.planning.problem import JourneyProblem, Residuals
from train_advisory.planning.reference import GRIDS, solve_reference
from train_advisory.sim.simulator import Trajectory
from train_advisory.units import j_to_kwh

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # cma warns that matplotlib is missing; plots are ours
    import cma

@dataclass(frozen=True)
class Phase:
    block_segments: int     # segments sharing one decision variable
    sigma0: float           # initial step size of Δu
    diagonal: bool          # separable CMA-ES (diagonal covariance)
    max_iterations: int


@dataclass(frozen=True)
class OptimizerSettings:
    phases: tuple[Phase, ...]
    popsize: int | None = None          # None: CMA-ES default 4 + 3 ln(n)
    tol_sigma: float = 1e-3             # stop a phase when sigma falls under this
    time_budget_s: float | None = None  # wall-clock budget over all phases
    seed: int = 1
    # driveable plans: after the free phases, a search over phase switching points under this rule
    # (planning/phases.py); None: the free command is the plan
    driveability: DriveabilityRule | None = None
    phase_iterations: int = 150         # CMA-ES iterations of that search
    phase_restarts: int = 1             # searches from each start (other seeds)
    # a start for that search: the independent reference's DP under the same rule, on this grid
    # ("coarse", "medium", "fine"; planning/reference/problem.py); None: no such start
    reference_start: str | None = None

    @staticmethod
    def load(path: str | Path) -> OptimizerSettings:
        """Read ``config/optimizer.yaml`` (format: ``config/README.md``); unknown keys are errors."""
        data, check = read_input(Path(path), "yaml")
        top = check.section(data, "", SETTINGS_KEYS)
        default = OptimizerSettings(phases=())
        popsize = top.raw("popsize", None)
        if popsize == "auto":
            popsize = None
        elif popsize is not None:
            if isinstance(popsize, str):
                check.fail("popsize", f"must be an integer >= 2, null or auto, got {popsize!r}")
            popsize = check.integer(popsize, "popsize", minimum=2)
        phases = tuple(Phase(block_segments=p.integer("block_segments", minimum=1),
                             sigma0=p.number("sigma0", minimum=0.0, exclusive=True),
                             diagonal=p.boolean("diagonal"),
                             max_iterations=p.integer("max_iterations", minimum=1))
                       for p in top.sections("phases", PHASE_KEYS, nonempty=True, what="phases"))
        rule, iterations, restarts = None, default.phase_iterations, default.phase_restarts
        reference_start = None
        if top.has("driveability"):
            d = top.section("driveability", DRIVEABILITY_KEYS)
            base = DriveabilityRule()
            rule = DriveabilityRule(
                min_phase_s=d.number("min_phase_s", base.min_phase_s, minimum=0.0),
                max_short_share=d.number("max_short_share", base.max_short_share, minimum=0.0, maximum=1.0),
                max_changes_per_min=d.number("max_changes_per_min", base.max_changes_per_min, minimum=0.0,
                                             exclusive=True))
            iterations = d.integer("max_iterations", iterations, minimum=1)
            restarts = d.integer("restarts", restarts, minimum=1)
            reference_start = d.raw("reference_start", None)
            if reference_start is not None and reference_start not in GRIDS:
                check.fail(d.key("reference_start"),
                           f"must be one of {', '.join(GRIDS)} or null, got {reference_start!r}")
        return OptimizerSettings(
            phases=phases, popsize=popsize,
            tol_sigma=top.number("tol_sigma", default.tol_sigma, minimum=0.0, exclusive=True),
            time_budget_s=top.number("time_budget_s", None, minimum=0.0, exclusive=True),
            seed=top.integer("seed", default.seed, minimum=0), driveability=rule, phase_iterations=iterations,
            phase_restarts=restarts, reference_start=reference_start)


SETTINGS_KEYS = {"popsize", "tol_sigma", "time_budget_s", "seed", "phases", "driveability"}
DRIVEABILITY_KEYS = {"min_phase_s", "max_short_share", "max_changes_per_min", "max_iterations", "restarts",
                     "reference_start"}
PHASE_KEYS = {"block_segments", "sigma0", "diagonal", "max_iterations"}


@dataclass
class IterationRecord:
    """One CMA-ES iteration: the population's energies and constraint values (Fig. 6)."""

    phase: int
    iteration: int
    evaluations: int
    sigma: float
    energy_kwh: np.ndarray
    constraints: np.ndarray         # (n_pop, 5), see JourneyProblem.constraint_values
    best_feasible_kwh: float


@dataclass
class OptimizationResult:
    u: np.ndarray
    trajectory: Trajectory
    residuals: Residuals
    energy_kwh: float
    start: FeasibleStart | None
    start_energy_kwh: float
    evaluations: int
    wall_s: float
    history: list[IterationRecord] = field(default_factory=list)
    stop_reason: str = ""
    # with a driveability rule: the free command's energy (the cost of driveability is measured
    # against it) and the driveable command's phases; None without one
    free_energy_kwh: float | None = None
    driveability: Driveability | None = None

    @property
    def driveability_cost_pct(self) -> float | None:
        """What driveability costs: % over the best command found without the rule (the free
        search's, or the driveable one itself when the phase search found a cheaper command than
        the free search: every driveable command is a free one too); None without a rule."""
        if self.free_energy_kwh is None:
            return None
        return 100.0 * (self.energy_kwh / min(self.free_energy_kwh, self.energy_kwh) - 1.0)


def _reference_start(problem: JourneyProblem, settings: OptimizerSettings) -> tuple[tuple[str, np.ndarray], ...]:
    """The reference DP's command under the rule (a driveable run near the optimum, by another
    model and integrator: the engine re-simulates it) on the configured grid, or on the next finer
    one when that finds no run meeting the rule (a coarse speed grid can miss the narrow way
    between close limits); nothing when neither does."""
    names = list(GRIDS)
    first = names.index(settings.reference_start)
    for name in names[first:first + 2]:
        try:
            solution = solve_reference(problem, GRIDS[name], rule=settings.driveability)
        except ValueError:
            continue
        return ((name, np.asarray(solution.u, dtype=float)),)
    return ()


def _expand(x: np.ndarray, block: int, n: int) -> np.ndarray:
    return np.repeat(x, block, axis=-1)[..., :n]


def optimize(problem: JourneyProblem, settings: OptimizerSettings, *, executor=None,
             start_u: np.ndarray | None = None,
             progress: Callable[[IterationRecord], None] | None = None) -> OptimizationResult:
    t_start = time.perf_counter()
    executor = executor or KernelThreads()
    start = None
    if start_u is None:
        start = feasible_start(problem)
        u_best = start.u.copy()
    else:
        u_best = np.clip(np.asarray(start_u, dtype=float), -1, 1)
    n = problem.n_segments
    if len(u_best) != n:
        raise ValueError(f"start command has {len(u_best)} segments, the problem {n}")

    first = executor.evaluate(problem, u_best[None, :])
    u_best = first.commands[0].copy()
    g0 = problem.constraint_values(first)[0]
    f_best = float(problem.energy_kwh(first)[0]) if np.all(g0 <= 0) else np.inf
    start_energy = float(problem.energy_kwh(first)[0])
    history: list[IterationRecord] = []
    evaluations = 1
    stop_reason = "phases done"
    rng_seed = settings.seed
    # One augmented Lagrangian for all phases, so the multipliers learnt in a phase carry over: a
    # fresh one starts at lambda = 0 and lets the next phase wander into cheaper, infeasible
    # commands first. Values come from the batch evaluation through this cache.
    cache: dict[bytes, tuple[float, np.ndarray]] = {}
    cfun = constrained_fitness(lambda x: cache[x.tobytes()][0], lambda x: list(cache[x.tobytes()][1]))

    # with a driveability rule the free phases leave 40 % of a time budget to the phase search
    free_budget_s = None if settings.time_budget_s is None else \
        settings.time_budget_s * (0.6 if settings.driveability is not None else 1.0)

    def out_of_time() -> bool:
        return free_budget_s is not None and time.perf_counter() - t_start > free_budget_s

    # A fresh plan under a driveability rule first searches the phases of the reference DP's run
    # under the same rule (planning/reference/, `reference_start`): a driveable run near the
    # optimum, which the phase search refines on the engine. Only when the DP finds no such run,
    # or no feasible driveable command comes of it, do the free phases and their phase search run.
    search_phase = len(settings.phases)   # the phase search's iterations, numbered after the free phases

    def phase_progress(sigma, energy, G, best_kwh):
        nonlocal evaluations_seen
        evaluations_seen += len(energy)
        rec = IterationRecord(search_phase, len(history), evaluations + evaluations_seen, sigma, energy, G, best_kwh)
        history.append(rec)
        if progress:
            progress(rec)

    evaluations_seen = 0
    if settings.driveability is not None and settings.reference_start is not None and start_u is None:
        for grid_name, u_ref in _reference_start(problem, settings):
            left = None if settings.time_budget_s is None else settings.time_budget_s - (time.perf_counter() - t_start)
            evaluations_seen = 0
            found = driveable_command(problem, u_ref, settings.driveability, restarts=settings.phase_restarts,
                                      executor=executor, max_iterations=settings.phase_iterations, seed=settings.seed,
                                      time_budget_s=left, progress=phase_progress)
            evaluations += found.evaluations
            if found.feasible:
                traj = problem.simulate(found.u)
                return OptimizationResult(
                    u=found.u, trajectory=traj, residuals=problem.trajectory_residuals(traj),
                    energy_kwh=j_to_kwh(traj.net_energy_j), start=start, start_energy_kwh=start_energy,
                    evaluations=evaluations, wall_s=time.perf_counter() - t_start, history=history,
                    stop_reason=f"phase search from the reference ({grid_name} grid) done",
                    free_energy_kwh=None, driveability=found.driveability)
    for phase_index, phase in enumerate(settings.phases):
        if out_of_time():
            stop_reason = "time budget"
            break
        u0 = u_best.copy()
        dim = int(np.ceil(n / phase.block_segments))
        if dim < 2:
            continue
        # stopping is ours (sigma threshold, iterations, time): pycma's own criteria are switched off
        opts = {"seed": rng_seed + phase_index, "verbose": -9, "verb_log": 0, "CMA_diagonal": phase.diagonal,
                "tolx": 0, "tolfun": 0, "tolflatfitness": 10**9, "tolstagnation": 10**9,
                "maxiter": phase.max_iterations}
        if settings.popsize:
            opts["popsize"] = int(settings.popsize)
        es = cma.CMAEvolutionStrategy(np.zeros(dim), phase.sigma0, opts)
        cache.clear()
        scale = 100.0 / max(start_energy, 1e-9)  # energies in % of the start's
        for iteration in range(phase.max_iterations):
            X = np.array(es.ask())
            U = np.clip(u0 + _expand(X, phase.block_segments, n), -1.0, 1.0)
            res = executor.evaluate(problem, U)
            U = res.commands  # with the stop-adapted final segments
            evaluations += len(X)
            energy = problem.energy_kwh(res)
            G = problem.constraint_values(res)
            for x, e, g in zip(X, energy, G):
                cache[x.tobytes()] = (float(e) * scale, g)
            feasible = np.all(G <= 0.0, axis=1)
            if np.any(feasible):
                i = int(np.argmin(np.where(feasible, energy, np.inf)))
                if energy[i] < f_best:
                    f_best, u_best = float(energy[i]), U[i].copy()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # pycma's AL reports its coefficient updates as warnings
                es.tell(list(X), [cfun(x) for x in X])
                cfun.update(es)
            rec = IterationRecord(phase_index, iteration, evaluations, float(es.sigma), energy, G, f_best)
            history.append(rec)
            if progress:
                progress(rec)
            if es.sigma < settings.tol_sigma:
                break
            if out_of_time():
                stop_reason = "time budget"
                break
        if stop_reason == "time budget":
            break

    free_kwh, driveability = None, None
    if settings.driveability is not None:
        left = None if settings.time_budget_s is None else settings.time_budget_s - (time.perf_counter() - t_start)
        if left is None or left > 0.0:
            # from the free optimum and from the feasible start (timetable driving: driveable by
            # construction, and a better start when the schedule is tight), each searched again
            extra = (start.u,) if start is not None and not np.array_equal(start.u, u_best) else ()
            evaluations_seen = 0
            found = driveable_command(problem, u_best, settings.driveability, extra_starts=extra,
                                      restarts=settings.phase_restarts, executor=executor,
                                      max_iterations=settings.phase_iterations, seed=settings.seed, time_budget_s=left,
                                      progress=phase_progress)
            evaluations += found.evaluations
            free_kwh = found.unconstrained_energy_kwh
            if found.feasible:   # else the free command stays the plan (its phases say it is not driveable)
                u_best = found.u
            else:
                stop_reason += "; no driveable command met the constraints"
    traj = problem.simulate(u_best)
    residuals = problem.trajectory_residuals(traj)
    if settings.driveability is not None:
        from train_advisory.planning.phases import assess, phases_of
        driveability = assess(phases_of(problem, u_best, traj), settings.driveability)
    return OptimizationResult(u=u_best, trajectory=traj, residuals=residuals, energy_kwh=j_to_kwh(traj.net_energy_j),
                              start=start, start_energy_kwh=start_energy, evaluations=evaluations,
                              wall_s=time.perf_counter() - t_start, history=history, stop_reason=stop_reason,
                              free_energy_kwh=free_kwh, driveability=driveability)
