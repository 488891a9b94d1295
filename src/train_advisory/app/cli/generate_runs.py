"""``train-advisory generate-runs --out DIR``: synthetic measured runs, to test a calibration on.

A truth model (the nominal train with moved parameters and undeclared effects) is driven by
drivers of several styles and an eco-driver following the project's plan, and a recorder writes
one bag per run (:mod:`train_advisory.app.synthetic_runs`). The settings default to
``bags/generator.yaml``, the truth of the bundled runs; the generation is deterministic (the seed
is in the settings), so ``--out bags/runs`` in a checkout writes the bundled bags again."""

from __future__ import annotations

import argparse
from pathlib import Path

from train_advisory.app.synthetic_runs import DEFAULT_SETTINGS, generate, load_settings


def add_parser(sub) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "generate-runs", help="generate synthetic measured runs (bags) from a truth model, to test a calibration")
    p.add_argument("--settings", type=Path, default=DEFAULT_SETTINGS,
                   help="generator settings YAML: truth, recorder, drivers, runs (default: bags/generator.yaml)")
    p.add_argument("--out", type=Path, required=True, help="output folder: one rosbag2 folder per run")
    p.set_defaults(func=run)


def run(args) -> int:
    for made in generate(load_settings(args.settings), args.out, progress=print):
        print(f"{made.run_id}: {made.running_time_s:.0f} s, {made.net_energy_j / 3.6e6:.0f} kWh, "
              f"stopped {made.stop_error_m:+.1f} m from the platform -> {made.path}")
    return 0
