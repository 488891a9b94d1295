"""Atomic outputs: a write that fails half-way (here: the file-size limit, RLIMIT_FSIZE, in a
subprocess; or an error raised while writing) leaves the previous good file as it was and no
temporary file; every output writer of the package goes through io/atomic.py."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from train_advisory.io import atomic
from train_advisory.io.atomic import atomic_files, atomic_open, atomic_path, write_bytes, write_text

PKG = Path(__file__).resolve().parents[2] / "src" / "train_advisory"
GOOD = "the previous good file\n"

# a writer of each output kind, run in a subprocess whose files may not grow past LIMIT bytes;
# argv: case, output folder, limit
WRITERS = textwrap.dedent("""
    import resource, sys
    from pathlib import Path
    from types import SimpleNamespace
    import numpy as np
    case, out, limit = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])

    def plan():
        from train_advisory.planning.plan import Plan
        from train_advisory.planning.problem import Residuals
        n = 2000
        start = np.arange(n) * 200.0
        return Plan(line_id="l", train_id="t", origin_m=0.0, destination_m=n * 200.0, start_time_s=0.0,
                    scheduled_arrival_s=9000.0, segment_length_m=200.0, start_m=start, end_m=start + 200.0,
                    u=np.linspace(-1, 1, n), speed_mps=np.ones(n), passing_time_s=np.arange(n) * 4.0,
                    exit_speed_mps=np.ones(n), exit_time_s=np.arange(n) * 4.0 + 4.0, energy_j=1e9,
                    running_time_s=8000.0, residuals=Residuals(0.0, 0.0, 0.0, 0.0, True), trajectory=None)

    def report(big):
        from train_advisory.io import resources
        from train_advisory.io.config_files import load_train
        train = load_train(resources.train_path("tgv_dasye"))
        return SimpleNamespace(to_dict=lambda: {"error_pct": list(range(100_000)) if big else 1.0},
                               with_effects=train, nominal=train, search=SimpleNamespace(selected=[]),
                               identification=[SimpleNamespace(run_id="r1")],
                               residual_rows=lambda: [("r1", "identification", 1.0, 1.1, 1.0, 1.0, 10.0, 1.0, 0.1)])

    def figure(path):
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots()
        ax.plot(np.random.default_rng(1).normal(size=2000))
        fig.savefig(path, dpi=100)

    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))   # from here on, writes fail past it
    if case == "plan.json":
        plan().write_json(out / "plan.json", note="x")
    elif case == "plan.csv":
        from train_advisory.planning.plan import write_plan_csv
        write_plan_csv(out / "plan.csv", [plan()])
    elif case == "calibrated_train.yaml":
        from train_advisory.io.config_files import save_train
        save_train(report(False).with_effects, out / "calibrated_train.yaml", header="calibrated")
    elif case == "report.json":
        from train_advisory.calibration.outputs import write_outputs
        write_outputs(report(True), out, plots=False)
    elif case == "report.json+calibrated_train.yaml":   # report.json fits, the train does not
        from train_advisory.calibration.outputs import write_outputs
        write_outputs(report(False), out, plots=False)
    elif case == "figure.png":
        from train_advisory.io.atomic import atomic_path
        with atomic_path(out / "figure.png") as tmp:
            figure(tmp)
    elif case == "figures":                             # several files staged, the last too big
        from train_advisory.io.atomic import atomic_files
        with atomic_files(out) as stage:
            (stage / "report.md").write_text("# new report\\n")
            figure(stage / "residual.png")
    elif case == "summary.json":                        # the simulated train's summary write
        import json
        from train_advisory.io.atomic import write_text
        write_text(out / "summary.json", json.dumps({"t": list(range(100_000))}))
