"""The reference's solve: the prices that make the DP's run meet the schedule and the rule, and the
error estimate by refinement.

**The time price.** ``lambda`` (J per s) is bracketed and narrowed until the running time meets
the schedule from below (:func:`_lambda_search`: steps interpolating the bracket's running times
alternate with bisection); where ``T(lambda)`` jumps (the grid is discrete), the fast
policy up to a segment and the slow one after it (the segment bisected) gives a run closer to the
schedule (:func:`_mixed`). The energy is corrected to the exact schedule with ``lambda``
(:attr:`~.solution.ReferenceSolution.energy_at_schedule_j`).

**The price per change of kind** (under a driveability rule, :mod:`.rule_dp`): ``mu`` = 0 first
(the phase minimum alone may be enough); else, from the coarser grid's price (halved or doubled)
or from 1e5 J (raised 4x), it is bracketed and bisected geometrically to within 15 % (down to
2.5e4 J): the smallest price found whose run meets the rule (:func:`_solve_under_rule`).
``lambda`` meets the schedule as in the free DP (searched from the last price's ``lambda``; to
0.5 s while ``mu`` is searched, to ``time_tolerance_s`` at the chosen ``mu``) and the energy is
corrected to the exact schedule the same way.

**The error estimate** (:func:`solve_with_error`, :func:`solve_references`): the same problem on
the next two coarser grids (under the rule, each grid its own ``mu`` and ``lambda``, the coarser
answer starting the finer's searches), the transition tables built once per grid and shared by the
free DP and the DP under the rule.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from train_advisory.planning.drive_rule import DriveabilityRule, check_rule, kinds_of
from train_advisory.planning.reference.free_dp import ReferenceRun, TransitionTables
from train_advisory.planning.reference.problem import GRIDS, GridSettings, ReferenceProblem
from train_advisory.planning.reference.rule_dp import RuleTables
from train_advisory.planning.reference.solution import ReferenceSolution, ReferencesWithError, ReferenceWithError

MU_START_J = 1e5            # the first price of a change of kind tried above 0 (then 4x steps)
MU_MAX_J = 1e11
MU_RATIO = 1.15             # the price is bisected (geometrically) until its bracket is this narrow
LAMBDA_RATIO = 1e-4        # the time price's bracket narrowed to this share of it (at a jump in T: no closer run)
SEARCH_TOLERANCE_S = 0.5    # the time tolerance while the price is searched (the final run: the caller's)


class Priced(NamedTuple):
    """The DP at one time price: its value function and the run its policy gives (None: no
    feasible run)."""

    time_multiplier_j_per_s: float
    run: ReferenceRun | None
    value: np.ndarray

    @property
    def ok(self) -> bool:
        return self.run is not None


class LambdaSearch(NamedTuple):
    """What the time price's search found: the fastest run in time, the slowest late one (None if
    none was feasible) and the bisection steps it took."""

    fast: Priced
    slow: Priced | None
    iterations: int


class PricedRun(NamedTuple):
    """The run chosen at one price per change of kind, its time price, and the slowest late run
    the time price's search met (None: none): the run on the other side of a jump in ``T(lambda)``."""

    time_multiplier_j_per_s: float
    run: ReferenceRun
    slow: ReferenceRun | None = None


