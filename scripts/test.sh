#!/usr/bin/env bash
# The whole test suite: set-up (idempotent, fast when up to date), lint, then pytest.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -k physics -x`.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$ROOT/scripts/setup.sh"
# The driver-display tests drive Debian's headless Chromium; installed when missing and root.
if ! command -v chromium >/dev/null && [[ $(id -u) == 0 ]] && command -v apt-get >/dev/null; then
  echo "[test] installing chromium from Debian (driver display tests)" >&2
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null
fi
# DDS discovery stays on this machine, in tests and CI alike; tests pick their own ROS_DOMAIN_IDs.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
cd "$ROOT"
.venv/bin/ruff check src tests benchmarks scripts bags
# numba compiles the engine's variants on first use (several minutes on 2 cores) and caches them
# next to the sources: once here, so no test pays it inside its own timeout
.venv/bin/python scripts/warm_up.py
exec .venv/bin/python -m pytest "$@"
