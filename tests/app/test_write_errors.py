"""An output the program cannot write — here the file-size limit (RLIMIT_FSIZE: the EFBIG a full
disk or a quota also gives) — is one line naming the file and the cause, exit status 2, no
traceback, and the previous file as it was. One case per command that writes files."""

from __future__ import annotations

import re
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from train_advisory.io import resources

BIN = Path(sys.executable).parent
GOOD = "the previous good file\n"

# command (``OUT`` is the output folder), files there before the run, file-size limit in bytes
CASES = {
    "simulate --csv": (["simulate", "--minimum-time", "--csv", "OUT/run.csv"], ["run.csv"], 20_000),
    "optimize --out": (["optimize", "--from", "51900", "--to", "60000", "--running-time", "300", "--out", "OUT"],
                       ["plan.json", "plan.csv", "fig7_speed_energy.png"], 3_000),
    "calibrate --out": (["calibrate", "--no-plots", "--out", "OUT"], ["report.json", "calibrated_train.yaml"],
                        20_000),
    "bag-reindex": (["bag-reindex", "OUT"], ["metadata.yaml"], 1_000),
}


def _limited(limit: int):
    def setup():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))   # Python ignores SIGXFSZ: writes fail EFBIG
    return setup


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_write_error_is_one_line_naming_the_file_exit_2_and_the_previous_file_stays(tmp_path, case):
    argv, before, limit = CASES[case]
    out = tmp_path / "out"
    if case == "bag-reindex":     # a bundled run's bag, its metadata.yaml to be rebuilt
        shutil.copytree(resources.bags_dir() / "runs" / "r01_bes_bel_sporty", out)
    else:
        out.mkdir()
    for name in before:
        (out / name).write_text(GOOD)
    proc = subprocess.run([str(BIN / "train-advisory"), *[a.replace("OUT", str(out)) for a in argv]],
                          capture_output=True, text=True, timeout=600, preexec_fn=_limited(limit))
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    last = proc.stderr.strip().splitlines()[-1]
    m = re.fullmatch(r"train-advisory: error: cannot write (\S+): File too large", last)
    assert m, last
    named = Path(m.group(1))
    assert named.parent == out, named                     # the file meant, not a temporary one
    if named.name in before:
        assert named.read_text() == GOOD                  # the previous file as it was
    left = [p.name for p in out.iterdir() if p.name.startswith(".")]
    assert not left, left                                 # no temporary file, no staging folder
