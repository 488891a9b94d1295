"""The supervisor passes its own ROS_AUTOMATIC_DISCOVERY_RANGE and ROS_DOMAIN_ID to the nodes it
starts and sets the range to LOCALHOST only where it is unset. The real supervisor
(``train-advisory stack``) runs a node that only writes its environment to a file: no ROS, no
DDS (a SUBNET range here must not send a packet off the machine)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import yaml

from train_advisory.app.supervisor import node_environment

KEYS = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "STACK_ONLY")
PRINT_ENV = ("import json, os, sys; "
             "open(sys.argv[1], 'w').write(json.dumps({k: os.environ.get(k) for k in sys.argv[2:]}))")


def _child_env(tmp_path, environ: dict[str, str], stack_env: dict[str, str] | None = None) -> dict:
    """What a node started by ``train-advisory stack`` (environment ``environ``) sees."""
    out = tmp_path / "env.json"
    spec = {"grace_s": 1.0, "nodes": [{"name": "printenv", "restart": False, "exit_stack": True,
                                       "command": [sys.executable, "-c", PRINT_ENV, str(out), *KEYS]}]}
    if stack_env:
        spec["env"] = stack_env
    config = tmp_path / "stack.yaml"
    config.write_text(yaml.safe_dump(spec))
    env = {k: v for k, v in os.environ.items() if k not in KEYS}
    env.update(environ)
    proc = subprocess.run([sys.executable, "-m", "train_advisory", "stack", "--config", str(config)], env=env,
                          capture_output=True, text=True, timeout=60, start_new_session=True)
    assert proc.returncode == 0, proc.stderr
    return json.loads(out.read_text())


def test_the_nodes_get_the_supervisors_range_and_domain(tmp_path):
    seen = _child_env(tmp_path, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_DOMAIN_ID": "73"})
    assert seen == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_DOMAIN_ID": "73", "STACK_ONLY": None}


def test_an_unset_range_is_localhost_for_the_nodes(tmp_path):
    seen = _child_env(tmp_path, {})
    assert seen == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": None, "STACK_ONLY": None}


def test_the_stack_files_env_comes_on_top(tmp_path):
    seen = _child_env(tmp_path, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_DOMAIN_ID": "73"},
                      {"ROS_DOMAIN_ID": "12", "STACK_ONLY": "x"})
    assert seen == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_DOMAIN_ID": "12", "STACK_ONLY": "x"}


@pytest.mark.parametrize("environ, expected", [
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_DOMAIN_ID": "5"},
     {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_DOMAIN_ID": "5"}),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"}, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"}),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": ""}, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}),
    ({"ROS_DOMAIN_ID": "9", "PATH": "/bin"}, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": "9",
                                               "PATH": "/bin"}),
])
def test_node_environment(environ, expected):
    before = dict(environ)
    assert node_environment({}, environ) == expected
    assert environ == before   # the given mapping is not changed
