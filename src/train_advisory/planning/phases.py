"""Driveable plans: the command as a short sequence of driving phases a driver can follow.

The energy-optimal control of a train is a short sequence of maximum power, speed hold, coasting
and braking (Pontryagin's principle; Howlett, Khmelnitsky). CMA-ES on free segment commands finds
a cheap command, but one that flips between kinds every few seconds: no driver can follow it. This
module turns such a command into a driveable one and searches the phase space:

1. **Phases** (:func:`phases_of`): consecutive segments of one kind (:func:`drive_rule.phase_of`: power,
   hold, coast, brake) are one phase, with its command level (the segments' time-weighted mean),
   bounds, duration and mean speed.
2. **Merge** (:func:`merge_short_phases`): the shortest phase (in planned time) is absorbed by its
   neighbours (by the neighbour of the same kind on both sides, else the longer one) until no phase
   but the final stop is under ``min_phase_s`` and there is at most ``max_changes_per_min`` change
   of kind per minute on average. Every phase then gets one command level.
3. **Search** (:func:`driveable_command`): CMA-ES with pycma's augmented Lagrangian over the phase
   switching points (continuous, in segments) and the levels of the hold and brake phases (power
   is 1, coasting 0) — a few dozen variables instead of hundreds — for the least energy that
   meets the problem's constraints. The kinds and their order stay those of the merge; each
   candidate is checked against the driveability rule on its own simulated times, a candidate that
   breaks it counts as infeasible.

The rule (:class:`DriveabilityRule`, with the kinds and their bands in :mod:`drive_rule`, which the
independent reference shares): at most ``max_changes_per_min`` changes of kind per minute
over the run, and at most ``max_short_share`` of the phases shorter than ``min_phase_s`` (the final
stop exempt). The result says what driveability costs: its energy against the unconstrained
command's.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, replace

import numpy as np

from train_advisory.planning.drive_rule import (
    KINDS,
    DriveabilityRule,
    check_rule,
    kind_bands,
    kinds_of,
    merged_level_bands,
)
from train_advisory.planning.lagrangian import constrained_fitness
from train_advisory.planning.problem import JourneyProblem
from train_advisory.sim.simulator import Trajectory

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    import cma


@dataclass(frozen=True)
class DrivePhase:
    """One phase of a plan: ``kind`` from ``start_m`` to ``end_m`` (run positions), entered at
    ``start_s`` and left at ``end_s`` (planned clock times), at command level ``u``;
    ``target_speed_mps`` is the planned speed it holds (a hold phase) or reaches at its end."""

    kind: str
    start_m: float
    end_m: float
    start_s: float
    end_s: float
    u: float
    target_speed_mps: float
    first_segment: int
    n_segments: int
    # what the line imposes here, for the driver ("coast through the neutral section at km 70.0");
    # such a phase is the line's, not the command's: the driveability rule does not judge it
    note: str = ""

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


@dataclass(frozen=True)
class Driveability:
    """How driveable a command is: its phases, changes of kind per minute, the share of short
    phases (final stop exempt), and whether it meets the rule."""

    phases: tuple[DrivePhase, ...]
    changes_per_min: float
    short_share: float
    n_short: int
    meets_rule: bool


def _segment_times(problem: JourneyProblem, traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Planned (time, speed) at each segment bound (the trajectory interpolated; a bound not
    reached gets the last time)."""
    bounds = problem.segment_bounds_m()
    pos, order = np.unique(traj.position_m, return_index=True)
    return np.interp(bounds, pos, traj.t_s[order]), np.interp(bounds, pos, traj.speed_mps[order])


def phases_of(problem: JourneyProblem, u: np.ndarray, traj: Trajectory | None = None) -> list[DrivePhase]:
    """The phases of command ``u`` on ``problem`` (simulated when ``traj`` is not given)."""
    traj = traj if traj is not None else problem.simulate(u)
    t_at, v_at = _segment_times(problem, traj)
    bounds = problem.segment_bounds_m()
    kinds = kinds_of(u)
    phases = []
    i = 0
    n = len(u)
    while i < n:
        j = i
        while j + 1 < n and kinds[j + 1] == kinds[i]:
            j += 1
        dt = np.maximum(np.diff(t_at[i:j + 2]), 1e-9)
        level = float(np.sum(u[i:j + 1] * dt) / np.sum(dt))
        kind = KINDS[kinds[i]]
        target = float(np.sum(0.5 * (v_at[i:j + 1] + v_at[i + 1:j + 2]) * dt) / np.sum(dt)) if kind == "hold" \
            else float(v_at[j + 1])
        phases.append(DrivePhase(kind, float(bounds[i]), float(bounds[j + 1]), float(t_at[i]), float(t_at[j + 1]),
                                 level, target, i, j - i + 1))
        i = j + 1
    return phases


