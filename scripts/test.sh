#!/usr/bin/env bash
# The whole test suite: set-up (idempotent, fast when up to date), lint, then pytest.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -k physics -x`.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$ROOT/scripts/setup.sh"
# DDS discovery stays on this machine, in tests and CI alike; tests pick their own ROS_DOMAIN_IDs.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
cd "$ROOT"
.venv/bin/ruff check src tests benchmarks scripts bags
exec .venv/bin/python -m pytest "$@"
