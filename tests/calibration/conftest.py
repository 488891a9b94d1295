"""What the calibration tests share: synthetic measured runs from the package's generator
(train_advisory.app.synthetic_runs) on the bundled truth, with each test's changes."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import NamedTuple

import pytest

from train_advisory.app import synthetic_runs as gen
from train_advisory.io.measured_run import MeasuredRun, read_runs


class Generated(NamedTuple):
    """What the generator made (run id, path, truth figures) and the runs read back from the bags."""

    made: list[gen.GeneratedRun]
    runs: list[MeasuredRun]


class RunGenerator:
    """The bundled generator settings (bags/generator.yaml), changed per test, written and read back."""

    def __init__(self):
        self.base = gen.load_settings(gen.DEFAULT_SETTINGS)

    def settings(self, runs: list | None = None, effects: dict | None = None, seed: int | None = None,
                 recorder: dict | None = None, **truth) -> dict:
        """The bundled settings with ``runs`` (run dicts, or ids of the bundled runs to keep), the truth's
        ``effects`` and other truth keys (``relative``, ``section_power``), the seed and recorder changes."""
        s = copy.deepcopy(self.base)
        if seed is not None:
            s["seed"] = seed
        if runs is not None:
            s["runs"] = ([r for r in s["runs"] if r["run_id"] in runs] if all(isinstance(r, str) for r in runs)
                         else runs)
        if effects is not None:
            s["truth"]["effects"] = effects
        s["truth"].update({k: v for k, v in truth.items() if v is not None})
        if recorder:
            s["recorder"] = {**s["recorder"], **recorder}
        return s

    def generate(self, out: Path, **changes) -> Generated:
        made = gen.generate(self.settings(**changes), out)
        got = read_runs([m.path for m in made])
        assert not got.errors, got.errors
        return Generated(made, got.runs)


@pytest.fixture(scope="session")
def run_generator() -> RunGenerator:
    return RunGenerator()