def with_neutral_sections(phases: list[DrivePhase], problem: JourneyProblem, traj: Trajectory) -> list[DrivePhase]:
    """``phases`` with a coasting phase wherever the pantograph has no power (a neutral section,
    ``TrackProfile.unpowered_spans_m``): a power or hold phase that crosses one is cut round it
    and the driver is told to coast through it (a braking phase keeps braking: the electric brake
    acts rheostatically there). Times from the trajectory."""
    spans = [(a, b) for a, b in problem.sim.profile.unpowered_spans_m()
             if b > problem.start_m and a < problem.destination_m]
    if not spans:
        return phases
    pos, order = np.unique(traj.position_m, return_index=True)

    def time_at(x: float) -> float:
        return float(np.interp(x, pos, traj.t_s[order]))

    def speed_at(x: float) -> float:
        return float(np.interp(x, pos, traj.speed_mps[order]))

    chainage = problem.sim.line.chainage
    sections = sorted(problem.sim.line.zones.neutral_sections, key=lambda z: z.start_m)
    out: list[DrivePhase] = []
    for ph in phases:
        pieces = [ph]
        if ph.kind in ("power", "hold", "coast"):
            pieces = []
            cursor = ph.start_m
            for a, b in spans:
                lo, hi = max(a, ph.start_m), min(b, ph.end_m)
                if hi <= lo:
                    continue
                if lo > cursor:
                    pieces.append(_replace_phase(ph, cursor, lo, time_at, speed_at))
                # the section the head span belongs to: the last that starts at or before it
                met = [z.start_m for z in sections if z.start_m <= a + 1e-6] or [a]
                km = float(chainage.chainage_m(met[-1])) / 1e3
                coast = _replace_phase(ph, lo, hi, time_at, speed_at, kind="coast", u=0.0,
                                       note=f"coast through the neutral section at km {km:.1f}")
                pieces.append(coast)
                cursor = hi
            if cursor < ph.end_m:
                pieces.append(_replace_phase(ph, cursor, ph.end_m, time_at, speed_at))
        out.extend(pieces)
    return out


def _replace_phase(ph: DrivePhase, start_m: float, end_m: float, time_at, speed_at, **changes) -> DrivePhase:
    target = ph.target_speed_mps if (ph.kind == "hold" and "kind" not in changes) else speed_at(end_m)
    return replace(ph, start_m=float(start_m), end_m=float(end_m), start_s=time_at(start_m), end_s=time_at(end_m),
                   target_speed_mps=target, **changes)


def assess(phases: list[DrivePhase], rule: DriveabilityRule) -> Driveability:
    """The driveability of ``phases`` under ``rule``."""
    run = rule.judged(phases[0].kind, np.array([p.duration_s for p in phases]), phases[-1].end_s - phases[0].start_s,
                      len(phases) - 1)
    durations = run.durations_s[:-1] if len(phases) > 1 and phases[-1].kind == "brake" else run.durations_s
    n_short = int(np.sum(durations < rule.min_phase_s))   # the final stop exempt
    share = n_short / max(len(durations), 1)
    per_min = run.n_changes / (max(run.running_s, 1e-9) / 60.0)
    ok = per_min <= rule.max_changes_per_min + 1e-9 and share <= rule.max_short_share + 1e-9
    return Driveability(tuple(phases), per_min, share, n_short, ok)


def meets_rule(u: np.ndarray, t_at: np.ndarray, rule: DriveabilityRule) -> bool:
    """:func:`assess`'s verdict from a command and its passing times at the segment bounds alone
    (for a whole population, without building phases): :func:`drive_rule.check_rule`."""
    return check_rule(u, t_at, rule).meets_rule


