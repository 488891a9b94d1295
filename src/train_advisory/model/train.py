"""The train model: masses, Davis resistance, capacities, efficiencies and auxiliaries, in SI.

Symbols follow Nespoulous et al. (2021), §2.2: ``k_corr`` the rotating-mass factor (eq. 1),
Davis ``A + B v + C (v - v_w)|v - v_w|`` (eq. 3), curve resistance ``m g k / R`` per car (eq. 4),
efficiencies ``eta_T = a P_T + b`` and ``eta_R = c P_B + d`` (eqs. 7-8).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from train_advisory.units import STANDARD_GRAVITY_MPS2

# Bounds on what a train may be, checked where trains come in (the file loaders, the simulator):
# the per-car sums are computed car by car, so the number of cars bounds their cost.
MAX_CARS = 200
MAX_TRAIN_LENGTH_M = 5_000.0


@dataclass(frozen=True)
class Davis:
    """Running resistance ``A + B v + C (v - v_w)|v - v_w|`` (paper eq. 3)."""

    a_n: float
    b_n_per_mps: float
    c_n_per_mps2: float


@dataclass(frozen=True)
class Capacity:
    """A force capacity ``F_max(v) = min(max_force_n, max_power_w / v)``."""

    max_force_n: float
    max_power_w: float


@dataclass(frozen=True)
class LinearEfficiency:
    """``eta(P) = slope_per_w * P + intercept``, P the mechanical power in W (paper eqs. 7-8)."""

    slope_per_w: float
    intercept: float

    def __call__(self, power_w: float) -> float:
        return self.slope_per_w * power_w + self.intercept


@dataclass(frozen=True)
class TunnelResistance:
    """Extra quadratic drag ``c v|v|`` inside a tunnel of the given cross-section."""

    cross_section_m2: float
    c_n_per_mps2: float


@dataclass(frozen=True)
class ModelEffects:
    """Physical terms beyond the paper's model, found by calibration (:mod:`train_advisory.calibration.effects`
    is the library that tests for them). Every default is neutral: a train without an ``effects``
    section behaves exactly as the paper's model.

    - ``tunnel_extra_c_n_per_mps2``: extra quadratic drag ``c f v|v|`` where ``f`` is the fraction
      of the cars inside a tunnel (on top of any ``tunnel_resistance`` table).
    - ``mass_offset_kg``: the actual mass is the declared one plus this offset.
    - ``aux_per_traction_power``: auxiliaries draw ``P_aux + k P_T`` (cooling that follows traction).
    - ``regen_max_power_w``: electric power fed back to the catenary is capped (not receptive);
      the cap is on what the catenary gets, after the train's own auxiliaries have taken what they
      need of the regenerated power; the braking force is unchanged, the surplus is burnt in the
      rheostats.
    - ``wind_offset_mps``: a constant wind the forecast does not have, along the line's increasing
      chainage like a wind file (+ a tailwind for a train running towards increasing chainage,
      a headwind for one running back).
    - ``meter_delay_s``: the energy meter's clock lags the kinematics by this much. A measurement
      term: calibration shifts the meter by it, the simulator and optimiser do not use it.
    - ``adhesion_max_force_n``: traction force capped (wet rail), below the motors' capacity.
    - ``traction_efficiency_per_mps``: ``eta_T`` gains ``e v`` (speed-dependent losses).
    """

    tunnel_extra_c_n_per_mps2: float = 0.0
    mass_offset_kg: float = 0.0
    aux_per_traction_power: float = 0.0
    regen_max_power_w: float = math.inf
    wind_offset_mps: float = 0.0
    meter_delay_s: float = 0.0
    adhesion_max_force_n: float = math.inf
    traction_efficiency_per_mps: float = 0.0

    def replace(self, **changes) -> ModelEffects:
        return dataclasses.replace(self, **changes)

    def non_neutral(self) -> dict[str, float]:
        """The fields that differ from their neutral value."""
        neutral = ModelEffects()
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) != getattr(neutral, f.name)}


@dataclass(frozen=True)
class Train:
    """A train; the mass is spread evenly over ``cars`` cars whose centres are evenly spaced
    behind the head over ``length_m``."""

    train_id: str
    name: str
    mass_kg: float
    rotating_mass_factor: float
    length_m: float
    cars: int
    davis: Davis
    traction: Capacity
    electric_brake: Capacity
    pneumatic_brake_force_n: float
    traction_efficiency: LinearEfficiency
    recovery_efficiency: LinearEfficiency
    aux_power_w: float
    curve_resistance_k_m: float
    max_speed_mps: float | None = None
    tunnel_resistance: tuple[TunnelResistance, ...] = ()
    # The paper's two efficiency corrections (§2.3): multiply eta_T and eta_R; 1 = no correction.
    traction_efficiency_factor: float = 1.0
    recovery_efficiency_factor: float = 1.0
    effects: ModelEffects = ModelEffects()
    # distance of each pantograph from the head (m; a neutral section acts while any is inside);
    # empty: not given, the whole train's length counts
    pantograph_offsets_m: tuple[float, ...] = ()
    # the mass on driven and braked axles, for adhesion limits (None: the whole mass)
    adhesive_mass_kg: float | None = None
    source: str = field(default="", compare=False)

    def replace(self, **changes) -> Train:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def with_mass(self, mass_kg: float) -> Train:
        """The same train with another declared mass (``effects.mass_offset_kg`` still applies)."""
        return self.replace(mass_kg=float(mass_kg))

    @property
    def actual_mass_kg(self) -> float:
        """The mass the physics uses: declared plus the calibrated offset."""
        return self.mass_kg + self.effects.mass_offset_kg

    @property
    def adhesive_weight_n(self) -> float:
        """The weight on the axles that drive and brake (``adhesive_mass_kg``, default the whole
        mass): adhesion times it bounds traction and braking force on a low-adhesion stretch."""
        mass = self.actual_mass_kg if self.adhesive_mass_kg is None else self.adhesive_mass_kg
        return mass * STANDARD_GRAVITY_MPS2

    def with_effects(self, **changes) -> Train:
        return self.replace(effects=self.effects.replace(**changes))

    def tunnel_c_n_per_mps2(self, cross_section_m2: float | None) -> float:
        """Extra drag coefficient in a tunnel: linear in the cross-section between the tabulated
        points, clamped outside; 0 when the tunnel or the train gives no data."""
        if cross_section_m2 is None or not self.tunnel_resistance:
            return 0.0
        pts = sorted(self.tunnel_resistance, key=lambda r: r.cross_section_m2)
        if cross_section_m2 <= pts[0].cross_section_m2:
            return pts[0].c_n_per_mps2
        for lo, hi in zip(pts, pts[1:]):
            if cross_section_m2 <= hi.cross_section_m2:
                w = (cross_section_m2 - lo.cross_section_m2) / (hi.cross_section_m2 - lo.cross_section_m2)
                return lo.c_n_per_mps2 + w * (hi.c_n_per_mps2 - lo.c_n_per_mps2)
        return pts[-1].c_n_per_mps2
