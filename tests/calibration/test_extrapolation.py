"""Selection and validation by extrapolation: the eco-driver of the generator follows
the project's own plan; the rule that judges effects on runs unlike the fitted ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from train_advisory.calibration.extrapolation import Extrapolation, ExtrapolationEvidence
from train_advisory.io.measured_run import read_run
from train_advisory.io.resources import bundled_split

PROJECT_ROOT = Path(__file__).resolve().parents[2]

VIL, BES = "Villers-les-Pots", "Besancon Franche-Comte TGV"


def _evidence(base: float, with_: float, improved: float = 1.0) -> ExtrapolationEvidence:
    return ExtrapolationEvidence(error_pct=with_, base_error_pct=base, reduction_pct=100 * (1 - with_ / base),
                                 improved_runs=improved)


@pytest.mark.parametrize("cv_ok, gates_ok, base, with_, improved, selected, says", [
    (True, True, 0.40, 0.38, 1.0, True, "passes"),                       # the cross-validation's choice stands
    (True, True, 0.40, 0.60, 0.0, False, "get worse"),                   # ... unless the runs unlike it get worse
    (True, True, 0.100, 0.115, 0.0, True, "passes"),                     # a rise within the noise floor is no harm
    (False, True, 1.80, 0.30, 1.0, True, "selected by extrapolation"),   # what same-style runs absorbed
    (False, True, 0.36, 0.26, 1.0, False, "held-out"),                   # below the explained error: nothing to explain
    (False, False, 1.80, 0.30, 1.0, False, "held-out"),                  # not determined / at a bound
    (False, True, 1.80, 1.00, 0.5, False, "held-out"),                   # only one of the two runs better
])
def test_the_extrapolation_rule(cv_ok, gates_ok, base, with_, improved, selected, says):
    rule = Extrapolation([])
    ok, reason = rule.verdict(cv_ok, "held-out error drops 3.0 % < 25 %", _evidence(base, with_, improved), gates_ok,
                              explained_pct=0.5)
    assert ok is selected and says in reason, reason


@pytest.fixture(scope="module")
def eco_and_steady(run_generator, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("eco")
    runs = [{"run_id": "eco", "from": VIL, "to": BES, "driver": "eco", "mass_kg": 424000, "wind_mps": 1.0},
            {"run_id": "steady", "from": VIL, "to": BES, "driver": "steady", "mass_kg": 424000, "wind_mps": 1.0}]
    made = run_generator.generate(tmp, runs=runs)
    return {m.run_id: m for m in made.made}, {r.run_id: r for r in made.runs}


def test_the_eco_driver_follows_the_projects_plan_in_the_truth_world(eco_and_steady):
    made, runs = eco_and_steady
    eco, advice = made["eco"], made["eco"].advice
    assert advice is not None and made["steady"].advice is None
    # the DAS advice: a driveable plan of the optimiser, made with the nominal train file at the run's mass
    assert advice.driveable and advice.plan.residuals.feasible
    assert advice.plan.train_id == "tgv_dasye" and advice.plan.trajectory.status == "stopped"
    kinds = [p.kind for p in advice.plan.phases]
    assert "coast" in kinds and kinds[-1] == "brake"
    # driven by a human in the truth world: not the plan, but close to it
    assert abs(eco.stop_error_m) < 5.0
    assert advice.scheduled_s - 5.0 < eco.running_time_s < 1.06 * advice.scheduled_s
    run = runs["eco"]
    plan_v = np.interp(run.position_m, advice.plan.trajectory.position_m, advice.plan.trajectory.speed_mps)
    assert np.sqrt(np.mean((run.speed_mps - plan_v) ** 2)) < 4.0
    # the truth train is not the nominal one: it draws more than the plan says (the nominal model is ~7 % off)
    assert eco.net_energy_j > 1.03 * advice.plan.energy_j
    # the advice saves energy against the steady driver on the same journey, at about the same time
    steady = made["steady"]
    assert eco.net_energy_j < 0.93 * steady.net_energy_j
    assert eco.running_time_s < 1.1 * steady.running_time_s
    # the scheduled running time in the bag is the plan's
    assert run.scheduled_running_time_s == pytest.approx(advice.scheduled_s)


def test_the_bundled_split_holds_runs_unlike_the_identification_runs():
    split = bundled_split()
    ident = [read_run(p) for p in split.identification]
    valid = [read_run(p) for p in split.validation]
    extra = [read_run(p) for p in split.extrapolation]
    assert {r.line.direction.label for r in ident} == {"increasing"}
    assert "decreasing" in {r.line.direction.label for r in valid}      # a return run is validated
    assert "decreasing" in {r.line.direction.label for r in extra}      # and one judges the effects
    assert any("eco" in r.run_id for r in extra)                         # the eco-driver, by style
    assert not {r.run_id for r in extra} & {r.run_id for r in ident + valid}