""")

CASES = {   # case -> (files there before, file-size limit in bytes)
    "plan.json": (["plan.json"], 20_000),
    "plan.csv": (["plan.csv"], 20_000),
    "calibrated_train.yaml": (["calibrated_train.yaml"], 400),
    "report.json": (["report.json", "calibrated_train.yaml"], 20_000),
    "report.json+calibrated_train.yaml": (["calibrated_train.yaml"], 400),
    "figure.png": (["figure.png"], 4_000),
    "figures": (["report.md", "residual.png"], 4_000),
    "summary.json": (["summary.json"], 20_000),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_write_that_fails_half_way_leaves_the_previous_file(tmp_path, case):
    before, limit = CASES[case]
    out = tmp_path / "out"
    out.mkdir()
    for name in before:
        (out / name).write_text(GOOD)
    script = tmp_path / "writers.py"
    script.write_text(WRITERS)
    proc = subprocess.run([sys.executable, str(script), case, str(out), str(limit)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode != 0 and "File too large" in proc.stderr, proc.stderr[-3000:]
    # the error names the file meant (in ``out``), not the temporary one, and the cause
    last = proc.stderr.strip().splitlines()[-1]
    m = re.fullmatch(r"train_advisory\.errors\.OutputError: cannot write (\S+): File too large", last)
    assert m and Path(m.group(1)).parent == out and not Path(m.group(1)).name.startswith("."), last
    names = sorted(p.name for p in out.iterdir())
    expected = sorted(set(before) | ({"report.json"} if case == "report.json+calibrated_train.yaml" else set()))
    assert names == expected, names   # no temporary file, no staging folder, nothing half-written
    for name in before:
        assert (out / name).read_text() == GOOD, name


def test_the_writers_write_when_nothing_fails(tmp_path):
    script = tmp_path / "writers.py"
    script.write_text(WRITERS)
    for case in ("plan.json", "plan.csv", "report.json+calibrated_train.yaml", "figures"):
        out = tmp_path / case
        out.mkdir()
        (out / "report.md").write_text(GOOD)
        proc = subprocess.run([sys.executable, str(script), case, str(out), str(2**30)], capture_output=True,
                              text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        names = sorted(p.name for p in out.iterdir())
        assert not [n for n in names if n.startswith(".")], names
        if case == "figures":
            assert (out / "report.md").read_text() == "# new report\n" and (out / "residual.png").stat().st_size
        if case == "plan.json":
            import json
            assert len(json.loads((out / "plan.json").read_text())["segments"]) == 2000
        if case == "plan.csv":
            assert len((out / "plan.csv").read_text().splitlines()) == 2001   # the header and 2000 segments
        if case == "report.json+calibrated_train.yaml":
            assert (out / "residuals.csv").read_text().startswith("run_id,set,")


def test_an_error_while_writing_leaves_the_previous_file(tmp_path):
    path = tmp_path / "plan.json"
    path.write_text(GOOD)
    with pytest.raises(RuntimeError), atomic_open(path) as fh:
        fh.write('{"segments": [')
        raise RuntimeError("serialisation failed half-way")
    with pytest.raises(RuntimeError), atomic_path(tmp_path / "fig.png") as tmp:
        tmp.write_bytes(b"half a png")
        raise RuntimeError("savefig failed")
    with pytest.raises(RuntimeError), atomic_files(tmp_path) as stage:
        (stage / "plan.json").write_text("new")
        raise RuntimeError("the next figure failed")
    assert path.read_text() == GOOD
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.json"]


def test_the_helpers_replace_whole_files_with_the_usual_permissions(tmp_path):
    path = tmp_path / "a.txt"
    write_text(path, "one")
    write_text(path, "two")
    write_bytes(tmp_path / "b.bin", b"\x00\x01")
    with atomic_path(tmp_path / "c.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path and not tmp.exists()
    assert not (tmp_path / "c.png").exists()      # nothing written: nothing replaced
    assert path.read_text() == "two" and (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.bin"]
    assert path.stat().st_mode & 0o777 == atomic._FILE_MODE
    with pytest.raises(ValueError):
        with atomic_open(path, "a"):
            pass


# where a file may be written in place: the helper itself, and the figure and report functions,
# which write where their callers say — a temporary path (atomic_path) or a staging folder
# (atomic_files); optimize.py and calibration/outputs.py call them so. Elsewhere a write is only
# allowed into a name bound by ``with atomic_path(...) as tmp`` / ``with atomic_files(...) as stage``.
IN_PLACE_ALLOWED = {"io/atomic.py", "planning/figures.py", "calibration/figures.py"}
WRITERS_OF_FILES = ("write_text", "write_bytes", "savefig", "dump", "to_csv", "tofile")


def _staged_names(tree: ast.AST) -> set[str]:
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.With, ast.AsyncWith)):
            for item in node.items:
                call = item.context_expr
                func = call.func if isinstance(call, ast.Call) else None
                name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
                if name in ("atomic_path", "atomic_files") and isinstance(item.optional_vars, ast.Name):
                    names.add(item.optional_vars.id)
    return names


def _root_name(node: ast.AST) -> str:
    """``tmp`` for ``tmp``, ``tmp / "x"``, ``(stage / "a").with_suffix(...)``."""
    while True:
        if isinstance(node, ast.Name):
            return node.id
        if isinstance(node, ast.BinOp):
            node = node.left
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            node = node.func.value
        elif isinstance(node, ast.Attribute):
            node = node.value
        else:
            return ""


def _in_place_writes(tree: ast.AST) -> list[int]:
    staged = _staged_names(tree) | {"atomic"}
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        func = node.func
        if isinstance(func, ast.Attribute):   # path.write_text(...), fig.savefig(path), json.dump(doc, fh)
            target = node.args[0] if func.attr in ("savefig", "to_csv", "tofile") and node.args else func.value
            if func.attr == "dump" and len(node.args) > 1:
                target = node.args[1]
            elif func.attr == "dump" and not any(k.arg == "stream" for k in node.keywords):
                continue      # yaml.dump(data): returns the text, writes nothing
            if func.attr in WRITERS_OF_FILES and _root_name(target) not in staged:
                found.append(node.lineno)
            name, at, target = func.attr, 0, func.value        # path.open(mode)
        else:
            name, at = (func.id if isinstance(func, ast.Name) else ""), 1   # open(file, mode)
            target = node.args[0] if node.args else None
        if name == "open" and _root_name(target) not in staged:
            mode = node.args[at] if len(node.args) > at else next((k.value for k in node.keywords
                                                                  if k.arg == "mode"), None)
            if isinstance(mode, ast.Constant) and isinstance(mode.value, str) and set(mode.value) & set("wax+"):
                found.append(node.lineno)
    return found


def test_every_output_writer_goes_through_the_atomic_helper():
    offenders = {}
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).as_posix()
        if rel in IN_PLACE_ALLOWED or rel.startswith("data/"):
            continue
        lines = _in_place_writes(ast.parse(path.read_text()))
        if lines:
            offenders[rel] = lines
    assert not offenders, offenders
    optimize = (PKG / "app" / "cli" / "optimize.py").read_text()
    assert optimize.count("with atomic_path(") == 6 and optimize.count("figures.fig") == 6


def test_the_in_place_write_detector_itself():
    def flagged(code: str) -> int:
        return len(_in_place_writes(ast.parse(textwrap.dedent(code))))

    assert flagged("Path(p).write_text('x')") == 1
    assert flagged("with open(p, 'w') as fh:\n    json.dump(d, fh)") == 2
    assert flagged("fig.savefig(out / 'f.png')") == 1
    assert flagged("yaml.dump(d, Dumper=D)") == 0 and flagged("yaml.dump(d, stream=fh)") == 1
    assert flagged("p.open('wb')") == 1 and flagged("open(p)") == 0 and flagged("p.open('rb')") == 0
    assert flagged("with atomic_path(p) as tmp:\n    fig.savefig(tmp)") == 0
    assert flagged("with atomic.atomic_path(p) as tmp, tmp.open('wb') as out:\n    out.write(b'x')") == 0
    assert flagged("with atomic_files(out) as stage:\n    (stage / 'r.md').write_text('x')") == 0
    assert flagged("write_text(p, 'x')\natomic.write_bytes(p, b'x')") == 0
