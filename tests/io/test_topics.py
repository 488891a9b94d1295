"""The topic contract (``train_advisory.io.topics``) is the one place topic names, types, QoS and
the latched set are written, and the nodes, the bridge, the recorder, the bag player, the
measured-run reader and the run generator use it. Static checks (ast): no rclpy needed."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
import yaml

from train_advisory.io import measured_run, topics
from train_advisory.io.topics import LATCHED_QOS, STREAM_QOS, Topic

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT / "src" / "train_advisory"
ROS = SRC / "ros"
CONTRACT_FILE = SRC / "io" / "topics.py"
# topic-name prefixes no source file but the contract may spell out
PREFIXES = ("/train/", "/advisory/", "/wind/", "/journey", "/run/", "/diagnostics")
CONTRACT_BY_ATTR = {name: value for name, value in vars(topics).items() if isinstance(value, Topic)}


def test_the_table_is_consistent():
    names = [t.name for t in topics.TOPICS]
    assert len(set(names)) == len(names)
    assert set(CONTRACT_BY_ATTR.values()) == set(topics.TOPICS)
    for t in topics.TOPICS:
        assert re.fullmatch(r"(/[a-z][a-z0-9_]*)+", t.name), t.name
        assert re.fullmatch(r"[a-z][a-z0-9_]*/msg/[A-Z][A-Za-z0-9]*", t.type), t.type
        assert t.qos in (LATCHED_QOS, STREAM_QOS), t.name
        assert t.description
        assert not t.bridge_write or t.bridge_read, f"{t.name}: writable but not readable"
        assert topics.topic(t.name) is t and topics.type_of(t.name) == t.type
    with pytest.raises(KeyError, match="not a topic of the stack"):
        topics.topic("/nope")
    assert not topics.is_latched("/nope")


def test_the_qos_kinds_are_the_stacks():
    assert (LATCHED_QOS.depth, LATCHED_QOS.durability, LATCHED_QOS.reliability, LATCHED_QOS.history) == \
        (1, "transient_local", "reliable", "keep_last")
    assert (STREAM_QOS.depth, STREAM_QOS.durability, STREAM_QOS.reliability, STREAM_QOS.history) == \
        (10, "volatile", "reliable", "keep_last")
    assert topics.LATCHED_TOPICS == {"/wind/forecast", "/journey", "/advisory/plan", "/run/info"}


def test_every_type_exists():
    from rosbags.typesys import Stores, get_typestore

    from train_advisory.io.bag import typestore
    standard = get_typestore(Stores.ROS2_JAZZY).types
    ours = typestore().types
    for t in topics.TOPICS:
        if t.package == topics.MSG_PACKAGE:
            assert (ROOT / "msg" / "msg" / f"{t.type_name}.msg").is_file(), t.type
            assert t.type in ours, t.type
        else:
            assert t.type in standard, f"{t.name}: {t.type} is neither ours nor a standard Jazzy type"


def test_the_measured_run_set_is_the_bag_contract_and_the_readers():
    flagged = [t for t in topics.TOPICS if t.measured_run]
    assert set(topics.MEASURED_RUN_TOPICS) == set(flagged)
    assert topics.MEASURED_RUN_TOPICS[0] is topics.RUN_INFO   # first in a bag
    # bags/README.md's table: | `/topic` | `type` | when |
    readme = (ROOT / "bags" / "README.md").read_text()
    rows = re.findall(r"^\| `(/[^`]+)` \| `([^`]+)` \|", readme, flags=re.M)
    assert rows == [(t.name, t.type) for t in topics.MEASURED_RUN_TOPICS]
    assert measured_run.TYPES == {t.name: t.type for t in topics.MEASURED_RUN_TOPICS}
    assert list(measured_run.TYPES) == [t.name for t in topics.MEASURED_RUN_TOPICS]
    assert (measured_run.TOPIC_INFO, measured_run.TOPIC_WIND, measured_run.TOPIC_STATE, measured_run.TOPIC_ENERGY) \
        == (topics.RUN_INFO.name, topics.WIND.name, topics.STATE.name, topics.ENERGY.name)


def test_the_bridge_defaults_and_the_nodes_file_agree():
    assert topics.BRIDGE_WRITABLE == (topics.JOURNEY.name,)   # consumers are read-only but for a journey
    params = yaml.safe_load((ROOT / "config" / "nodes.yaml").read_text())["rosbridge"]["ros__parameters"]
    assert params["readable_topics"] == list(topics.BRIDGE_READABLE)
    assert params["writable_topics"] == list(topics.BRIDGE_WRITABLE)


def test_the_driver_display_subscribes_to_readable_contract_topics():
    js = (SRC / "dmi" / "dmi.js").read_text()
    used = re.findall(r'name: "([^"]+)", messageType: "([^"]+)"', js)
    assert used
    for name, type_ in used:
        assert topics.type_of(name) == type_ and name in topics.BRIDGE_READABLE, name


# -- the code uses the contract ------------------------------------------------------------------

def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
                    and isinstance(first.value.value, str):
                ids.add(id(first.value))
    return ids


def _sources():
    return [p for p in sorted(SRC.rglob("*.py")) + sorted((ROOT / "bags").glob("*.py")) if p != CONTRACT_FILE]


# Leftovers in files another change owns; each one is a topic of the contract spelled out again.
KNOWN_LITERALS = {("ros/simulated_train_node.py", "/clock")}


def test_no_topic_name_is_spelled_out_outside_the_contract():
    found = []
    for path in _sources():
        tree = ast.parse(path.read_text(), str(path))
        skip = _docstrings(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip:
                value = node.value
                if value.startswith(PREFIXES) or value in topics.BY_NAME:
                    rel = path.relative_to(SRC).as_posix() if SRC in path.parents else path.relative_to(ROOT).as_posix()
                    if (rel, value) not in KNOWN_LITERALS:
                        found.append(f"{rel}:{node.lineno}: {value!r}")
    assert not found, "topic names outside src/train_advisory/io/topics.py:\n" + "\n".join(found)


def test_message_class_is_defined_once():
    defs = [f"{p.relative_to(SRC)}" for p in SRC.rglob("*.py")
            for node in ast.walk(ast.parse(p.read_text()))
            if isinstance(node, ast.FunctionDef) and node.name == "message_class"]
    assert defs == ["ros/msg_json.py"]


def _common_topic_names() -> dict[str, Topic]:
    """ros/common.py's ``TOPIC_X = topics.Y.name`` re-exports."""
    out = {}
    for stmt in ast.parse((ROS / "common.py").read_text()).body:
        if isinstance(stmt, ast.Assign) and isinstance(stmt.targets[0], ast.Name) \
                and stmt.targets[0].id.startswith("TOPIC_"):
            v = stmt.value
            assert isinstance(v, ast.Attribute) and v.attr == "name" and isinstance(v.value, ast.Attribute) \
                and isinstance(v.value.value, ast.Name) and v.value.value.id == "topics", \
                f"ros/common.py: {stmt.targets[0].id} must be topics.X.name"
            out[stmt.targets[0].id] = CONTRACT_BY_ATTR[v.value.attr]
    return out


