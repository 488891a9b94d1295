"""``train-advisory calibrate``: calibrate the train on measured runs, find the effect the model lacks."""

from __future__ import annotations

import argparse
import sys

from train_advisory.app.cli.common import ProgressBar
from train_advisory.calibration.outputs import write_outputs
from train_advisory.calibration.report import calibrate_runs, load_settings, select_runs
from train_advisory.errors import InputError
from train_advisory.io import resources
from train_advisory.io.config_files import load_train
from train_advisory.io.formats import load_line_file, load_train_file
from train_advisory.io.measured_run import read_runs


def add_parser(sub) -> None:
    p: argparse.ArgumentParser = sub.add_parser("calibrate", help="calibrate the train on measured runs (bags), "
                                                                  "find the missing effect")
    p.add_argument("--runs", nargs="+", metavar="BAG", help="identification bags (rosbag2 folders); default: the "
                   "bundled runs of bags/split.yaml")
    p.add_argument("--validate", nargs="+", metavar="BAG", default=[], help="validation bags, never used to fit")
    p.add_argument("--extrapolate", nargs="+", metavar="BAG", default=[],
                   help="extrapolation bags: runs unlike the identification runs (another driving style, the "
                        "other direction), never fitted; the effects are chosen by how well they are predicted")
    p.add_argument("--line", help="line file; default: config/lines/<RunInfo.line_id>.yaml")
    p.add_argument("--train", help="train file; default: config/trains/<RunInfo.train_id>.yaml")
    p.add_argument("--settings", help="calibration settings YAML (default config/calibration.yaml)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures and report.md")
    p.add_argument("--progress", action="store_true", help="show the progress bar even when not on a terminal")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run)


def run(args) -> int:
    if not args.runs and not args.validate and not args.extrapolate:
        ident_paths, valid_paths, extra_paths = resources.bundled_split()
        print(f"calibrate: the bundled runs ({len(ident_paths)} identification, {len(valid_paths)} validation, "
              f"{len(extra_paths)} extrapolation; bags/split.yaml)", flush=True)
    elif not args.runs:
        raise InputError("--runs", None, "give the identification bags with --runs BAG [BAG ...]")
    else:
        ident_paths, valid_paths, extra_paths = args.runs, args.validate or [], args.extrapolate or []
    settings_path = args.settings or str(resources.config_dir() / "calibration.yaml")
    cal_settings, search_settings = load_settings(settings_path)
    line = load_line_file(args.line) if args.line else None
    train = load_train_file(args.train) if args.train else None
    bar = ProgressBar(len(ident_paths) + len(valid_paths) + len(extra_paths) + 25, "calibrate",
                      enabled=True if args.progress else None)
    done = [0]

    def step(note: str):
        done[0] += 1
        bar.update(done[0], note)

    ident = read_runs(ident_paths, line, train)
    step("identification bags read")
    valid = read_runs(valid_paths, line, train)
    step("validation bags read")
    extra = read_runs(extra_paths, line, train)
    step("extrapolation bags read")
    rejected = ident.errors + valid.errors + extra.errors
    for err in rejected:
        print(f"calibrate: skipped bag: {err}", file=sys.stderr)
    if not ident.runs:
        bar.close()
        raise InputError("--runs", None, "no usable identification run (every bag was rejected)")
    nominal = train or load_train(resources.train_path(ident.runs[0].train.train_id))
    chosen = select_runs(ident.runs, valid.runs, nominal.train_id, extra.runs)
    for why in chosen.skipped:
        print(f"calibrate: skipped {why}", file=sys.stderr)
    runs_i, runs_v, runs_x = chosen.identification, chosen.validation, chosen.extrapolation
    report = calibrate_runs(runs_i, runs_v, nominal, cal_settings, search_settings, rejected, progress=step,
                            extrapolation=runs_x)
    step("figures")
    files = write_outputs(report, args.out, plots=not args.no_plots)
    bar.update(bar.total, "done")
    bar.close()
    d = report.to_dict()
    err = d["error_pct"]

    def f(x):
        return "   -  " if x is None else f"{x:6.2f}"

    print(f"calibrate: {len(runs_i)} identification, {len(runs_v)} validation, {len(runs_x)} extrapolation runs, "
          f"{len(rejected)} bags rejected; {report.wall_s:.1f} s")
    print("  energy error (%)   identification  validation  extrapolation")
    for name in ("nominal", "calibrated", "with_effects"):
        print(f"  {name:<18} {f(err[name]['identification'])}          {f(err[name]['validation'])}      "
              f"{f(err[name]['extrapolation'])}")
    sel = d["effects"]["selected"]
    if sel:
        for e in sel:
            params = ", ".join(f"{k}={v:.4g}" for k, v in e["parameters"].items())
            by = " (named by the kinematics)" if e["evidence"].get("selected_by") == "kinematics" else ""
            print(f"  effect found: {e['id']} ({params}), held-out error "
                  f"-{e['evidence']['error_reduction_pct']:.0f} %{by}")
    else:
        print("  effect found: none")
    nf = d["effects"]["noise_floor"]
    if "floor_pct" in nf:
        print(f"  held-out error {d['effects']['held_out_error_pct']['with_effects']:.2f} %, unexplained above "
              f"{nf['threshold_pct']:.2f} % ({nf['factor']:g} x the noise floor {nf['floor_pct']:.3f} % from the data)")
    if d["effects"]["unexplained"]:
        print(f"  residual unexplained: {' '.join(d['effects']['notes'])}")
    print(f"  wrote {', '.join(str(files[k]) for k in ('report', 'train', 'residuals'))}"
          + (f", {files['markdown']}" if "markdown" in files else ""))
    return 0
