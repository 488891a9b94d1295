"""The bundled data, found through :mod:`importlib.resources`, and lookup of files by id.

The wheel carries the bundled data as package data under ``train_advisory/data/``: ``config/``
(lines, trains, journeys, TTOBench samples, settings, the stack files), ``bags/`` (the bundled
measured runs and their split) and ``msg/`` (the ``.msg`` files of ``train_advisory_msgs``, for
the bag type store). In a checkout those three are symlinks to the repository's top-level
``config/``, ``bags/`` and ``msg/msg/``, so an editable install and a regular one read the same
files. ``$TRAIN_ADVISORY_CONFIG`` replaces the config folder.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path
from typing import NamedTuple

from train_advisory.errors import InputError

DEFAULT_JOURNEY = "besancon_belfort"


def data_dir() -> Path:
    """The package's bundled data folder (installed unzipped, as pip always does)."""
    return Path(str(files("train_advisory") / "data"))


def config_dir() -> Path:
    """``$TRAIN_ADVISORY_CONFIG`` if set, else the bundled ``config/``."""
    return Path(os.environ.get("TRAIN_ADVISORY_CONFIG") or data_dir() / "config")


def bags_dir() -> Path:
    return data_dir() / "bags"


def msg_dir() -> Path:
    """The ``.msg`` files of ``train_advisory_msgs``."""
    return data_dir() / "msg"


def dmi_dir() -> Path:
    """The driver display's static files."""
    return Path(str(files("train_advisory") / "dmi"))


def bundled_path(relative: str | Path) -> Path | None:
    """``relative`` (for instance ``config/nodes.yaml``) under the bundled data, if it is there."""
    path = data_dir() / relative
    return path if path.exists() else None


def calibration_report_path() -> Path:
    """The bundled calibration report of the bundled train (``config/calibration/report.json``:
    the parameter uncertainty ``optimize --calibration bundled`` reads)."""
    return config_dir() / "calibration" / "report.json"


def _find(kind: str, item_id: str) -> Path:
    path = config_dir() / kind / f"{item_id}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in (config_dir() / kind).glob("*.yaml"))
        raise InputError(str(config_dir() / kind), f"{kind[:-1]}_id",
                         f"unknown id {item_id!r} (no {path.name}; known: {', '.join(known) or 'none'})")
    return path


def line_path(line_id: str) -> Path:
    return _find("lines", line_id)


def train_path(train_id: str) -> Path:
    return _find("trains", train_id)


def journey_path(journey_id: str = DEFAULT_JOURNEY) -> Path:
    return _find("journeys", journey_id)


def journey_setup(journey_file=None, line_file=None, train_file=None):
    """(journey, line, train): the journey file (default: the bundled default journey) and its
    line and train from config/, unless files are given."""
    from train_advisory.io.config_files import load_line, load_train
    from train_advisory.io.journey_file import load_journey
    journey = load_journey(journey_file or journey_path())
    line = load_line(line_file or line_path(journey.line_id))
    train = load_train(train_file or train_path(journey.train_id))
    return journey, line, train


class RunSplit(NamedTuple):
    """Bags of measured runs by their role in a calibration: fitted on (identification), only
    checked (validation), unlike the fitted ones and judging the effects (extrapolation)."""

    identification: list[Path]
    validation: list[Path]
    extrapolation: list[Path]


def bundled_split() -> RunSplit:
    """The bundled measured runs by role, per ``bags/split.yaml`` (``extrapolation`` optional)."""
    from train_advisory.io.checker import read_input

    data, check = read_input(bags_dir() / "split.yaml", "yaml")
    top = check.section(data, "", {"identification", "validation", "extrapolation"})
    runs = bags_dir() / "runs"
    return RunSplit([runs / r for r in top.strings("identification", nonempty=True)],
                    [runs / r for r in top.strings("validation", nonempty=True)],
                    [runs / r for r in top.strings("extrapolation", [])])


def bundled_runs() -> tuple[list[Path], list[Path]]:
    """The bundled measured runs split into (identification, validation), per ``bags/split.yaml``
    (the extrapolation runs: :func:`bundled_split`)."""
    split = bundled_split()
    return split.identification, split.validation
