"""The driver command the optimiser decides: ``u`` piecewise constant over position segments.

A :class:`SegmentCommand` is plain data (the paper's decision variable); the simulator drives it,
the command files (``io/command_file.py``) read it, the journey problem builds it from the
optimiser's vector.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SegmentCommand:
    """``u[k]`` holds for head positions in ``[start_m + k L, start_m + (k+1) L)``; the last value
    holds beyond the last segment."""

    start_m: float
    segment_length_m: float
    u: np.ndarray

    def __post_init__(self):
        u = np.asarray(self.u, dtype=float)
        if u.ndim != 1 or len(u) == 0:
            raise ValueError("SegmentCommand.u must be a non-empty 1-D array")
        if not np.all(np.isfinite(u)) or np.any(np.abs(u) > 1.0):
            raise ValueError("SegmentCommand.u must be finite and within [-1, 1]")
        if not self.segment_length_m > 0:
            raise ValueError("SegmentCommand.segment_length_m must be > 0")
        object.__setattr__(self, "u", u)

    @staticmethod
    def n_segments(start_m: float, end_m: float, segment_length_m: float) -> int:
        return max(1, int(np.ceil((end_m - start_m) / segment_length_m - 1e-9)))

    @classmethod
    def constant(cls, start_m: float, end_m: float, value: float, segment_length_m: float = 200.0):
        return cls(start_m, segment_length_m, np.full(cls.n_segments(start_m, end_m, segment_length_m), value))

    @property
    def bounds_m(self) -> np.ndarray:
        return self.start_m + np.arange(len(self.u) + 1) * self.segment_length_m
