"""numba options shared by every compiled function of the core.

``nogil`` lets ROS callbacks run while a replan integrates in a worker thread.
``error_model="numpy"`` drops the Python-semantics checks on every division (the kernel never
divides by zero: capacities are guarded, masses are validated), which the RK4 hot loop pays for
at every stage otherwise. Compiled code is cached on disk next to the sources.
"""

from functools import partial

from numba import njit

jit = partial(njit, cache=True, error_model="numpy", nogil=True)
jit_inline = partial(njit, cache=True, error_model="numpy", nogil=True, inline="always")
