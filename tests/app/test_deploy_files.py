"""The deployment files that cannot be run here (no Docker engine, no ros2 launch) are at least
consistent with the project: same set-up steps, executables that exist, stack files that load."""

import re
import tomllib
from pathlib import Path

import yaml

from train_advisory.app.supervisor import load_stack

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"])


def test_the_dockerfile_runs_the_readme_setup():
    text = (ROOT / "docker" / "Dockerfile").read_text()
    assert "RUN bash scripts/setup.sh" in text
    assert "bash scripts/setup.sh" in (ROOT / "README.md").read_text()
    for tool in ("cmake", "g++", "npm", "python3-venv"):   # what setup.sh needs from Debian
        assert tool in text


def test_stack_files_name_existing_executables():
    for path in (ROOT / "config" / "stack" / "demo.yaml", ROOT / "docker" / "stack.yaml"):
        config = load_stack(path)
        for node in config.nodes:
            assert node.command[0] in SCRIPTS, (path, node.command)
            for i, arg in enumerate(node.command):
                if arg == "--params-file":
                    assert (ROOT / node.command[i + 1]).is_file()
    compose = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    cmd = compose["services"]["stack"]["command"]
    assert cmd[:3] == ["train-advisory", "stack", "--config"] and (ROOT / cmd[3]).is_file()


def test_the_launch_file_names_existing_executables():
    text = (ROOT / "config" / "launch" / "advisory.launch.py").read_text()
    names = re.findall(r'executable="([^"]+)"', text)
    assert names and set(names) <= SCRIPTS
    assert "train-advisory-bridge" in names
