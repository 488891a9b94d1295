"""A regular (non-editable) install runs from any folder: the bundled data travels as package data."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A new venv with the wheel built from this checkout; the dependencies come from the test's
    own environment through a .pth file (a path entry: the checkout's editable install is not
    seen there)."""
    tmp = tmp_path_factory.mktemp("install")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(tmp / "wheels"), str(ROOT)], check=True, capture_output=True, timeout=300)
    wheel = next((tmp / "wheels").glob("train_advisory-*.whl"))
    env = tmp / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env)], check=True, timeout=120)
    py = env / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    (site / "deps-from-test-env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "-q", str(wheel)],
                   check=True, capture_output=True, timeout=300)
    return env


def run_in(env: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "TRAIN_ADVISORY_CONFIG")}
    # a fresh install compiles the engine variants it runs on first use (half a minute on 2 cores)
    return subprocess.run([str(a) for a in args], cwd=cwd, env=clean, capture_output=True, text=True, timeout=600)


def test_simulate_runs_from_another_folder(installed, tmp_path):
    proc = run_in(installed, tmp_path, installed / "bin" / "train-advisory", "simulate", "--minimum-time", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["line_id"] == "lgv_rhin_rhone_est" and out["status"] == "stopped"
    assert abs(out["final_position_error_m"]) < 1.0


def test_the_installed_package_reads_its_own_data(installed, tmp_path):
    code = ("import train_advisory, json; from train_advisory.io import bag, resources; "
            "i, v, x = resources.bundled_split(); "
            "print(json.dumps({'pkg': train_advisory.__file__, 'config': str(resources.config_dir()), "
            "'runs': len(i) + len(v) + len(x), 'runs_exist': all(p.is_dir() for p in i + v + x), "
            "'dmi': (resources.dmi_dir() / 'index.html').is_file(), "
            "'msgs': len(list(resources.msg_dir().glob('*.msg'))), "
            "'typestore': 'train_advisory_msgs/msg/TrainState' in bag.typestore().fielddefs}))")
    proc = run_in(installed, tmp_path, installed / "bin" / "python", "-c", code)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["pkg"].startswith(str(installed)), out["pkg"]      # not the checkout's src/
    assert out["config"].startswith(str(installed))
    assert out["runs"] == 13 and out["runs_exist"] and out["dmi"] and out["msgs"] >= 7 and out["typestore"]


def test_pyproject_declares_every_runtime_dependency():
    """Each third-party package the source imports is a declared dependency (or a ROS one)."""
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {d.split("[")[0].split(">")[0].split("=")[0].strip().lower().replace("_", "-")
                for d in meta["dependencies"] + [x for v in meta["optional-dependencies"].values() for x in v]}
    import_names = {"numpy": "numpy", "numba": "numba", "yaml": "pyyaml", "ruamel": "ruamel.yaml", "cma": "cma",
                    "matplotlib": "matplotlib", "scipy": "scipy", "threadpoolctl": "threadpoolctl",
                    "rosbags": "rosbags", "mcap": "mcap", "mcap_ros2": "mcap-ros2-support",
                    "websockets": "websockets", "cbor2": "cbor2", "distributed": "distributed",
                    "rclpy": "ros-jazzy-rclpy"}
    ros_built = {"train_advisory_msgs"}                                      # msg/, built by scripts/setup.sh
    ros_common = {"rcl_interfaces", "builtin_interfaces", "diagnostic_msgs", "rosgraph_msgs", "std_msgs"}
    import ast
    seen = set()
    for path in (ROOT / "src" / "train_advisory").rglob("*.py"):
        if "data" in path.relative_to(ROOT / "src" / "train_advisory").parts:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                seen |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                seen.add(node.module.split(".")[0])
    third_party = {m for m in seen if m not in sys.stdlib_module_names and m != "train_advisory"}
    for mod in sorted(third_party):
        if mod in ros_built:
            continue
        if mod in ros_common:
            assert "ros-jazzy-common-interfaces" in declared
            continue
        assert mod in import_names, f"{mod} is imported but not mapped to a distribution in this test"
        assert import_names[mod] in declared, f"{mod} ({import_names[mod]}) is not declared in pyproject.toml"
    assert (ROOT / "src" / "train_advisory" / "py.typed").is_file()