def command_of(kinds: list[str], starts: np.ndarray, levels: np.ndarray, n: int) -> np.ndarray:
    """The segment command of phases ``kinds`` beginning at segments ``starts`` (``starts[0] = 0``,
    increasing) at ``levels``."""
    u = np.empty(n)
    ends = np.append(starts[1:], n)
    for kind, a, b, level in zip(kinds, starts, ends, levels):
        u[a:b] = 1.0 if kind == "power" else 0.0 if kind == "coast" else level
    return u


KEPT_SIGMA_FACTOR = 0.2   # the initial step of a search from a start that already met the rule, relative
STALL_RELATIVE = 1e-4   # a stall: the best feasible energy fell by less than 0.01 %


def merge_short_phases(problem: JourneyProblem, u: np.ndarray, rule: DriveabilityRule,
                       max_rounds: int = 400) -> np.ndarray:
    """A command of few, long phases made from ``u``: the shortest phase is absorbed by its
    neighbours until the rule holds (see the module docstring); each phase then has one level."""
    u = np.asarray(u, dtype=float).copy()
    n = len(u)
    levels = merged_level_bands()   # the one level of a merged phase, inside its kind's band
    for _ in range(max_rounds):
        traj = problem.simulate(u)
        phases = phases_of(problem, u, traj)
        d = assess(phases, rule)
        if len(phases) <= 2:
            break
        # the levels of each phase made uniform (a hold is one notch, a brake one step)
        judged = phases[:-1] if phases[-1].kind == "brake" else phases
        # durations as the rule judges them (the phase in progress of a replan with its whole length)
        length = rule.judged(phases[0].kind, np.array([p.duration_s for p in phases]), 0.0, 0).durations_s
        too_many = d.changes_per_min > rule.max_changes_per_min
        short = [k for k in range(len(judged)) if length[k] < rule.min_phase_s]
        if not short and not too_many:
            break
        pool = short if short else list(range(len(judged)))
        k = min(pool, key=lambda i: length[i])
        before = phases[k - 1] if k > 0 else None
        after = phases[k + 1] if k + 1 < len(phases) else None
        if before is not None and after is not None and before.kind == after.kind:
            into = before
            span = (before.first_segment, after.first_segment + after.n_segments)
        elif before is None or (after is not None and after.duration_s > before.duration_s
                                and not (k + 1 == len(phases) - 1 and after.kind == "brake")):
            into, span = after, (phases[k].first_segment, after.first_segment + after.n_segments)
        else:
            into, span = before, (before.first_segment, phases[k].first_segment + phases[k].n_segments)
        lo, hi = levels[KINDS.index(into.kind)]
        u[span[0]:span[1]] = np.clip(into.u, lo, hi) if lo < hi else lo
    # one level per phase
    phases = phases_of(problem, u)
    for p in phases:
        lo, hi = levels[KINDS.index(p.kind)]
        u[p.first_segment:p.first_segment + p.n_segments] = np.clip(p.u, lo, hi) if lo < hi else lo
    return u[:n]


@dataclass(frozen=True)
class DriveableResult:
    """The driveable command, its phases and driveability, its energy, and the unconstrained
    command's energy it is compared with (the cost of driveability)."""

    u: np.ndarray
    trajectory: Trajectory
    driveability: Driveability
    energy_kwh: float
    unconstrained_energy_kwh: float
    feasible: bool
    evaluations: int
    wall_s: float

    @property
    def cost_pct(self) -> float:
        """What driveability costs, % of the unconstrained command's energy."""
        return 100.0 * (self.energy_kwh / self.unconstrained_energy_kwh - 1.0)


