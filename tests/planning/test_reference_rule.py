"""The independent reference under the driveability rule (planning/reference/, ``rule=``): its run
meets the rule (on its own integrator and re-simulated by the engine), costs at least the free
reference up to the grid error while changing kind far less often, binds its price per change
when the rule is tight, and carries its error estimate by refinement; the gap of a driveable
plan is taken against it (planning/gap.py)."""

import json

import numpy as np
import pytest
import yaml
from factories import flat_line, simple_train

from train_advisory.app.cli import main
from train_advisory.io import resources as bundled
from train_advisory.planning.drive_rule import DriveabilityRule, check_rule
from train_advisory.planning.gap import certify, certify_references
from train_advisory.planning.problem import JourneyProblem
from train_advisory.planning.reference import GRIDS, ReferenceProblem, simulate_command, solve_reference
from train_advisory.planning.reference.integrator import Discretised
from train_advisory.planning.reference.rule_dp import UNREACHABLE, phase_minimum_segments
from train_advisory.sim.simulator import Simulator

TTO = bundled.config_dir() / "ttobench"
RULE = DriveabilityRule()


@pytest.fixture(scope="module")
def both(small_journey):
    """The free reference and the one under the default rule, each certified on the fine grid (on
    the same transition tables)."""
    refs = certify_references(small_journey, GRIDS["fine"], RULE)
    assert refs.for_gap is refs.under_rule
    return refs


def test_the_reference_under_the_rule_meets_it_and_the_engine_agrees(small_journey, both):
    cert = both.under_rule
    ref = cert.reference
    check = ref.driveability()
    assert ref.rule == RULE and check.meets_rule, check
    assert check.n_short == 0 and check.shortest_phase_s >= RULE.min_phase_s   # every phase long, on any run
    # the DP's run closest to the schedule (a late one corrected to it like an early one)
    assert abs(ref.running_time_s - ref.scheduled_running_time_s) < 1.0
    # its own integrator reruns the command to the same energy and stops at the destination
    own = simulate_command(ReferenceProblem.of(small_journey), ref.u, GRIDS["fine"].substeps)
    assert own.status == "stopped" and abs(own.final_position_m - small_journey.destination_m) < 2e-3
    assert abs(own.energy_j - ref.energy_j) < 1e-6 * ref.energy_j
    # the engine: a feasible run of the plan's problem, same energy and time, and driveable too
    assert cert.engine_residuals.feasible
    assert abs(cert.engine_energy_j / ref.energy_j - 1) < 1e-5
    assert abs(cert.engine_running_time_s - ref.running_time_s) < 0.01
    assert cert.engine_driveability is not None and cert.engine_driveability.meets_rule
    assert cert.engine_driveability.changes_per_min == pytest.approx(check.changes_per_min, rel=1e-3)


def test_the_shared_tables_give_what_each_reference_gives_alone(small_journey, both):
    """The free reference solved beside the rule's is the free reference alone, to the bit."""
    alone = certify(small_journey, GRIDS["fine"])
    assert alone.reference.energy_j == both.free.reference.energy_j
    assert np.array_equal(alone.reference.u, both.free.reference.u)


def test_the_rule_costs_at_least_the_free_optimum_and_changes_kind_far_less(both):
    free, rule = both.free, both.under_rule
    grid_error = free.error_j + rule.error_j
    assert rule.energy_at_schedule_j >= free.energy_at_schedule_j - grid_error
    assert rule.energy_at_schedule_j <= free.energy_at_schedule_j * 1.01          # a small price on this journey
    free_check, rule_check = free.reference.driveability(RULE), rule.reference.driveability()
    assert not free_check.meets_rule                                             # the free optimum chatters
    assert rule_check.changes_per_min < 0.7 * free_check.changes_per_min
    assert rule_check.short_share == 0.0 < free_check.short_share


def test_the_error_estimate_by_refinement_is_under_the_same_rule(both):
    cert = both.under_rule
    runs = [cert.reference, cert.coarser, cert.coarsest]
    assert all(r is not None and r.rule == RULE and r.driveability().meets_rule for r in runs)
    assert [r.grid for r in runs] == [GRIDS["fine"], GRIDS["medium"], GRIDS["coarse"]]
    e = [r.energy_at_schedule_j for r in runs]
    assert cert.error_j == pytest.approx(max(abs(e[0] - e[1]), 0.5 * abs(e[1] - e[2])))
    assert 0.0 < cert.error_j < 0.005 * e[0]


