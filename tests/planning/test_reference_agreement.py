"""The reference and the engine agree (issue #24, item 2) on every bundled journey and on the
TTOBench journeys of the optimiser benchmark: the reference's own energy of its run and the
engine's run of the same command, two implementations of one model, within 0.2 % of the drawn
energy and within the reference's error estimate; the run the certificate takes is the DP's run
under the rule closest to the schedule, so its first-order correction to the schedule is small;
and where the DP's running time jumps across the schedule (the Zurich urban run: two phase
structures, 2.4 s early or 1.3 s late), the DP over each structure alone meets it."""

import pytest

from train_advisory.io import resources as bundled
from train_advisory.io.ttobench import load_ttobench_track, load_ttobench_train
from train_advisory.planning.drive_rule import DriveabilityRule
from train_advisory.planning.gap import certify
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.optimizer import AUTO_REFERENCE_WORK, auto_reference_grid, reference_work
from train_advisory.planning.problem import JourneyProblem
from train_advisory.planning.reference import GRIDS
from train_advisory.sim.simulator import Simulator

TTO = bundled.config_dir() / "ttobench"
RULE = DriveabilityRule()


def _bundled(journey_id: str):
    journey, line, train = bundled.journey_setup(bundled.journey_path(journey_id))
    route = journey.route(line)
    sim = Simulator(line, train)
    return JourneyProblem(sim, route.origin_m, route.destination_m, journey.scheduled_running_time_s), "coarse"


def _tto(track: str, train: str, a: float, b: float, segment_m: float):
    sim = Simulator(load_ttobench_track(TTO / "tracks" / f"{track}.json"),
                    load_ttobench_train(TTO / "trains" / f"{train}.json"))
    running_s = round(1.12 * minimum_time_run(sim, a, b).running_time_s, 1)   # as bench_optimizer.py
    return JourneyProblem(sim, a, b, running_s, segment_length_m=segment_m), "medium"


JOURNEYS = {
    "besancon_belfort": lambda: _bundled("besancon_belfort"),
    "belfort_besancon": lambda: _bundled("belfort_besancon"),
    "ttobench_metro": lambda: _tto("CN_Songjiazhuang_Yizhuang", "CN_Beijing_Subway", 3906.0, 6272.0, 50.0),
    "ttobench_regional": lambda: _tto("CH_StGallen_Wil", "CH_Stadler_FLIRT_TPF", 0.0, 29556.1, 200.0),
    # the fine grid: on the coarse one (the medium's coarser, for its error estimate) no run meets the rule
    "ttobench_urban": lambda: _tto("CH_Stadelhofen_Altstetten", "CH_Stadler_FLIRT_TPF", 0.0, 5790.0, 100.0)[:1]
    + ("fine",),
}
_CERTIFICATES = {}


def certificate(name: str):
    """The journey's reference under the rule, certified (once per module)."""
    if name not in _CERTIFICATES:
        problem, grid = JOURNEYS[name]()
        _CERTIFICATES[name] = certify(problem, GRIDS[grid], RULE)
    return _CERTIFICATES[name]


@pytest.mark.parametrize("name", sorted(JOURNEYS))
def test_the_reference_and_the_engine_agree_on_every_journey(name):
    cert = certificate(name)
    ref = cert.reference
    assert cert.engine_residuals.feasible and cert.engine_driveability.meets_rule
    # one command, two implementations: the same energy, in % of the drawn energy
    assert abs(cert.engine_agreement_pct) < 0.2, cert.engine_agreement_pct
    assert abs(cert.engine_energy_j - ref.energy_j) < max(cert.error_j, 1.0)
    assert abs(cert.engine_running_time_s - ref.running_time_s) < 0.05
    # the run is near the schedule: its correction to it is first order and small
    assert abs(ref.running_time_s - ref.scheduled_running_time_s) < 1.5
    assert abs(cert.schedule_correction_j) < 0.25e-2 * cert.drawn_energy_j
    # the drawn energy scales the gap: positive even where the net energy is not (the metro leg)
    assert cert.drawn_energy_j > max(cert.engine_energy_j, 0.0)


def test_the_reference_meets_the_schedule_where_the_dp_jumps_across_it():
    """Zurich urban, the fine grid: at the price per change chosen, the DP's runs are 282.0 s (in
    time, 14.80 kWh) or 285.7 s (late, 14.36 kWh), two phase structures; the DP over the slow
    one's structure alone meets the 284.4 s schedule at 14.59 kWh, and the Lagrangian bound of
    the DP's own run lies below it."""
    cert = certificate("ttobench_urban")
    ref = cert.reference
    assert ref.grid == GRIDS["fine"]
    assert ref.driveability().meets_rule and ref.change_price_j > 0.0
    assert abs(ref.running_time_s - ref.scheduled_running_time_s) <= 0.05
    assert abs(cert.engine_agreement_pct) < 1e-3
    assert ref.lagrangian_bound_j < ref.energy_at_schedule_j
    assert ref.energy_at_schedule_j < 0.995 * (ref.lagrangian_bound_j + 0.33 * 3.6e6)   # not the 14.80 kWh run


def test_reference_start_auto_takes_the_finest_grid_a_journey_affords():
    """``reference_start: auto``: the finest grid whose DP has at most AUTO_REFERENCE_WORK
    transitions: the metro leg (48 segments at 80 km/h) fine, the regional run medium, the
    high-speed journey coarse; the work grows with every refinement."""
    picks = {}
    for name in ("ttobench_metro", "ttobench_regional", "besancon_belfort"):
        problem, _ = JOURNEYS[name]()
        work = [reference_work(problem, GRIDS[g]) for g in ("coarse", "medium", "fine")]
        assert work[0] < work[1] < work[2]
        picks[name] = auto_reference_grid(problem)
        assert reference_work(problem, GRIDS[picks[name]]) <= AUTO_REFERENCE_WORK or picks[name] == "coarse"
    assert picks == {"ttobench_metro": "fine", "ttobench_regional": "medium", "besancon_belfort": "coarse"}
