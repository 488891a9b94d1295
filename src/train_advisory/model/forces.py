"""Longitudinal forces on the train (Nespoulous et al. 2021, §2.2, eqs. 2-6), in N.

Small pure functions, compiled with numba so the simulator kernel can inline them; each can be
called from plain Python too. Sign conventions: resistances and braking forces are returned as
positive magnitudes that oppose motion; the weight component is positive when it accelerates the
train (downhill).
"""

from __future__ import annotations

import numpy as np

from train_advisory._jit import jit_inline
from train_advisory.units import STANDARD_GRAVITY_MPS2 as G


@jit_inline
def davis_force_n(a_n, b_n_per_mps, c_n_per_mps2, speed_mps, wind_along_track_mps):
    """Davis running resistance ``A + B v + C (v - v_w)|v - v_w|`` (eq. 3); ``v_w`` > 0 is a tailwind."""
    relative = speed_mps - wind_along_track_mps
    return a_n + b_n_per_mps * speed_mps + c_n_per_mps2 * relative * abs(relative)


@jit_inline
def tunnel_drag_n(c_tunnel_n_per_mps2, speed_mps):
    """Extra aerodynamic drag inside tunnels, ``c v|v|`` (TTOBench tunnel resistance)."""
    return c_tunnel_n_per_mps2 * speed_mps * abs(speed_mps)


@jit_inline
def curve_force_n(mass_kg, curve_k_m, mean_curvature_per_m):
    """Curve resistance summed over the cars, ``sum_a m_a g k / R(s_a)`` (eq. 4).

    With the mass spread evenly, that is ``m g k`` times the mean over the cars of ``1/R``.
    """
    return mass_kg * G * curve_k_m * mean_curvature_per_m


@jit_inline
def gradient_force_n(mass_kg, mean_sin_slope):
    """Weight along the track summed over the cars, ``-sum_a m_a g sin(theta(s_a))`` (eq. 5)."""
    return -mass_kg * G * mean_sin_slope


@jit_inline
def capacity_force_n(max_force_n, max_power_w, speed_mps):
    """Speed-dependent capacity ``min(F_max, P_max / v)`` (traction, or electric braking)."""
    if speed_mps * max_force_n <= max_power_w:
        return max_force_n
    return max_power_w / speed_mps


@jit_inline
def brake_split_n(demand_n, electric_capacity_n):
    """Split a braking demand: the electric (regenerative) brake first, the pneumatic for the rest.

    Returns ``(electric_n, pneumatic_n)``.
    """
    electric = demand_n if demand_n < electric_capacity_n else electric_capacity_n
    return electric, demand_n - electric


def sin_slope(gradient_ratio):
    """sin(theta) of a gradient given as rise per metre run."""
    return gradient_ratio / np.sqrt(1.0 + np.square(gradient_ratio))