def test_a_tight_rule_binds_the_price_of_a_change(small_journey, both):
    """At most 0.35 changes a minute (3 in the 528 s): the phase minimum alone leaves more, so the
    price per change is raised until the run meets the rule; the Lagrangian bound lies below."""
    tight = DriveabilityRule(min_phase_s=10.0, max_short_share=0.1, max_changes_per_min=0.35)
    ref = solve_reference(small_journey, GRIDS["medium"], rule=tight)
    check = ref.driveability()
    assert check.meets_rule and check.changes_per_min <= 0.35, check
    assert ref.change_price_j > 0.0
    assert ref.lagrangian_bound_j <= ref.energy_at_schedule_j
    # fewer changes cost energy: at least the default rule's optimum (up to its grid error)
    loose = both.under_rule
    assert ref.energy_at_schedule_j >= loose.coarser.energy_at_schedule_j - loose.error_j
    # the forward pass kept the kinds: one level per phase band, no short phase
    assert check.n_short == 0


def test_the_phase_minimum_counts_segments_at_the_fastest_passage():
    """200 m segments under 200 km/h: at least 3.6 s each, so a 10 s phase needs 3 of them; the
    first two boundaries cannot end a phase that is certainly that long."""
    sim = Simulator(flat_line(10_000.0, limit_kmh=200.0), simple_train())
    rp = ReferenceProblem.of(JourneyProblem(sim, 0.0, 6_000.0, 400.0))
    d = Discretised.build(rp, 1)
    cmin = phase_minimum_segments(rp, d, 10.0)
    assert list(cmin[1:3]) == [UNREACHABLE, UNREACHABLE]
    assert np.all(cmin[3:] == 3)
    assert np.all(phase_minimum_segments(rp, d, 0.0)[1:] == 1)


def test_the_rule_exempts_the_final_stop_only():
    rule = DriveabilityRule(min_phase_s=10.0, max_short_share=0.0, max_changes_per_min=60.0)
    u = np.array([1.0, 1.0, 0.0, 0.0, -0.5])
    t_short_end = np.array([0.0, 10.0, 20.0, 30.0, 40.0, 42.0])      # the last (braking) phase 2 s: exempt
    assert check_rule(u, t_short_end, rule).meets_rule
    t_short_mid = np.array([0.0, 10.0, 20.0, 23.0, 26.0, 40.0])      # the coasting phase 6 s: short
    c = check_rule(u, t_short_mid, rule)
    assert not c.meets_rule and c.n_short == 1 and c.n_changes == 2
    coasting_end = np.array([1.0, 1.0, 1.0, 1.0, 0.0])               # a last phase of coasting (2 s) is judged
    assert not check_rule(coasting_end, t_short_end, rule).meets_rule


def test_optimize_reports_the_gap_to_the_reference_under_the_plans_rule(tmp_path):
    """``optimize --reference`` for a driveable plan: ``gap_pct`` against the reference under the
    settings' rule, ``gap_free_pct`` against the free one, both by the one definition."""
    settings = tmp_path / "fast.yaml"
    settings.write_text(yaml.safe_dump({
        "popsize": 6, "seed": 1,
        "stages": [{"block_segments": 10, "sigma0": 0.05, "diagonal": False, "max_iterations": 15}],
        "driveability": {"min_phase_s": 10.0, "max_short_share": 0.1, "max_changes_per_min": 1.0,
                         "max_iterations": 10, "restarts": 1}}))
    out = tmp_path / "out"
    code = main(["optimize", "--from", "0", "--to", "20000", "--margin", "10", "--reference", "coarse",
                 "--settings", str(settings), "--out", str(out)])
    t = json.loads((out / "plan.json").read_text())["totals"]
    assert code == (0 if t["feasible"] else 1)   # the exit status says whether the plan met its tolerances
    assert t["reference_rule"] == {"min_phase_s": 10.0, "max_short_share": 0.1, "max_changes_per_min": 1.0}
    assert t["reference_driveable"] and t["reference_engine_driveable"] and t["reference_engine_feasible"]
    assert t["reference_changes_per_min"] <= 1.0 and t["reference_short_phase_share"] <= 0.1
    assert t["gap_pct"] == pytest.approx(
        100 * (t["energy_kwh"] - t["reference_energy_kwh"]) / t["reference_drawn_energy_kwh"], abs=2e-3)
    assert t["gap_free_pct"] == pytest.approx(
        100 * (t["energy_kwh"] - t["free_reference_energy_kwh"]) / t["free_reference_drawn_energy_kwh"], abs=2e-3)
    assert "free_reference_rule" not in t and t["free_reference_engine_feasible"]
    assert t["reference_lagrangian_bound_kwh"] <= t["reference_energy_kwh"] + 1e-3
