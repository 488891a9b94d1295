"""Import TTOBench track and train JSON files (Kouzoupis et al., BSD-2) into the core models.

TTOBench states a unit beside every value; each one is checked and converted to SI here:
km/h, kN, kW, %, kN/(km/h) and kN/(km/h)^2. Curvatures are ``[position, radius at start, radius
at end]`` rows (a clothoid when the radii differ; ``"infinity"`` = straight; the sign only gives
the direction, so the curve resistance uses ``|1/R|``). Tunnels are ``[start, length,
cross-section]``. What TTOBench does not give is set so that the term vanishes, and said so in the
train's name: no auxiliary power, no curve resistance, constant efficiencies (``a = c = 0``).
TTOBench's maximum acceleration and deceleration cap the force capacities (``F <= m (1 + rho) a``),
since the model bounds forces, not accelerations.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from train_advisory.errors import InputError
from train_advisory.model.line import CurveSection, Line, Station, StepProfile, Tunnel
from train_advisory.model.train import Capacity, Davis, LinearEfficiency, Train, TunnelResistance
from train_advisory.units import KMH_PER_MPS, kmh_to_mps, permil_to_ratio

_FACTORS = {  # unit -> factor to SI
    "m": 1.0, "kg": 1.0, "-": 1.0, "m^2": 1.0, "s": 1.0, "m/s^2": 1.0,
    "km/h": 1.0 / KMH_PER_MPS, "kN": 1e3, "kW": 1e3, "%": 1e-2, "permil": 1e-3,
    "kN/(km/h)": 1e3 * KMH_PER_MPS, "kN/(km/h)^2": 1e3 * KMH_PER_MPS**2,
}


def _read(path: Path) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise InputError(str(path), None, f"cannot read file: {exc.strerror or exc}") from exc
    except json.JSONDecodeError as exc:
        raise InputError(str(path), None, f"not valid JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise InputError(str(path), "top level", "must be a JSON object")
    return data


def _scalar(data: dict, key: str, src: str, expected_units: tuple[str, ...], default=None) -> float:
    if key not in data:
        if default is not None:
            return default
        raise InputError(src, key, "missing key")
    entry = data[key]
    unit = entry.get("unit") if isinstance(entry, dict) else None
    if unit not in expected_units:
        raise InputError(src, f"{key}.unit", f"expected one of {expected_units}, got {unit!r}")
    value = entry.get("value")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(src, f"{key}.value", f"must be a finite number, got {value!r}")
    return float(value) * _FACTORS[unit]


def _rows(data: dict, key: str, src: str, units: dict[str, str], required: bool = True) -> list[list]:
    if key not in data:
        if required:
            raise InputError(src, key, "missing key")
        return []
    entry = data[key]
    got = entry.get("units") if isinstance(entry, dict) else None
    if not isinstance(got, dict):
        raise InputError(src, f"{key}.units", "missing units")
    for name, unit in units.items():
        if got.get(name) != unit:
            raise InputError(src, f"{key}.units.{name}", f"expected {unit!r}, got {got.get(name)!r}")
    values = entry.get("values")
    if not isinstance(values, list) or (required and not values):
        raise InputError(src, f"{key}.values", "must be a non-empty list of rows")
    return values


def _radius_to_curvature(value, src: str, field: str) -> float:
    if isinstance(value, str) and value.strip().lower() in ("infinity", "inf"):
        return 0.0
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value == 0 or not math.isfinite(value):
        raise InputError(src, field, f"radius must be a non-zero number or 'infinity', got {value!r}")
    return 1.0 / abs(float(value))


def load_ttobench_track(path: str | Path) -> Line:
    path = Path(path)
    src = str(path)
    data = _read(path)
    track_id = str(data.get("metadata", {}).get("id") or path.stem)
    stop_entry = data.get("stops")
    if not isinstance(stop_entry, dict) or stop_entry.get("unit") != "m" or not stop_entry.get("values"):
        raise InputError(src, "stops", "must give 'unit': 'm' and a non-empty list of positions")
    stops = [float(x) for x in stop_entry["values"]]
    if any(b <= a for a, b in zip(stops, stops[1:])):
        raise InputError(src, "stops.values", "stop positions must be strictly increasing")
    length = stops[-1]

    def step(key, value_unit_name, value_unit, convert):
        rows = _rows(data, key, src, {"position": "m", value_unit_name: value_unit})
        starts = np.array([float(r[0]) for r in rows])
        values = np.array([convert(float(r[1])) for r in rows])
        if starts[0] != 0.0 or np.any(np.diff(starts) <= 0) or starts[-1] >= length:
            raise InputError(src, f"{key}.values", "positions must start at 0, increase and stay before the last stop")
        return StepProfile(starts, values)

    gradients = step("gradients", "slope", "permil", permil_to_ratio)
    limits = step("speed limits", "velocity", "km/h", kmh_to_mps)
    curves = []
    rows = _rows(data, "curvatures", src, {"position": "m", "radius at start": "m", "radius at end": "m"},
                 required=False)
    for i, row in enumerate(rows):
        start = float(row[0])
        end = float(rows[i + 1][0]) if i + 1 < len(rows) else length
        k0 = _radius_to_curvature(row[1], src, f"curvatures.values[{i}][1]")
        k1 = _radius_to_curvature(row[2], src, f"curvatures.values[{i}][2]")
        if end <= start:
            raise InputError(src, f"curvatures.values[{i}]", "positions must increase")
        if k0 > 0 or k1 > 0:
            curves.append(CurveSection(start, end, k0, k1))
    tunnels = []
    rows = _rows(data, "tunnels", src, {"position": "m", "length": "m", "cross section": "m^2"}, required=False)
    for i, (start, tlen, section) in enumerate(rows):
        if tlen <= 0 or start < 0 or start + tlen > length:
            raise InputError(src, f"tunnels.values[{i}]", "tunnel must have a positive length inside the track")
        tunnels.append(Tunnel(float(start), float(start) + float(tlen), float(section)))
    altitude = _scalar(data, "altitude", src, ("m",), default=0.0)
    stations = tuple(Station(f"stop {i} ({p:g} m)", p) for i, p in enumerate(stops))
    return Line(line_id=track_id, name=f"TTOBench {track_id}", length_m=length, gradients=gradients,
                speed_limits=limits, curves=tuple(curves), tunnels=tuple(tunnels), stations=stations,
                start_altitude_m=altitude, source=src)


def load_ttobench_train(path: str | Path) -> Train:
    path = Path(path)
    src = str(path)
    data = _read(path)
    train_id = str(data.get("metadata", {}).get("id") or path.stem)
    mass = _scalar(data, "mass", src, ("kg",))
    rho = _scalar(data, "rho", src, ("%",), default=0.0)
    eta_t = _scalar(data, "efficiency traction", src, ("%",))
    eta_r = _scalar(data, "efficiency reg brake", src, ("%",))
    if not (0 < eta_t <= 1 and 0 <= eta_r <= 1):
        raise InputError(src, "efficiency traction", "efficiencies must lie in (0, 100] %")
    tunnel = []
    if "tunnel resistance" in data:
        for section, coeff in _rows(data, "tunnel resistance", src,
                                    {"cross section": "m^2", "coefficient": "kN/(km/h)^2"}):
            tunnel.append(TunnelResistance(float(section), float(coeff) * _FACTORS["kN/(km/h)^2"]))
    vmax = _scalar(data, "max speed", src, ("km/h",), default=-1.0)
    # TTOBench bounds the acceleration and deceleration; the model bounds forces, so the force
    # capacities are capped at what gives those accelerations on the flat
    inertia = mass * (1.0 + rho)
    a_max = _scalar(data, "max acceleration", src, ("m/s^2",), default=math.inf)
    d_max = _scalar(data, "max deceleration", src, ("m/s^2",), default=math.inf)
    traction_force = min(_scalar(data, "max traction force", src, ("kN",)), inertia * a_max)
    ebrake_force = min(_scalar(data, "max reg braking force", src, ("kN",)), inertia * d_max)
    pn_force = min(_scalar(data, "max pn braking force", src, ("kN",), default=0.0),
                   max(inertia * d_max - ebrake_force, 0.0))
    cars = int(_scalar(data, "num coaches", src, ("-",), default=1.0))
    return Train(
        train_id=train_id,
        name=f"TTOBench {train_id} (no auxiliary power, no curve resistance, constant efficiencies)",
        mass_kg=mass, rotating_mass_factor=1.0 + rho,
        length_m=_scalar(data, "length", src, ("m",), default=0.0),  # 0: a point mass when not given
        cars=max(cars, 1),
        davis=Davis(_scalar(data, "rolling resistance r0", src, ("kN",)),
                    _scalar(data, "rolling resistance r1", src, ("kN/(km/h)",)),
                    _scalar(data, "rolling resistance r2", src, ("kN/(km/h)^2",))),
        traction=Capacity(traction_force, _scalar(data, "max traction power", src, ("kW",))),
        electric_brake=Capacity(ebrake_force, _scalar(data, "max reg braking power", src, ("kW",))),
        pneumatic_brake_force_n=pn_force,
        traction_efficiency=LinearEfficiency(0.0, eta_t), recovery_efficiency=LinearEfficiency(0.0, eta_r),
        aux_power_w=0.0, curve_resistance_k_m=0.0,
        max_speed_mps=vmax if vmax > 0 else None, tunnel_resistance=tuple(tunnel), source=src,
    )


def load_ttobench_journey(path: str | Path):
    """A TTOBench journey: timing points ``[position, lower time, upper time, lower speed, upper
    speed]`` (m, s, s, km/h, km/h; null = unbounded). A point with both speeds 0 is a stop; two
    rows at the same position are the arrival and the departure windows of a stop with dwell.
    Returns a :class:`~train_advisory.planning.multi_stop.MultiStopJourney` split into legs between stops."""
    from train_advisory.model.journey import Leg, MultiStopJourney, TimingWindow

    path = Path(path)
    src = str(path)
    data = _read(path)
    meta = data.get("metadata", {})
    rows = _rows(data, "timing points", src, {"position": "m", "lower time constraint": "s",
                                               "upper time constraint": "s", "lower speed constraint": "km/h",
                                               "upper speed constraint": "km/h"})

    def num(value, i, j, what, convert=lambda x: x):
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(src, f"timing points.values[{i}][{j}]", f"{what} must be a number or null, got {value!r}")
        return float(convert(value))

    points = []
    for i, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != 5:
            raise InputError(src, f"timing points.values[{i}]", f"must have 5 values, got {row!r}")
        pos = num(row[0], i, 0, "position")
        if pos is None:
            raise InputError(src, f"timing points.values[{i}][0]", "position is required")
        t_lo, t_hi = num(row[1], i, 1, "lower time"), num(row[2], i, 2, "upper time")
        v_lo, v_hi = num(row[3], i, 3, "lower speed", kmh_to_mps), num(row[4], i, 4, "upper speed", kmh_to_mps)
        if t_lo is not None and t_hi is not None and t_hi < t_lo:
            raise InputError(src, f"timing points.values[{i}]", f"upper time {t_hi:g} s is before lower {t_lo:g} s")
        if points and pos < points[-1][0]:
            raise InputError(src, f"timing points.values[{i}][0]", "positions must not decrease")
        points.append((pos, t_lo, t_hi, v_lo, v_hi, i))

    def is_stop(pt):
        return pt[3] == 0.0 and pt[4] == 0.0

    if not points or not is_stop(points[0]) or not is_stop(points[-1]):
        raise InputError(src, "timing points.values", "the first and last timing points must be stops (speed 0)")
    legs = []
    origin, departure = points[0][0], points[0][1] or 0.0
    windows = []
    k = 1
    while k < len(points):
        pt = points[k]
        if is_stop(pt) and pt[0] > origin:
            dep_window = None
            if k + 1 < len(points) and points[k + 1][0] == pt[0]:
                dep_window = points[k + 1]
                k += 1
            legs.append(Leg(origin_m=origin, destination_m=pt[0], earliest_departure_s=departure,
                            arrival_earliest_s=pt[1], arrival_latest_s=pt[2], timing_points=tuple(windows)))
            windows = []
            origin = pt[0]
            departure = (dep_window[1] if dep_window and dep_window[1] is not None else pt[1]) or 0.0
            if dep_window is not None and legs:
                legs[-1] = legs[-1].with_next_departure(dep_window[1], dep_window[2])
        elif is_stop(pt):
            raise InputError(src, f"timing points.values[{pt[5]}]", "a stop at the origin position of its leg")
        else:
            windows.append(TimingWindow(pt[0], pt[1], pt[2], pt[3], pt[4]))
        k += 1
    return MultiStopJourney(journey_id=str(meta.get("id") or path.stem),
                            track_id=str(meta.get("associated track") or ""), legs=tuple(legs), source=src)
