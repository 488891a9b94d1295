"""Bounded input: what would exhaust memory or time (YAML alias bombs, deep nesting, huge lengths,
car counts, steps or segments, infinities) is refused early as one InputError naming the file, key
or option; messages stay short; the command line answers one line and exit status 2."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from factories import flat_line, simple_train

from train_advisory.app.cli import main
from train_advisory.errors import InputError
from train_advisory.io import checker
from train_advisory.io import resources as bundled
from train_advisory.io.checker import read_input
from train_advisory.io.command_file import load_command_file
from train_advisory.io.config_files import load_line, load_train
from train_advisory.io.journey_file import load_journey
from train_advisory.io.ttobench import load_ttobench_track, load_ttobench_train
from train_advisory.model.command import SegmentCommand
from train_advisory.planning.problem import MAX_SEGMENTS, JourneyProblem
from train_advisory.sim import simulator
from train_advisory.sim.simulator import Simulator

CONFIG = bundled.config_dir()
TTO = CONFIG / "ttobench"
LINE = yaml.safe_load(bundled.line_path("lgv_rhin_rhone_est").read_text())
TRAIN = yaml.safe_load(bundled.train_path("tgv_dasye").read_text())


def alias_bomb(levels: int = 9) -> str:
    """The "billion laughs" in YAML: under 1 kB, 9**levels strings once expanded."""
    text = 'a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
    for i in range(1, levels):
        text += f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]\n"
    return text


def error_of(call) -> InputError:
    with pytest.raises(InputError) as info:
        call()
    err = info.value
    assert "\n" not in str(err) and len(str(err)) < 1200, str(err)[:2000]
    return err


def write_yaml(tmp_path: Path, name: str, data) -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return path


# --- the files: aliases, nesting, size, encoding, long values --------------------------------------

def test_a_yaml_alias_bomb_is_refused_at_once(tmp_path):
    text = alias_bomb()
    assert len(text) < 1024
    path = write_yaml(tmp_path, "line.yaml", "line_id: x\n" + text)
    t0 = time.monotonic()
    err = error_of(lambda: load_line(path))
    assert time.monotonic() - t0 < 2.0
    assert err.source == str(path) and err.problem.startswith("not valid YAML: aliases are not accepted (*a0)")
    assert "(line 3, column" in err.problem


@pytest.mark.parametrize("text", [
    "base: &b {x: 1}\nother:\n  <<: *b\n",             # a merge key is an alias too
    "line_id: &id x\nname: *id\n",
])
def test_any_alias_is_refused_but_an_anchor_alone_is_harmless(tmp_path, text):
    err = error_of(lambda: read_input(write_yaml(tmp_path, "f.yaml", text)))
    assert "aliases are not accepted" in err.problem
    assert read_input(write_yaml(tmp_path, "g.yaml", "a: &anchor 1\nb: 2\n"))[0] == {"a": 1, "b": 2}


def test_no_bundled_file_uses_aliases():
    for path in [*CONFIG.rglob("*.yaml"), *CONFIG.rglob("*.json")]:
        read_input(path)   # would raise on an alias (every bundled input file is read this way)


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_deep_nesting_is_refused_not_a_recursion_error(tmp_path, suffix):
    for depth in (100, 200_000):
        path = tmp_path / f"deep{depth}{suffix}"
        path.write_text('{"a": ' + "[" * depth + "]" * depth + "}")
        err = error_of(lambda: read_input(path))  # noqa: B023 - called at once
        assert "nested" in err.problem, err


def test_a_file_over_the_size_limit_is_refused_before_it_is_parsed(tmp_path, monkeypatch):
    monkeypatch.setattr(checker, "MAX_INPUT_BYTES", 1000)
    path = write_yaml(tmp_path, "wind.yaml", "position_m: [" + ", ".join(["0"] * 600) + "]\n")
    err = error_of(lambda: read_input(path))
    assert err.field is None and err.problem.startswith("cannot read file: larger than")


def test_a_file_that_is_not_utf8_is_one_clean_error(tmp_path):
    path = tmp_path / "line.yaml"
    path.write_bytes(b"line_id: x\nname: Besan\xe7on\n")   # Latin-1
    err = error_of(lambda: load_line(path))
    assert err.problem == "cannot read file: not UTF-8 text (byte 0xe7 on line 2, offset 22)"


def test_a_long_value_is_cut_in_the_message(tmp_path):
    data = dict(LINE, line_id=list(range(100_000)))
    err = error_of(lambda: load_line(write_yaml(tmp_path, "line.yaml", data)))
    assert err.field == "line_id" and err.problem.startswith("must be a non-empty string, got [0, 1, 2")
    data = dict(LINE, name="x" * 1_000_000)
    data[("k" * 10_000)] = 1
    err = error_of(lambda: load_line(write_yaml(tmp_path, "line.yaml", data)))
    assert err.field.startswith("kkkk") and "characters)" in err.field and "unknown key" in err.problem
    err = error_of(lambda: checker.Checker("f").number("z" * 5000, "k"))
    assert len(err.problem) < 300 and "zzz...zzz" in err.problem


# --- upper bounds on lengths, cars, steps, segments -----------------------------------------------

@pytest.mark.parametrize("kind, edit, field, fragment", [
    ("line", {"length_m": 1e12}, "length_m", "must be <= 1e+06"),
    ("line", {"length_m": math.inf}, "length_m", "must be finite"),
    ("train", {"cars": 100_000_000}, "cars", "must be <= 200"),
    ("train", {"cars": 1e8}, "cars", "must be an integer"),
    ("train", {"length_m": 1e9}, "length_m", "must be <= 5000"),
    ("journey", {"scheduled_running_time_s": 1e9}, "scheduled_running_time_s", "must be <= 86400"),
    ("command", {"segment_length_m": math.inf}, "segment_length_m", "must be finite"),
    ("command", {"segment_length_m": 1e12}, "segment_length_m", "must be <= 1e+06"),
    ("command", {"start_m": 1e15}, "start_m", "must be <= 1e+06"),
])
def test_upper_bounds_in_the_yaml_files(tmp_path, kind, edit, field, fragment):
    base = {"line": LINE, "train": TRAIN, "journey": yaml.safe_load(bundled.journey_path().read_text()),
            "command": {"start_m": 0, "segment_length_m": 200, "u": [1.0]}}[kind]
    loader = {"line": load_line, "train": load_train, "journey": load_journey, "command": load_command_file}[kind]
    path = write_yaml(tmp_path, f"{kind}.yaml", {**base, **edit})
    t0 = time.monotonic()
    err = error_of(lambda: loader(path))
    assert time.monotonic() - t0 < 5.0
    assert (err.source, err.field) == (str(path), field) and fragment in err.problem, str(err)


@pytest.mark.parametrize("kind, key, value, field, fragment", [
    ("track", "stops", {"unit": "m", "values": [0, 1e12]}, "stops.values[1]", "must be <= 1e+06"),
    ("train", "num coaches", {"unit": "-", "value": 1e8}, "num coaches.value", "must be <= 200"),
    ("train", "length", {"unit": "m", "value": 1e7}, "length.value", "must be <= 5000"),
])
def test_upper_bounds_in_ttobench_files(tmp_path, kind, key, value, field, fragment):
    src = {"track": TTO / "tracks" / "00_reference.json", "train": TTO / "trains" / "CH_Stadler_FLIRT_TPF.json"}
    data = json.loads(src[kind].read_text())
    data[key] = value
    path = tmp_path / f"{kind}.json"
    path.write_text(json.dumps(data))
    loader = load_ttobench_track if kind == "track" else load_ttobench_train
    err = error_of(lambda: loader(path))
    assert err.field == field and fragment in err.problem, str(err)


@pytest.mark.parametrize("dt", [0.0, -1.0, 1e-5, 20.0, math.nan, math.inf])
def test_the_simulator_refuses_a_time_step_out_of_range(dt):
    err = error_of(lambda: Simulator(flat_line(5000.0), simple_train(), dt_s=dt))
    assert (err.source, err.field) == (simulator.SOURCE, "dt_s") and "[0.001, 10] s" in err.problem


def test_the_simulator_bounds_the_steps_of_a_run_and_the_time_limit():
    cmd = SegmentCommand.constant(0.0, 5000.0, 1.0)
    fine = Simulator(flat_line(5000.0), simple_train(), dt_s=1e-3)
    err = error_of(lambda: fine.run(cmd, 0.0))   # 4 h at 1 ms: 14.4 million steps
    assert err.field == "dt_s" and "14400000 steps, more than 2000000" in err.problem
    assert fine.run(cmd, 0.0, time_limit_s=60.0).status in ("time_limit", "end_of_line")
    sim = Simulator(flat_line(5000.0), simple_train())
    for limit in (math.inf, math.nan):
        err = error_of(lambda: sim.run(cmd, 0.0, time_limit_s=limit))  # noqa: B023 - called at once
        assert err.field == "time_limit_s"
    err = error_of(lambda: Simulator(flat_line(5000.0), simple_train()).run(SegmentCommand(0.0, math.inf,
                                                                                           np.ones(2)), 0.0))
    assert err.field == "segment_length_m"


def test_the_simulator_refuses_lines_and_trains_beyond_the_bounds():
    """Built in code (not read from a file): the simulator checks what it gets."""
    err = error_of(lambda: Simulator(flat_line(1e12), simple_train()))
    assert err.field == "length_m" and "at most 1e+06 m" in err.problem
    err = error_of(lambda: Simulator(flat_line(5000.0), simple_train(cars=100_000_000)))
    assert err.field == "cars"
    err = error_of(lambda: Simulator(flat_line(5000.0), simple_train(length_m=math.inf)))
    assert err.field == "length_m"
    err = error_of(lambda: Simulator(flat_line(900_000.0), simple_train(), grid_step_m=0.01))
    assert err.field == "grid_step_m"


@pytest.mark.parametrize("changes, field, fragment", [
    ({"segment_length_m": math.inf}, "segment_length_m", "finite"),
    ({"segment_length_m": 10_000.0}, "segment_length_m", "longer than the line"),
    ({"segment_length_m": 1.0}, "segment_length_m", f"more than {MAX_SEGMENTS}"),
    ({"arrival_time_s": math.inf}, "arrival_time_s", "finite"),
    ({"arrival_time_s": 1e6}, "arrival_time_s", "more than 86400 s"),
    ({"start_speed_mps": math.nan}, "start_speed_mps", "finite"),
])
def test_a_journey_problem_refuses_unbounded_segments_and_times(changes, field, fragment):
    sim = Simulator(flat_line(5000.0), simple_train())
    kw = {"segment_length_m": 200.0, **changes}
    arrival = kw.pop("arrival_time_s", 300.0)
    err = error_of(lambda: JourneyProblem(sim, 0.0, 4000.0, arrival, **kw))
    assert err.field == field and fragment in err.problem, str(err)


# --- the command line: one line, exit 2 -----------------------------------------------------------

def _big_line(tmp_path):
    return write_yaml(tmp_path, "line.yaml", {**LINE, "length_m": 1e12})


def _many_cars(tmp_path):
    return write_yaml(tmp_path, "train.yaml", {**TRAIN, "cars": 100_000_000})


def _inf_command(tmp_path):
    return write_yaml(tmp_path, "cmd.yaml", "start_m: 51900\nsegment_length_m: .inf\nu: [1, 0]\n")


def _bomb(tmp_path):
    return write_yaml(tmp_path, "line.yaml", "line_id: x\n" + alias_bomb())


def _latin1(tmp_path):
    path = tmp_path / "train.yaml"
    path.write_bytes(b"train_id: x\nname: \xe9\n")
    return path


CLI_FAULTS = {
    "dt_zero": (lambda t: ["simulate", "--dt", "0"], "--dt: must be >= 0.001 s, got 0"),
    "dt_tiny": (lambda t: ["simulate", "--dt", "1e-5"], "--dt: must be >= 0.001 s, got 1e-05"),
    "dt_nan": (lambda t: ["simulate", "--dt", "nan"], "--dt: must be a finite number"),
    "dt_steps": (lambda t: ["simulate", "--dt", "0.002"], "--dt: 14400 s at a time step of 0.002 s is 7200000 steps"),
    "running_time_inf": (lambda t: ["simulate", "--running-time", "inf"], "--running-time: must be a finite number"),
    "running_time_zero": (lambda t: ["simulate", "--running-time", "0"], "--running-time: must be > 0 s"),
    "running_time_huge": (lambda t: ["simulate", "--running-time", "1e9"], "--running-time: must be <= 86400 s"),
    "line_length": (lambda t: ["simulate", "--line", str(_big_line(t))], "length_m: must be <= 1e+06, got 1e+12"),
    "cars": (lambda t: ["simulate", "--train", str(_many_cars(t))], "cars: must be <= 200, got 100000000"),
    "segment_inf": (lambda t: ["simulate", "--command", str(_inf_command(t))], "segment_length_m: must be finite"),
    "alias_bomb": (lambda t: ["simulate", "--line", str(_bomb(t))], "not valid YAML: aliases are not accepted"),
    "not_utf8": (lambda t: ["simulate", "--train", str(_latin1(t))], "cannot read file: not UTF-8 text"),
    "optimize_segment_inf": (lambda t: ["optimize", "--segment-length", "inf", "--out", str(t / "o")],
                             "--segment-length: must be a finite number"),
    "optimize_segment_zero": (lambda t: ["optimize", "--segment-length", "0", "--out", str(t / "o")],
                              "--segment-length: must be > 0 m"),
    "optimize_margin_inf": (lambda t: ["optimize", "--margin", "inf", "--out", str(t / "o")],
                            "--margin: must be a finite number"),
}


@pytest.mark.parametrize("case", sorted(CLI_FAULTS))
def test_each_unbounded_input_on_the_command_line_is_one_line_and_exit_2(tmp_path, capsys, case):
    argv, fragment = CLI_FAULTS[case]
    t0 = time.monotonic()
    code = main(argv(tmp_path))
    err = capsys.readouterr().err
    assert time.monotonic() - t0 < 60.0
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("train-advisory: error: "), err
    assert fragment in lines[0], err


def test_optimize_names_the_segment_length_that_makes_too_many_segments(tmp_path, capsys):
    code = main(["optimize", "--segment-length", "1", "--margin", "5", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and err.strip().splitlines() == [
        f"train-advisory: error: --segment-length: 1 m makes 79100 segments over 79100 m, more than {MAX_SEGMENTS}: "
        "use longer segments"], err
