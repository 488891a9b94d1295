"""Compile every variant of the engine the project uses, once, into numba's on-disk cache: the
last step of ``scripts/setup.sh``, so a fresh clone's first run (and every test) only loads the
machine code. Both train variants (nominal, and with effects beyond the paper) on the bundled
default journey, the independent reference, and the calibration's inverse model. The two train
variants compile in two processes at once (one per core; numba's cache is safe for that, see
``train_advisory._jit``). When the cache is up to date this takes a few seconds (it loads and
checks every variant).

    .venv/bin/python scripts/warm_up.py [--json] [--variant nominal|effects]

``--json`` prints the report (seconds and compiled functions per variant) as one JSON object on
stdout; set ``NUMBA_CACHE_DIR`` to an empty folder to time the compilation from nothing (what
``benchmarks/bench_simulator.py`` does).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

from train_advisory._jit import counting_compilations
from train_advisory.calibration.inverse import N_OUT, net_energy_at, reconstruct
from train_advisory.io import resources
from train_advisory.planning.warm_up import VariantTime, WarmUpReport, warm_up
from train_advisory.sim.simulator import Simulator


def calibration_variants(sim: Simulator) -> VariantTime:
    """The inverse model of calibration (command and energy reconstructed from a measured run)."""
    t0 = time.perf_counter()
    with counting_compilations() as seen:
        s = np.linspace(100.0, 200.0, 8)
        v = np.full(8, 10.0)
        a = np.zeros(8)
        reconstruct(sim.params, sim.effects, sim.profile.cells, s, v, a, np.zeros((8, N_OUT)))
        net_energy_at(sim.params, sim.effects, sim.profile.cells, s, v, a, 1.0, np.arange(4), np.zeros(4),
                      np.zeros(4))
    return VariantTime("calibration_inverse", time.perf_counter() - t0, seen.count)


VARIANTS = ("nominal", "effects")


def one_variant(label: str) -> dict:
    """Warm up one train variant in this process: {variant name: {seconds, compiled_functions}}."""
    journey, line, train = resources.journey_setup()
    route = journey.route(line)
    each = train if label == "nominal" else train.with_effects(tunnel_extra_c_n_per_mps2=1.0)
    sim = Simulator(route.line, each)
    # the reference's compiled code does not depend on the train's effects: once is enough
    result = warm_up(sim, route.origin_m, reference=label == "nominal")
    return WarmUpReport((*result.variants, calibration_variants(sim))).as_dict()["variants"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    ap.add_argument("--variant", choices=VARIANTS, help="only this train variant, in this process")
    args = ap.parse_args()
    if args.variant:
        print(json.dumps(one_variant(args.variant)))
        return 0
    t0 = time.perf_counter()
    workers = {label: subprocess.Popen([sys.executable, __file__, "--variant", label], stdout=subprocess.PIPE,
                                       text=True)
               for label in VARIANTS}
    report = {}
    for label, proc in workers.items():
        out, _ = proc.communicate()
        if proc.returncode != 0:
            print(f"[warm-up] error: the {label} variant failed (exit {proc.returncode}; its error above)",
                  file=sys.stderr)
            return 1
        report[label] = json.loads(out)
    total_s = time.perf_counter() - t0
    compiled = sum(v["compiled_functions"] for variants in report.values() for v in variants.values())
    if args.json:
        print(json.dumps({"seconds": round(total_s, 2), "compiled_functions": compiled, "variants": report},
                         indent=2))
    print(f"[warm-up] {compiled} functions compiled, every variant of the engine cached, in {total_s:.0f} s"
          + (" (all loaded from the cache)" if compiled == 0 else ""), file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
