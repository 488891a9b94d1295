"""The files of a calibration: report.json (strict JSON), calibrated_train.yaml, residuals.csv,
figures, report.md.

    write_outputs(report, out_dir)

Each file is written atomically (:mod:`train_advisory.io.atomic`): a calibration that fails
half-way (a full disk, a file-size limit) leaves the previous files of ``out_dir`` as they were.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from train_advisory.calibration.report import RESIDUALS_CSV_COLUMNS, CalibrationReport, calibrated_train
from train_advisory.io.atomic import atomic_files, write_text
from train_advisory.io.config_files import save_train
from train_advisory.io.csv_files import write_csv


def write_outputs(report: CalibrationReport, out_dir: str | Path, plots: bool = True) -> dict[str, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"report": out / "report.json", "train": out / "calibrated_train.yaml", "residuals": out / "residuals.csv"}
    write_text(files["report"], json.dumps(_finite(report.to_dict()), indent=2, default=_json_default,
                                           allow_nan=False) + "\n")
    sel = ", ".join(e.id for e in report.search.selected) or "none"
    save_train(calibrated_train(report), files["train"],
               header=f"Calibrated by train-advisory calibrate on runs: "
                      f"{', '.join(m.run_id for m in report.identification)}\n"
                      f"Effects added: {sel}. Nominal file: {report.nominal.source}")
    write_csv(files["residuals"], RESIDUALS_CSV_COLUMNS, report.residual_rows())
    if plots:
        from train_advisory.calibration.figures import write_figures, write_markdown
        with atomic_files(out) as stage:   # the figures and report.md are written there, then moved in
            staged = write_figures(report, stage)
            staged["markdown"] = write_markdown(report, stage, {**files, **staged})
        files.update({key: out / path.name for key, path in staged.items()})
    return files


def _finite(x):
    """NaN and infinities as null: JSON has neither."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (float, np.floating)) and not np.isfinite(x):
        return None
    return x


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
