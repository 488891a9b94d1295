"""The deployment files that cannot be run here (no Docker engine, no ros2 launch) are at least
consistent with the project: same set-up steps, executables that exist, stack files that load,
and the same node set as config/stack/demo.yaml (the one definition the demo command runs)."""

import ast
import re
import tomllib
from pathlib import Path

import pytest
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


# --- the demo's node set: config/stack/demo.yaml is the one definition -------------------------

DEMO = ROOT / "config" / "stack" / "demo.yaml"
LAUNCH = ROOT / "config" / "launch" / "advisory.launch.py"

# what the container needs on top of demo.yaml (docker/stack.yaml): the bridge reachable from the
# host through compose's port mapping, and a simulated train that keeps serving after arrival
# (so it no longer ends the stack)
DOCKER_EXTRA_ARGS = {"rosbridge": ["-p", "host:=0.0.0.0"], "simulated_train": ["-p", "exit_on_arrival:=false"]}
DOCKER_NOT_EXIT_STACK = {"simulated_train"}
# what the launch file adds: the `rate` launch argument (the demo's --rate)
LAUNCH_EXTRA_PARAMETERS = {"simulated_train": {"rate"}}


def _params_files(command: list[str]) -> list[Path]:
    return [(ROOT / command[i + 1]).resolve() for i, arg in enumerate(command[:-1]) if arg == "--params-file"]


def _ros_params(command: list[str]) -> list[str]:
    return [command[i + 1] for i, arg in enumerate(command[:-1]) if arg == "-p"]


def test_docker_stack_is_the_demo_stack_plus_the_listed_differences():
    demo, docker = load_stack(DEMO), load_stack(ROOT / "docker" / "stack.yaml")
    assert [n.name for n in docker.nodes] == [n.name for n in demo.nodes]
    assert set(DOCKER_EXTRA_ARGS) | DOCKER_NOT_EXIT_STACK <= {n.name for n in demo.nodes}
    for d, c in zip(demo.nodes, docker.nodes):
        assert c.command == d.command + DOCKER_EXTRA_ARGS.get(d.name, []), d.name
        assert c.restart == d.restart, d.name
        assert c.exit_stack == (d.exit_stack and d.name not in DOCKER_NOT_EXIT_STACK), d.name
    assert docker.env == demo.env and docker.grace_s == demo.grace_s


def _launch_nodes() -> list[dict]:
    """The launch file's Node(...) actions, read with ast (no `launch` wheel here): name,
    executable, parameter files (resolved), parameter dict keys, respawn, shutdown on exit."""
    tree = ast.parse(LAUNCH.read_text(), str(LAUNCH))
    files = {}
    for stmt in tree.body:   # module-level path constants such as PARAMS = str(Path(__file__)... / "x.yaml")
        if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and isinstance(stmt.targets[0], ast.Name):
            expr = ast.Expression(stmt.value)
            try:
                # evaluated with only Path, str and __file__: the path the launch file would compute
                files[stmt.targets[0].id] = Path(eval(compile(expr, str(LAUNCH), "eval"),
                                                      {"Path": Path, "str": str, "__file__": str(LAUNCH)}))
            except NameError:
                pass
    nodes = []
    for call in ast.walk(tree):
        if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Name) and call.func.id == "Node"):
            continue
        kw = {k.arg: k.value for k in call.keywords}
        params = kw["parameters"].elts if "parameters" in kw else []
        on_exit = kw.get("on_exit")
        nodes.append({
            "name": ast.literal_eval(kw["name"]),
            "executable": ast.literal_eval(kw["executable"]),
            "files": [files[p.id].resolve() for p in params if isinstance(p, ast.Name)],
            "parameters": {ast.literal_eval(k) for p in params if isinstance(p, ast.Dict) for k in p.keys},
            "respawn": ast.literal_eval(kw["respawn"]) if "respawn" in kw else False,
            "shutdown_on_exit": isinstance(on_exit, ast.Call) and isinstance(on_exit.func, ast.Name)
                                and on_exit.func.id == "Shutdown",
        })
    assert nodes, f"no Node(...) in {LAUNCH}"
    return nodes


