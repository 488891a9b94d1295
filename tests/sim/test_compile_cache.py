"""numba's on-disk cache with several processes: the stack's nodes start together on an empty cache
and compile the same functions at once; what they compiled must serve the next run whole."""

import json
import os
import subprocess
import sys
import time

import pytest

from train_advisory._jit import counting_compilations, jit

# One process's warm-up: both train variants, in the order given (two processes in opposite orders
# save different signatures of the same functions at the same moments), no reference (its code does
# not depend on the train). Prints the number of functions it compiled.
CHILD = """
import json, sys
from train_advisory._jit import counting_compilations
from train_advisory.io import resources
from train_advisory.planning.warm_up import warm_up
from train_advisory.sim.simulator import Simulator
journey, line, train = resources.journey_setup()
route = journey.route(line)
trains = {"nominal": train, "effects": train.with_effects(tunnel_extra_c_n_per_mps2=1.0)}
with counting_compilations() as seen:
    for name in sys.argv[1:]:
        warm_up(Simulator(route.line, trains[name]), route.origin_m, reference=False)
print(json.dumps({"compiled": seen.count}))
"""


def _start(cache_dir, *variants):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    return subprocess.Popen([sys.executable, "-c", CHILD, *variants], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _compiled(proc, timeout_s=600.0) -> int:
    out, err = proc.communicate(timeout=timeout_s)
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])["compiled"]


def test_two_processes_compiling_at_once_on_an_empty_cache_leave_a_cache_the_next_run_only_loads(tmp_path):
    cache = tmp_path / "numba-cache"
    first = _start(cache, "nominal", "effects")
    second = _start(cache, "effects", "nominal")
    compiled = [_compiled(first), _compiled(second)]
    assert min(compiled) > 0        # the cache was empty: both compiled (at the same time)
    t0 = time.perf_counter()
    assert _compiled(_start(cache, "nominal", "effects")) == 0     # and the next run compiles nothing
    assert time.perf_counter() - t0 < 60.0
    indexes = list(cache.rglob("kernel.run-*.nbi"))
    assert indexes and all(p.with_name(p.name + ".lock").exists() for p in indexes)   # saved under the lock


def test_the_cache_lock_keeps_every_signature_of_a_function_saved_at_once(tmp_path, monkeypatch):
    """The lost update itself, in one process: many threads save different signatures of one
    function through numba's cache at once; the index keeps every one, each with its own data."""
    import threading

    from numba.core import caching

    cache_file = caching.IndexDataCacheFile(str(tmp_path), "f-1.py311", ("stamp", 1))
    keys = [(f"sig{i}", "magic", ("code", "")) for i in range(24)]
    barrier = threading.Barrier(len(keys))

    def save(key):
        barrier.wait()
        cache_file.save(key, {"payload": key[0]})

    threads = [threading.Thread(target=save, args=(k,)) for k in keys]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for key in keys:
        assert cache_file.load(key) == {"payload": key[0]}     # every entry kept, with its own code


@jit
def _doubled(x):
    return 2.0 * x


def test_counting_compilations_counts_compiles_not_cache_loads():
    with counting_compilations() as seen:
        _doubled(1.5)            # float64: compiled now, or loaded from the cache of an earlier run
        _doubled(3)              # int64: another signature
        _doubled(2.5)            # already in memory: neither
    assert seen.count <= 2 and all(name.endswith("_doubled") for name in seen.functions)
    with counting_compilations() as again:
        _doubled(4.5)
    assert again.count == 0


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))


CALLEE = "from ._jit import jit_inline\n\n\n@jit_inline\ndef gain(x):\n    return {factor} * x\n"
CALLER = ("from ._jit import jit\nfrom .callee import gain\n\n\n@jit\ndef run(x):\n    return gain(x) + 1.0\n\n\n"
          "if __name__ == '__main__':\n    print(run(2.0))\n")


def test_a_change_to_a_compiled_module_makes_its_callers_cache_stale(tmp_path):
    """numba alone stamps a cache entry with the hash of the function's own file: a caller in another
    file would keep its old machine code, the callee inlined into it. A package with this project's
    _jit.py: the caller follows the callee's change, and only loads from the cache when nothing changed."""
    from train_advisory import _jit

    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "_jit.py").write_text(open(_jit.__file__).read())
    (pkg / "caller.py").write_text(CALLER)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(tmp_path)}

    def result(factor: float) -> str:
        (pkg / "callee.py").write_text(CALLEE.format(factor=factor))
        run = subprocess.run([sys.executable, "-m", "pkg.caller"], env=env, capture_output=True, text=True,
                             timeout=300)
        assert run.returncode == 0, run.stderr
        return run.stdout.strip()

    assert result(2.0) == "5.0"
    assert result(3.0) == "7.0"          # numba's own stamp would still say 5.0 here
    assert result(3.0) == "7.0"
    assert list((tmp_path / "cache").rglob("*.nbi"))


def test_the_package_stamp_covers_the_compiled_modules_only(tmp_path):
    from train_advisory._jit import compiled_sources_digest

    (tmp_path / "_jit.py").write_text("FLAGS = 1\n")
    (tmp_path / "engine.py").write_text("@jit\ndef f(x):\n    return x\n")
    (tmp_path / "node.py").write_text("from ._jit import counting_compilations\n")
    before = compiled_sources_digest(tmp_path)
    (tmp_path / "node.py").write_text("from ._jit import counting_compilations  # changed\n")
    assert compiled_sources_digest(tmp_path) == before      # compiles nothing: no recompilation for it
    (tmp_path / "engine.py").write_text("@jit\ndef f(x):\n    return 2 * x\n")
    changed = compiled_sources_digest(tmp_path)
    assert changed != before
    (tmp_path / "_jit.py").write_text("FLAGS = 2\n")
    assert compiled_sources_digest(tmp_path) != changed
