"""The simulation engine: the numba RK4 kernel and the Simulator around it."""
