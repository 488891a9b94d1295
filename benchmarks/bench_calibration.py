"""Calibration benchmark: `train-advisory calibrate` on the bundled runs (bags/split.yaml: 13 runs,
identification, validation and extrapolation), its wall time (target <= 60 s on the 2-core
development machine) and the error figures. Prints one JSON object; times are medians over
``--repeat`` runs in this process (the numba compile of the first run is reported apart as
``first_call_s``).

    .venv/bin/python benchmarks/bench_calibration.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time

from train_advisory.calibration import identification as cal
from train_advisory.calibration.outputs import write_outputs
from train_advisory.calibration.report import calibrate_runs
from train_advisory.io.config_files import load_train
from train_advisory.io.measured_run import read_runs
from train_advisory.io.resources import bundled_split, train_path


def once(split, nominal, plots: bool) -> dict:
    t0 = time.perf_counter()
    ident = read_runs(split.identification)
    valid = read_runs(split.validation)
    extra = read_runs(split.extrapolation)
    t_read = time.perf_counter() - t0
    report = calibrate_runs(ident.runs, valid.runs, nominal, extrapolation=extra.runs)
    t_cal = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        write_outputs(report, tmp, plots=plots)
    return {"read_s": t_read, "calibrate_wall_s": t_cal, "with_outputs_s": time.perf_counter() - t0,
            "report": report}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    split = bundled_split()
    nominal = load_train(train_path("tgv_dasye"))
    t0 = time.perf_counter()
    first = once(split, nominal, plots=False)
    first_call = time.perf_counter() - t0
    runs = [once(split, nominal, plots=True) for _ in range(args.repeat)]
    report = runs[-1]["report"]
    models = report.identification
    t = time.perf_counter()
    n_eval = 200
    for _ in range(n_eval):
        for m in models:
            m.residual(report.calibrated.train)
    eval_ms = 1e3 * (time.perf_counter() - t) / n_eval
    d = report.to_dict()
    out = {
        "runs": {k: len(d["runs"][k]) for k in ("identification", "validation", "extrapolation")},
        "first_call_s": round(first_call, 2),
        "calibrate_wall_s": round(statistics.median(r["calibrate_wall_s"] for r in runs), 2),
        "read_bags_s": round(statistics.median(r["read_s"] for r in runs), 2),
        "calibrate_with_figures_s": round(statistics.median(r["with_outputs_s"] for r in runs), 2),
        "target_calibrate_wall_s": 60.0,
        "model_evaluation_ms": round(eval_ms, 2),
        "identification_fit_evaluations": report.calibrated.fit.evaluations,
        "error_pct": {k: {s: (round(v, 3) if v is not None else None) for s, v in e.items()}
                      for k, e in d["error_pct"].items()},
        "effects_selected": [e["id"] for e in d["effects"]["selected"]],
        "unexplained": d["effects"]["unexplained"],
        "samples_per_run": int(statistics.median(len(m.sample_position_m) for m in models)),
        "spacing_m": cal.SAMPLE_SPACING_M,
        "repeat": args.repeat,
    }
    del first
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
