"""Line, train, journey, wind and command files: loaded to SI, and every bad input named."""

import copy
import math

import numpy as np
import pytest
import yaml

from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.io.command_file import load_command_file
from train_advisory.io.config_files import load_line, load_train, save_train
from train_advisory.io.journey_file import load_journey
from train_advisory.io.wind_file import load_wind

LINE = yaml.safe_load(bundled.line_path("lgv_rhin_rhone_est").read_text())
TRAIN = yaml.safe_load(bundled.train_path("tgv_dasye").read_text())


def test_bundled_files_load_in_si():
    line = load_line(bundled.line_path("lgv_rhin_rhone_est"))
    assert line.length_m == 137_500
    assert line.speed_limits(60_000.0) == pytest.approx(320 / 3.6)
    assert line.gradients(61_000.0) == pytest.approx(0.030)
    assert line.station("Besancon Franche-Comte TGV").position_m == 51_900
    assert [t.start_m for t in line.tunnels] == [115_100, 119_000]
    assert line.curvature_per_m(13_000.0) == pytest.approx(1 / 6250)
    train = load_train(bundled.train_path("tgv_dasye"))
    assert train.davis.b_n_per_mps == pytest.approx(31.2 * 3.6)
    assert train.davis.c_n_per_mps2 == pytest.approx(0.427 * 3.6**2)
    assert train.max_speed_mps == pytest.approx(320 / 3.6)


def test_a_saved_train_loads_back_equal(tmp_path):
    train = load_train(bundled.train_path("tgv_dasye")).replace(traction_efficiency_factor=0.97)
    save_train(train, tmp_path / "t.yaml", header="calibrated")
    again = load_train(tmp_path / "t.yaml")
    assert again == train


def test_a_train_with_effects_saves_and_loads_back_equal(tmp_path):
    train = load_train(bundled.train_path("tgv_dasye")).with_effects(
        tunnel_extra_c_n_per_mps2=8.0, regen_max_power_w=3e6, meter_delay_s=-2.5, mass_offset_kg=1.5e4)
    save_train(train, tmp_path / "t.yaml")
    again = load_train(tmp_path / "t.yaml")
    assert again == train
    assert again.actual_mass_kg == train.mass_kg + 1.5e4
    assert "adhesion_max_force_n" not in (tmp_path / "t.yaml").read_text()   # neutral values are not written


