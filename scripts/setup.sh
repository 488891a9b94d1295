#!/usr/bin/env bash
# Set up the project on a bare Debian machine with Python 3.11 and no ROS installed.
#
#   1. .venv/                      a virtual environment with the ROS 2 Jazzy wheels and the
#                                  Python dependencies (requirements*.txt)
#   2. the CMake exports of the wheels are pointed at this interpreter (they name the manylinux
#      build image's include dirs; see ../shared/notes/ros2-from-pip.md, obstacle 4)
#   3. msg/ (train_advisory_msgs) is built with cmake and installed into .venv
#   4. this package is installed into .venv in editable mode (console script train-advisory)
#   5. roslibjs (npm package roslib, pinned) into .venv/share/train-advisory for the driver
#      display; the bridge serves it with the page (npm comes from Debian when missing and root)
#   6. the engine compiled into numba's on-disk cache (scripts/warm_up.py: every variant, about
#      1.5 minutes on 2 cores from nothing, a few seconds to check when up to date), so the first
#      run of the stack loads machine code instead of compiling it
#
# Steps 1-5 are skipped when their inputs have not changed since they last ran (stamp files under
# .venv/.stamps hold a hash of the inputs); step 6 checks numba's cache itself (it recompiles what
# a source change made stale), so a re-run takes a few seconds.
# Environment: PYTHON (interpreter, default python3.11 or python3), TRAIN_ADVISORY_VENV (venv dir).
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV=${TRAIN_ADVISORY_VENV:-$ROOT/.venv}
PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
STAMPS=$VENV/.stamps
BUILD=$ROOT/build/msg

log() { printf '[setup] %s\n' "$*" >&2; }
digest() { cat "$@" | sha256sum | cut -c1-16; }
# pip warns once per package about this machine's extra index folders that do not exist; keep
# its other messages.
quiet_pip() { "$VPY" -m pip "$@" 2> >(grep -v "is ignored: it is neither a file nor a directory" >&2); }
up_to_date() { [[ -f $STAMPS/$1 && $(cat "$STAMPS/$1") == "$2" ]]; }
mark() { mkdir -p "$STAMPS"; printf '%s' "$2" > "$STAMPS/$1"; }

# Build tools for msg/ (present on most development machines; installed from Debian when root).
missing=()
command -v cmake >/dev/null || missing+=(cmake)
command -v g++ >/dev/null || missing+=(g++)
command -v npm >/dev/null || missing+=(npm)
"$PYTHON" -c 'import os, sys, sysconfig; sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))' \
  || missing+=(python3-dev)
if (( ${#missing[@]} )); then
  if [[ $(id -u) == 0 ]] && command -v apt-get >/dev/null; then
    log "installing ${missing[*]} from Debian"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  else
    log "error: ${missing[*]} not found; install them (Debian: apt-get install cmake g++) and re-run"
    exit 1
  fi
fi

if [[ ! -x $VENV/bin/python ]]; then
  log "creating virtual environment $VENV with $PYTHON"
  "$PYTHON" -c 'import sys; assert sys.version_info[:2] == (3, 11), "Python 3.11 is required (the ROS 2 Jazzy wheels are cp311), found " + sys.version' 
  "$PYTHON" -m venv "$VENV" || { log "error: could not create a venv (Debian: apt-get install python3-venv)"; exit 1; }
fi
VPY=$VENV/bin/python

deps_key=$(digest "$ROOT/requirements.txt" "$ROOT/requirements-msgbuild.txt" "$ROOT/constraints.txt" "$ROOT/scripts/fix_cmake_exports.py")
if ! up_to_date deps "$deps_key"; then
  log "installing Python and ROS 2 Jazzy wheels into $VENV"
  quiet_pip install --quiet --disable-pip-version-check \
    -r "$ROOT/requirements.txt" -r "$ROOT/requirements-msgbuild.txt" -c "$ROOT/constraints.txt"
  log "pointing the wheels' CMake exports at $VPY"
  "$VPY" "$ROOT/scripts/fix_cmake_exports.py" "$VENV"
  mark deps "$deps_key"
fi

msg_key=$(digest <(printf '%s' "$deps_key") <(cd "$ROOT/msg" && find . -type f | sort | xargs cat))
if ! up_to_date msg "$msg_key"; then
  log "building the interface package msg/ (train_advisory_msgs) with cmake"
  rm -rf "$BUILD"; mkdir -p "$(dirname "$BUILD")"
  export AMENT_PREFIX_PATH=$VENV
  cmake -S "$ROOT/msg" -B "$BUILD" -DCMAKE_INSTALL_PREFIX="$VENV" -DCMAKE_PREFIX_PATH="$VENV" \
    -DPython3_EXECUTABLE="$VPY" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release > "$BUILD.configure.log" 2>&1 \
    || { cat "$BUILD.configure.log" >&2; exit 1; }
  cmake --build "$BUILD" -j"$(nproc)" > "$BUILD.build.log" 2>&1 || { tail -50 "$BUILD.build.log" >&2; exit 1; }
  cmake --install "$BUILD" > "$BUILD.install.log" 2>&1 || { cat "$BUILD.install.log" >&2; exit 1; }
  mark msg "$msg_key"
fi

pkg_key=$(digest <(printf '%s' "$deps_key") "$ROOT/pyproject.toml")
if ! up_to_date package "$pkg_key"; then
  log "installing train_advisory (editable) into $VENV"
  quiet_pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e "$ROOT"
  mark package "$pkg_key"
fi
ROSLIBJS=roslib@1.4.1   # the UMD build (build/roslib.min.js) loads with a plain <script> tag
if ! up_to_date roslibjs "$ROSLIBJS" || [[ ! -f $VENV/share/train-advisory/node_modules/roslib/build/roslib.min.js ]]; then
  log "installing $ROSLIBJS (npm) for the driver display"
  mkdir -p "$VENV/share/train-advisory"
  npm install --prefix "$VENV/share/train-advisory" --no-audit --no-fund --no-save --loglevel=error "$ROSLIBJS" >/dev/null
  mark roslibjs "$ROSLIBJS"
fi
log "stage install: $SECONDS s"
compile_start=$SECONDS
log "compiling the engine into numba's cache (loads in seconds once compiled)"
"$VPY" "$ROOT/scripts/warm_up.py"
log "stage compile: $((SECONDS - compile_start)) s"
log "ready: $VENV/bin/train-advisory"
