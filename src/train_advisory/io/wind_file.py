"""Wind files: YAML or JSON with ``position_m`` and ``along_track_mps``."""

from __future__ import annotations

from pathlib import Path

from train_advisory.io.checker import read_input
from train_advisory.model.wind import WindProfile

# the WindProfile message as a file; its ``header`` may be there (a message dump) and is ignored
WIND_KEYS = {"position_m", "along_track_mps", "header"}


def load_wind(path: str | Path) -> WindProfile:
    """Load a wind file: YAML or JSON (``*.json``) with lists ``position_m`` and ``along_track_mps``."""
    data, check = read_input(Path(path))
    top = check.section(data, "", WIND_KEYS)
    top.section("header", None, required=False)
    position = top.numbers("position_m")
    wind = top.numbers("along_track_mps")
    # the profile checks the rest: as many winds as positions, strictly increasing, plausible
    return WindProfile.from_arrays(position, wind, str(path))