def _lambda_search(solve: Callable[[float], Priced], target: float, time_tolerance_s: float, max_iterations: int,
                   lam0: float | None) -> LambdaSearch:
    """The time price meeting ``target`` from below (``solve(lam)``: the DP at that price).
    Bracketed from ``lam0`` (a guess: steps of 25 %) or from 1e5 J/s up (steps of 4x), then
    bisected until the run is within ``time_tolerance_s`` of the target."""

    def in_time(trial: Priced) -> bool:
        return trial.ok and trial.run.running_time_s <= target

    if lam0 is None:
        lo, hi = 0.0, 1e5
        trial = solve(hi)
        while trial.ok and not in_time(trial) and hi < 1e11:
            lo, hi = hi, hi * 4.0
            trial = solve(hi)
        slow = None
    else:
        trial = solve(lam0)
        slow = None
        if in_time(trial):
            hi, fast = lam0, trial
            lo = lam0 / 1.25
            while True:
                trial_lo = solve(lo)
                if not in_time(trial_lo):
                    if trial_lo.ok:
                        slow = trial_lo
                    break
                hi, fast = lo, trial_lo
                if lo < 1.0:
                    lo = 0.0
                    break
                lo /= 1.25
            trial = fast
        else:
            lo, hi = lam0, lam0 * 1.25
            if trial.ok:
                slow = trial
            trial = solve(hi)
            while trial.ok and not in_time(trial) and hi < 1e11:
                lo, hi = hi, hi * 1.25
                slow = trial
                trial = solve(hi)
    if not trial.ok:
        raise ValueError("the reference DP found no feasible run (grid too coarse or the request impossible)")
    if not in_time(trial):
        raise ValueError(f"the reference DP cannot run in {target:.1f} s "
                         f"(fastest on its grid: {trial.run.running_time_s:.1f} s)")
    fast = trial
    iterations = 0
    while (iterations < max_iterations and target - fast.run.running_time_s > time_tolerance_s
           and hi - lo > LAMBDA_RATIO * hi):
        iterations += 1
        lam = 0.5 * (lo + hi)
        if iterations % 2 == 1 and slow is not None and slow.time_multiplier_j_per_s == lo:
            # every other step the price where the bracket's running times interpolate linearly to
            # the target (kept off the bracket's ends): few steps where T(lambda) is smooth, and
            # the bisection's halving still every second step where it jumps
            t_slow, t_fast = slow.run.running_time_s, fast.run.running_time_s
            share = (t_slow - target) / (t_slow - t_fast)
            lam = lo + (hi - lo) * min(max(share, 0.1), 0.9)
        trial = solve(lam)
        if in_time(trial):
            hi, fast = lam, trial
        else:
            lo = lam
            if trial.ok:
                slow = trial
    return LambdaSearch(fast, slow, iterations)


def _mixed(forward, fast: Priced, slow: Priced, target: float,
           accept: Callable[[ReferenceRun], bool] = lambda run: True) -> ReferenceRun:
    """Where ``T(lambda)`` jumps (the grid is discrete): the fast policy up to segment k and the
    slow one after it, k bisected, is another run of the integrator, closer to the schedule."""
    run = fast.run
    k_lo, k_hi = 0, len(run.u)
    while k_hi - k_lo > 1:
        k = (k_lo + k_hi) // 2
        mixed = forward(fast.time_multiplier_j_per_s, fast.value, slow.time_multiplier_j_per_s, slow.value, k)
        if mixed is not None and mixed.running_time_s <= target:
            k_hi = k
            if mixed.running_time_s > run.running_time_s and accept(mixed):
                run = mixed
        else:
            k_lo = k
    return run


def solve_reference(problem, grid: GridSettings = GRIDS["medium"], *, rule: DriveabilityRule | None = None,
                    hint: ReferenceSolution | None = None, time_tolerance_s: float = 0.05,
                    max_iterations: int = 60, late: bool = True) -> ReferenceSolution:
    """The DP optimum of ``problem`` (a :class:`~.problem.ReferenceProblem`, or a ``JourneyProblem``)
    meeting its running time from below (within ``time_tolerance_s``, else the closest run not
    later). With a ``rule``, the optimum under it (:func:`_solve_under_rule`; ``hint``, a solution
    on a coarser grid, starts its searches; ``late`` False: never a late run, :func:`_finish`)."""
    t_wall = time.perf_counter()
    rp = problem if isinstance(problem, ReferenceProblem) else ReferenceProblem.of(problem)
    return _solve_on(rp, TransitionTables.build(rp, grid), grid, rule, hint, time_tolerance_s, max_iterations, t_wall,
                     late)