def _resolve_topic(expr: ast.expr, names: dict[str, Topic]) -> Topic | None:
    """The contract topic an expression names statically (``TOPIC_X``, ``topics.X``,
    ``topics.X.name``, a literal), or None for a run-time value."""
    if isinstance(expr, ast.Constant) and isinstance(expr.value, str):
        return topics.topic(expr.value)
    if isinstance(expr, ast.Name):
        return names.get(expr.id)
    if isinstance(expr, ast.Attribute) and expr.attr == "name":
        expr = expr.value
    if isinstance(expr, ast.Attribute) and isinstance(expr.value, ast.Name) and expr.value.id == "topics":
        return CONTRACT_BY_ATTR[expr.attr]
    return None


def _message_types(tree: ast.Module) -> dict[str, str]:
    """Imported message classes: local name -> 'pkg/msg/Name'."""
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.endswith(".msg"):
            for alias in node.names:
                out[alias.asname or alias.name] = f"{node.module.split('.')[0]}/msg/{alias.name}"
    return out


# the two places that take a run-time topic's QoS from the bag or the graph, not the contract
RECORDED_QOS = {("bag_player_node.py", "qos_profile(spec)"), ("recorder_node.py", "recording_qos(topic, offered)")}


def test_the_nodes_publish_and_subscribe_with_the_contracts_types_and_qos():
    names = _common_topic_names()
    assert {t.name for t in names.values()} >= set(topics.BY_NAME) - {topics.CLOCK.name, topics.RUN_INFO.name}
    uses = []
    for path in sorted(ROS.glob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        msg_types = _message_types(tree)
        for call in ast.walk(tree):
            if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute)
                    and call.func.attr in ("create_publisher", "create_subscription")):
                continue
            where = f"{path.name}:{call.lineno}"
            cls, topic_expr = call.args[0], call.args[1]
            qos_expr = call.args[3 if call.func.attr == "create_subscription" else 2]
            topic = _resolve_topic(topic_expr, names)
            if isinstance(qos_expr, ast.Call) and isinstance(qos_expr.func, ast.Name) and qos_expr.func.id == "qos_for":
                # the contract's QoS for the same topic
                arg = qos_expr.args[0]
                assert _resolve_topic(arg, names) == topic if topic else ast.dump(arg) == ast.dump(topic_expr), where
                latched = topic.latched if topic else None
            elif isinstance(qos_expr, ast.Name) and qos_expr.id in ("LATCHED", "STREAM"):
                latched = qos_expr.id == "LATCHED"
            elif isinstance(qos_expr, ast.Constant) and isinstance(qos_expr.value, int):
                latched = False   # a depth: rclpy's default profile, volatile
            elif (path.name, ast.unparse(qos_expr)) in RECORDED_QOS:
                # what a bag recorded (the player) or what the publishers offer (the recorder),
                # for topics known only at run time: tests/ros/test_bag_qos.py
                assert topic is None, where
                continue
            else:
                raise AssertionError(f"{where}: QoS {ast.unparse(qos_expr)} is neither qos_for(), LATCHED nor STREAM")
            if topic is None:
                # a topic known only at run time (bridge, recorder, bag player): its QoS must be the contract's
                assert isinstance(qos_expr, ast.Call), f"{where}: a run-time topic needs qos_for(topic)"
                continue
            assert latched == topic.latched, f"{where}: {topic.name} with {'latched' if latched else 'stream'} QoS"
            if isinstance(cls, ast.Name) and cls.id in msg_types:
                assert msg_types[cls.id] == topic.type, f"{where}: {topic.name} as {msg_types[cls.id]}"
            uses.append(topic.name)
    # the walk sees the stack: the forecast, the journey and the plan (latched), states and advice
    assert {topics.WIND.name, topics.STATE.name, topics.ADVICE.name, topics.CLOCK.name} <= set(uses), uses
