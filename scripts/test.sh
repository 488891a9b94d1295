#!/usr/bin/env bash
# The whole test suite: set-up (idempotent, fast when up to date; its last step compiles the engine
# into numba's cache), lint, then pytest with its 15 slowest tests. Each stage prints its time.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -k physics -x`.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
stage_start=$SECONDS
stage() { echo "[test] stage $1: $((SECONDS - stage_start)) s" >&2; stage_start=$SECONDS; }
bash "$ROOT/scripts/setup.sh"
stage "set-up and compile"
# The driver-display tests drive Debian's headless Chromium, the system-clock fault test steps a
# node's clock with libfaketime; installed when missing and root.
missing=()
command -v chromium >/dev/null || missing+=(chromium)
compgen -G "/usr/lib/*/faketime/libfaketime.so.1" >/dev/null || missing+=(libfaketime)
if (( ${#missing[@]} )) && [[ $(id -u) == 0 ]] && command -v apt-get >/dev/null; then
  echo "[test] installing ${missing[*]} from Debian (driver display and clock fault tests)" >&2
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    "${missing[@]}" >/dev/null
fi
# DDS discovery stays on this machine, in tests and CI alike; tests pick their own ROS_DOMAIN_IDs.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
cd "$ROOT"
stage "browser"
.venv/bin/ruff check src tests benchmarks scripts
stage "lint"
status=0
.venv/bin/python -m pytest --durations=15 "$@" || status=$?
stage "tests"
exit $status
