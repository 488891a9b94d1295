"""The package's layers, read from the source with ``ast`` (so they stay true as the code grows).

    base (errors, units, _jit) <- model <- sim, io <- planning <- onboard
                                           sim, io <- calibration
    sim and io stand side by side on model: neither imports the other.
    app: everything but ros/;  ros: everything but app/;  rclpy and ROS messages only in ros/
    MCAP is written only in io/bag/
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "train_advisory"
BASE = {"model", "sim", "io", "planning", "calibration", "onboard", "app", "ros"}
ALLOWED = {
    "base": {"base"},
    "model": {"base", "model"},
    "sim": {"base", "model", "sim"},
    "io": {"base", "model", "io"},
    "planning": {"base", "model", "sim", "io", "planning"},
    "calibration": {"base", "model", "sim", "io", "calibration"},
    "onboard": {"base", "model", "sim", "io", "planning", "onboard"},
    "app": {"base", "model", "sim", "io", "planning", "calibration", "onboard", "app"},
    "ros": {"base", "model", "sim", "io", "planning", "calibration", "onboard", "ros"},
}
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "diagnostic_msgs", "rosgraph_msgs",
                "geometry_msgs", "sensor_msgs", "train_advisory_msgs", "rosidl_runtime_py", "rpyutils"}


def modules() -> dict[str, Path]:
    """Dotted module name (without ``train_advisory.``) -> file."""
    out = {}
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).with_suffix("")
        if "data" in rel.parts:   # the bundled data (config/launch holds a launch file)
            continue
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def layer(module: str) -> str:
    head = module.split(".")[0]
    if head == "__main__":
        return "app"
    return head if head in BASE else "base"


def imports(module: str, path: Path) -> list[tuple[str, int]]:
    """Every import of the file, function-local ones too: (absolute dotted name, line)."""
    tree = ast.parse(path.read_text(), str(path))
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                name = ".".join(["train_advisory", *base] + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.append((name, node.lineno))
            # `from train_advisory.io import resources` imports the module train_advisory.io.resources
            found += [(f"{name}.{a.name}", node.lineno) for a in node.names]
    return found


def internal_edges() -> dict[str, set[str]]:
    mods = modules()
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        for name, _ in imports(mod, path):
            if name.startswith("train_advisory."):
                target = name[len("train_advisory."):]
                while target and target not in mods:
                    target = target.rpartition(".")[0]
                if target and target != mod and not mod.startswith(target + ".") and target != "":
                    edges[mod].add(target)
    return edges


def test_the_package_top_is_small_and_split_into_subpackages():
    top = [p for p in PKG.glob("*.py")]
    subpackages = [p for p in PKG.iterdir() if (p / "__init__.py").is_file()]
    assert len(top) <= 8, sorted(p.name for p in top)
    assert len(subpackages) >= 4
    assert {p.name for p in subpackages} >= {"model", "sim", "planning", "onboard", "calibration", "io", "app", "ros"}


@pytest.mark.parametrize("module", sorted(modules()))
def test_imports_follow_the_layers(module):
    path = modules()[module]
    own = layer(module)
    for name, line in imports(module, path):
        root = name.split(".")[0]
        if root in ROS_PACKAGES:
            assert own == "ros", f"{path.name}:{line} imports {name}: ROS is imported only under ros/"
        if name.startswith("train_advisory."):
            target = name[len("train_advisory."):]
            other = layer(target)
            assert other in ALLOWED[own], f"{module} ({own}) imports {name} ({other}) at line {line}"


def test_no_import_cycles():
    edges = internal_edges()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(edges[m]):
            if state.get(n) == 1:
                cycle = stack[stack.index(n):] + [n]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)


def test_no_private_names_imported_across_modules():
    for mod, path in modules().items():
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("train_advisory"):
                private = [a.name for a in node.names if a.name.startswith("_") and a.name != "__version__"]
                assert not private, f"{mod} imports private {private} from {node.module} (line {node.lineno})"


def test_the_layer_check_sees_a_forbidden_import(tmp_path):
    """The checks above would catch a model module importing the simulator, an io module importing
    it, and a cycle."""
    assert "sim" not in ALLOWED["model"] and "planning" not in ALLOWED["calibration"]
    assert "sim" not in ALLOWED["io"] and "io" not in ALLOWED["sim"]
    fake = tmp_path / "x.py"
    fake.write_text("from train_advisory.sim.simulator import Simulator\nimport rclpy\n")
    names = [n for n, _ in imports("model.x", fake)]
    assert "train_advisory.sim.simulator" in names and "rclpy" in names
    assert layer("sim.simulator") not in ALLOWED[layer("model.x")]
    assert layer("sim.simulator") not in ALLOWED[layer("io.x")]


# MCAP is written in one place: the bag package (its crash-safe writer, and the salvage that writes an
# unfinished file again); everything else that records goes through its BagWriter.
BAG_PACKAGE = "io.bag"
MCAP_WRITERS = ("mcap.writer", "mcap_ros2.writer", "rosbags.rosbag2.writer", "rosbags.rosbag2.Writer")


def mcap_writer_imports(module: str, path: Path) -> list[str]:
    """The imports of an MCAP writer in the file: ``name (line N)``."""
    return [f"{name} (line {line})" for name, line in imports(module, path)
            if any(name == w or name.startswith(w + ".") for w in MCAP_WRITERS)]


def test_only_the_bag_package_writes_mcap():
    for module, path in modules().items():
        if module == BAG_PACKAGE or module.startswith(BAG_PACKAGE + "."):
            continue
        found = mcap_writer_imports(module, path)
        assert not found, f"{module} writes MCAP ({', '.join(found)}): record through train_advisory.io.bag.BagWriter"


def test_the_mcap_writer_check_sees_a_writer_import(tmp_path):
    """The check above would catch each way of importing a writer, and the bag package does import one."""
    fake = tmp_path / "x.py"
    fake.write_text("import mcap.writer\nfrom mcap.writer import Writer\nfrom mcap_ros2.writer import Writer as W\n"
                    "from rosbags.rosbag2 import Writer as R\nfrom mcap.reader import make_reader\n")
    assert [f.split(" ")[0] for f in mcap_writer_imports("io.x", fake)] == [
        "mcap.writer", "mcap.writer", "mcap.writer.Writer", "mcap_ros2.writer", "mcap_ros2.writer.Writer",
        "rosbags.rosbag2.Writer"]
    mods = modules()
    assert mcap_writer_imports("io.bag.writer", mods["io.bag.writer"])


# The independent reference shares no code with the engine: every module it reaches, from any of
# its own modules, directly or through the modules it imports (and the packages they sit in), is
# its own, plain data or the package's base — never the simulator, the force and energy functions
# or the per-car track table.
REFERENCE = "planning.reference"
REFERENCE_MODULES = sorted(m for m in modules() if m == REFERENCE or m.startswith(REFERENCE + "."))
REFERENCE_MAY_REACH = {*REFERENCE_MODULES, "planning.drive_rule", "model.line", "model.train", "model.wind",
                       "model.zones", "errors", "units", "_jit", "", "model", "planning"}  # last 3: package inits
ENGINE = ("sim", "model.forces", "model.energy", "model.track_profile")


def reached(module: str, edges: dict[str, set[str]] | None = None) -> set[str]:
    """Every module that importing ``module`` runs: its imports, theirs, and their packages."""
    edges = internal_edges() if edges is None else edges
    seen: set[str] = set()
    stack = [module]
    while stack:
        m = stack.pop()
        if m in seen:
            continue
        seen.add(m)
        stack += sorted(edges.get(m, ()))
        parts = m.split(".")
        stack += [".".join(parts[:i]) for i in range(len(parts))]   # its packages, "" the root
    return seen


@pytest.mark.parametrize("module", REFERENCE_MODULES)
def test_the_reference_shares_no_code_with_the_engine(module):
    reach = reached(module)
    assert reach <= REFERENCE_MAY_REACH, f"{module} reaches {sorted(reach - REFERENCE_MAY_REACH)}"
    assert not [m for m in reach for e in ENGINE if m == e or m.startswith(e + ".")]


def test_the_reference_check_sees_an_engine_import():
    """The walk finds the engine behind an indirect import (the optimiser reaches the kernel through
    the problem and the simulator), and would find it behind the reference too."""
    assert "sim.kernel" in reached("planning.optimizer")
    edges = internal_edges()
    edges[REFERENCE] = edges[REFERENCE] | {"planning.problem"}
    assert {"sim.simulator", "sim.kernel", "model.track_profile"} <= reached(REFERENCE, edges)
