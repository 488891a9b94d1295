"""Calibration on measured runs: inverse method, identification, effects, report."""
