"""CMA-ES with an augmented Lagrangian on the segment command (paper §3.2).

The decision variable is a deviation ``Δu`` around a command that already meets punctuality (the
paper's perturbation method; the start comes from :mod:`feasible_start` or a previous plan):
``u = clip(u0 + E Δu, -1, 1)``, where ``E`` repeats each entry of ``Δu`` over a block of
segments. The search runs in stages (:class:`SearchStage`) from coarse blocks to single segments
(each stage starts from the previous one's best command); high-dimensional stages use the
diagonal (separable) CMA-ES.
Constraints go through pycma's own :class:`cma.ConstrainedFitnessAL`, whose ``update`` is called
every iteration; a whole population is simulated in one batch call of the executor.

The returned command is the best *feasible* one evaluated (every constraint value <= 0, i.e.
within half the problem's tolerances); the start is feasible, so there always is one.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from train_advisory.io.checker import read_input
from train_advisory.planning.drive_rule import DriveabilityRule
from train_advisory.planning.executors import KernelThreads
from train_advisory.planning.feasible_start import FeasibleStart, feasible_start
from train_advisory.planning.lagrangian import constrained_fitness
from train_advisory.planning.phases import Driveability, DriveableResult, assess, driveable_command, phases_of
from train_advisory.planning.problem import JourneyProblem, Residuals
from train_advisory.planning.reference import GRIDS, solve_reference
from train_advisory.sim.simulator import Trajectory
from train_advisory.units import j_to_kwh

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # cma warns that matplotlib is missing; plots are ours
    import cma


@dataclass(frozen=True)
class SearchStage:
    """One stage of the free CMA-ES search: a deviation ``Δu`` in blocks of ``block_segments``."""

    block_segments: int     # segments sharing one decision variable
    sigma0: float           # initial step size of Δu
    diagonal: bool          # separable CMA-ES (diagonal covariance)
    max_iterations: int


@dataclass(frozen=True)
class OptimizerSettings:
    """How :func:`optimize` searches (``config/optimizer.yaml``): the free CMA-ES stages, the
    population, stopping and seed, and the driveability rule with its phase search."""

    stages: tuple[SearchStage, ...]
    popsize: int | None = None          # None: CMA-ES default 4 + 3 ln(n)
    tol_sigma: float = 1e-3             # stop a stage when sigma falls under this
    time_budget_s: float | None = None  # wall-clock budget over the whole search
    seed: int = 1
    # driveable plans: after the free stages, a search over phase switching points under this rule
    # (planning/phases.py); None: the free command is the plan
    driveability: DriveabilityRule | None = None
    phase_iterations: int = 150         # CMA-ES iterations of that search
    phase_restarts: int = 1             # searches from each start (other seeds)
    phase_stall_iterations: int | None = None   # a search ends after this many iterations without gain
    # a start for that search: the independent reference's DP under the same rule, on this grid
    # ("coarse", "medium", "fine"; planning/reference/problem.py); None: no such start
    reference_start: str | None = None

    @staticmethod
    def load(path: str | Path) -> OptimizerSettings:
        """Read ``config/optimizer.yaml`` (format: ``config/README.md``); unknown keys are errors."""
        data, check = read_input(Path(path), "yaml")
        top = check.section(data, "", SETTINGS_KEYS)
        default = OptimizerSettings(stages=())
        popsize = top.raw("popsize", None)
        if popsize == "auto":
            popsize = None
        elif popsize is not None:
            if isinstance(popsize, str):
                check.fail("popsize", f"must be an integer >= 2, null or auto, got {popsize!r}")
            popsize = check.integer(popsize, "popsize", minimum=2)
        stages = tuple(SearchStage(block_segments=s.integer("block_segments", minimum=1),
                                   sigma0=s.number("sigma0", minimum=0.0, exclusive=True),
                                   diagonal=s.boolean("diagonal"),
                                   max_iterations=s.integer("max_iterations", minimum=1))
                       for s in top.sections("stages", STAGE_KEYS, nonempty=True, what="stages"))
        rule, iterations, restarts, stall = None, default.phase_iterations, default.phase_restarts, None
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
            stall = d.raw("stall_iterations", None)
            if stall is not None:
                stall = d.integer("stall_iterations", minimum=1)
            restarts = d.integer("restarts", restarts, minimum=1)
            reference_start = d.raw("reference_start", None)
            if reference_start is not None and reference_start not in (*GRIDS, "auto"):
                check.fail(d.key("reference_start"),
                           f"must be one of {', '.join(GRIDS)}, auto or null, got {reference_start!r}")
        return OptimizerSettings(
            stages=stages, popsize=popsize,
            tol_sigma=top.number("tol_sigma", default.tol_sigma, minimum=0.0, exclusive=True),
            time_budget_s=top.number("time_budget_s", None, minimum=0.0, exclusive=True),
            seed=top.integer("seed", default.seed, minimum=0), driveability=rule, phase_iterations=iterations,
            phase_restarts=restarts, phase_stall_iterations=stall, reference_start=reference_start)


SETTINGS_KEYS = {"popsize", "tol_sigma", "time_budget_s", "seed", "stages", "driveability"}
DRIVEABILITY_KEYS = {"min_phase_s", "max_short_share", "max_changes_per_min", "max_iterations", "restarts",
                     "stall_iterations", "reference_start"}
STAGE_KEYS = {"block_segments", "sigma0", "diagonal", "max_iterations"}


@dataclass
class IterationRecord:
    """One CMA-ES iteration: the population's energies and constraint values (Fig. 6). ``stage``
    is the index of the free stage in ``OptimizerSettings.stages``; the phase search's iterations
    come after them, as stage ``len(stages)``."""

    stage: int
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


AUTO_REFERENCE_WORK = 8e5   # reference_start "auto": the finest grid with at most this many transitions


def reference_work(problem: JourneyProblem, grid) -> float:
    """The size of the reference DP on ``grid``: segments x speed nodes (up to the journey's
    highest limit) x control levels x sub-steps, what its transition table integrates."""
    line = problem.sim.line
    a, b = np.searchsorted(line.speed_limits.starts_m, [problem.start_m, problem.destination_m], side="right") - 1
    top_mps = float(np.max(line.speed_limits.values[max(a, 0):b + 1]))
    return problem.n_segments * (top_mps / grid.speed_step_mps + 1.0) * grid.n_controls * grid.substeps


def auto_reference_grid(problem: JourneyProblem) -> str:
    """``reference_start: auto``: the finest grid of :data:`GRIDS` whose DP is at most
    :data:`AUTO_REFERENCE_WORK` transitions (:func:`reference_work`; the coarse grid at least):
    a short journey (a metro leg, a regional run) starts its phase search from a finer, cheaper
    run, a long one from the coarse grid, within the time a plan may take."""
    chosen = "coarse"
    for name, grid in GRIDS.items():
        if reference_work(problem, grid) <= AUTO_REFERENCE_WORK:
            chosen = name
    return chosen


def _reference_start(problem: JourneyProblem, settings: OptimizerSettings) -> tuple[tuple[str, np.ndarray], ...]:
    """The reference DP's command under the rule (a driveable run near the optimum, by another
    model and integrator: the engine re-simulates it) on the configured grid, or on the next finer
    one when that finds no run meeting the rule (a coarse speed grid can miss the narrow way
    between close limits); nothing when neither does."""
    names = list(GRIDS)
    grid = settings.reference_start
    first = names.index(auto_reference_grid(problem) if grid == "auto" else grid)
    for name in names[first:first + 2]:
        try:
            solution = solve_reference(problem, GRIDS[name], rule=settings.driveability, late=False)
        except ValueError:
            continue
        return ((name, np.asarray(solution.u, dtype=float)),)
    return ()


def _expand(x: np.ndarray, block: int, n: int) -> np.ndarray:
    return np.repeat(x, block, axis=-1)[..., :n]


def optimize(problem: JourneyProblem, settings: OptimizerSettings, *, executor=None,
             start_u: np.ndarray | None = None, start_when_needed: bool = False,
             progress: Callable[[IterationRecord], None] | None = None) -> OptimizationResult:
    """The least-energy feasible command for ``problem``, from ``start_u`` (a previous plan's
    command) or from the feasible start.

    A fresh plan under a driveability rule with a ``reference_start`` first searches the phases of
    the reference DP's run under the same rule (:func:`_search_from_reference`). When that gives
    no feasible driveable command, or does not apply (a given ``start_u``, no rule or no
    ``reference_start``), the free CMA-ES stages run (:func:`_free_stages`), followed under a rule
    by the phase search from their command (:func:`_driveable_search`). The result is built in one
    place (:func:`_result`). ``progress`` is called with every iteration's record.

    ``start_when_needed``: the feasible start (timetable driving, 0.4 s of the 2.4 s a fresh plan
    of the default journey takes) is made only when the search from the reference does not give
    the plan; the result's ``start`` is then None and its ``start_energy_kwh`` NaN (the
    replanner's first plan, which must come fast; the CLI reports the start)."""
    reference_applies = settings.driveability is not None and settings.reference_start is not None \
        and start_u is None
    if reference_applies and start_when_needed:
        run = _Run(problem, settings, executor or KernelThreads(), progress, time.perf_counter(), None,
                   start_energy_kwh=math.nan, u_best=np.zeros(problem.n_segments), f_best_kwh=math.inf, evaluations=0)
        if _search_from_reference(run):
            return _result(run, free_energy_kwh=None)
        # no driveable plan from the reference: the feasible start after all, the search spent so far kept
        spent = _begin(problem, settings, run.executor, None, progress)
        spent.t_start_s, spent.history, spent.evaluations = run.t_start_s, run.history, \
            spent.evaluations + run.evaluations
        run = spent
    else:
        run = _begin(problem, settings, executor, start_u, progress)
        if reference_applies and _search_from_reference(run):
            return _result(run, free_energy_kwh=None)
    _free_stages(run)
    free_energy_kwh = _driveable_search(run) if settings.driveability is not None else None
    return _result(run, free_energy_kwh)


