"""Every kind of input file goes through the one checker: unknown keys, wrongly typed values and
unreadable files are one InputError naming the file, the key and the problem; the bundled files load."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
import yaml

from train_advisory.app.cli import main
from train_advisory.app.supervisor import load_stack
from train_advisory.calibration.report import load_settings
from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.io.checker import REQUIRED, Checker, Section, read_input
from train_advisory.io.command_file import load_command_file
from train_advisory.io.config_files import load_line, load_train
from train_advisory.io.journey_file import load_journey
from train_advisory.io.ttobench import load_ttobench_journey, load_ttobench_track, load_ttobench_train
from train_advisory.io.wind_file import load_wind
from train_advisory.planning.optimizer import OptimizerSettings

ROOT = Path(__file__).resolve().parents[2]
CONFIG = bundled.config_dir()
TTO = CONFIG / "ttobench"
SHARED_TTO = Path("/work/shared/ttobench")


def _yaml(path: Path):
    return yaml.safe_load(path.read_text())


def _json(path: Path):
    return json.loads(path.read_text())


WIND = {"position_m": [0, 1000], "along_track_mps": [1.0, -2.0]}
COMMAND = {"start_m": 51900, "segment_length_m": 200, "u": [0.5, -0.5]}
PLAN = {"line_id": "x", "train_id": "y", "segment_length_m": 200, "totals": {"energy_kwh": 1.0},
        "segments": [{"start_m": 0.0, "end_m": 200.0, "u": 1.0, "speed_mps": 0.0, "passing_time_s": 0.0,
                      "exit_speed_mps": 5.0, "exit_time_s": 30.0},
                     {"start_m": 200.0, "end_m": 400.0, "u": 0.0},
                     {"start_m": 400.0, "end_m": 450.0, "u": -1.0}]}

# kind -> (loader, a valid file's content, suffix)
KINDS = {
    "line": (load_line, _yaml(bundled.line_path("lgv_rhin_rhone_est")), ".yaml"),
    "train": (load_train, _yaml(bundled.train_path("tgv_dasye")), ".yaml"),
    "journey": (load_journey, _yaml(bundled.journey_path()), ".yaml"),
    "wind": (load_wind, WIND, ".yaml"),
    "wind_json": (load_wind, WIND, ".json"),
    "command": (load_command_file, COMMAND, ".yaml"),
    "plan_command": (load_command_file, PLAN, ".json"),
    "optimiser_settings": (OptimizerSettings.load, _yaml(CONFIG / "optimizer.yaml"), ".yaml"),
    "calibration_settings": (load_settings, _yaml(CONFIG / "calibration.yaml"), ".yaml"),
    "stack": (load_stack, _yaml(CONFIG / "stack" / "demo.yaml"), ".yaml"),
    "ttobench_track": (load_ttobench_track, _json(TTO / "tracks" / "00_reference_with_tunnels.json"), ".json"),
    "ttobench_train": (load_ttobench_train, _json(TTO / "trains" / "CH_Stadler_FLIRT_TPF.json"), ".json"),
    "ttobench_journey": (load_ttobench_journey, _json(TTO / "journeys" / "CH_StGallen_Wil_Journey_01.json"),
                         ".json"),
}


def _write(tmp_path: Path, kind: str, data) -> Path:
    suffix = KINDS[kind][2]
    path = tmp_path / f"{kind}{suffix}"
    if isinstance(data, str):
        path.write_text(data)
    else:
        path.write_text(json.dumps(data) if suffix == ".json" else yaml.safe_dump(data, sort_keys=False))
    return path


def _error(kind: str, path: Path) -> InputError:
    with pytest.raises(InputError) as info:
        KINDS[kind][0](path)
    err = info.value
    assert err.source == str(path), str(err)
    assert str(err).startswith(f"{path}: "), str(err)
    assert "\n" not in str(err), str(err)
    return err


def _edited(kind: str, edit):
    data = copy.deepcopy(KINDS[kind][1])
    edit(data)
    return data


def _set(*keys_and_value):
    """An edit setting data[k1][k2]... = value (list indices allowed; missing mappings are made)."""
    *keys, value = keys_and_value

    def edit(data):
        target = data
        for k in keys[:-1]:
            target = target.setdefault(k, {}) if isinstance(target, dict) else target[k]
        target[keys[-1]] = value
    return edit


def _drop(*keys):
    def edit(data):
        target = data
        for k in keys[:-1]:
            target = target[k]
        del target[keys[-1]]
    return edit


# --- the bundled files ---------------------------------------------------------------------------

BUNDLED = (
    [(load_line, p) for p in sorted((CONFIG / "lines").glob("*.yaml"))]
    + [(load_train, p) for p in sorted((CONFIG / "trains").glob("*.yaml"))]
    + [(load_journey, p) for p in sorted((CONFIG / "journeys").glob("*.yaml"))]
    + [(load_ttobench_journey, p) for p in sorted((CONFIG / "journeys").glob("*.json"))]
    + [(OptimizerSettings.load, CONFIG / "optimizer.yaml"), (load_settings, CONFIG / "calibration.yaml")]
    + [(load_stack, p) for p in [*sorted((CONFIG / "stack").glob("*.yaml")), ROOT / "docker" / "stack.yaml"]]
    + [(load_ttobench_track, p) for p in sorted((TTO / "tracks").glob("*.json"))]
    + [(load_ttobench_train, p) for p in sorted((TTO / "trains").glob("*.json"))]
    + [(load_ttobench_journey, p) for p in sorted((TTO / "journeys").glob("*.json"))]
)


@pytest.mark.parametrize("loader, path", BUNDLED, ids=[str(p.relative_to(ROOT)) for _, p in BUNDLED])
def test_every_bundled_file_loads(loader, path):
    assert loader(path) is not None


def test_the_bundled_settings_load_as_written():
    settings = OptimizerSettings.load(CONFIG / "optimizer.yaml")
    assert settings.popsize is None and settings.time_budget_s is None and settings.seed == 1
    assert [s.block_segments for s in settings.stages] == [10, 2]
    assert [s.diagonal for s in settings.stages] == [False, True]
    cal, search = load_settings(CONFIG / "calibration.yaml")
    assert cal.prior["b_eta"] == 0.05 and cal.bound_sd == 3.0 and search.max_effects == 3
    stack = load_stack(CONFIG / "stack" / "demo.yaml")
    assert [n.name for n in stack.nodes] == ["wind", "replanner", "rosbridge", "simulated_train"]
    assert stack.nodes[-1].exit_stack and not stack.nodes[-1].restart and stack.grace_s == 5.0


@pytest.mark.skipif(not SHARED_TTO.is_dir(), reason="no TTOBench checkout in /work/shared/ttobench")
@pytest.mark.parametrize("kind", ["tracks", "trains", "journeys"])
def test_every_ttobench_file_loads(kind):
    loader = {"tracks": load_ttobench_track, "trains": load_ttobench_train, "journeys": load_ttobench_journey}[kind]
    paths = sorted((SHARED_TTO / kind).glob("*.json"))
    assert paths
    for path in paths:
        assert loader(path) is not None, path


# --- unknown keys --------------------------------------------------------------------------------

UNKNOWN = {
    "line": [(["gradiants"], "gradiants")],
    "train": [(["davis", "d_n"], "davis.d_n"), (["effects", "tunnel_drag"], "effects.tunnel_drag")],
    "journey": [(["scheduled_runing_time_s"], "scheduled_runing_time_s")],
    "wind": [(["along_track_kmh"], "along_track_kmh")],
    "wind_json": [(["speed"], "speed")],
    "command": [(["segment_lenght_m"], "segment_lenght_m")],
    "plan_command": [(["segmnets_count"], "segmnets_count"), (["segments", 1, "uu"], "segments[1].uu")],
    "optimiser_settings": [(["pop_size"], "pop_size"), (["stages", 1, "sigma_0"], "stages[1].sigma_0")],
    "calibration_settings": [(["identification", "prior", "e_n"], "identification.prior.e_n"),
                             (["effects", "max_effect"], "effects.max_effect"), (["search"], "search")],
    "stack": [(["nodes", 0, "restrat"], "nodes[0].restrat"), (["graceful_s"], "graceful_s")],
    "ttobench_track": [(["speed limit"], "speed limit"), (["altitude", "units"], "altitude.units"),
                       (["tunnels", "units", "height"], "tunnels.units.height"),
                       (["ETCS braking data", "K_xyz"], "ETCS braking data.K_xyz")],
    "ttobench_train": [(["max jerk"], "max jerk"), (["mass", "uncertainty"], "mass.uncertainty"),
                       (["ETCS braking data", "T_xyz"], "ETCS braking data.T_xyz")],
    "ttobench_journey": [(["timing point"], "timing point"), (["timing points", "unit"], "timing points.unit")],
}
UNKNOWN_CASES = [(kind, keys, field) for kind, cases in UNKNOWN.items() for keys, field in cases]


@pytest.mark.parametrize("kind, keys, field", UNKNOWN_CASES, ids=[f"{k}:{f}" for k, _, f in UNKNOWN_CASES])
def test_an_unknown_key_is_an_error_naming_the_file_and_the_key(tmp_path, kind, keys, field):
    err = _error(kind, _write(tmp_path, kind, _edited(kind, _set(*keys, 1))))
    assert err.field == field, str(err)
    assert "unknown key" in err.problem and "allowed: " in err.problem, str(err)


def test_the_unknown_key_message_lists_the_allowed_keys(tmp_path):
    err = _error("optimiser_settings", _write(tmp_path, "optimiser_settings",
                                              _edited("optimiser_settings", _set("time_budget", 5))))
    assert err.problem == ("unknown key at top level (allowed: driveability, popsize, seed, stages, time_budget_s, "
                           "tol_sigma)")


def test_optimiser_settings_that_say_phases_for_the_stages_are_refused(tmp_path):
    """The CMA-ES stages are ``stages:``; ``phases:`` (the driving phases' word) is an unknown key."""
    data = _edited("optimiser_settings", lambda d: d.update(phases=d.pop("stages")))
    err = _error("optimiser_settings", _write(tmp_path, "optimiser_settings", data))
    assert err.field == "phases" and err.problem.startswith("unknown key at top level"), str(err)
    assert "stages" in err.problem, str(err)


def test_documentation_keys_and_ttobench_keys_we_ignore_are_accepted(tmp_path):
    data = _edited("stack", _set("notes", "the demo"))
    data["nodes"][0]["description"] = "the forecast"
    assert load_stack(_write(tmp_path, "stack", data)).nodes[0].name == "wind"
    train = _edited("ttobench_train", _set("num seats", {"unit": "-", "value": 300}))
    assert "ETCS braking data" in train
    assert load_ttobench_train(_write(tmp_path, "ttobench_train", train)).cars == 4
    track = _edited("ttobench_track", _set("ETCS braking data", {"M_NVAVADH": {"unit": "-", "value": 0},
                                                                 "Kt_int": {"unit": "-", "value": 1.15}}))
    track["metadata"]["anything"] = "metadata is free-form"
    assert load_ttobench_track(_write(tmp_path, "ttobench_track", track)).length_m == track["stops"]["values"][-1]
    level = _edited("ttobench_track", _drop("gradients"))   # optional in the format: a level track
    assert load_ttobench_track(_write(tmp_path, "ttobench_track", level)).gradients(1000.0) == 0.0


def test_a_yaml_key_that_is_not_a_string_is_reported_not_a_crash(tmp_path):
    path = _write(tmp_path, "stack", "nodes:\n  - {name: a, command: [x]}\ntrue: 1\n")   # a bool key
    err = _error("stack", path)
    assert err.field == "True" and "unknown key" in err.problem
    path = _write(tmp_path, "stack", "nodes:\n  - {name: a, command: [x]}\non: true\n")   # YAML 1.2: "on" is a string
    err = _error("stack", path)
    assert err.field == "on" and "unknown key" in err.problem


# --- wrongly typed or out-of-range values --------------------------------------------------------

BAD_VALUES = [
    ("line", _set("length_m", "long"), "length_m", "must be a number"),
    ("line", _set("name", 7), "name", "must be a string"),
    ("train", _set("cars", 2.5), "cars", "must be an integer"),
    ("train", _set("name", ["TGV"]), "name", "must be a string"),
    ("journey", _set("journey_id", 5), "journey_id", "must be a non-empty string"),
    ("journey", _set("from", [1, 2]), "from", "station name or a position"),
    ("journey", _set("to", -5.0), "to", "must be >= 0"),
    ("journey", _set("scheduled_running_time_s", "19 min"), "scheduled_running_time_s", "must be a number"),
    ("wind", _set("position_m", "0, 1000"), "position_m", "must be a list of numbers"),
    ("wind", _set("along_track_mps", [1.0, True]), "along_track_mps[1]", "list of numbers"),
    ("wind_json", _set("position_m", [0, None]), "position_m[1]", "list of numbers"),
    ("wind", _set("header", "today"), "header", "must be a mapping"),
    ("command", _set("u", "full"), "u", "must be a non-empty list of numbers"),
    ("command", _set("u", []), "u", "must be a non-empty list of numbers"),
    ("command", _set("u", [0.5, -1.5]), "u[1]", "within [-1, 1]"),
    ("command", _set("start_m", "zero"), "start_m", "must be a number"),
    ("command", _set("start_m", -10), "start_m", "must be >= 0"),
    ("plan_command", _set("segments", 1, "u", "coast"), "segments[1].u", "must be a number"),
    ("plan_command", _set("segments", 1, "u", 2.0), "segments[1].u", "within [-1, 1]"),
    ("plan_command", _set("segments", 1, "start_m", 250.0), "segments[1].start_m", "contiguous"),
    ("plan_command", _set("segments", 0, "end_m", 150.0), "segments[1].start_m", "contiguous"),
    ("plan_command", _set("segments", 1, "end_m", 300.0), "segments[1]", "equal segments"),
    ("plan_command", _set("segments", []), "segments", "non-empty list of segments"),
    ("plan_command", _set("segments", 0, "oops"), "segments[0]", "must be a mapping"),
    ("plan_command", _set("totals", [1]), "totals", "must be a mapping"),
    ("optimiser_settings", _set("popsize", 1), "popsize", "must be >= 2"),
    ("optimiser_settings", _set("popsize", 3.5), "popsize", "must be an integer"),
    ("optimiser_settings", _set("popsize", "big"), "popsize", "integer >= 2, null or auto"),
    ("optimiser_settings", _set("popsize", True), "popsize", "must be an integer"),
    ("optimiser_settings", _set("time_budget_s", 0), "time_budget_s", "must be > 0"),
    ("optimiser_settings", _set("time_budget_s", "1 min"), "time_budget_s", "must be a number"),
    ("optimiser_settings", _set("tol_sigma", -1e-3), "tol_sigma", "must be > 0"),
    ("optimiser_settings", _set("seed", 1.5), "seed", "must be an integer"),
    ("optimiser_settings", _set("stages", []), "stages", "non-empty list of stages"),
    ("optimiser_settings", _set("stages", {"block_segments": 2}), "stages", "non-empty list of stages"),
    ("optimiser_settings", _set("stages", 0, "oops"), "stages[0]", "must be a mapping"),
    ("optimiser_settings", _set("stages", 0, "diagonal", "yes"), "stages[0].diagonal", "must be true or false"),
    ("optimiser_settings", _set("stages", 1, "block_segments", 0), "stages[1].block_segments", "must be >= 1"),
    ("optimiser_settings", _set("stages", 1, "block_segments", 2.0), "stages[1].block_segments", "integer"),
    ("optimiser_settings", _set("stages", 0, "sigma0", -0.1), "stages[0].sigma0", "must be > 0"),
    ("optimiser_settings", _set("stages", 0, "max_iterations", "300"), "stages[0].max_iterations", "integer"),
    ("optimiser_settings", _drop("stages", 1, "max_iterations"), "stages[1].max_iterations", "missing key"),
    ("calibration_settings", _set("identification", "prior", "a_n", "big"), "identification.prior.a_n",
     "must be a number"),
    ("calibration_settings", _set("identification", "bound_sd", 0), "identification.bound_sd", "must be > 0"),
    ("calibration_settings", _set("effects", "max_effects", 1.5), "effects.max_effects", "must be an integer"),
    ("calibration_settings", _set("effects", "min_reduction_pct", 120), "effects.min_reduction_pct", "<= 100"),
    ("calibration_settings", _set("identification", [1, 2]), "identification", "must be a mapping"),
    ("stack", _set("nodes", 0, "restart", "yes"), "nodes[0].restart", "must be true or false"),
    ("stack", _set("nodes", 3, "exit_stack", 1), "nodes[3].exit_stack", "must be true or false"),
    ("stack", _set("nodes", 1, "command", ["train-advisory-replanner", 42]), "nodes[1].command[1]",
     "list of strings"),
    ("stack", _set("nodes", 1, "command", []), "nodes[1].command", "must be a non-empty list of strings"),
    ("stack", _set("nodes", 2, "name", ""), "nodes[2].name", "must be a non-empty string"),
    ("stack", _drop("nodes", 2, "name"), "nodes[2].name", "missing key"),
    ("stack", _set("nodes", 2, "name", "wind"), "nodes[2].name", "duplicate node name 'wind'"),
    ("stack", _set("nodes", "wind"), "nodes", "must be a non-empty list of nodes"),
    ("stack", _set("grace_s", "5 s"), "grace_s", "must be a number"),
    ("stack", _set("grace_s", -1), "grace_s", "must be >= 0"),
    ("stack", _set("env", ["ROS_DOMAIN_ID=42"]), "env", "must be a mapping"),
    ("stack", _set("env", {"ROS_DOMAIN_ID": 42}), "env.ROS_DOMAIN_ID", "must be a string"),
    ("ttobench_track", _set("stops", "values", [0, "end"]), "stops.values[1]", "list of numbers"),
    ("ttobench_track", _set("stops", "unit", "mi"), "stops.unit", "unknown unit 'mi' for a length: give one of m, km"),
    ("ttobench_track", _set("speed limits", "values", 0, 1, "fast"), "speed limits.values[0][1]",
     "must be a number"),
    ("ttobench_track", _set("speed limits", "values", 0, [0.0]), "speed limits.values[0]", "list of 2 values"),
    ("ttobench_track", _set("tunnels", "values", 0, 2, 0), "tunnels.values[0][2]", "must be > 0"),
    ("ttobench_track", _set("altitude", "value", "high"), "altitude.value", "must be a finite number"),
    ("ttobench_track", _set("speed limits", "units", "velocity", "mph"), "speed limits.units.velocity",
     "give one of m/s, km/h"),
    ("ttobench_track", _set("metadata", "id", 7), "metadata.id", "must be a non-empty string"),
    ("ttobench_track", _set("ETCS braking data", "on"), "ETCS braking data", "must be a mapping"),
    ("ttobench_train", _set("mass", "value", -5), "mass.value", "must be > 0"),
    ("ttobench_train", _set("mass", "unit", "lb"), "mass.unit", "unknown unit 'lb' for a mass: give one of kg, t"),
    ("ttobench_train", _set("num coaches", "value", 2.5), "num coaches.value", "whole number"),
    ("ttobench_train", _set("max speed", 160), "max speed", "must be a mapping"),
    ("ttobench_train", _set("rolling resistance r1", "value", -0.01), "rolling resistance r1.value",
     "must be >= 0"),
    ("ttobench_train", _set("tunnel resistance", "values", 0, 0, "big"), "tunnel resistance.values[0][0]",
     "must be a number"),
    ("ttobench_journey", _set("metadata", "associated track", ["CH"]), "metadata.associated track",
     "must be a non-empty string"),
    ("ttobench_journey", _set("timing points", "values", 1, [12500, 480, 540, 10]), "timing points.values[1]",
     "list of 5 values"),
    ("ttobench_journey", _set("timing points", "values", 1, 3, "slow"), "timing points.values[1][3]",
     "must be a number or null"),
    ("ttobench_journey", _set("timing points", "values", 1, 4, 5), "timing points.values[1]",
     "upper speed 5 km/h is under lower 10 km/h"),
]


@pytest.mark.parametrize("kind, edit, field, fragment", BAD_VALUES,
                         ids=[f"{c[0]}:{c[2]}:{c[3]}" for c in BAD_VALUES])
def test_a_bad_value_names_the_key_and_the_problem(tmp_path, kind, edit, field, fragment):
    err = _error(kind, _write(tmp_path, kind, _edited(kind, edit)))
    assert err.field == field, str(err)
    assert fragment in err.problem, str(err)


def test_null_counts_as_absent_and_auto_is_the_default_population(tmp_path):
    data = _edited("optimiser_settings", _set("popsize", "auto"))
    data.update(time_budget_s=None, tol_sigma=None, seed=None)
    settings = OptimizerSettings.load(_write(tmp_path, "optimiser_settings", data))
    assert (settings.popsize, settings.time_budget_s, settings.tol_sigma, settings.seed) == (None, None, 1e-3, 1)
    data.update(popsize=12, time_budget_s=2.5)
    settings = OptimizerSettings.load(_write(tmp_path, "optimiser_settings", data))
    assert (settings.popsize, settings.time_budget_s) == (12, 2.5)
    assert load_settings(_write(tmp_path, "calibration_settings", {"effects": None})) == load_settings(
        _write(tmp_path, "calibration_settings", {"identification": {"prior": {}}}))


def test_the_stack_env_and_a_plan_load(tmp_path):
    data = _edited("stack", _set("env", {"ROS_DOMAIN_ID": "42"}))
    data["grace_s"] = 1
    config = load_stack(_write(tmp_path, "stack", data))
    assert config.env == {"ROS_DOMAIN_ID": "42"} and config.grace_s == 1.0
    command = load_command_file(_write(tmp_path, "plan_command", PLAN))
    assert (command.start_m, command.segment_length_m, list(command.u)) == (0.0, 200.0, [1.0, 0.0, -1.0])


# --- unreadable and unparseable files ------------------------------------------------------------

BROKEN = {".yaml": ("nodes: [\n", "not valid YAML"), ".json": ('{"stops": [1, 2,', "not valid JSON")}
TOP_LIST = {".yaml": "- 1\n- 2\n", ".json": "[1, 2]"}


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_an_unreadable_or_unparseable_file_is_one_clean_error(tmp_path, kind):
    suffix = KINDS[kind][2]
    err = _error(kind, tmp_path / f"missing{suffix}")
    assert err.field is None and err.problem.startswith("cannot read file: "), str(err)
    folder = tmp_path / f"folder{suffix}"
    folder.mkdir()
    assert _error(kind, folder).problem.startswith("cannot read file: ")
    text, fragment = BROKEN[suffix]
    err = _error(kind, _write(tmp_path, kind, text))
    assert err.field is None and err.problem.startswith(fragment), str(err)
    for empty in ("", "\n  \n", "# only a comment\n" if suffix == ".yaml" else " "):
        err = _error(kind, _write(tmp_path, kind, empty))
        assert (err.field, err.problem) == ("top level", "file is empty"), str(err)
    err = _error(kind, _write(tmp_path, kind, TOP_LIST[suffix]))
    assert (err.field, err.problem) == ("top level", "must be a mapping, got list"), str(err)


def test_a_file_that_is_not_text_cannot_be_read(tmp_path):
    path = tmp_path / "wind.yaml"
    path.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(InputError, match="cannot read file"):
        load_wind(path)


# --- the command line: exit status 2 and one line ------------------------------------------------

FLIRT = str(TTO / "trains" / "CH_Stadler_FLIRT_TPF.json")
TWO_LEGS = str(CONFIG / "journeys" / "stgallen_wil_two_legs.json")

CLI_CASES = {
    "stack": ("stack.yaml", "nodes:\n  - {name: a, command: [x], restrat: true}\n",
              lambda p, out: ["stack", "--config", p], "nodes[0].restrat: unknown key"),
    "calibration_settings": ("calibration.yaml", "effects: {max_effects: many}\n",
                             lambda p, out: ["calibrate", "--runs", "no_such_bag", "--settings", p, "--out", out],
                             "effects.max_effects: must be an integer"),
    "optimiser_settings": ("optimizer.yaml", "popsize: 8\ntime_budget_s: 10\nphase: []\n",
                           lambda p, out: ["optimize", "--journey", TWO_LEGS, "--train", FLIRT, "--settings", p,
                                           "--out", out], "phase: unknown key"),
    "journey": ("journey.yaml", "journey_id: j\nline_id: l\ntrain_id: t\nfrom: 0\nto: 5\nvia: x\n",
                lambda p, out: ["simulate", "--journey", p], "via: unknown key"),
    "wind": ("wind.json", '{"position_m": [0], "along_track_mps": [1], "gust_mps": [3]}',
             lambda p, out: ["simulate", "--wind", p], "gust_mps: unknown key"),
    "command": ("cmd.yaml", "start_m: 51900\nsegment_length_m: 200\nu: [1, x]\n",
                lambda p, out: ["simulate", "--command", p], "u[1]: must be a list of numbers"),
    "line": ("line.yaml", "line_id: [\n", lambda p, out: ["simulate", "--line", p], "not valid YAML"),
    "train": ("train.yaml", "", lambda p, out: ["simulate", "--train", p], "top level: file is empty"),
    "ttobench_track": ("track.json", '{"stops": {"unit": "m", "values": [0, 1000]}, "sped limits": {}}',
                       lambda p, out: ["simulate", "--line", p], "sped limits: unknown key"),
}


@pytest.mark.parametrize("case", sorted(CLI_CASES))
def test_the_cli_refuses_a_bad_file_with_exit_2_and_one_line(tmp_path, capsys, case):
    name, text, argv, fragment = CLI_CASES[case]
    path = tmp_path / name
    path.write_text(text)
    code = main(argv(str(path), str(tmp_path / "out")))
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"train-advisory: error: {path}: "), err
    assert fragment in lines[0], err


