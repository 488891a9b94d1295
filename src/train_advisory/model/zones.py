"""Zones of a line where the power supply or the rail change what the train can do.

What a real line imposes beyond its speed limits (UIC IRS 90940 "SFERA" carries each as a
constraint sent to the train):

- a **neutral section** (phase separation): while any pantograph is inside, no power flows at the
  pantograph: no traction, no regeneration, and the auxiliaries are fed from the train's own
  supply (the line's energy does not change). The electric brake still acts, **rheostatically**
  (its energy is burnt on board, as on the TGV family); the pneumatic brake is unchanged;
- a **regeneration-off** zone (a substation that cannot take energy back): the electric brake
  still acts, rheostatically, and nothing is recovered;
- a **power limit** (a weak supply): the power drawn at the pantograph, auxiliaries included,
  stays under ``max_power_w``; traction is limited accordingly (the mechanical power whose
  electric power meets the limit, from the train's traction efficiency);
- a **low-adhesion** stretch (leaf fall, a journey-level condition): traction and braking force
  each at most ``adhesion`` times the adhesive weight (the train's ``adhesive_mass_kg`` g) while
  any part of the train is on it.

Positions are run positions of the line they belong to (``start_m < end_m``); a line file gives
them in its chainage and :meth:`LineZones.mirrored` turns them round with the line. Which head
positions each zone acts on (the pantographs' offsets, the train's length) is the track profile's
business (:mod:`train_advisory.model.track_profile`), and the reference's own
(:mod:`train_advisory.planning.reference.model`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

MAX_ADHESION = 0.5      # dry steel on steel is about 0.3-0.4; more than 0.5 is not a rail
MAX_ZONES = 1000        # zones of one kind on one line (a file or a message is bounded)


@dataclass(frozen=True)
class Span:
    """A stretch of line ``[start_m, end_m)`` (a neutral section, a regeneration-off zone)."""

    start_m: float
    end_m: float


@dataclass(frozen=True)
class PowerLimit:
    """At most ``max_power_w`` drawn at the pantograph on ``[start_m, end_m)``."""

    start_m: float
    end_m: float
    max_power_w: float


@dataclass(frozen=True)
class LowAdhesion:
    """Adhesion coefficient ``adhesion`` (0 < adhesion <= 0.5) on ``[start_m, end_m)``."""

    start_m: float
    end_m: float
    adhesion: float


def _mirror_all(items, length_m: float) -> tuple:
    """Zones of one kind seen from ``length_m`` backwards, sorted again."""
    return tuple(sorted((replace(z, start_m=length_m - z.end_m, end_m=length_m - z.start_m) for z in items),
                        key=lambda z: z.start_m))


@dataclass(frozen=True)
class LineZones:
    """Every zone of a line (each kind sorted by position, disjoint within its kind)."""

    neutral_sections: tuple[Span, ...] = ()
    regeneration_off: tuple[Span, ...] = ()
    power_limits: tuple[PowerLimit, ...] = ()
    low_adhesion: tuple[LowAdhesion, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.neutral_sections or self.regeneration_off or self.power_limits or self.low_adhesion)

    def mirrored(self, length_m: float) -> LineZones:
        """The zones seen from ``length_m`` backwards (position ``x`` -> ``length_m - x``)."""
        return LineZones(_mirror_all(self.neutral_sections, length_m), _mirror_all(self.regeneration_off, length_m),
                         _mirror_all(self.power_limits, length_m), _mirror_all(self.low_adhesion, length_m))


def check_spans(spans, length_m: float, what: str) -> str | None:
    """Why the sorted-or-not ``spans`` (objects with ``start_m``, ``end_m``) are not disjoint
    stretches of a line ``length_m`` long, naming ``what[i]``; None when they are."""
    previous = None
    for i, z in enumerate(spans):
        if not (math.isfinite(z.start_m) and math.isfinite(z.end_m)):
            return f"{what}[{i}]: {z.start_m!r} to {z.end_m!r} m is not finite"
        if not z.end_m > z.start_m:
            return f"{what}[{i}]: end {z.end_m:g} m is not after start {z.start_m:g} m (reversed or empty)"
        if z.start_m < 0.0 or z.end_m > length_m:
            return f"{what}[{i}]: {z.start_m:g} to {z.end_m:g} m is outside the line (0 to {length_m:g} m)"
        if previous is not None and z.start_m < previous.end_m:
            return (f"{what}[{i}]: {z.start_m:g} to {z.end_m:g} m overlaps or is not sorted after "
                    f"{what}[{i - 1}] (ends at {previous.end_m:g} m)")
        previous = z
    return None


def check_low_adhesion(stretches, length_m: float, what: str = "low_adhesion") -> str | None:
    """Why ``stretches`` (:class:`LowAdhesion`) are not disjoint stretches of the line with an
    adhesion in (0, MAX_ADHESION], naming ``what[i]``; None when they are."""
    why = check_spans(stretches, length_m, what)
    if why:
        return why
    for i, z in enumerate(stretches):
        if not 0.0 < z.adhesion <= MAX_ADHESION:     # NaN fails too
            return f"{what}[{i}]: adhesion {z.adhesion!r} is outside (0, {MAX_ADHESION}]"
    return None
