"""Where the bundled data lives, and lookup of line and train files by id."""

from __future__ import annotations

import os
from pathlib import Path

from .errors import InputError

PROJECT_ROOT = Path(__file__).resolve().parents[2]


def config_dir() -> Path:
    """``$TRAIN_ADVISORY_CONFIG`` if set, else the repository's ``config/``."""
    return Path(os.environ.get("TRAIN_ADVISORY_CONFIG", PROJECT_ROOT / "config"))


DEFAULT_JOURNEY = "besancon_belfort"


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
    from .config_files import load_line, load_train
    from .journey import load_journey
    journey = load_journey(journey_file or journey_path())
    line = load_line(line_file or line_path(journey.line_id))
    train = load_train(train_file or train_path(journey.train_id))
    return journey, line, train


def bags_dir() -> Path:
    return PROJECT_ROOT / "bags"


def bundled_runs() -> tuple[list[Path], list[Path]]:
    """The bundled measured runs split into (identification, validation), per ``bags/split.yaml``."""
    import yaml

    split = yaml.safe_load((bags_dir() / "split.yaml").read_text())
    runs = bags_dir() / "runs"
    return [runs / r for r in split["identification"]], [runs / r for r in split["validation"]]
