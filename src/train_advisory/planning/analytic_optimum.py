"""The analytic optimum of train control on a straight line of constant gradient: the check of the
reference and the plan against the optimality conditions (issue #24, item 3).

With one speed limit above the holding speed, no curves, no wind, a constant traction efficiency
``eta``, no regeneration and no auxiliary power, energy-optimal control is known in closed form
(Howlett, Pudney, Albrecht et al., *The key principles of optimal train control*, Transportation
Research B, 2016, parts 1-2): full power to the holding speed ``V``, hold ``V``, coast, full brake.
Pontryagin's principle along the distance (state ``v``, ``t``; adjoint ``a`` of the speed, time
multiplier ``l``), with the running resistance ``R(v)`` (Davis) plus the constant weight along the
track ``W`` (``m g sin(theta)``, + uphill), ``phi(v) = v (R(v) + W)`` and ``psi(v) = v^2 R'(v)``:

- holding ``V`` is singular: ``a = v = V`` and ``l = psi(V)``;
- on the coast the adjoint is ``a(v) = (C v - l) / (R(v) + W)`` with ``a(V) = V``; braking begins
  where ``a = 0``: at ``U = V psi(V) / (phi(V) + psi(V))``.

``V`` is the one free value (:meth:`AnalyticOptimum.for_time` finds it for a running time); each
phase is integrated with ``scipy.integrate.solve_ivp``, on this module's own force expressions:
nothing of the engine (``sim/``) or the reference (``planning/reference/``) is used. The hold
needs a traction force (``R(V) + W > 0``: no downhill steep enough to accelerate the coasting
train) and the strategy's phases must fit the line (a short line has no hold: power, coast, brake,
not handled here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from train_advisory.model.line import Line, StepProfile
from train_advisory.model.train import LinearEfficiency, ModelEffects, Train
from train_advisory.units import STANDARD_GRAVITY_MPS2


@dataclass(frozen=True)
class OptimalRun:
    """The closed-form strategy at one holding speed: power to ``holding_speed_mps``, hold it,
    coast to ``braking_speed_mps``, full brake to the stop."""

    holding_speed_mps: float
    braking_speed_mps: float
    running_time_s: float
    energy_j: float                     # drawn: traction work over the efficiency
    power_m: float                      # the length of each phase
    hold_m: float
    coast_m: float
    brake_m: float

    @property
    def phase_lengths_m(self) -> tuple[float, float, float, float]:
        return self.power_m, self.hold_m, self.coast_m, self.brake_m


class AnalyticOptimum:
    """The closed-form optimum of ``train`` from a stop to a stop over ``length_m`` on a constant
    ``gradient`` (rise per metre run), with the constant traction efficiency ``efficiency``."""

    def __init__(self, train: Train, length_m: float, efficiency: float, gradient: float = 0.0):
        if not 0.0 < efficiency <= 1.0:
            raise ValueError(f"efficiency must be in (0, 1], got {efficiency}")
        self.length_m, self.efficiency = float(length_m), float(efficiency)
        self.inertia_kg = train.mass_kg * train.rotating_mass_factor
        self.weight_n = train.mass_kg * STANDARD_GRAVITY_MPS2 * gradient / math.sqrt(1.0 + gradient * gradient)
        self._davis = train.davis
        self._traction = train.traction
        self._brake = train.electric_brake
        self._pneumatic_n = train.pneumatic_brake_force_n

    def resistance_n(self, v: float) -> float:
        """Davis resistance plus the weight along the track (no wind)."""
        d = self._davis
        return d.a_n + d.b_n_per_mps * v + d.c_n_per_mps2 * v * v + self.weight_n

    def resistance_slope_n_per_mps(self, v: float) -> float:
        d = self._davis
        return d.b_n_per_mps + 2.0 * d.c_n_per_mps2 * v

    def traction_n(self, v: float) -> float:
        return min(self._traction.max_force_n, self._traction.max_power_w / max(v, 1e-9))

    def brake_n(self, v: float) -> float:
        return min(self._brake.max_force_n, self._brake.max_power_w / max(v, 1e-9)) + self._pneumatic_n

    def braking_speed_mps(self, holding_speed_mps: float) -> float:
        """Where the coasting train starts braking: ``U = V psi(V) / (phi(V) + psi(V))``."""
        V = holding_speed_mps
        phi, psi = V * self.resistance_n(V), V * V * self.resistance_slope_n_per_mps(V)
        return V * psi / (phi + psi)

    def _phase(self, accel, v0: float, v1: float, work=None) -> tuple[float, float, float]:
        """``dv/dt = accel(v)`` from ``v0`` until ``v`` reaches ``v1``: time, distance, traction work."""
        def rhs(_, y):
            v = y[0]
            return [accel(v), v, (work(v) * v if work else 0.0)]

        def reach(_, y):
            return y[0] - v1
        reach.terminal = True
        sol = solve_ivp(rhs, (0.0, 1e5), [v0, 0.0, 0.0], events=reach, rtol=1e-11, atol=1e-9, max_step=1.0)
        if not len(sol.t_events[0]):
            raise ValueError(f"the speed never reaches {v1:.3f} m/s from {v0:.3f} m/s")
        return sol.t_events[0][0], sol.y_events[0][0][1], sol.y_events[0][0][2]

    def run(self, holding_speed_mps: float) -> OptimalRun:
        """The strategy at holding speed ``V``: each phase integrated, the hold filling the rest."""
        V = holding_speed_mps
        if self.resistance_n(V) <= 0.0:
            raise ValueError(f"holding {V:.2f} m/s needs no traction on this gradient: not the strategy here")
        U = self.braking_speed_mps(V)
        m = self.inertia_kg
        t_p, x_p, w_p = self._phase(lambda v: (self.traction_n(v) - self.resistance_n(v)) / m, 1e-6, V,
                                    self.traction_n)
        t_c, x_c, _ = self._phase(lambda v: -self.resistance_n(v) / m, V, U)
        t_b, x_b, _ = self._phase(lambda v: -(self.brake_n(v) + self.resistance_n(v)) / m, U, 1e-6)
        hold = self.length_m - x_p - x_c - x_b
        if hold <= 0.0:
            raise ValueError(f"holding {V:.2f} m/s leaves no room to hold on {self.length_m:.0f} m")
        energy = (w_p + self.resistance_n(V) * hold) / self.efficiency
        return OptimalRun(V, U, t_p + hold / V + t_c + t_b, energy, x_p, hold, x_c, x_b)

    def for_time(self, running_time_s: float, bracket_mps: tuple[float, float]) -> OptimalRun:
        """The optimum for ``running_time_s``: the holding speed found (brentq) inside ``bracket_mps``."""
        V = brentq(lambda v: self.run(v).running_time_s - running_time_s, *bracket_mps, xtol=1e-10)
        return self.run(V)


def analytic_train(train: Train, efficiency: float) -> Train:
    """``train`` as the closed form takes it: a constant traction efficiency, nothing recovered,
    no auxiliary power, no effects beyond the paper's model."""
    none = LinearEfficiency(0.0, 0.0)
    return train.replace(traction_efficiency=LinearEfficiency(0.0, efficiency), recovery_efficiency=none,
                         aux_power_w=0.0, effects=ModelEffects())


def straight_line(length_m: float, gradient: float, limit_mps: float) -> Line:
    """A straight line of one ``gradient`` (rise per metre run) and one speed limit, no tunnels."""
    return Line(line_id="analytic", name=f"straight, {1000.0 * gradient:g} per mille", length_m=float(length_m),
                gradients=StepProfile(np.array([0.0]), np.array([float(gradient)])),
                speed_limits=StepProfile(np.array([0.0]), np.array([float(limit_mps)])))
