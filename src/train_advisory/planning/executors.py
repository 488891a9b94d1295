"""Where a population of commands is evaluated: the pluggable worker pool.

Every executor has ``evaluate(problem, u_batch) -> BatchResult`` and ``close()``.

- :class:`KernelThreads` (default): the batch kernel's own numba threads, on the local cores.
- :class:`ProcessPool`: a ``concurrent.futures`` process pool, the population split in chunks;
  kept to measure against the threads (``benchmarks/bench_optimizer.py``).
- :class:`DaskExecutor`: a Dask distributed cluster (``dask://HOST:PORT``), for more machines;
  the problem is scattered to the workers once and chunks are mapped over them.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from train_advisory.errors import InputError
from train_advisory.planning.problem import JourneyProblem
from train_advisory.sim.simulator import BatchResult

_FIELDS = ("status", "arrival_time_s", "final_position_m", "final_speed_mps", "max_overspeed_mps",
           "overspeed_integral_m", "consumed_j", "regenerated_j", "commands", "checkpoint_time_s",
           "checkpoint_speed_mps")


def concat(results: list[BatchResult]) -> BatchResult:
    return BatchResult(**{f: np.concatenate([getattr(r, f) for r in results]) for f in _FIELDS})


def evaluate_chunk(problem: JourneyProblem, u_chunk: np.ndarray) -> BatchResult:
    """Module-level so process pools and Dask workers can pickle it."""
    return problem.simulate_batch(u_chunk)


class KernelThreads:
    name = "threads"

    def evaluate(self, problem: JourneyProblem, u_batch: np.ndarray) -> BatchResult:
        return problem.simulate_batch(u_batch)

    def close(self):
        pass


_WORKER_PROBLEM: dict = {}


def _init_worker(problem: JourneyProblem):
    import numba
    numba.set_num_threads(1)
    _WORKER_PROBLEM["problem"] = problem


def _worker_eval(u_chunk: np.ndarray) -> BatchResult:
    return _WORKER_PROBLEM["problem"].simulate_batch(u_chunk)


class ProcessPool:
    """A process pool bound to one problem (sent to each worker once, at start)."""

    name = "processes"

    def __init__(self, workers: int | None = None):
        self.workers = workers or os.cpu_count() or 1
        self._pool = None
        self._problem_id = None

    def evaluate(self, problem: JourneyProblem, u_batch: np.ndarray) -> BatchResult:
        if self._pool is None or self._problem_id != id(problem):
            self.close()
            # spawn, not fork: numba's OpenMP threads make fork() unsafe in the parent
            self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_init_worker, initargs=(problem,))
            self._problem_id = id(problem)
        chunks = np.array_split(u_batch, self.workers)
        return concat(list(self._pool.map(_worker_eval, [c for c in chunks if len(c)])))

    def close(self):
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None


class DaskExecutor:
    name = "dask"

    def __init__(self, address: str):
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - distributed is a declared dependency
            raise InputError("--executor", None, "dask executor needs the 'distributed' package") from exc
        self.address = address
        try:
            self.client = Client(address, timeout=10)
        except OSError as exc:
            raise InputError("--executor", None, f"cannot connect to the Dask scheduler at {address}: {exc}") from exc
        self._scattered = None
        self._problem_id = None

    def evaluate(self, problem: JourneyProblem, u_batch: np.ndarray) -> BatchResult:
        if self._problem_id != id(problem):
            self._scattered = self.client.scatter(problem, broadcast=True)
            self._problem_id = id(problem)
        n = max(len(self.client.nthreads()), 1)
        chunks = [c for c in np.array_split(u_batch, n) if len(c)]
        futures = self.client.map(evaluate_chunk, [self._scattered] * len(chunks), chunks, pure=False)
        return concat(self.client.gather(futures))

    def close(self):
        self.client.close()


def make_executor(spec: str | None):
    """``None``/``"threads"``, ``"processes[:N]"`` or ``"dask://HOST:PORT"``."""
    if spec in (None, "", "threads", "local"):
        return KernelThreads()
    if spec.startswith("processes"):
        _, _, n = spec.partition(":")
        return ProcessPool(int(n) if n else None)
    if spec.startswith("dask://"):
        return DaskExecutor("tcp://" + spec[len("dask://"):])
    if spec.startswith("tcp://"):
        return DaskExecutor(spec)
    raise InputError("--executor", None, f"unknown executor {spec!r} (threads, processes[:N] or dask://HOST:PORT)")
