"""The files of a calibration: report.json (strict JSON), calibrated_train.yaml, figures, report.md.

    write_outputs(report, out_dir)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from train_advisory.calibration.report import CalibrationReport, calibrated_train
from train_advisory.io.config_files import save_train


def write_outputs(report: CalibrationReport, out_dir: str | Path, plots: bool = True) -> dict[str, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"report": out / "report.json", "train": out / "calibrated_train.yaml"}
    files["report"].write_text(json.dumps(_finite(report.to_dict()), indent=2, default=_json_default,
                                          allow_nan=False) + "\n")
    sel = ", ".join(e.id for e in report.search.selected) or "none"
    save_train(calibrated_train(report), files["train"],
               header=f"Calibrated by train-advisory calibrate on runs: "
                      f"{', '.join(m.run_id for m in report.identification)}\n"
                      f"Effects added: {sel}. Nominal file: {report.nominal.source}")
    if plots:
        from train_advisory.calibration.figures import write_figures, write_markdown
        files.update(write_figures(report, out))
        files["markdown"] = write_markdown(report, out, files)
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