@dataclass
class _Run:
    """One call of :func:`optimize` under way: the problem and its settings, the start, the best
    feasible command so far, and what has been counted and recorded."""

    problem: JourneyProblem
    settings: OptimizerSettings
    executor: object
    progress: Callable[[IterationRecord], None] | None
    t_start_s: float                 # time.perf_counter() at the call
    start: FeasibleStart | None      # the feasible start (None: started from a given command)
    start_energy_kwh: float
    u_best: np.ndarray
    f_best_kwh: float                # the best feasible command's energy (inf: the start is infeasible)
    evaluations: int = 1
    history: list[IterationRecord] = field(default_factory=list)
    stop_reason: str = "stages done"

    def time_left_s(self) -> float | None:
        """What is left of the whole time budget (None: no budget)."""
        budget_s = self.settings.time_budget_s
        return None if budget_s is None else budget_s - (time.perf_counter() - self.t_start_s)

    def record(self, rec: IterationRecord) -> None:
        self.history.append(rec)
        if self.progress:
            self.progress(rec)


def _begin(problem: JourneyProblem, settings: OptimizerSettings, executor, start_u: np.ndarray | None,
           progress) -> _Run:
    """The start: the given command (clipped to [-1, 1]) or the feasible start, evaluated once
    (with its stop-adapted final segments); it is the best command so far when it is feasible."""
    t_start_s = time.perf_counter()
    executor = executor or KernelThreads()
    start = None
    if start_u is None:
        start = feasible_start(problem)
        u = start.u.copy()
    else:
        u = np.clip(np.asarray(start_u, dtype=float), -1, 1)
    n = problem.n_segments
    if len(u) != n:
        raise ValueError(f"start command has {len(u)} segments, the problem {n}")
    first = executor.evaluate(problem, u[None, :])
    g0 = problem.constraint_values(first)[0]
    energy_kwh = float(problem.energy_kwh(first)[0])
    return _Run(problem, settings, executor, progress, t_start_s, start, start_energy_kwh=energy_kwh,
                u_best=first.commands[0].copy(), f_best_kwh=energy_kwh if np.all(g0 <= 0) else np.inf)