def _solve_on(rp: ReferenceProblem, tables: TransitionTables, grid: GridSettings, rule: DriveabilityRule | None,
              hint: ReferenceSolution | None, time_tolerance_s: float, max_iterations: int,
              t_wall: float, late: bool = True) -> ReferenceSolution:
    """:func:`solve_reference` on tables already built."""
    target = rp.running_time_s
    if rule is not None:
        return _solve_under_rule(rp, tables, grid, rule, hint, time_tolerance_s, max_iterations, t_wall, late)

    def solve(lam: float) -> Priced:
        value = tables.values(lam)
        return Priced(lam, tables.forward(lam, value), value)

    fast, slow, iterations = _lambda_search(solve, target, time_tolerance_s, max_iterations, None)
    run = fast.run
    if target - run.running_time_s > time_tolerance_s and slow is not None:
        run = _mixed(tables.forward, fast, slow, target)
    return _solution(rp, run, fast.time_multiplier_j_per_s, grid, iterations, t_wall)


def _meets(run: ReferenceRun, rule: DriveabilityRule) -> bool:
    """Whether a run of the DP meets ``rule`` (its phases' times as its own integrator gives them)."""
    return check_rule(run.u, run.elapsed_s, rule).meets_rule


def _solution(rp: ReferenceProblem, run: ReferenceRun, lam: float, grid: GridSettings, iterations: int,
              t_wall: float, **rule_fields) -> ReferenceSolution:
    return ReferenceSolution(u=run.u, bounds_m=rp.bounds_m.copy(), speed_mps=run.speed_mps,
                             time_s=rp.start_time_s + run.elapsed_s, energy_j=float(run.energy_at_j[-1]),
                             running_time_s=run.running_time_s, time_multiplier_j_per_s=lam, grid=grid,
                             iterations=iterations, scheduled_running_time_s=rp.running_time_s,
                             wall_s=time.perf_counter() - t_wall, **rule_fields)


def _solve_under_rule(rp: ReferenceProblem, tables: TransitionTables, grid: GridSettings, rule: DriveabilityRule,
                      hint: ReferenceSolution | None, time_tolerance_s: float, max_iterations: int,
                      t_wall: float, late: bool = True) -> ReferenceSolution:
    """The least ``E + lambda T + mu N`` (``N`` changes of kind) over runs whose phases are all
    certainly no shorter than ``min_phase_s`` (the final stop exempt), ``lambda`` meeting the
    schedule, ``mu`` the smallest price (bisected) whose run has at most ``max_changes_per_min``
    changes a minute (:mod:`.rule_dp`; the search: this module's docstring)."""
    rt = RuleTables(rp, tables, rule)
    target = rp.running_time_s
    iterations = 0

    def meets(run: ReferenceRun) -> bool:
        return _meets(run, rule)

    def at_price(mu: float, lam0: float | None, tolerance_s: float) -> PricedRun:
        nonlocal iterations

        def solve(lam: float) -> Priced:
            value = rt.values(lam, mu)
            return Priced(lam, rt.forward(mu, lam, value), value)

        fast, slow, it = _lambda_search(solve, target, tolerance_s, max_iterations, lam0)
        iterations += it + 1
        run = fast.run
        if target - run.running_time_s > tolerance_s and slow is not None:
            run = _mixed(lambda la, va, lb, vb, k: rt.forward(mu, la, va, lb, vb, k), fast, slow, target,
                         accept=meets if meets(run) else (lambda r: True))
        return PricedRun(fast.time_multiplier_j_per_s, run, None if slow is None else slow.run)

    lam_guess = hint.time_multiplier_j_per_s if hint is not None else None
    # no price at all first, at the final tolerance: the phase minimum alone may be enough
    lam, run, slow = at_price(0.0, lam_guess, time_tolerance_s)
    if meets(run):
        return _finish(rp, tables, rt, PricedRun(lam, run, slow), 0.0, grid, iterations, time_tolerance_s,
                       max_iterations, t_wall, late)
    # bracket the price: lo breaks the rule (0 does), hi meets it; from the coarser grid's price
    lo, hi, best = 0.0, MU_START_J, None
    if hint is not None and hint.change_price_j > 0.0:
        hi = hint.change_price_j
        at_hi = at_price(hi, lam, SEARCH_TOLERANCE_S)
        if meets(at_hi.run):
            best = at_hi
            while hi / 2.0 >= MU_START_J / 4.0:
                at_lo = at_price(hi / 2.0, best.time_multiplier_j_per_s, SEARCH_TOLERANCE_S)
                if not meets(at_lo.run):
                    lo = hi / 2.0
                    break
                hi, best = hi / 2.0, at_lo
        else:
            lo, hi = hi, 2.0 * hi
    while best is None:
        at_hi = at_price(hi, lam, SEARCH_TOLERANCE_S)
        if meets(at_hi.run):
            best = at_hi
        elif hi >= MU_MAX_J:
            raise ValueError("the reference DP found no run meeting the driveability rule")
        else:
            lo, hi, lam = hi, hi * 4.0, at_hi.time_multiplier_j_per_s
    # bisected geometrically (from 0: down in steps of 4x to MU_START_J / 4)
    while (lo == 0.0 and hi / 4.0 >= MU_START_J / 4.0) or (lo > 0.0 and hi / lo > MU_RATIO):
        mu = math.sqrt(lo * hi) if lo > 0.0 else hi / 4.0
        at_mu = at_price(mu, best.time_multiplier_j_per_s, SEARCH_TOLERANCE_S)
        if meets(at_mu.run):
            hi, best = mu, at_mu
        else:
            lo = mu
    # the chosen price's run at the caller's tolerance (raised a little where that breaks the rule)
    mu = hi
    for _ in range(8):
        chosen = at_price(mu, best.time_multiplier_j_per_s, time_tolerance_s)
        if meets(chosen.run):
            break
        mu *= 1.1
    else:
        chosen, mu = best, hi
    return _finish(rp, tables, rt, chosen, mu, grid, iterations, time_tolerance_s, max_iterations, t_wall, late)