class _PhaseSpace:
    """Decode a search vector into a command: internal switching points (segments, continuous)
    shifted from the start's, and a level offset of each hold and brake phase. Every phase keeps
    the start's command profile over its segments (one level after a merge: power 1, coasting 0;
    a speed hold's notches from the reference), a hold or brake phase shifted by its offset, each
    kept inside its kind's band; a segment a switching point moves into a phase takes the
    profile's nearest value."""

    def __init__(self, kinds: list[str], starts: np.ndarray, base_u: np.ndarray):
        self.kinds, self.n = kinds, len(base_u)
        self.starts0 = starts.astype(float)
        self.spans0 = list(zip(starts.astype(int), np.append(starts[1:], self.n).astype(int)))
        self.base = np.asarray(base_u, dtype=float)
        self.free = [k for k, kind in enumerate(kinds) if kind in ("hold", "brake")]
        self.dim = (len(kinds) - 1) + len(self.free)
        # per phase: its span in the start, its kind's band (decoding is one pass of array operations:
        # it runs for every candidate of every generation, beside a batch kernel that is faster)
        self._first0 = np.array([a for a, _ in self.spans0])
        self._last0 = np.array([b - 1 for _, b in self.spans0])
        bands = kind_bands()
        self._lo = np.array([bands[KINDS.index(kind)][0] for kind in kinds], dtype=float)
        self._hi = np.array([bands[KINDS.index(kind)][1] for kind in kinds], dtype=float)
        self._rank = np.arange(len(kinds))
        self._segment = np.arange(self.n)

    def command(self, x: np.ndarray, switch_scale: float, level_scale: float) -> np.ndarray:
        m = len(self.kinds) - 1
        cuts = self.starts0[1:] + switch_scale * x[:m]
        cuts = np.clip(np.round(np.sort(cuts)), 1, self.n - 1).astype(int)
        starts = np.maximum.accumulate(np.concatenate([[0], cuts]))
        # every phase at least one segment (starts[k] >= starts[k-1] + 1), and room for the ones after
        starts = np.maximum.accumulate(starts - self._rank) + self._rank
        starts = np.minimum(starts, self.n - (len(starts) - self._rank))
        offsets = np.zeros(len(self.kinds))
        offsets[self.free] = level_scale * x[m:m + len(self.free)]
        phase = np.repeat(self._rank, np.diff(np.append(starts, self.n)))   # each segment's phase
        # each phase keeps its start's profile (the nearest segment of it), shifted, inside its band
        source = np.clip(self._segment, self._first0[phase], self._last0[phase])
        return np.clip(self.base[source] + offsets[phase], self._lo[phase], self._hi[phase])


def driveable_command(problem: JourneyProblem, u_free: np.ndarray, rule: DriveabilityRule = DriveabilityRule(), *,
                      extra_starts: tuple[np.ndarray, ...] = (), restarts: int = 1, executor=None,
                      max_iterations: int = 150, seed: int = 1, time_budget_s: float | None = None,
                      switch_scale: float = 3.0, level_scale: float = 0.1, sigma0: float = 0.5,
                      stall_iterations: int | None = None, progress=None) -> DriveableResult:
    """The cheapest driveable command found from ``u_free`` (the unconstrained optimum) and the
    ``extra_starts`` (e.g. the feasible start: timetable driving, driveable by construction),
    each merged, then searched ``restarts`` times (seeds ``seed``, ``seed + 1``, ...); see the
    module docstring. ``feasible`` is False when no candidate met both the problem's
    constraints and the rule (the first merged start is returned then). ``progress(sigma, energy_kwh,
    constraints, best_kwh)`` is called after every CMA-ES iteration (the population's values).
    ``stall_iterations``: a search also ends when its best feasible energy has not fallen by
    :data:`STALL_RELATIVE` in that many iterations (None: only ``max_iterations`` and the step size)."""
    from train_advisory.planning.executors import KernelThreads
    t0 = time.perf_counter()
    executor = executor or KernelThreads()
    free_traj = problem.simulate(u_free)
    unconstrained_kwh = free_traj.net_energy_j / 3.6e6
    search = _PhaseSearch(problem, rule, executor, scale=100.0 / max(abs(unconstrained_kwh), 1e-9), progress=progress)
    # a start that already meets the rule is searched as it is (its phases keep their command
    # profiles); the others are merged first
    starts = [np.clip(np.asarray(u, dtype=float), -1.0, 1.0) for u in (u_free, *extra_starts)]
    merged, kept = [], []
    for u in starts:
        kept.append(meets_rule(u, _segment_times(problem, problem.simulate(u))[0], rule))
        merged.append(u if kept[-1] else merge_short_phases(problem, u, rule))
    search.best_u = merged[0]
    search.consider(np.array(merged))
    # a start kept as it was (a run near the optimum, e.g. the reference's, tight against the
    # limits) is searched with a smaller step than a merged one
    runs = [(start, seed + r, sigma0 * (KEPT_SIGMA_FACTOR if was_kept else 1.0))
            for r in range(max(restarts, 1)) for start, was_kept in zip(merged, kept)]
    for k, (start, run_seed, run_sigma0) in enumerate(runs):
        left = None if time_budget_s is None else time_budget_s - (time.perf_counter() - t0)
        if left is not None and left <= 0.0:
            break
        # an equal share of what is left for each search still to run
        search.run(start, run_seed, max_iterations, None if left is None else left / (len(runs) - k),
                   switch_scale, level_scale, run_sigma0, stall_iterations)
    traj = problem.simulate(search.best_u)
    d = assess(phases_of(problem, search.best_u, traj), rule)
    feasible = bool(np.isfinite(search.best_e)) and d.meets_rule
    return DriveableResult(search.best_u, traj, d, traj.net_energy_j / 3.6e6, unconstrained_kwh, feasible,
                           search.evaluations, time.perf_counter() - t0)


