"""Input files are read as YAML 1.2 (io/checker.py ``load_yaml_text``, through the real loaders):
``8.8e6`` is a number, only ``true``/``false`` are booleans (``yes``/``no``/``on``/``off`` are
strings, which a boolean field refuses with the checker's message), a key given twice is an
InputError naming the file, the key and both lines; what the program writes reads back the same."""

from __future__ import annotations

import pytest
import yaml

from train_advisory.app.supervisor import load_stack
from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.io.bag import metadata_text
from train_advisory.io.checker import dump_yaml_text, load_yaml_text, read_input
from train_advisory.io.config_files import load_train, save_train

TRAIN = bundled.train_path("tgv_dasye").read_text()
STACK = "nodes:\n  - name: a\n    command: [x]\n    restart: RESTART\n"


def _train_file(tmp_path, text: str):
    path = tmp_path / "train.yaml"
    path.write_text(text)
    return path


def _error(loader, path) -> InputError:
    with pytest.raises(InputError) as info:
        loader(path)
    err = info.value
    assert err.source == str(path) and str(path) in str(err)
    return err


def test_a_train_power_written_8_8e6_is_a_number(tmp_path):
    assert "max_power_w: 9280000.0" in TRAIN
    path = _train_file(tmp_path, TRAIN.replace("max_power_w: 9280000.0", "max_power_w: 8.8e6"))
    train = load_train(path)
    assert train.traction.max_power_w == 8.8e6
    assert train.electric_brake.max_power_w == 7e6   # the other 'max_power_w' is left as it was


@pytest.mark.parametrize("text, value", [("1e3", 1000.0), ("-2.5E-4", -2.5e-4), ("8.8e6", 8.8e6), ("+1E+3", 1000.0),
                                         ("0o17", 15), ("017", 17), ("0x1f", 31), (".inf", float("inf"))])
def test_numbers_in_yaml_1_2_form(tmp_path, text, value):
    path = tmp_path / "f.yaml"
    path.write_text(f"x: {text}\n")
    data, _ = read_input(path)
    assert data["x"] == value and type(data["x"]) is type(value)


@pytest.mark.parametrize("word", ["yes", "no", "on", "off", "Yes", "ON", "y", "n"])
def test_yes_no_on_off_in_a_boolean_field_are_refused_naming_file_and_key(tmp_path, word):
    path = tmp_path / "stack.yaml"
    path.write_text(STACK.replace("RESTART", word))
    err = _error(load_stack, path)
    assert err.field == "nodes[0].restart"
    assert err.problem == f"must be true or false, got str {word!r}"


@pytest.mark.parametrize("word, value", [("true", True), ("false", False), ("True", True), ("FALSE", False)])
def test_true_and_false_stay_booleans(tmp_path, word, value):
    path = tmp_path / "stack.yaml"
    path.write_text(STACK.replace("RESTART", word))
    assert load_stack(path).nodes[0].restart is value


def test_on_as_a_string_value_stays_on(tmp_path):
    path = _train_file(tmp_path, TRAIN.replace("name: TGV Duplex Dasye (M+8R+M)", "name: on"))
    assert load_train(path).name == "on"
    path.write_text("a: on\nb: off\nc: yes\nd: no\non: 1\n")
    data, _ = read_input(path)
    assert data == {"a": "on", "b": "off", "c": "yes", "d": "no", "on": 1}


def test_a_duplicated_train_key_is_refused_naming_the_key_and_both_lines(tmp_path):
    lines = TRAIN.splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("mass_kg:")) + 1
    path = _train_file(tmp_path, TRAIN + "mass_kg: 1\n")
    err = _error(load_train, path)
    assert err.field == "mass_kg"
    assert err.problem == (f"duplicate key: given on line {first} and again on line {len(lines) + 1} "
                           f"(give each key once)")


def test_a_duplicated_nested_key_is_refused_with_its_key_path(tmp_path):
    path = _train_file(tmp_path, TRAIN.replace("  a_n: 2680.0\n", "  a_n: 2680.0\n  a_n: 1.0\n"))
    err = _error(load_train, path)
    assert err.field == "davis.a_n" and "duplicate key" in err.problem
    path.write_text("nodes:\n  - {name: a, command: [x]}\n  - {name: b, command: [y], name: c}\n")
    err = _error(load_stack, path)
    assert err.field == "nodes[1].name" and "given twice on line 3" in err.problem


def test_keys_equal_only_once_read_are_refused_too(tmp_path):
    path = tmp_path / "f.yaml"
    path.write_text("1: a\n0x1: b\n")
    err = _error(read_input, path)
    assert "duplicate key 1" in err.problem and "line 2" in err.problem


@pytest.mark.parametrize("name", ["1e3", "8.8e6", "-2.5E-4", "0o17", "yes", "on", "off", "true", "1:30", "2024-01-01"])
def test_a_saved_train_whose_strings_look_like_other_values_loads_back_equal(tmp_path, name):
    train = load_train(bundled.train_path("tgv_dasye")).replace(name=name, train_id=name)
    save_train(train, tmp_path / "t.yaml")
    assert load_train(tmp_path / "t.yaml") == train
    assert yaml.safe_load((tmp_path / "t.yaml").read_text())["name"] == name   # and so does a YAML 1.1 reader


def test_bag_metadata_reads_back_the_same_in_yaml_1_2_and_1_1():
    text = metadata_text("x.mcap", [], None, None, {"note": "8.8e6", "flag": "on", "n": "1e3"})
    assert load_yaml_text(text) == yaml.safe_load(text)
    assert load_yaml_text(text)["rosbag2_bagfile_information"]["custom_data"] == \
        {"note": "8.8e6", "flag": "on", "n": "1e3"}
    assert load_yaml_text(dump_yaml_text({"a": [1e20, 1e-7, 8.8e6]})) == {"a": [1e20, 1e-7, 8.8e6]}