def test_the_launch_file_has_the_demo_stack_nodes():
    demo = load_stack(DEMO)
    launch = _launch_nodes()
    assert [n["name"] for n in launch] == [n.name for n in demo.nodes]
    for d, node in zip(demo.nodes, launch):
        assert node["executable"] == d.command[0], d.name
        assert node["files"] == _params_files(d.command), d.name
        assert {p.split(":=")[0] for p in _ros_params(d.command)} | LAUNCH_EXTRA_PARAMETERS.get(d.name, set()) \
            == node["parameters"], d.name
        assert node["respawn"] == d.restart, d.name
        assert node["shutdown_on_exit"] == d.exit_stack, d.name


def test_the_demo_command_runs_demo_yaml_with_only_its_command_line_added(tmp_path):
    from train_advisory.app.cli.demo import demo_stack, demo_stack_file
    from train_advisory.io.resources import config_dir

    assert demo_stack_file().resolve() == DEMO.resolve()
    demo = load_stack(DEMO)
    summary = str(tmp_path / "summary.json")
    config = demo_stack(port=9123, rate=7.5, summary_file=summary, exit_on_arrival=False, domain="77")
    added = {"rosbridge": ["-p", "port:=9123"],
             "simulated_train": ["-p", "rate:=7.5", "-p", f"summary_file:={summary}", "-p", "exit_on_arrival:=false"]}
    assert [n.name for n in config.nodes] == [n.name for n in demo.nodes]
    for d, c in zip(demo.nodes, config.nodes):
        # the parameter files are read from config_dir() ($TRAIN_ADVISORY_CONFIG), as the demo always did
        expected = [str(config_dir() / Path(a).relative_to("config")) if i and d.command[i - 1] == "--params-file"
                    else a for i, a in enumerate(d.command)]
        assert c.command == expected + added.get(d.name, []), d.name
        assert (c.restart, c.exit_stack) == (d.restart, d.exit_stack), d.name
    assert config.env == {**demo.env, "ROS_DOMAIN_ID": "77"} and config.grace_s == demo.grace_s


def test_demo_params_go_to_their_node_after_the_demo_s_own(tmp_path):
    from train_advisory.app.cli.demo import demo_stack

    config = demo_stack(port=9123, rate=7.5, summary_file=str(tmp_path / "s.json"), exit_on_arrival=True, domain="77",
                        params=["simulated_train.reaction_delay_s:=0", "replanner.time_reserve_s:=0.0",
                                "simulated_train.rate:=3"])
    nodes = {n.name: n.command for n in config.nodes}
    train = nodes["simulated_train"]
    assert train[-4:] == ["-p", "reaction_delay_s:=0", "-p", "rate:=3"]   # the user's rate after the demo's
    assert train.index("rate:=7.5") < train.index("rate:=3")
    assert nodes["replanner"][-2:] == ["-p", "time_reserve_s:=0.0"]


@pytest.mark.parametrize("value, fragment", [
    ("reaction_delay_s:=0", "is not NODE.NAME:=VALUE"),
    ("simulated_train.reaction_delay_s=0", "is not NODE.NAME:=VALUE"),
    ("simulated_train.:=0", "is not NODE.NAME:=VALUE"),
    ("simulated_train.rate:=", "is not NODE.NAME:=VALUE"),
    ("planner.rate:=3", "the demo runs no node 'planner'"),
])
def test_a_bad_demo_param_is_named_before_any_node_starts(tmp_path, value, fragment):
    from train_advisory.app.cli.demo import demo_stack
    from train_advisory.errors import InputError

    with pytest.raises(InputError, match=fragment) as caught:
        demo_stack(port=9123, rate=7.5, summary_file=str(tmp_path / "s.json"), exit_on_arrival=True, domain="77",
                   params=[value])
    assert "--param" in str(caught.value)
