"""What the planning tests share: the small TTOBench journey the optimiser and the reference are
checked on."""

from __future__ import annotations

import pytest

from train_advisory.io import resources as bundled
from train_advisory.io.ttobench import load_ttobench_track, load_ttobench_train
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.problem import JourneyProblem
from train_advisory.sim.simulator import Simulator

TTO = bundled.config_dir() / "ttobench"


@pytest.fixture(scope="module")
def small_journey() -> JourneyProblem:
    """St. Gallen - 15 km (Stadler FLIRT) at 10 % above its minimum running time."""
    line = load_ttobench_track(TTO / "tracks" / "CH_StGallen_Wil.json")
    sim = Simulator(line, load_ttobench_train(TTO / "trains" / "CH_Stadler_FLIRT_TPF.json"))
    t_min = minimum_time_run(sim, 0.0, 15_000.0).running_time_s
    return JourneyProblem(sim, 0.0, 15_000.0, 1.1 * t_min)
