"""Electric power at the pantograph (Nespoulous et al. 2021, §2.2 and §3.1, eqs. 7-10), in W.

Traction draws ``P_T / eta_T(P_T) + P_aux``; electric braking returns ``eta_R(P_B) P_B`` and the
auxiliaries still draw ``P_aux``; coasting draws ``P_aux``. Positive = drawn from the catenary.

A line that is not fully receptive (``ModelEffects.regen_max_power_w``) caps what goes *to the
catenary*: the train's own auxiliaries are fed first from what the electric brake regenerates, and
only the surplus ``eta_R P_B - P_aux`` fed back is capped (the rest is burnt in the rheostats).

The efficiency lines of a loaded train lie in (0, 1] over its power range (the train loader checks
both ends, calibration fits them inside it): the guards below are for the paper's correction
factors and the speed-dependent term, which can push a product outside; they never act on a
calibrated line.
"""

from __future__ import annotations

import numpy as np

from train_advisory._jit import jit_inline

MIN_TRACTION_EFFICIENCY = 0.05  # guards eta_T against a calibrated line crossing zero


@jit_inline
def traction_efficiency(a_per_w, b, factor, traction_power_w):
    """``eta_T(P_T) = (a P_T + b) * factor`` (eq. 7 with the paper's correction factor), in (0, 1]."""
    eta = (a_per_w * traction_power_w + b) * factor
    if eta < MIN_TRACTION_EFFICIENCY:
        return MIN_TRACTION_EFFICIENCY
    if eta > 1.0:
        return 1.0
    return eta


@jit_inline
def recovery_efficiency(c_per_w, d, factor, braking_power_w):
    """``eta_R(P_B) = (c P_B + d) * factor`` (eq. 8 with the paper's correction factor), in [0, 1]."""
    eta = (c_per_w * braking_power_w + d) * factor
    if eta < 0.0:
        return 0.0
    if eta > 1.0:
        return 1.0
    return eta


@jit_inline
def electric_power_w(traction_power_w, electric_brake_power_w, aux_power_w,
                     a_per_w, b, traction_factor, c_per_w, d, recovery_factor,
                     aux_per_traction_power=0.0, regen_max_power_w=np.inf):
    """Net electric power at the pantograph (eqs. 9-10): + drawn, - fed back.

    Beyond the paper (``ModelEffects``): auxiliaries that draw ``aux_per_traction_power * P_T``
    on top of ``P_aux``, and a cap ``regen_max_power_w`` on the power the catenary takes back,
    applied after the auxiliaries are netted: braking at ``P_B`` feeds the catenary
    ``min(regen_max, eta_R P_B - P_aux)`` when the regenerated power exceeds the auxiliaries',
    and draws ``P_aux - eta_R P_B`` otherwise (no cap is involved)."""
    power = aux_power_w
    if traction_power_w > 0.0:
        power += traction_power_w / traction_efficiency(a_per_w, b, traction_factor, traction_power_w)
        power += aux_per_traction_power * traction_power_w
    if electric_brake_power_w > 0.0:
        power -= recovery_efficiency(c_per_w, d, recovery_factor, electric_brake_power_w) * electric_brake_power_w
        if power < -regen_max_power_w:   # what goes to the catenary, not what the brake regenerates
            power = -regen_max_power_w
    return power


def traction_power_for_pantograph_w(train, pantograph_limit_w: float) -> float:
    """The most mechanical traction power ``P_T`` whose pantograph power ``P_T / eta_T(P_T) +
    P_aux (+ the auxiliaries that follow traction)`` stays within ``pantograph_limit_w`` (a power
    limit of the line, :mod:`train_advisory.model.zones`), found by bisection (the drawn power
    rises with ``P_T``); 0 when the auxiliaries alone reach the limit, the train's own maximum
    when the limit never binds. Plain Python: it runs once per zone when a track profile is built.
    The speed term of ``eta_T`` (``ModelEffects.traction_efficiency_per_mps``) is left out."""
    eff, fx = train.traction_efficiency, train.effects

    def drawn(p_t: float) -> float:
        eta = traction_efficiency.py_func(eff.slope_per_w, eff.intercept, train.traction_efficiency_factor, p_t)
        return train.aux_power_w + (p_t / eta + fx.aux_per_traction_power * p_t if p_t > 0.0 else 0.0)

    top = train.traction.max_power_w
    if drawn(top) <= pantograph_limit_w:
        return top
    if drawn(0.0) >= pantograph_limit_w:
        return 0.0
    lo, hi = 0.0, top
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if drawn(mid) <= pantograph_limit_w:
            lo = mid
        else:
            hi = mid
    return lo