class _PhaseSearch:
    """CMA-ES over one start's phase space; the best driveable feasible command over all runs."""

    def __init__(self, problem: JourneyProblem, rule: DriveabilityRule, executor, scale: float, progress=None):
        self.problem, self.rule, self.executor, self.scale = problem, rule, executor, scale
        self.progress = progress
        self.best_u: np.ndarray | None = None
        self.best_e = np.inf
        self.evaluations = 0

    def consider(self, U: np.ndarray):
        """Simulate a population (one batch), its energies and constraints; the rule is checked
        (a recorded run of the candidate: its phases' times) only for a feasible candidate that
        would become the best — the others pass it unchecked. Keeps the best."""
        problem = self.problem
        res = self.executor.evaluate(problem, U)
        self.evaluations += len(U)
        energy = problem.energy_kwh(res)
        G = problem.constraint_values(res)
        rule_ok = np.ones(len(U), dtype=bool)
        for i in np.argsort(energy):
            if not np.all(G[i] <= 0.0):
                continue
            if energy[i] >= self.best_e:
                break
            traj = problem.simulate(res.commands[i])
            t_at, _ = _segment_times(problem, traj)
            rule_ok[i] = meets_rule(res.commands[i], t_at, self.rule)
            if rule_ok[i]:
                self.best_u, self.best_e = res.commands[i].copy(), float(energy[i])
                break
        return energy, G, rule_ok

    def run(self, start: np.ndarray, seed: int, max_iterations: int, budget_s: float | None, switch_scale: float,
            level_scale: float, sigma0: float, stall_iterations: int | None = None) -> None:
        t0 = time.perf_counter()
        # stagnation: this run's best feasible energy (the rule unchecked: a signal, not a result)
        # and the iteration it last fell by STALL_RELATIVE
        run_best, improved_at = np.inf, 0
        phases = phases_of(self.problem, start)
        space = _PhaseSpace([p.kind for p in phases], np.array([p.first_segment for p in phases]), start)
        if space.dim < 2:
            return
        cache: dict[bytes, tuple[float, np.ndarray]] = {}
        cfun = constrained_fitness(lambda x: cache[x.tobytes()][0], lambda x: list(cache[x.tobytes()][1]))
        es = cma.CMAEvolutionStrategy(np.zeros(space.dim), sigma0,
                                      {"seed": seed, "verbose": -9, "verb_log": 0, "tolx": 0, "tolfun": 0,
                                       "tolflatfitness": 10**9, "tolstagnation": 10**9, "maxiter": max_iterations})
        for iteration in range(max_iterations):
            X = np.array(es.ask())
            U = np.array([space.command(x, switch_scale, level_scale) for x in X])
            energy, G, rule_ok = self.consider(U)
            feasible = np.all(G <= 0.0, axis=1) & rule_ok
            if np.any(feasible):
                best_now = float(np.min(energy[feasible]))
                if best_now < run_best - STALL_RELATIVE * abs(run_best if np.isfinite(run_best) else best_now):
                    improved_at = iteration
                run_best = min(run_best, best_now)
            for x, e, g, ok in zip(X, energy, G, rule_ok):
                cache[x.tobytes()] = (float(e) * self.scale, np.append(g, 0.0 if ok else 1.0))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                es.tell(list(X), [cfun(x) for x in X])
                cfun.update(es)
            if self.progress is not None:
                self.progress(float(es.sigma), energy, G, self.best_e)
            if es.sigma < 1e-3 or (budget_s is not None and time.perf_counter() - t0 > budget_s):
                break
            if stall_iterations is not None and iteration - improved_at >= stall_iterations:
                break
