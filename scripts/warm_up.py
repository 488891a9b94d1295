"""Compile the engine's variants once, before the tests: numba compiles each on first use (a
minute or more for all of them on a 2-core machine) and caches it next to the sources, so no test
then pays the compilation inside its own timeout. The runs are short; what is compiled depends on
the argument types, not on the data.

    .venv/bin/python scripts/warm_up.py
"""

from __future__ import annotations

import time

import numpy as np

from train_advisory.io import resources
from train_advisory.planning.drive_rule import DriveabilityRule
from train_advisory.planning.feasible_start import feasible_start
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.problem import JourneyProblem
from train_advisory.planning.reference import GRIDS, solve_reference
from train_advisory.sim import kernel
from train_advisory.sim.simulator import SegmentCommand, Simulator


def main() -> None:
    t0 = time.perf_counter()
    journey, line, train = resources.journey_setup()
    origin = journey.route(line).origin_m
    destination = origin + 6_000.0
    for each in (train, train.with_effects(tunnel_extra_c_n_per_mps2=1.0)):   # nominal and effects variants
        sim = Simulator(line, each)
        run = minimum_time_run(sim, origin, destination)                      # speed-target tracker, recorded
        problem = JourneyProblem(sim, origin, destination, 1.2 * run.running_time_s)
        start = feasible_start(problem)                                       # the feasible start's stepper
        command = SegmentCommand(problem.segment_origin_m, problem.segment_length_m, start.u)
        sim.run(command, origin)                                              # a recorded segment run
        u = np.tile(start.u, (2, 1))
        for stop in (None, destination):                                      # batches, free and stopping
            sim.run_batch(u, segment_start_m=problem.segment_origin_m, segment_length_m=problem.segment_length_m,
                          start_m=origin, stop_at_m=stop, time_limit_s=2 * run.running_time_s)
        state = sim.new_state(origin)
        sim.advance(state, 0.5, 1.0)                                          # drivers outside the kernel
        kernel.traction_capacity_n(sim.params, sim.effects, 10.0)            # the simulated driver's stop
        kernel.ebrake_capacity_n(sim.params, 10.0)
    solve_reference(problem, GRIDS["coarse"])          # the independent reference's own compiled code
    # and under the driveability rule: every fresh plan starts from it (config/optimizer.yaml
    # reference_start), the demo's first plan included, whose budget must not go to compiling
    solve_reference(problem, GRIDS["coarse"], rule=DriveabilityRule())
    print(f"[warm-up] engine compiled and cached in {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
