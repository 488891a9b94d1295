"""``demo`` succeeds only when the simulated train arrived within the tolerances (no DDS here)."""

import argparse
import json
import math
import re

import pytest

from train_advisory.app.cli import demo
from train_advisory.planning.problem import Tolerances

HEALTHY = {"arrival_time_error_s": 4.5, "final_position_error_m": -0.2, "max_overspeed_mps": 0.0,
           "net_energy_j": 2.9e9}


def test_a_healthy_closed_loop_run_passes():
    assert demo.arrival_problems(HEALTHY) == []
    # the margins: 10 s and 15 m in all, and none on the speed limit
    assert demo.arrival_problems({**HEALTHY, "arrival_time_error_s": -9.9, "final_position_error_m": 14.9,
                                  "max_overspeed_mps": Tolerances().overspeed_mps}) == []


@pytest.mark.parametrize("changes, fragment", [
    ({"final_position_error_m": -72_000.0}, "stopped 72000.0 m short of the stop (allowed ±15 m)"),
    ({"final_position_error_m": 20.0}, "stopped 20.0 m past the stop"),
    ({"arrival_time_error_s": 30.0}, "arrived 30.0 s late (allowed ±10 s)"),
    ({"arrival_time_error_s": -12.0}, "arrived 12.0 s early"),
    ({"max_overspeed_mps": 1.0 / 3.6}, "1.00 km/h over the speed limit (allowed 0.50 km/h)"),
    ({"arrival_time_error_s": math.nan}, "arrival_time_error_s is nan"),
    ({"final_position_error_m": None}, "final_position_error_m is missing"),
])
def test_a_run_outside_the_tolerances_is_a_problem(changes, fragment):
    problems = demo.arrival_problems({**HEALTHY, **changes})
    assert len(problems) == 1 and fragment in problems[0], problems


class FakeStack:
    """The stack, as far as ``demo`` sees it: it runs, and the simulated train writes its summary."""

    summary: dict = {}

    def __init__(self, config):
        self.config = config

    def node_pids(self):
        return {}

    def run(self):
        node = next(n for n in self.config.nodes if n.name == "simulated_train")
        path = next(a.split(":=", 1)[1] for a in node.command if a.startswith("summary_file:="))
        with open(path, "w") as f:
            json.dump(self.summary, f)
        return 0


@pytest.mark.parametrize("as_json", [False, True])
def test_demo_exits_1_and_says_why_when_the_train_stopped_short(monkeypatch, capsys, as_json):
    FakeStack.summary = {**HEALTHY, "final_position_error_m": -72_000.0, "arrival_time_error_s": 600.0}
    monkeypatch.setattr(demo, "Stack", FakeStack)
    args = argparse.Namespace(rate=10.0, keep_serving=False, port=9999, json=as_json)
    assert demo.run(args) == 1
    out, err = capsys.readouterr()
    assert re.search(r"demo: failed: the train did not arrive within the tolerances: arrived 600.0 s late .*; "
                     r"stopped 72000.0 m short of the stop", err), err
    if as_json:
        summary = json.loads(out)      # stdout is the one JSON document, every other line on stderr
        assert summary["arrived_within_tolerances"] is False and len(summary["problems"]) == 2
        assert "demo: driver display at" in err
    else:
        assert "saved" not in out      # no saving claimed for a run that did not arrive


def test_demo_exits_0_with_the_saving_when_the_train_arrived(monkeypatch, capsys):
    FakeStack.summary = HEALTHY
    monkeypatch.setattr(demo, "Stack", FakeStack)
    args = argparse.Namespace(rate=10.0, keep_serving=False, port=9999, json=False)
    assert demo.run(args) == 0
    out, err = capsys.readouterr()
    assert "% saved" in out and "failed" not in err


def test_the_summary_sets_the_first_plans_promise_beside_what_the_run_achieved(monkeypatch, capsys):
    """planned_* from the first plan's prediction (recorded by the simulated train), against the same
    baseline as the achieved saving; the execution loss is the difference in points."""
    FakeStack.summary = {**HEALTHY, "planned_energy_j": 2.8e9}
    monkeypatch.setattr(demo, "Stack", FakeStack)
    args = argparse.Namespace(rate=10.0, keep_serving=False, port=9999, json=True)
    assert demo.run(args) == 0
    out, _ = capsys.readouterr()
    summary = json.loads(out)
    base = summary["baseline_energy_kwh"]
    assert summary["planned_energy_kwh"] == pytest.approx(2.8e9 / 3.6e6)
    assert summary["planned_saving_pct"] == pytest.approx(100 * (1 - summary["planned_energy_kwh"] / base))
    assert summary["execution_loss_pct"] == pytest.approx(100 * (2.9e9 - 2.8e9) / 3.6e6 / base)
    FakeStack.summary = dict(HEALTHY)            # no prediction recorded: said so, not invented
    assert demo.run(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["planned_energy_kwh"] is None and summary["execution_loss_pct"] is None
