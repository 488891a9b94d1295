"""Small hand-made lines and trains for physics tests, plus the bundled ones."""

from __future__ import annotations

import numpy as np

from train_advisory.io import resources as bundled
from train_advisory.model.line import CurveSection, Line, StepProfile
from train_advisory.model.train import Capacity, Davis, LinearEfficiency, Train
from train_advisory.units import kmh_to_mps


def flat_line(length_m: float = 50_000.0, limit_kmh: float = 400.0, gradients=((0.0, 0.0),), curves=(),
              limits=None) -> Line:
    g = np.array(gradients, dtype=float)
    lim = np.array(limits if limits is not None else [(0.0, limit_kmh)], dtype=float)
    return Line(line_id="test", name="test line", length_m=length_m,
                gradients=StepProfile(g[:, 0], g[:, 1] / 1000.0),
                speed_limits=StepProfile(lim[:, 0], kmh_to_mps(lim[:, 1])),
                curves=tuple(CurveSection(a, b, 1 / r, 1 / r) for a, b, r in curves))


def simple_train(**changes) -> Train:
    base = Train(
        train_id="test", name="test train", mass_kg=400_000.0, rotating_mass_factor=1.04, length_m=200.0, cars=10,
        davis=Davis(2680.0, 112.32, 5.53392), traction=Capacity(220e3, 9.28e6), electric_brake=Capacity(160e3, 7e6),
        pneumatic_brake_force_n=250e3, traction_efficiency=LinearEfficiency(8.6e-9, 0.80),
        recovery_efficiency=LinearEfficiency(1e-8, 0.75), aux_power_w=450e3, curve_resistance_k_m=0.65,
    )
    return base.replace(**changes)


def bundled_setup():
    return bundled.journey_setup()
