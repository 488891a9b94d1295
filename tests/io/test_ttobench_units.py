"""All of TTOBench: every vendored TTOBench v1.5 file loads; the same train,
track and journey written in any of the units TTOBench's validators accept load to the same SI
model; the optional fields take TTOBench's defaults; ETCS braking data is checked and reported as
ignored; a unit, a missing field or a value TTOBench would refuse is an InputError naming the file
and the field."""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
import pytest

from train_advisory.errors import InputError
from train_advisory.io.resources import config_dir
from train_advisory.io.ttobench import load_ttobench_journey, load_ttobench_track, load_ttobench_train
from train_advisory.io.ttobench_units import UNITS
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.sim.simulator import Simulator

TTOBENCH = config_dir() / "ttobench"
SHARED = Path(__file__).resolve().parents[3] / "shared" / "ttobench"   # ../shared beside the clone, if any
LOADERS = {"tracks": load_ttobench_track, "trains": load_ttobench_train, "journeys": load_ttobench_journey}
VENDORED = sorted(TTOBENCH.glob("*/*.json"))
FLIRT = TTOBENCH / "trains" / "CH_Stadler_FLIRT_TPF.json"
SUBWAY = TTOBENCH / "trains" / "CN_Beijing_Subway.json"
STGALLEN = TTOBENCH / "tracks" / "CH_StGallen_Wil.json"
TUNNELS = TTOBENCH / "tracks" / "00_reference_with_tunnels.json"
JOURNEY = TTOBENCH / "journeys" / "CH_StGallen_Wil_Journey_01.json"
LOGGER = "train_advisory.io.ttobench"

# SI per unit, typed out here (not taken from the loader's table) so the two check each other
SI = {"m": 1.0, "km": 1000.0, "kg": 1.0, "t": 1000.0, "m/s": 1.0, "km/h": 1 / 3.6, "N": 1.0, "kN": 1000.0,
      "W": 1.0, "kW": 1000.0, "MW": 1e6, "-": 1.0, "%": 0.01, "N/(m/s)": 1.0, "kN/(m/s)": 1000.0,
      "kN/(km/h)": 3600.0, "N/(m/s)^2": 1.0, "kN/(m/s)^2": 1000.0, "kN/(km/h)^2": 12960.0, "kg/m": 1.0}


def _write(tmp_path: Path, name: str, data) -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def _raw(path: Path) -> dict:
    return json.loads(path.read_text())


def _numbers(obj, out=None) -> list:
    """Every number and string of a model object, in order (``source`` left out): what two loads of
    the same data in other units must agree on."""
    out = [] if out is None else out
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            if f.name != "source":
                _numbers(getattr(obj, f.name), out)
    elif isinstance(obj, (tuple, list)):
        for item in obj:
            _numbers(item, out)
    elif isinstance(obj, np.ndarray):
        out.extend(float(x) for x in obj.ravel())
    else:
        out.append(obj)
    return out


def _same_model(a, b):
    xs, ys = _numbers(a), _numbers(b)
    assert len(xs) == len(ys)
    for x, y in zip(xs, ys):
        if isinstance(x, float) and isinstance(y, float):
            assert y == pytest.approx(x, rel=1e-12, abs=1e-12)
        else:
            assert x == y


def _rescale(entry: dict, unit: str) -> None:
    """``{"unit", "value"}`` rewritten in ``unit`` (same physical value)."""
    entry["value"] = entry["value"] * SI[entry["unit"]] / SI[unit]
    entry["unit"] = unit


def _rescale_rows(entry: dict, column: str, unit: str) -> None:
    """One column of ``{"units", "values"}`` rewritten in ``unit`` (numbers only; "infinity" stays)."""
    j = list(entry["units"]).index(column)
    k = SI[entry["units"][column]] / SI[unit]
    for row in entry["values"]:
        if isinstance(row[j], (int, float)):
            row[j] = row[j] * k
    entry["units"][column] = unit


# --- every file of TTOBench v1.5 is vendored and loads --------------------------------------------

@pytest.mark.skipif(not SHARED.is_dir(), reason="no TTOBench checkout in ../shared/ttobench")
def test_every_ttobench_v1_5_file_is_vendored_unchanged():
    shared = sorted(p.relative_to(SHARED) for p in SHARED.glob("*/*.json"))
    assert shared
    for rel in shared:
        assert (TTOBENCH / rel).read_bytes() == (SHARED / rel).read_bytes(), rel
    assert (TTOBENCH / "LICENSE").read_text() == (SHARED / "LICENSE").read_text()


