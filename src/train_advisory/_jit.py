"""numba options shared by every compiled function of the core.

``nogil`` lets ROS callbacks run while a replan integrates in a worker thread.
``error_model="numpy"`` drops the Python-semantics checks on every division (the kernel never
divides by zero: capacities are guarded, masses are validated), which the RK4 hot loop pays for
at every stage otherwise. Compiled code is cached on disk next to the sources, safely for several
processes at once (:func:`_locked_save`, below), and stale as soon as any compiled module of the
package changes (:func:`compiled_sources_digest`, below).

**Inlining is LLVM's, not numba's.** The small functions of the model (forces, energy, the RK4
stage, the event-aware step) are decorated :data:`jit_inline`: numba types and lowers each once
per signature and marks it ``alwaysinline`` (numba's ``forceinline``), and LLVM inlines it into
every caller when the caller's module is optimised. numba's own ``inline="always"`` inlines at
numba's IR level and types the caller again with every copy: the engine's driver loops took
6 minutes each to compile that way (40 minutes for all variants, 6.6 GB resident), for the same
machine code (docs/performance.md, "Compile time").

**Every flag is explicit.** A numba function compiled for a caller inherits the caller's unset
flags (fast-math, inlining) and keeps them for every later caller of the same signature, in the
process and in the on-disk cache: which caller came first would decide the code. So both
decorators set them: the inlined model functions allow fused multiply-adds (``contract``: one
rounding for ``a * b + c``, nothing else of fast-math; RK4's stages are chains of them), the
called functions do not unless they say so (the stepping loops do).
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import itertools
import os
import re
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

from numba import njit
from numba.core import caching, event

FUSED_MULTIPLY_ADD = {"contract"}   # the fast-math flags of the model and the stepping loops

_COMMON = {"cache": True, "error_model": "numpy", "nogil": True}
jit = partial(njit, **_COMMON, fastmath=False, forceinline=False)
jit_inline = partial(njit, **_COMMON, fastmath=FUSED_MULTIPLY_ADD, forceinline=True)


# -- the on-disk cache, safe with several processes ------------------------------------------------
# numba keeps one index file per function (signature -> data file) and adds an entry by reading the
# index, picking the first free data-file number and writing both back, with no lock. The stack's
# nodes start together and compile or load the same functions at once: two processes that add
# entries together both pick number 1, the index keeps one of the two entries (the other process's
# work is compiled again next time) and its data file can hold the other signature's code. Here the
# read-pick-write runs under an exclusive lock on a file beside the index, and the data is written
# before the index names it, so a reader never meets an entry without its code.
def _locked_save(self, key, data):
    os.makedirs(self._cache_path, exist_ok=True)
    lock = os.open(self._index_path + ".lock", os.O_RDWR | os.O_CREAT, 0o644)   # nothing is written to it
    try:
        fcntl.flock(lock, fcntl.LOCK_EX)
        overloads = self._load_index()
        data_name = overloads.get(key)
        if data_name is None:
            taken = set(overloads.values())
            data_name = next(name for name in map(self._data_name, itertools.count(1)) if name not in taken)
        self._save_data(data_name, data)
        if overloads.get(key) != data_name:
            overloads[key] = data_name
            self._save_index(overloads)
    finally:
        os.close(lock)   # releases the lock


caching.IndexDataCacheFile.save = _locked_save


# -- when the cache is stale -------------------------------------------------------------------------
# numba stamps a function's cache entries with the hash of the function's own source file only: a
# change to a function it calls in another file goes unseen, and the caller keeps machine code with
# the old callee inlined into it (the model's functions are inlined into the stepping loops of
# sim/kernel.py by LLVM). The stamp of every function of this package is therefore its own file's
# hash and that of every module of the package that compiles anything: one changed compiled module
# makes the whole package's cache stale, and the next run (or the set-up's warm-up) compiles again.
PACKAGE_DIR = Path(__file__).resolve().parent
_COMPILED = re.compile(rb"^@jit(_inline)?\b", re.M)


def compiled_sources_digest(package_dir: Path = PACKAGE_DIR) -> bytes:
    """The hash of every module under ``package_dir`` that compiles with numba (a function decorated
    ``@jit`` or ``@jit_inline``), and of this module (the flags): names and contents."""
    h = hashlib.sha256()
    for path in sorted(package_dir.rglob("*.py")):
        text = path.read_bytes()
        if path.name == "_jit.py" or _COMPILED.search(text):
            h.update(str(path.relative_to(package_dir)).encode())
            h.update(hashlib.sha256(text).digest())
    return h.digest()


_package_digest = functools.cache(compiled_sources_digest)
_own_file_stamp = caching._SourceFileBackedLocatorMixin.get_source_stamp


def _package_stamp(self):
    stamp = _own_file_stamp(self)
    if Path(self._py_file).resolve().is_relative_to(PACKAGE_DIR):
        return hashlib.sha256(stamp + _package_digest()).digest()
    return stamp


caching._SourceFileBackedLocatorMixin.get_source_stamp = _package_stamp


# -- what was compiled ------------------------------------------------------------------------------
@dataclass
class Compilations:
    """The numba compilations seen while a :func:`counting_compilations` block ran (any thread)."""

    functions: list[str] = field(default_factory=list)   # qualified names, in the order they finished

    @property
    def count(self) -> int:
        return len(self.functions)


class _CompileListener(event.Listener):
    def __init__(self, callback: Callable[[str], None]):
        self.callback = callback

    def on_start(self, ev):
        pass

    def on_end(self, ev):
        fn = ev.data["dispatcher"].py_func
        self.callback(f"{fn.__module__}.{fn.__qualname__}")


@contextlib.contextmanager
def counting_compilations() -> Iterator[Compilations]:
    """Count the functions numba compiles (not those it loads from the cache) inside the block."""
    seen = Compilations()
    lock = threading.Lock()

    def add(name: str) -> None:
        with lock:
            seen.functions.append(name)

    with event.install_listener("numba:compile", _CompileListener(add)):
        yield seen


def on_every_compilation(callback: Callable[[str], None]) -> Callable[[], None]:
    """Call ``callback(qualified name)`` after each function numba compiles from now on (in any
    thread; not for those loaded from the cache). Returns the function that stops it."""
    listener = _CompileListener(callback)
    event.register("numba:compile", listener)
    return lambda: event.unregister("numba:compile", listener)