def _finish(rp: ReferenceProblem, tables: TransitionTables, rt: RuleTables, chosen: PricedRun, mu: float,
            grid: GridSettings, iterations: int, time_tolerance_s: float, max_iterations: int,
            t_wall: float, late: bool = True) -> ReferenceSolution:
    """The solution under the rule from the runs found at price ``mu``: its Lagrangian bound from
    the DP's run in time, and as the answer the run meeting the rule *closest to the schedule*
    (its energy corrected to it to first order): the run in time, the slowest late one, and, where
    both miss the schedule by more than ``time_tolerance_s`` (``T(lambda)`` jumps between two phase
    structures there), the runs of either structure alone on the schedule (:func:`_on_schedule`).
    ``late`` False: the slowest late run is not a candidate (a start for the plan's search, which
    must not be late)."""
    rule, target = rt.rule, rp.running_time_s
    lam, run = chosen.time_multiplier_j_per_s, chosen.run
    check = check_rule(run.u, run.elapsed_s, rule)
    # weak duality on the DP's own run (E + lambda T + mu N minimised): ReferenceSolution.lagrangian_bound_j
    n_max = rule.max_changes_per_min * run.running_time_s / 60.0
    bound = float(run.energy_at_j[-1]) + lam * (run.running_time_s - target) \
        - mu * max(n_max - check.n_changes, 0.0)
    found = [OnSchedule(lam, run, 0)]
    slow = chosen.slow if chosen.slow is not None and _meets(chosen.slow, rule) else None
    if late and slow is not None:
        found.append(OnSchedule(lam, slow, 0))
    if min(abs(f.run.running_time_s - target) for f in found) > time_tolerance_s:
        found += _on_schedule(rp, tables, rt, chosen, time_tolerance_s, max_iterations)
    best = min(found, key=lambda f: abs(f.run.running_time_s - target))
    iterations += sum(f.iterations for f in found)
    return _solution(rp, best.run, best.time_multiplier_j_per_s, grid, iterations, t_wall, rule=rule,
                     change_price_j=mu, min_phase_segments=rt.n_count, lagrangian_bound_j=bound)


class OnSchedule(NamedTuple):
    """A run meeting the rule near the schedule, its time price and the DP passes it took."""

    time_multiplier_j_per_s: float
    run: ReferenceRun
    iterations: int