def _phase_search_progress(run: _Run) -> Callable:
    """The progress callback of one phase search (:func:`phases.driveable_command`): its iterations
    recorded as stage ``len(stages)``, after the free stages, evaluations counted on from the run's."""
    stage = len(run.settings.stages)
    evaluations_before = run.evaluations
    seen = 0

    def report(sigma, energy, G, best_kwh):
        nonlocal seen
        seen += len(energy)
        run.record(IterationRecord(stage, len(run.history), evaluations_before + seen, sigma, energy, G, best_kwh))

    return report


def _phase_search(run: _Run, u_from: np.ndarray, *, extra_starts: tuple[np.ndarray, ...] = (),
                  time_budget_s: float | None) -> DriveableResult:
    """:func:`phases.driveable_command` from ``u_from`` (and ``extra_starts``) under the settings'
    rule, iterations, restarts and seed; its iterations recorded and its evaluations counted in the run."""
    settings = run.settings
    found = driveable_command(run.problem, u_from, settings.driveability, extra_starts=extra_starts,
                              restarts=settings.phase_restarts, executor=run.executor,
                              max_iterations=settings.phase_iterations, seed=settings.seed,
                              stall_iterations=settings.phase_stall_iterations,
                              time_budget_s=time_budget_s, progress=_phase_search_progress(run))
    run.evaluations += found.evaluations
    return found


def _search_from_reference(run: _Run) -> bool:
    """The phase search from the reference DP's run under the rule (planning/reference/,
    ``reference_start``): a driveable run near the optimum, which the phase search refines on the
    engine. True when it found a feasible driveable command, then the run's best."""
    for grid_name, u_ref in _reference_start(run.problem, run.settings):
        found = _phase_search(run, u_ref, time_budget_s=run.time_left_s())
        if found.feasible:
            run.u_best = found.u
            run.stop_reason = f"phase search from the reference ({grid_name} grid) done"
            return True
    return False


