"""CSV output files (``plan.csv``, ``simulate --csv``, the calibration's ``residuals.csv``).

    write_csv(out / "plan.csv", ("start_m", "u"), [(0.0, 1.0), (200.0, 0.5)])

One header line with the column names, then one line per row, comma-separated, ``\\n`` line
ends, UTF-8; written atomically (:mod:`train_advisory.io.atomic`). Numbers are written so that
they read back exactly: a float as its ``repr`` (shortest round-trip form; ``nan``, ``inf``,
``-inf`` as Python writes them), an integer as an integer, a bool as ``true``/``false``, None as
an empty field; strings as given (quoted by the csv module when they need it).
"""

from __future__ import annotations

import csv
import numbers
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from train_advisory.io.atomic import atomic_open


def csv_field(value) -> str:
    """The text of one field (see the module's docstring)."""
    if value is None:
        return ""
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    raise TypeError(f"not a CSV field: {type(value).__name__}")


def write_csv(path: str | Path, columns: Sequence[str], rows: Iterable[Sequence]) -> None:
    """Write ``columns`` as the header and each of ``rows`` (as many fields as columns) to
    ``path``, atomically. A row of the wrong length is a ``ValueError`` and leaves ``path`` as it
    was."""
    columns = [str(c) for c in columns]
    with atomic_open(path, "w") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(columns)
        for i, row in enumerate(rows):
            fields = [csv_field(v) for v in row]
            if len(fields) != len(columns):
                raise ValueError(f"{path}: row {i} has {len(fields)} fields for {len(columns)} columns")
            writer.writerow(fields)


__all__ = ["csv_field", "write_csv"]