def _on_schedule(rp: ReferenceProblem, tables: TransitionTables, rt: RuleTables, chosen: PricedRun,
                 time_tolerance_s: float, max_iterations: int) -> list[OnSchedule]:
    """The DP over each phase structure alone, of the run in time and of the slowest late one
    (:class:`~.rule_dp.RuleTables` ``phase_kinds``: the same phases, each segment's command inside
    its kind's band), its time price searched again from below the schedule: runs of the same kinds
    and changes nearer the schedule, those meeting the rule (none where a structure has no run in
    time on the grid: a hold at a limit needs both sides of the holding command on it)."""
    rule, target = rt.rule, rp.running_time_s
    out = []
    for run in (chosen.run, chosen.slow):
        if run is None:
            continue
        fixed = RuleTables(rp, tables, rule, phase_kinds=kinds_of(run.u))

        def solve(lam: float, fixed=fixed) -> Priced:
            value = fixed.values(lam, 0.0)
            return Priced(lam, fixed.forward(0.0, lam, value), value)

        try:
            fast, slow, it = _lambda_search(solve, target, time_tolerance_s, max_iterations,
                                            chosen.time_multiplier_j_per_s)
        except ValueError:       # this structure has no run in time on the grid
            continue
        found = fast.run
        if target - found.running_time_s > time_tolerance_s and slow is not None:
            found = _mixed(lambda la, va, lb, vb, k, fixed=fixed: fixed.forward(0.0, la, va, lb, vb, k), fast, slow,
                           target, accept=lambda r: _meets(r, rule))
        if _meets(found, rule):
            out.append(OnSchedule(fast.time_multiplier_j_per_s, found, it + 1))
    return out


def solve_with_error(problem, grid: GridSettings = GRIDS["medium"], rule: DriveabilityRule | None = None
                     ) -> ReferenceWithError:
    """:func:`solve_reference` on ``grid`` and on the next two coarser grids (under ``rule`` if
    given: each grid its own prices, the coarser grid's answer starting the finer's searches): the
    answer with its error estimate by refinement (:class:`~.solution.ReferenceWithError`)."""
    both = _solve_grids(problem, grid, rule, free=rule is None)
    return both.free if rule is None else both.under_rule


def solve_references(problem, grid: GridSettings = GRIDS["medium"], rule: DriveabilityRule = DriveabilityRule()
                     ) -> ReferencesWithError:
    """The free reference and the one under ``rule``, each with its error estimate
    (:func:`solve_with_error`), on the same transition tables (built once per grid: they do not
    depend on the rule). A solution's ``wall_s`` is its own; the free one's includes the tables."""
    return _solve_grids(problem, grid, rule, free=True)


def _solve_grids(problem, grid: GridSettings, rule: DriveabilityRule | None, free: bool) -> ReferencesWithError:
    """The free solutions (if ``free``) and those under ``rule`` (if given) on the three grids,
    coarsest first, one grid's tables at a time."""
    rp = problem if isinstance(problem, ReferenceProblem) else ReferenceProblem.of(problem)
    grids = (grid.coarser().coarser(), grid.coarser(), grid)
    free_runs: list[ReferenceSolution | None] = []
    rule_runs: list[ReferenceSolution | None] = []
    hint = None
    for i, g in enumerate(grids):
        t_wall = time.perf_counter()
        tables = TransitionTables.build(rp, g)
        for runs, r in ((free_runs, None), (rule_runs, rule)):
            if (r is None and not free) or (runs is rule_runs and rule is None):
                continue
            try:
                runs.append(_solve_on(rp, tables, g, r, hint if r is not None else None, 0.05, 60, t_wall))
            except ValueError:
                if i > 0:          # only the coarsest grid may find no run (None: ReferenceWithError)
                    raise
                runs.append(None)
            t_wall = time.perf_counter()
        if rule_runs and rule_runs[-1] is not None:
            hint = rule_runs[-1]
        del tables

    def with_error(runs):
        return ReferenceWithError(runs[2], runs[1], runs[0]) if runs else None

    return ReferencesWithError(with_error(free_runs), with_error(rule_runs))