def _free_stages(run: _Run) -> None:
    """The paper's CMA-ES on the segment command, stage after stage (:class:`SearchStage`), each
    from the best feasible command so far; keeps the best feasible command evaluated."""
    problem, settings, executor = run.problem, run.settings, run.executor
    n = problem.n_segments
    # with a driveability rule the free stages leave 40 % of a time budget to the phase search
    free_budget_s = None if settings.time_budget_s is None else \
        settings.time_budget_s * (0.6 if settings.driveability is not None else 1.0)

    def out_of_time() -> bool:
        return free_budget_s is not None and time.perf_counter() - run.t_start_s > free_budget_s

    # One augmented Lagrangian for all stages, so the multipliers learnt in a stage carry over: a
    # fresh one starts at lambda = 0 and lets the next stage wander into cheaper, infeasible
    # commands first. Values come from the batch evaluation through this cache.
    cache: dict[bytes, tuple[float, np.ndarray]] = {}
    cfun = constrained_fitness(lambda x: cache[x.tobytes()][0], lambda x: list(cache[x.tobytes()][1]))
    scale = 100.0 / max(run.start_energy_kwh, 1e-9)  # energies in % of the start's
    for stage_index, stage in enumerate(settings.stages):
        if out_of_time():
            run.stop_reason = "time budget"
            return
        u0 = run.u_best.copy()
        dim = int(np.ceil(n / stage.block_segments))
        if dim < 2:
            continue
        # stopping is ours (sigma threshold, iterations, time): pycma's own criteria are switched off
        opts = {"seed": settings.seed + stage_index, "verbose": -9, "verb_log": 0, "CMA_diagonal": stage.diagonal,
                "tolx": 0, "tolfun": 0, "tolflatfitness": 10**9, "tolstagnation": 10**9,
                "maxiter": stage.max_iterations}
        if settings.popsize:
            opts["popsize"] = int(settings.popsize)
        es = cma.CMAEvolutionStrategy(np.zeros(dim), stage.sigma0, opts)
        cache.clear()
        for iteration in range(stage.max_iterations):
            X = np.array(es.ask())
            U = np.clip(u0 + _expand(X, stage.block_segments, n), -1.0, 1.0)
            res = executor.evaluate(problem, U)
            U = res.commands  # with the stop-adapted final segments
            run.evaluations += len(X)
            energy = problem.energy_kwh(res)
            G = problem.constraint_values(res)
            for x, e, g in zip(X, energy, G):
                cache[x.tobytes()] = (float(e) * scale, g)
            feasible = np.all(G <= 0.0, axis=1)
            if np.any(feasible):
                i = int(np.argmin(np.where(feasible, energy, np.inf)))
                if energy[i] < run.f_best_kwh:
                    run.f_best_kwh, run.u_best = float(energy[i]), U[i].copy()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # pycma's AL reports its coefficient updates as warnings
                es.tell(list(X), [cfun(x) for x in X])
                cfun.update(es)
            run.record(IterationRecord(stage_index, iteration, run.evaluations, float(es.sigma), energy, G,
                                       run.f_best_kwh))
            if es.sigma < settings.tol_sigma:
                break
            if out_of_time():
                run.stop_reason = "time budget"
                return


def _driveable_search(run: _Run) -> float | None:
    """The phase search from the free command and from the feasible start (timetable driving:
    driveable by construction, and a better start when the schedule is tight), each searched
    again; its feasible driveable command becomes the plan, else the free command stays (its
    phases then say it is not driveable). Returns the free command's energy (kWh) the cost of
    driveability is measured against; None when no time was left for the search."""
    left = run.time_left_s()
    if left is not None and left <= 0.0:
        return None
    start = run.start
    extra = (start.u,) if start is not None and not np.array_equal(start.u, run.u_best) else ()
    found = _phase_search(run, run.u_best, extra_starts=extra, time_budget_s=left)
    if found.feasible:
        run.u_best = found.u
    else:
        run.stop_reason += "; no driveable command met the constraints"
    return found.unconstrained_energy_kwh


def _result(run: _Run, free_energy_kwh: float | None) -> OptimizationResult:
    """The run's best command as the result: simulated once more, with its residuals and, under a
    driveability rule, its phases judged by the rule."""
    problem = run.problem
    traj = problem.simulate(run.u_best)
    driveability = None
    if run.settings.driveability is not None:
        driveability = assess(phases_of(problem, run.u_best, traj), run.settings.driveability)
    return OptimizationResult(u=run.u_best, trajectory=traj, residuals=problem.trajectory_residuals(traj),
                              energy_kwh=j_to_kwh(traj.net_energy_j), start=run.start,
                              start_energy_kwh=run.start_energy_kwh, evaluations=run.evaluations,
                              wall_s=time.perf_counter() - run.t_start_s, history=run.history,
                              stop_reason=run.stop_reason, free_energy_kwh=free_energy_kwh,
                              driveability=driveability)
