"""Line and train files of either format, chosen by suffix: the project's YAML, or TTOBench JSON."""

from __future__ import annotations

from pathlib import Path

from train_advisory.io.config_files import load_line, load_train
from train_advisory.io.ttobench import load_ttobench_track, load_ttobench_train
from train_advisory.model.line import Line
from train_advisory.model.train import Train


def load_line_file(path: str | Path) -> Line:
    """A line: TTOBench track JSON (``.json``) or a line YAML."""
    return load_ttobench_track(path) if str(path).endswith(".json") else load_line(path)


def load_train_file(path: str | Path) -> Train:
    """A train: TTOBench train JSON (``.json``) or a train YAML."""
    return load_ttobench_train(path) if str(path).endswith(".json") else load_train(path)
