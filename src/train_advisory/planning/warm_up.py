"""Compile (or load from the on-disk cache) every variant of the engine a plan needs, before it is
needed.

numba compiles a function for each combination of argument types on its first call and caches
the machine code next to the sources. What is compiled depends on the types only, not on the
data: a nominal train (``effects`` None) and a train with any effect beyond the paper are the two
variants of every kernel function, a recorded run and a batch are two more of the stepping loop.
:func:`warm_up` drives each variant once through a short run on the given simulator, so a
process that calls it before it reports ready never compiles while a schedule depends on it: the
replanner does (its diagnostics say "preparing" meanwhile), the set-up does for both variants
(``scripts/warm_up.py``, so a fresh clone's first run only loads), and the compile-time benchmark
times each variant from an empty cache.

    report = warm_up(Simulator(line, train))
    report.compiled    # functions numba compiled (0: everything came from the cache)
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from train_advisory._jit import counting_compilations
from train_advisory.model.command import SegmentCommand
from train_advisory.planning.drive_rule import DriveabilityRule
from train_advisory.planning.feasible_start import feasible_start
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.problem import JourneyProblem
from train_advisory.planning.reference import GRIDS, solve_reference
from train_advisory.sim import kernel
from train_advisory.sim.simulator import Simulator

WARM_UP_DISTANCE_M = 6_000.0   # the runs are short: the types decide what is compiled, not the distance


@dataclass(frozen=True)
class VariantTime:
    """One variant: what it exercises, the wall time it took, the functions numba compiled for it."""

    name: str
    seconds: float
    compiled: int


@dataclass(frozen=True)
class WarmUpReport:
    variants: tuple[VariantTime, ...]

    @property
    def seconds(self) -> float:
        return sum(v.seconds for v in self.variants)

    @property
    def compiled(self) -> int:
        return sum(v.compiled for v in self.variants)

    def as_dict(self) -> dict:
        return {"seconds": round(self.seconds, 2), "compiled_functions": self.compiled,
                "variants": {v.name: {"seconds": round(v.seconds, 2), "compiled_functions": v.compiled}
                             for v in self.variants}}


def warm_up_stepper(sim: Simulator, origin_m: float) -> None:
    """The stepper of Python-side drivers (:meth:`Simulator.advance`) and the capacity functions a
    simulated driver's stop uses: what the simulated train needs before its clock starts."""
    sim.advance(sim.new_state(origin_m), 0.5, 1.0)
    kernel.traction_capacity_at(sim.params, sim.effects, sim.profile.cells, origin_m, 10.0)
    kernel.brake_capacity_at(sim.params, sim.profile.cells, origin_m, 10.0)


def warm_up(sim: Simulator, origin_m: float | None = None, *, reference: bool = True,
            progress: Callable[[VariantTime], None] | None = None) -> WarmUpReport:
    """Drive every compiled variant a plan on ``sim``'s train uses: the speed-target tracker and
    segment commands (recorded runs), batches free and stopping at a destination, the feasible
    start, the stepper of Python-side drivers, the simulated driver's capacity functions, and
    (``reference``) the independent reference's dynamic programme, free and under the
    driveability rule (every fresh plan starts from it). ``origin_m``: where the short runs start
    (default the line's start)."""
    origin = 0.0 if origin_m is None else float(origin_m)
    destination = min(origin + WARM_UP_DISTANCE_M, sim.line.length_m)
    if destination - origin < 1_000.0:
        origin = max(destination - WARM_UP_DISTANCE_M, 0.0)
    done: list[VariantTime] = []
    state: dict = {}

    def variant(name: str, fn: Callable[[], None]) -> None:
        t0 = time.perf_counter()
        with counting_compilations() as seen:
            fn()
        done.append(VariantTime(name, time.perf_counter() - t0, seen.count))
        if progress is not None:
            progress(done[-1])

    def tracker():
        state["run"] = minimum_time_run(sim, origin, destination)
        state["problem"] = JourneyProblem(sim, origin, destination, 1.2 * state["run"].running_time_s)

    def start():
        state["start"] = feasible_start(state["problem"])

    def segments():
        problem = state["problem"]
        traj = sim.run(SegmentCommand(problem.segment_origin_m, problem.segment_length_m, state["start"].u), origin)
        sim.forces(traj)     # the driving forces of a recorded run (simulate --csv)

    def batches():
        problem = state["problem"]
        u = np.tile(state["start"].u, (2, 1))
        for stop in (None, destination):
            sim.run_batch(u, segment_start_m=problem.segment_origin_m, segment_length_m=problem.segment_length_m,
                          start_m=origin, stop_at_m=stop, time_limit_s=2.0 * state["run"].running_time_s)

    variant("speed_target_run", tracker)
    variant("feasible_start", start)
    variant("segment_run", segments)
    variant("batch_runs", batches)
    variant("advance", lambda: warm_up_stepper(sim, origin))
    if reference:
        variant("reference_dp", lambda: solve_reference(state["problem"], GRIDS["coarse"]))
        variant("reference_dp_rule", lambda: solve_reference(state["problem"], GRIDS["coarse"],
                                                             rule=DriveabilityRule()))
    return WarmUpReport(tuple(done))