def _write(tmp_path, data, name="f.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


def _expect(loader, path, field, fragment):
    with pytest.raises(InputError) as info:
        loader(path)
    err = info.value
    assert err.source == str(path)
    assert field in (err.field or ""), str(err)
    assert fragment in err.problem, str(err)
    assert str(path) in str(err)


def _mutated(base, edit):
    data = copy.deepcopy(base)
    edit(data)
    return data


LINE_CASES = {
    "missing key": (lambda d: d.pop("length_m"), "length_m", "missing key"),
    "wrong type": (lambda d: d.update(length_m="long"), "length_m", "must be a number"),
    "negative length": (lambda d: d.update(length_m=-5), "length_m", "must be >"),
    "NaN": (lambda d: d["gradients"][3].__setitem__(1, math.nan), "gradients[3][1]", "finite"),
    "unsorted positions": (lambda d: d["gradients"].__setitem__(2, [1000, 1.0]), "gradients[2][0]",
                           "strictly increasing"),
    "first gradient not at 0": (lambda d: d["gradients"].pop(0), "gradients[0][0]", "must start at 0"),
    "speed limit of 0": (lambda d: d["speed_limits"][1].__setitem__(1, 0), "speed_limits[1][1]", "must be > 0"),
    "radius under 100 m": (lambda d: d["curves"][0].__setitem__(2, 80), "curves[0][2]", "under 100 m"),
    "overlapping curves": (lambda d: d["curves"][1].__setitem__(0, 7000), "curves[1]", "overlaps"),
    "curve of negative length": (lambda d: d["curves"][0].__setitem__(1, 4000), "curves[0]", "negative or zero"),
    "position beyond length_m": (lambda d: d["stations"][3].__setitem__(1, 140_000), "stations[3][1]",
                                 "beyond length_m"),
    "tunnel beyond the line": (lambda d: d["tunnels"][1].__setitem__(1, 200_000), "tunnels[1][1]",
                               "beyond length_m"),
    "bad row width": (lambda d: d["gradients"].__setitem__(1, [1500]), "gradients[1]", "list of 2"),
    "unknown key": (lambda d: d.update(gradiants=[]), "gradiants", "unknown key"),
    "gradient beyond 100 permil": (lambda d: d["gradients"][1].__setitem__(1, 140), "gradients[1][1]", "<= 100"),
    "duplicate station": (lambda d: d["stations"].append(["Petit-Croix", 100]), "stations[4][0]", "duplicate"),
    "boolean as number": (lambda d: d.update(length_m=True), "length_m", "must be a number"),
}


@pytest.mark.parametrize("case", sorted(LINE_CASES))
def test_bad_line_files_name_the_file_key_and_problem(tmp_path, case):
    edit, field, fragment = LINE_CASES[case]
    _expect(load_line, _write(tmp_path, _mutated(LINE, edit)), field, fragment)


TRAIN_CASES = {
    "missing key": (lambda d: d.pop("mass_kg"), "mass_kg", "missing key"),
    "missing nested key": (lambda d: d["davis"].pop("c_n_per_mps2"), "davis.c_n_per_mps2", "missing key"),
    "wrong type": (lambda d: d["traction"].update(max_power_w="9 MW"), "traction.max_power_w", "must be a number"),
    "negative": (lambda d: d["davis"].update(a_n=-1.0), "davis.a_n", "must be >= 0"),
    "NaN": (lambda d: d.update(aux_power_w=math.nan), "aux_power_w", "finite"),
    "cars not an integer": (lambda d: d.update(cars=2.5), "cars", "integer"),
    "k_corr below 1": (lambda d: d.update(rotating_mass_factor=0.9), "rotating_mass_factor", ">= 1"),
    "efficiency over 1": (lambda d: d["efficiency"]["traction"].update(b=0.99), "efficiency.traction",
                          "outside (0, 1]"),
    "not a mapping": (lambda d: d.update(davis=[1, 2, 3]), "davis", "must be a mapping"),
    "unknown nested key": (lambda d: d["davis"].update(d_n=1.0), "davis.d_n", "unknown key"),
    "unknown effect": (lambda d: d.update(effects={"tunnel_drag": 3.0}), "effects.tunnel_drag", "unknown key"),
    "effect out of range": (lambda d: d.update(effects={"aux_per_traction_power": 2.0}),
                            "effects.aux_per_traction_power", "<= 1"),
    "effect leaves no mass": (lambda d: d.update(effects={"mass_offset_kg": -1e9}), "effects.mass_offset_kg",
                              "no mass"),
    "no brakes": (lambda d: (d["electric_brake"].update(max_force_n=0), d["pneumatic_brake"].update(max_force_n=0)),
                  "pneumatic_brake.max_force_n", "no braking"),
}


@pytest.mark.parametrize("case", sorted(TRAIN_CASES))
def test_bad_train_files_name_the_file_key_and_problem(tmp_path, case):
    edit, field, fragment = TRAIN_CASES[case]
    _expect(load_train, _write(tmp_path, _mutated(TRAIN, edit)), field, fragment)


@pytest.mark.parametrize("loader", [load_line, load_train, load_journey])
def test_unreadable_files(tmp_path, loader):
    _expect(loader, tmp_path / "missing.yaml", "", "cannot read file")
    _expect(loader, _write(tmp_path, "gradients: [0, 1\n", "broken.yaml"), "", "not valid YAML")
    _expect(loader, _write(tmp_path, "", "empty.yaml"), "top level", "empty")
    _expect(loader, _write(tmp_path, "- 1\n- 2\n", "list.yaml"), "top level", "must be a mapping")


def test_journey_file_errors(tmp_path):
    base = yaml.safe_load(bundled.journey_path().read_text())
    _expect(load_journey, _write(tmp_path, _mutated(base, lambda d: d.pop("to"))), "to", "missing key")
    _expect(load_journey, _write(tmp_path, _mutated(base, lambda d: d.update(scheduled_running_time_s=-3))),
            "scheduled_running_time_s", "must be >")
    line = load_line(bundled.line_path("lgv_rhin_rhone_est"))
    nowhere = load_journey(_write(tmp_path, _mutated(base, lambda d: d.update({"to": d["from"]}))))
    with pytest.raises(InputError, match="is the origin"):
        nowhere.route(line)
    unknown = load_journey(_write(tmp_path, _mutated(base, lambda d: d.update(to="Paris Gare de Lyon"))))
    with pytest.raises(InputError, match="no station named 'Paris Gare de Lyon'"):
        unknown.route(line)
    with pytest.raises(InputError, match="outside the line"):
        line.resolve_position("150000")


def test_wind_file_errors(tmp_path):
    good = load_wind(_write(tmp_path, {"position_m": [0, 1000], "along_track_mps": [1.0, -2.0]}))
    assert good(500.0) == pytest.approx(-0.5)
    _expect(load_wind, _write(tmp_path, {"position_m": [0, 1000]}), "along_track_mps", "missing key")
    _expect(load_wind, _write(tmp_path, {"position_m": [0, 1000], "along_track_mps": [1.0]}), "along_track_mps",
            "one value per position")
    _expect(load_wind, _write(tmp_path, {"position_m": [1000, 0], "along_track_mps": [1.0, 2.0]}), "position_m[1]",
            "strictly increasing")
    _expect(load_wind, _write(tmp_path, {"position_m": [0, 1], "along_track_mps": ["a", 2.0]}), "along_track_mps",
            "list of numbers")
    _expect(load_wind, _write(tmp_path, {"position_m": [0, 1], "along_track_mps": [0.0, 99.0]}), "along_track_mps",
            "not plausible")


def test_command_file_errors(tmp_path):
    ok = load_command_file(_write(tmp_path, {"start_m": 0, "segment_length_m": 200, "u": [0.5, -0.5]}))
    np.testing.assert_array_equal(ok.u, [0.5, -0.5])
    _expect(load_command_file, _write(tmp_path, {"start_m": 0, "u": [0.5]}), "segment_length_m", "missing key")
    _expect(load_command_file, _write(tmp_path, {"start_m": 0, "segment_length_m": 200, "u": [1.5]}), "u",
            "within [-1, 1]")
    _expect(load_command_file, _write(tmp_path, {"start_m": 0, "segment_length_m": 0, "u": [0.5]}),
            "segment_length_m", "must be > 0")
    _expect(load_command_file, _write(tmp_path, {"segments": [{"start_m": 0}]}), "segments", "numeric start_m")