def test_the_cli_names_a_missing_settings_file(tmp_path, capsys):
    missing = tmp_path / "nowhere.yaml"
    code = main(["stack", "--config", str(missing)])
    err = capsys.readouterr().err
    assert code == 2 and err.strip() == f"train-advisory: error: {missing}: cannot read file: No such file or directory"


# --- the checker itself --------------------------------------------------------------------------

def test_the_checker_accessors():
    check = Checker("f.yaml")
    top = check.section({"a": 1, "b": None, "c": [1, 2.5], "d": {"x": "y"}, "e": "red", "f": False}, "",
                        {"a", "b", "c", "d", "e", "f"})
    assert top.integer("a", minimum=1) == 1 and top.number("a") == 1.0
    assert top.number("b", 3.0) == 3.0 and top.number("b", None) is None and top.integer("missing", 7) == 7
    assert top.numbers("c", nonempty=True, maximum=3) == [1.0, 2.5]
    assert top.string_map("d") == {"x": "y"} and top.section("d", {"x"}).string("x") == "y"
    assert top.choice("e", ("red", "green")) == "red" and top.boolean("f") is False
    assert top.section("nothing", {"x"}, required=False).number("x", 2.0) == 2.0
    assert top.sections("nothing", {"x"}, []) == []
    assert isinstance(top, Section) and repr(REQUIRED) == "REQUIRED"
    for call, field, problem in [
        (lambda: top.number("b"), "b", "missing key"),
        (lambda: top.choice("e", ("green", "blue")), "e", "must be one of green, blue, got 'red'"),
        (lambda: top.boolean("a"), "a", "must be true or false, got int 1"),
        (lambda: top.integer("a", maximum=0), "a", "must be <= 0, got 1"),
        (lambda: top.number("f"), "f", "must be a number, got bool False"),
        (lambda: top.section("d", {"z"}), "d.x", "unknown key at d (allowed: z)"),
        (lambda: top.section("d", None).section("x", None), "d.x", "must be a mapping, got str"),
        (lambda: check.section([], "", {"a"}), "top level", "must be a mapping, got list"),
    ]:
        with pytest.raises(InputError) as info:
            call()
        assert (info.value.source, info.value.field, info.value.problem) == ("f.yaml", field, problem)


def test_read_input_chooses_the_parser_by_suffix(tmp_path):
    (tmp_path / "a.json").write_text('{"x": 1}')
    (tmp_path / "a.yaml").write_text("x: 1  # a comment\n")
    assert read_input(tmp_path / "a.json")[0] == read_input(tmp_path / "a.yaml")[0] == {"x": 1}
    (tmp_path / "b.json").write_text("x: 1\n")   # YAML, not JSON
    with pytest.raises(InputError, match="not valid JSON"):
        read_input(tmp_path / "b.json")
    data, check = read_input(tmp_path / "b.json", "yaml")
    assert data == {"x": 1} and check.source == str(tmp_path / "b.json")