def test_the_vendored_copy_has_its_licence_and_every_kind():
    assert "BSD 2-Clause License" in (TTOBENCH / "LICENSE").read_text()
    assert {p.parent.name for p in VENDORED} == set(LOADERS)
    assert len([p for p in VENDORED if p.parent.name == "tracks"]) == 14


@pytest.mark.parametrize("path", VENDORED, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_every_vendored_ttobench_file_loads(path):
    model = LOADERS[path.parent.name](path)
    assert model.source == str(path)
    raw = _raw(path)
    if path.parent.name == "tracks":
        assert model.line_id == raw["metadata"]["id"]
        assert model.length_m == raw["stops"]["values"][-1]
    elif path.parent.name == "trains":
        assert model.train_id == raw["metadata"]["id"] and model.mass_kg == raw["mass"]["value"]
    else:
        assert model.track_id == raw["metadata"]["associated track"] and model.legs


# --- unit variants -------------------------------------------------------------------------------

TRAIN_VARIANTS = {
    "SI": {"mass": "kg", "length": "m", "rho": "-", "max traction power": "W", "max reg braking power": "W",
           "max traction force": "N", "max reg braking force": "N", "max pn braking force": "N", "max speed": "m/s",
           "rolling resistance r0": "N", "rolling resistance r1": "N/(m/s)", "rolling resistance r2": "N/(m/s)^2",
           "efficiency traction": "-", "efficiency reg brake": "-", "tunnel": "N/(m/s)^2", "etcs v": "km/h",
           "etcs u": "-"},
    "big": {"mass": "t", "length": "km", "rho": "%", "max traction power": "MW", "max reg braking power": "MW",
            "max traction force": "kN", "max reg braking force": "kN", "max pn braking force": "kN",
            "max speed": "km/h", "rolling resistance r0": "kN", "rolling resistance r1": "kN/(m/s)",
            "rolling resistance r2": "kN/(m/s)^2", "efficiency traction": "%", "efficiency reg brake": "-",
            "tunnel": "kg/m", "etcs v": "m/s", "etcs u": "%"},
    "mixed": {"mass": "t", "max traction power": "kW", "max reg braking power": "MW", "max traction force": "N",
              "rolling resistance r1": "kN/(km/h)", "rolling resistance r2": "kN/(km/h)^2", "tunnel": "kN/(km/h)^2"},
}


def _train_in(raw: dict, units: dict) -> dict:
    data = copy.deepcopy(raw)
    for key, unit in units.items():
        if key in data:
            _rescale(data[key], unit)
    if "tunnel" in units and "tunnel resistance" in data:
        _rescale_rows(data["tunnel resistance"], "coefficient", units["tunnel"])
    etcs = data.get("ETCS braking data")
    if etcs and "etcs v" in units:
        for curve in ("A_brake_emergency", "A_brake_service"):
            _rescale_rows(etcs[curve], "velocity", units["etcs v"])
        _rescale(etcs["v_uncertainty"], units["etcs u"])
    return data


@pytest.mark.parametrize("variant", sorted(TRAIN_VARIANTS))
@pytest.mark.parametrize("source", [FLIRT, SUBWAY], ids=lambda p: p.stem)
def test_a_train_in_other_units_loads_to_the_same_si_values(tmp_path, source, variant):
    data = _train_in(_raw(source), TRAIN_VARIANTS[variant])
    assert data != _raw(source)
    _same_model(load_ttobench_train(source), load_ttobench_train(_write(tmp_path, source.name, data)))


def test_the_train_units_convert_as_written():
    """The "big" FLIRT by hand: t, km, %, MW, kN/(m/s), kN/(m/s)^2, kg/m."""
    raw = _raw(FLIRT)
    train = load_ttobench_train(FLIRT)
    assert train.mass_kg == 122_000.0 and train.length_m == 58.6 and train.rotating_mass_factor == 1.1
    assert train.traction.max_power_w == 2.6e6 and train.max_speed_mps == pytest.approx(160 / 3.6)
    assert train.davis.b_n_per_mps == pytest.approx(raw["rolling resistance r1"]["value"] * 3600.0)
    assert train.davis.c_n_per_mps2 == pytest.approx(raw["rolling resistance r2"]["value"] * 12960.0)
    assert train.tunnel_resistance[0].c_n_per_mps2 == pytest.approx(0.0011698 * 12960.0)


def _track_in(raw: dict, position: str, speed: str) -> dict:
    data = copy.deepcopy(raw)
    if "altitude" in data:
        _rescale(data["altitude"], position)
    k = SI[data["stops"]["unit"]] / SI[position]
    data["stops"] = {"unit": position, "values": [v * k for v in data["stops"]["values"]]}
    for key in ("speed limits", "gradients", "curvatures", "tunnels"):
        if key in data:
            for column, unit in data[key]["units"].items():
                if unit in ("m", "km"):
                    _rescale_rows(data[key], column, position)
    _rescale_rows(data["speed limits"], "velocity", speed)
    return data


TRACKS = sorted((TTOBENCH / "tracks").glob("*.json"))


@pytest.mark.parametrize("position, speed", [("km", "m/s"), ("km", "km/h"), ("m", "m/s")])
@pytest.mark.parametrize("source", TRACKS, ids=lambda p: p.stem)
def test_a_track_in_other_units_loads_to_the_same_si_values(tmp_path, source, position, speed):
    data = _track_in(_raw(source), position, speed)
    _same_model(load_ttobench_track(source), load_ttobench_track(_write(tmp_path, source.name, data)))


def test_a_track_in_km_keeps_its_clothoids_and_tunnels(tmp_path):
    line = load_ttobench_track(_write(tmp_path, "StGallen.json", _track_in(_raw(STGALLEN), "km", "m/s")))
    k = line.curvature_per_m(np.array([49.6, 87.6]))
    assert k[0] == pytest.approx(1 / 502.0) and k[1] == pytest.approx(0.5 * (1 / 502.0 + 1 / 3570.0), rel=1e-3)
    assert line.start_altitude_m == pytest.approx(675.2)
    line = load_ttobench_track(_write(tmp_path, "tunnels.json", _track_in(_raw(TUNNELS), "km", "m/s")))
    assert (line.tunnels[0].start_m, line.tunnels[0].end_m) == pytest.approx((7000.0, 8050.0))


@pytest.mark.parametrize("position, speed", [("km", "m/s"), ("km", "km/h"), ("m", "m/s")])
def test_a_journey_in_other_units_loads_to_the_same_si_values(tmp_path, position, speed):
    data = _raw(JOURNEY)
    tp = data["timing points"]
    _rescale_rows(tp, "position", position)
    _rescale_rows(tp, "lower speed constraint", speed)
    _rescale_rows(tp, "upper speed constraint", speed)
    _same_model(load_ttobench_journey(JOURNEY), load_ttobench_journey(_write(tmp_path, JOURNEY.name, data)))


def test_a_ttobench_pair_in_other_units_runs_the_same(tmp_path):
    """Minimum time over the tunnel track with the FLIRT, as bundled and in km, m/s, t, MW, kg/m."""
    track = _write(tmp_path, "track.json", _track_in(_raw(TUNNELS), "km", "m/s"))
    train = _write(tmp_path, "train.json", _train_in(_raw(FLIRT), TRAIN_VARIANTS["big"]))
    runs = []
    for line, vehicle in ((TUNNELS, FLIRT), (track, train)):
        sim = Simulator(load_ttobench_track(line), load_ttobench_train(vehicle))
        runs.append(minimum_time_run(sim, 0.0, 8500.0).trajectory)
    assert runs[0].status == runs[1].status == "stopped"
    assert runs[1].running_time_s == pytest.approx(runs[0].running_time_s, rel=1e-9)
    assert runs[1].net_energy_j == pytest.approx(runs[0].net_energy_j, rel=1e-9)


def test_the_unit_table_is_the_ttobench_validators_list():
    """Exactly the units of TTOBench v1.5's validators (utils/validate_*.py), per quantity."""
    assert {q: set(u) for q, u in UNITS.items()} == {
        "length": {"m", "km"}, "mass": {"kg", "t"}, "speed": {"m/s", "km/h"}, "force": {"N", "kN"},
        "power": {"W", "kW", "MW"}, "acceleration": {"m/s^2"}, "time": {"s"}, "area": {"m^2"},
        "gradient": {"permil"}, "fraction": {"-", "%"}, "count": {"-"}, "factor": {"-"},
        "linear resistance": {"N/(m/s)", "kN/(m/s)", "kN/(km/h)"},
        "quadratic resistance": {"N/(m/s)^2", "kN/(m/s)^2", "kN/(km/h)^2"},
        "tunnel resistance": {"N/(m/s)^2", "kN/(km/h)^2", "kg/m"}}
    for units in UNITS.values():
        for unit, factor in units.items():
            if unit in SI:
                assert factor == pytest.approx(SI[unit], rel=1e-15), unit


# --- optional fields and their defaults ----------------------------------------------------------

TRAIN_OPTIONAL = ["rho", "num seats", "num coaches", "length", "max pn braking force", "max acceleration",
                  "max deceleration", "efficiency traction", "efficiency reg brake", "tunnel resistance",
                  "ETCS braking data"]


def test_a_train_with_only_the_required_fields_takes_the_ttobench_defaults(tmp_path):
    data = {k: v for k, v in _raw(FLIRT).items() if k not in TRAIN_OPTIONAL}
    train = load_ttobench_train(_write(tmp_path, "bare.json", data))
    assert train.rotating_mass_factor == 1.0                      # rho omitted: total mass = mass
    assert train.pneumatic_brake_force_n == 0.0                   # pn braking omitted: 0
    assert train.traction.max_force_n == 200e3                    # no acceleration cap
    assert train.electric_brake.max_force_n == 200e3              # no deceleration cap
    assert (train.cars, train.length_m, train.tunnel_resistance) == (1, 0.0, ())
    assert train.traction_efficiency(1e6) == 1.0 and train.recovery_efficiency(1e6) == 1.0
    assert "efficiencies not given: 100 %" in train.name and "ETCS" not in train.name


@pytest.mark.parametrize("given", ["efficiency traction", "efficiency reg brake"])
def test_one_efficiency_without_the_other_is_refused(tmp_path, given):
    other = ({"efficiency traction", "efficiency reg brake"} - {given}).pop()
    data = _raw(FLIRT)
    del data[other]
    path = _write(tmp_path, "train.json", data)
    err = _error(lambda: load_ttobench_train(path), path)
    assert err.field == other and "both efficiencies or neither" in err.problem


def test_a_track_with_only_stops_and_speed_limits_is_level_straight_and_open(tmp_path):
    raw = _raw(STGALLEN)
    data = {k: raw[k] for k in ("metadata", "stops", "speed limits")}
    line = load_ttobench_track(_write(tmp_path, "bare.json", data))
    assert line.gradients(1000.0) == 0.0 and line.curves == () and line.tunnels == ()
    assert line.start_altitude_m == 0.0 and "ETCS" not in line.name


def test_a_tunnel_of_length_zero_is_accepted_and_has_no_effect(tmp_path):
    data = _raw(TUNNELS)
    data["tunnels"]["values"][0][1] = 0.0
    line = load_ttobench_track(_write(tmp_path, "t.json", data))
    assert [(t.start_m, t.end_m) for t in line.tunnels] == [(20000.0, 25050.0)]


def test_curvature_radii_may_be_numeric_strings_or_signed_infinity(tmp_path):
    data = _raw(STGALLEN)
    rows = data["curvatures"]["values"]
    rows[0][1:] = ["-Infinity", "-infinity"]
    rows[1][1] = str(rows[1][1])
    line = load_ttobench_track(_write(tmp_path, "c.json", data))
    assert line.curvature_per_m(np.array([10.0, 49.6])) == pytest.approx([0.0, 1 / 502.0])


# --- ETCS braking data: checked, then reported as ignored ----------------------------------------

@pytest.mark.parametrize("loader, path", [(load_ttobench_train, FLIRT), (load_ttobench_track, STGALLEN)],
                         ids=["train", "track"])
def test_etcs_braking_data_is_reported_as_ignored(caplog, loader, path):
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        model = loader(path)
    warned = [r.getMessage() for r in caplog.records if r.name == LOGGER]
    assert warned == [f"{path}: ETCS braking data: ignored: the model has no ETCS braking curves (plans brake "
                      f"with the train's electric and pneumatic force and power capacities)"]
    assert model.name.endswith("ETCS braking data ignored)")


def test_no_etcs_no_warning(caplog):
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        load_ttobench_train(SUBWAY)
        load_ttobench_track(TUNNELS)
    assert not [r for r in caplog.records if r.name == LOGGER]


def _etcs_edit(*keys, value=None, drop=False):
    def edit(data):
        target = data["ETCS braking data"]
        for k in keys[:-1]:
            target = target[k]
        if drop:
            del target[keys[-1]]
        else:
            target[keys[-1]] = value
    return edit


ETCS_BAD = [
    ("train", _etcs_edit("T_bs", drop=True), "ETCS braking data.T_bs", "missing key"),
    ("train", _etcs_edit("A_brake_service", "units", "velocity", value="mph"),
     "ETCS braking data.A_brake_service.units.velocity", "give one of m/s, km/h"),
    ("train", _etcs_edit("A_brake_emergency", "values", 1, 0, value=0),
     "ETCS braking data.A_brake_emergency.values[1][0]", "strictly increasing"),
    ("train", _etcs_edit("A_brake_emergency", "values", 0, 1, value=-0.5),
     "ETCS braking data.A_brake_emergency.values[0][1]", "must be > 0"),
    ("train", _etcs_edit("T_be", "unit", value="min"), "ETCS braking data.T_be.unit", "give one of s"),
    ("train", _etcs_edit("v_uncertainty", "value", value=150), "ETCS braking data.v_uncertainty.value",
     "must be <= 100"),
    ("train", _etcs_edit("K_dry_rst", "value", value="dry"), "ETCS braking data.K_dry_rst.value",
     "must be a finite number"),
    ("track", _etcs_edit("Kt_int", drop=True), "ETCS braking data.Kt_int", "missing key"),
    ("track", _etcs_edit("M_NVAVADH", "unit", value="%"), "ETCS braking data.M_NVAVADH.unit",
     "not a dimensionless factor unit: give one of -"),
]


@pytest.mark.parametrize("kind, edit, field, fragment", ETCS_BAD, ids=[c[2] + ":" + c[3] for c in ETCS_BAD])
def test_bad_etcs_data_is_an_error_naming_the_field(tmp_path, kind, edit, field, fragment):
    _check_bad(tmp_path, kind, edit, field, fragment)


# --- bad input: unknown unit, a unit of another quantity, missing field, not a number -------------

def _error(call, path: Path) -> InputError:
    with pytest.raises(InputError) as info:
        call()
    err = info.value
    assert err.source == str(path) and str(err).startswith(f"{path}: "), str(err)
    return err


def _set(*keys_and_value):
    *keys, value = keys_and_value

    def edit(data):
        target = data
        for k in keys[:-1]:
            target = target[k]
        target[keys[-1]] = value
    return edit


def _drop(*keys):
    def edit(data):
        target = data
        for k in keys[:-1]:
            target = target[k]
        del target[keys[-1]]
    return edit


BASE = {"train": (FLIRT, load_ttobench_train), "track": (STGALLEN, load_ttobench_track),
        "journey": (JOURNEY, load_ttobench_journey)}


def _check_bad(tmp_path, kind, edit, field, fragment):
    source, loader = BASE[kind]
    data = _raw(source)
    edit(data)
    path = _write(tmp_path, f"{kind}.json", data)
    err = _error(lambda: loader(path), path)
    assert err.field == field, str(err)
    assert fragment in err.problem, str(err)


BAD = [
    # an unknown unit
    ("train", _set("mass", "unit", "lb"), "mass.unit", "unknown unit 'lb' for a mass: give one of kg, t"),
    ("train", _set("max traction power", "unit", "hp"), "max traction power.unit",
     "unknown unit 'hp' for a power: give one of W, kW, MW"),
    ("train", _set("rolling resistance r1", "unit", "N/(km/h)"), "rolling resistance r1.unit",
     "give one of N/(m/s), kN/(m/s), kN/(km/h)"),
    ("track", _set("gradients", "units", "slope", "%"), "gradients.units.slope", "give one of permil"),
    ("track", _set("curvatures", "units", "radius at end", "mi"), "curvatures.units.radius at end",
     "unknown unit 'mi' for a length"),
    ("journey", _set("timing points", "units", "upper time constraint", "min"),
     "timing points.units.upper time constraint", "unknown unit 'min' for a time: give one of s"),
    # a unit of another quantity
    ("train", _set("max traction power", "unit", "km/h"), "max traction power.unit",
     "'km/h' is a speed unit, not a power unit: give one of W, kW, MW"),
    ("train", _set("mass", "unit", "kN"), "mass.unit", "'kN' is a force unit, not a mass unit"),
    ("train", _set("rolling resistance r2", "unit", "kN/(km/h)"), "rolling resistance r2.unit",
     "is a linear resistance coefficient unit, not a quadratic resistance coefficient unit"),
    ("train", _set("max speed", "unit", "km"), "max speed.unit", "'km' is a length unit, not a speed unit"),
    ("track", _set("speed limits", "units", "velocity", "kN"), "speed limits.units.velocity",
     "'kN' is a force unit, not a speed unit: give one of m/s, km/h"),
    ("track", _set("stops", "unit", "km/h"), "stops.unit", "'km/h' is a speed unit, not a length unit"),
    ("journey", _set("timing points", "units", "position", "s"), "timing points.units.position",
     "'s' is a time unit, not a length unit"),
    ("journey", _set("timing points", "units", "lower speed constraint", "m"),
     "timing points.units.lower speed constraint", "'m' is a length unit, not a speed unit"),
    # a missing unit or a missing required field
    ("train", _drop("mass", "unit"), "mass.unit", "missing unit: give one of kg, t"),
    ("train", _drop("max speed"), "max speed", "missing key"),
    ("train", _drop("rolling resistance r2"), "rolling resistance r2", "missing key"),
    ("train", _drop("max reg braking power"), "max reg braking power", "missing key"),
    ("track", _drop("speed limits"), "speed limits", "missing key"),
    ("track", _drop("stops"), "stops", "missing key"),
    ("track", _drop("speed limits", "units", "velocity"), "speed limits.units.velocity", "missing unit"),
    ("journey", _drop("timing points"), "timing points", "missing key"),
    # a value that is not a number, or out of TTOBench's range
    ("train", _set("mass", "value", "heavy"), "mass.value", "must be a finite number, got 'heavy'"),
    ("train", _set("max traction power", "value", None), "max traction power.value", "must be a finite number"),
    ("train", _set("efficiency traction", "value", 101), "efficiency traction.value", "must be <= 100"),
    ("train", _set("efficiency traction", {"unit": "-", "value": 1.2}), "efficiency traction.value",
     "must be <= 1"),
    ("train", _set("tunnel resistance", "values", 0, 1, "big"), "tunnel resistance.values[0][1]",
     "must be a number"),
    ("track", _set("stops", "values", 1, "end"), "stops.values[1]", "list of numbers"),
    ("track", _set("stops", {"unit": "km", "values": [0, 2000]}), "stops.values[1]", "must be <= 1000"),
    ("track", _set("speed limits", "values", 0, 1, "fast"), "speed limits.values[0][1]", "must be a number"),
    ("track", _set("curvatures", "values", 0, 1, "round"), "curvatures.values[0][1]",
     "radius must be a non-zero number or 'infinity'"),
    ("journey", _set("timing points", "values", 1, 0, "far"), "timing points.values[1][0]",
     "position must be a number or null"),
]


@pytest.mark.parametrize("kind, edit, field, fragment", BAD, ids=[f"{c[0]}:{c[2]}:{c[3][:30]}" for c in BAD])
def test_bad_ttobench_input_is_an_error_naming_the_file_and_the_field(tmp_path, kind, edit, field, fragment):
    _check_bad(tmp_path, kind, edit, field, fragment)


def test_the_speed_message_of_a_journey_quotes_its_own_units(tmp_path):
    data = _raw(JOURNEY)
    tp = data["timing points"]
    _rescale_rows(tp, "lower speed constraint", "m/s")
    tp["values"][1][4] = 1.0   # upper 1 km/h, lower 10 km/h = 2.78 m/s
    path = _write(tmp_path, "j.json", data)
    err = _error(lambda: load_ttobench_journey(path), path)
    assert err.field == "timing points.values[1]" and "upper speed 1 km/h is under lower 2.77778 m/s" in err.problem
