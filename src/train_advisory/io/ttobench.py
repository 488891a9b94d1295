"""Import TTOBench track, train and journey JSON files (Kouzoupis et al., BSD-2) into the core models.

TTOBench states a unit beside every value; each one is checked and converted to SI here, through
the one table of :mod:`train_advisory.io.ttobench_units`: every unit TTOBench v1.5's validators
accept for the field (lengths and positions m or km, mass kg or t, speeds m/s or km/h, forces N
or kN, powers W, kW or MW, rho and efficiencies ``-`` or %, resistance coefficients N/(m/s),
kN/(m/s), kN/(km/h) and their squares, tunnel drag also kg/m, slopes permil). Any other unit is
an error naming the file, the field and the allowed units. Curvatures are ``[position, radius at
start, radius at end]`` rows (a clothoid when the radii differ; ``"infinity"`` = straight; the
sign only gives the direction, so the curve resistance uses ``|1/R|``). Tunnels are ``[start,
length, cross-section]`` (a tunnel of length 0, which TTOBench allows, has no effect).

Optional fields, with the defaults TTOBench documents (its tracks/ and trains/ READMEs):

- track: ``gradients`` omitted = a level track; ``curvatures`` omitted = straight; ``tunnels``
  omitted = none; ``altitude`` omitted = 0 m (it only offsets the altitude profile).
- train: ``rho`` omitted = 0 (the total mass is the mass); ``max pn braking force`` omitted = 0;
  ``max acceleration`` / ``max deceleration`` omitted = no cap; ``num coaches`` omitted = 1;
  ``length`` omitted = 0 m (a point mass); ``tunnel resistance`` omitted = no extra drag in
  tunnels. ``efficiency traction`` and ``efficiency reg brake`` come both or neither (TTOBench's
  validator); TTOBench documents no value for them ("documentation pending"), so omitted means
  100 % (energies are then mechanical energy at the wheel), and the train's name says so.
- journey: ``null`` time or speed bounds = unbounded.

What TTOBench does not give is set so that the term vanishes, and said so in the train's name: no
auxiliary power, no curve resistance, constant efficiencies (``a = c = 0``). TTOBench's maximum
acceleration and deceleration cap the force capacities (``F <= m (1 + rho) a``), since the model
bounds forces, not accelerations.

``ETCS braking data`` (tracks: ``M_NVAVADH``, ``Kt_int``; trains: the emergency and service
deceleration curves, correction factors, delays and speed uncertainty) is checked as TTOBench
defines it (all sub-fields, their units and signs) and then **ignored**: the model brakes with its
electric and pneumatic force and power capacities and has no ETCS braking-curve supervision, so
the curves do not map onto it. The loader says so: a ``logging`` warning
``<file>: ETCS braking data: ignored ...`` (the command line prints it on stderr), and the line's
or train's name ends in ``(... ETCS braking data ignored)``.

Keys are those of the TTOBench format (v1.5); ``num seats`` is checked and not used; any other key
is an error. ``metadata`` is free-form (TTOBench: "a dictionary of key-value pairs"); only its
``id`` and ``associated track`` are read.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from train_advisory.io.checker import Checker, Section, read_input, shown
from train_advisory.io.ttobench_units import factor_to_si
from train_advisory.model.line import MAX_LINE_LENGTH_M, CurveSection, Line, Station, StepProfile, Tunnel
from train_advisory.model.train import (
    MAX_CARS,
    MAX_TRAIN_LENGTH_M,
    Capacity,
    Davis,
    LinearEfficiency,
    Train,
    TunnelResistance,
)

log = logging.getLogger(__name__)

ETCS = "ETCS braking data"
ETCS_IGNORED = ("ignored: the model has no ETCS braking curves (plans brake with the train's electric and "
                "pneumatic force and power capacities)")
TRACK_KEYS = {"metadata", "altitude", "stops", "speed limits", "gradients", "curvatures", "tunnels", ETCS}
TRACK_ETCS_KEYS = {"M_NVAVADH", "Kt_int"}
TRAIN_KEYS = {"metadata", "num seats", "num coaches", "length", "mass", "rho", "max traction power",
              "max reg braking power", "max traction force", "max reg braking force", "max pn braking force",
              "max acceleration", "max deceleration", "max speed", "rolling resistance r0", "rolling resistance r1",
              "rolling resistance r2", "tunnel resistance", ETCS,
              "efficiency traction", "efficiency reg brake"}   # the efficiencies: "documentation pending"
TRAIN_ETCS_KEYS = {"A_brake_emergency", "A_brake_service", "K_dry_rst", "K_wet_rst", "T_traction", "T_be", "T_bs",
                   "v_uncertainty"}
JOURNEY_KEYS = {"metadata", "timing points"}
SCALAR_KEYS = {"unit", "value"}
ROWS_KEYS = {"units", "values"}
POSITIVE = {"minimum": 0.0, "exclusive": True}
NONNEGATIVE = {"minimum": 0.0}


def _read(path: Path) -> tuple[Section, Checker]:
    """The file's top level, as a section whose keys are checked by the caller."""
    data, check = read_input(path, "json")
    return Section(check, data), check


def _metadata(top: Section, keys: tuple[str, ...]) -> dict[str, str | None]:
    meta = top.section("metadata", None, required=False)
    return {k: meta.string(k, None) for k in keys}


def _ignored(src: str, field: str, why: str) -> None:
    """A field of the file that is read and checked but not used: said, never silently dropped."""
    log.warning("%s: %s: %s", src, field, why)


def _scalar(top: Section, key: str, quantity: str, default=None, *, minimum: float | None = None,
            exclusive: bool = False, maximum: float | None = None) -> float:
    """``{"unit": U, "value": x}`` in SI (U one of ``quantity``'s TTOBench units). ``minimum``
    applies to the value as written (0, or 1 for a count: the same in every unit), ``maximum`` is
    in SI (checked in U, so the message quotes the file's own numbers)."""
    if not top.has(key):
        if default is not None:
            return default
        top.raw(key)   # missing key
    entry = top.section(key, SCALAR_KEYS)
    factor = factor_to_si(top.check, entry.key("unit"), quantity, entry.data.get("unit"))
    value = entry.data.get("value")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        top.check.fail(entry.key("value"), f"must be a finite number, got {shown(value)}")
    value = entry.number("value", minimum=minimum, exclusive=exclusive,
                         maximum=None if maximum is None else maximum / factor)
    return value * factor


def _rows(top: Section, key: str, columns: dict[str, str], required: bool = True) -> tuple[list[list], list[float]]:
    """``{"units": {name: unit, ...}, "values": [[...], ...]}``: the rows (one value per column,
    as written) and each column's factor to SI; ``columns`` maps a column name to its quantity."""
    if not top.has(key):
        if required:
            top.raw(key)   # missing key
        return [], [1.0] * len(columns)
    entry = top.section(key, ROWS_KEYS)
    check = top.check
    if not isinstance(entry.data.get("units"), dict):
        check.fail(entry.key("units"), "missing units")
    got = entry.section("units", columns)
    factors = [factor_to_si(check, got.key(name), quantity, got.data.get(name)) for name, quantity in columns.items()]
    values = entry.data.get("values")
    if not isinstance(values, list) or (required and not values):
        check.fail(entry.key("values"), "must be a non-empty list of rows")
    return check.rows(values, entry.key("values"), (len(columns),), False), factors


def _cell(check: Checker, rows_key: str, i: int, j: int, value, factor: float = 1.0, **bounds) -> float:
    """One number of a row, in SI (``bounds`` on the value as written: signs)."""
    return check.number(value, f"{rows_key}.values[{i}][{j}]", **bounds) * factor


def _radius_to_curvature(value, factor: float, check: Checker, field: str) -> float:
    """|1/R| in 1/m; ``"infinity"`` (any spelling ``float()`` reads, as TTOBench's validator) = 0."""
    radius = None
    if isinstance(value, str):
        try:
            radius = float(value.strip())
        except ValueError:
            radius = None
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        radius = float(value)
    if radius is None or radius == 0 or math.isnan(radius):
        check.fail(field, f"radius must be a non-zero number or 'infinity', got {shown(value)}")
    return 0.0 if math.isinf(radius) else 1.0 / abs(radius * factor)


def _track_etcs(top: Section, src: str) -> None:
    """TTOBench's infrastructure ETCS data: every sub-field checked as TTOBench defines it, then ignored."""
    if not top.has(ETCS):
        return
    etcs = top.section(ETCS, TRACK_ETCS_KEYS)
    _scalar(etcs, "M_NVAVADH", "factor", **NONNEGATIVE)
    _scalar(etcs, "Kt_int", "factor", **POSITIVE)
    _ignored(src, ETCS, ETCS_IGNORED)


def _train_etcs(top: Section, src: str) -> None:
    """TTOBench's train ETCS data: both deceleration curves (velocity strictly increasing, >= 0;
    deceleration > 0), the correction factors, delays and speed uncertainty checked, then ignored."""
    if not top.has(ETCS):
        return
    etcs = top.section(ETCS, TRAIN_ETCS_KEYS)
    check = top.check
    for curve in ("A_brake_emergency", "A_brake_service"):
        key = etcs.key(curve)
        rows, (f_v, f_a) = _rows(etcs, curve, {"velocity": "speed", "deceleration": "acceleration"})
        speeds = [_cell(check, key, i, 0, r[0], f_v, **NONNEGATIVE) for i, r in enumerate(rows)]
        for i, r in enumerate(rows):
            _cell(check, key, i, 1, r[1], f_a, **POSITIVE)
        for i in range(1, len(speeds)):
            if speeds[i] <= speeds[i - 1]:
                check.fail(f"{key}.values[{i}][0]", "velocities must be strictly increasing")
    for name in ("K_dry_rst", "K_wet_rst"):
        _scalar(etcs, name, "factor", **POSITIVE)
    for name in ("T_traction", "T_be", "T_bs"):
        _scalar(etcs, name, "time", **POSITIVE)
    _scalar(etcs, "v_uncertainty", "fraction", maximum=1.0, **NONNEGATIVE)
    _ignored(src, ETCS, ETCS_IGNORED)


def load_ttobench_track(path: str | Path) -> Line:
    path = Path(path)
    src = str(path)
    top, check = _read(path)
    top.no_unknown_keys(TRACK_KEYS)
    track_id = _metadata(top, ("id",))["id"] or path.stem
    stop_entry = top.section("stops", {"unit", "values"})
    f_stop = factor_to_si(check, "stops.unit", "length", stop_entry.data.get("unit"))
    stops = [s * f_stop for s in stop_entry.numbers("values", nonempty=True, minimum=0.0,
                                                     maximum=MAX_LINE_LENGTH_M / f_stop)]
    if any(b <= a for a, b in zip(stops, stops[1:])):
        check.fail("stops.values", "stop positions must be strictly increasing")
    length = stops[-1]

    def step(key, value_name, quantity, required=True, **bounds):
        rows, (f_pos, f_val) = _rows(top, key, {"position": "length", value_name: quantity}, required=required)
        if not rows:   # optional and absent (gradients: a level track)
            return StepProfile(np.array([0.0]), np.array([0.0]))
        starts = np.array([_cell(check, key, i, 0, r[0], f_pos) for i, r in enumerate(rows)])
        values = np.array([_cell(check, key, i, 1, r[1], f_val, **bounds) for i, r in enumerate(rows)])
        if starts[0] != 0.0 or np.any(np.diff(starts) <= 0) or starts[-1] >= length:
            check.fail(f"{key}.values", "positions must start at 0, increase and stay before the last stop")
        return StepProfile(starts, values)

    gradients = step("gradients", "slope", "gradient", required=False)
    limits = step("speed limits", "velocity", "speed", **POSITIVE)
    curves = []
    rows, (f_pos, f_r0, f_r1) = _rows(top, "curvatures", {"position": "length", "radius at start": "length",
                                                          "radius at end": "length"}, required=False)
    for i, row in enumerate(rows):
        start = _cell(check, "curvatures", i, 0, row[0], f_pos)
        end = _cell(check, "curvatures", i + 1, 0, rows[i + 1][0], f_pos) if i + 1 < len(rows) else length
        k0 = _radius_to_curvature(row[1], f_r0, check, f"curvatures.values[{i}][1]")
        k1 = _radius_to_curvature(row[2], f_r1, check, f"curvatures.values[{i}][2]")
        if end <= start:
            check.fail(f"curvatures.values[{i}]", "positions must increase")
        if k0 > 0 or k1 > 0:
            curves.append(CurveSection(start, end, k0, k1))
    tunnels = []
    rows, (f_pos, f_len, f_area) = _rows(top, "tunnels", {"position": "length", "length": "length",
                                                          "cross section": "area"}, required=False)
    for i, row in enumerate(rows):
        start, tlen = _cell(check, "tunnels", i, 0, row[0], f_pos), _cell(check, "tunnels", i, 1, row[1], f_len)
        section = _cell(check, "tunnels", i, 2, row[2], f_area, **POSITIVE)
        if tlen < 0 or start < 0 or start + tlen > length:
            check.fail(f"tunnels.values[{i}]", "tunnel must have a length >= 0 inside the track")
        if tlen > 0:   # TTOBench allows a tunnel of length 0: nothing to model
            tunnels.append(Tunnel(start, start + tlen, section))
    altitude = _scalar(top, "altitude", "length", default=0.0)
    _track_etcs(top, src)
    stations = tuple(Station(f"stop {i} ({p:g} m)", p) for i, p in enumerate(stops))
    name = f"TTOBench {track_id}" + (f" ({ETCS} ignored)" if top.has(ETCS) else "")
    return Line(line_id=track_id, name=name, length_m=length, gradients=gradients,
                speed_limits=limits, curves=tuple(curves), tunnels=tuple(tunnels), stations=stations,
                start_altitude_m=altitude, source=src)


def _efficiencies(top: Section) -> tuple[float, float, bool]:
    """(traction, recovery, given): both or neither (TTOBench); neither = 100 %."""
    keys = ("efficiency traction", "efficiency reg brake")
    given = [top.has(k) for k in keys]
    if not any(given):
        return 1.0, 1.0, False
    if not all(given):
        top.check.fail(keys[given.index(False)], f"missing key: TTOBench gives both efficiencies or neither "
                                                 f"({keys[given.index(True)]} is given)")
    return (_scalar(top, keys[0], "fraction", maximum=1.0, **POSITIVE),
            _scalar(top, keys[1], "fraction", maximum=1.0, **NONNEGATIVE), True)


def load_ttobench_train(path: str | Path) -> Train:
    path = Path(path)
    src = str(path)
    top, check = _read(path)
    top.no_unknown_keys(TRAIN_KEYS)
    train_id = _metadata(top, ("id",))["id"] or path.stem
    mass = _scalar(top, "mass", "mass", **POSITIVE)
    rho = _scalar(top, "rho", "fraction", default=0.0, **NONNEGATIVE)
    eta_t, eta_r, eta_given = _efficiencies(top)
    tunnel = []
    rows, (f_area, f_coeff) = _rows(top, "tunnel resistance", {"cross section": "area",
                                                               "coefficient": "tunnel resistance"}, required=False)
    if top.has("tunnel resistance") and not rows:
        check.fail("tunnel resistance.values", "must be a non-empty list of rows")
    for i, (section, coeff) in enumerate(rows):
        tunnel.append(TunnelResistance(_cell(check, "tunnel resistance", i, 0, section, f_area, **POSITIVE),
                                       _cell(check, "tunnel resistance", i, 1, coeff, f_coeff, **NONNEGATIVE)))
    vmax = _scalar(top, "max speed", "speed", **POSITIVE)
    # TTOBench bounds the acceleration and deceleration; the model bounds forces, so the force
    # capacities are capped at what gives those accelerations on the flat
    inertia = mass * (1.0 + rho)
    a_max = _scalar(top, "max acceleration", "acceleration", default=math.inf, **POSITIVE)
    d_max = _scalar(top, "max deceleration", "acceleration", default=math.inf, **POSITIVE)
    traction_force = min(_scalar(top, "max traction force", "force", **POSITIVE), inertia * a_max)
    ebrake_force = min(_scalar(top, "max reg braking force", "force", **NONNEGATIVE), inertia * d_max)
    pn_force = min(_scalar(top, "max pn braking force", "force", default=0.0, **NONNEGATIVE),
                   max(inertia * d_max - ebrake_force, 0.0))
    cars = _scalar(top, "num coaches", "count", default=1.0, minimum=1.0, maximum=MAX_CARS)
    if not float(cars).is_integer():
        check.fail("num coaches.value", f"must be a whole number, got {cars:g}")
    _scalar(top, "num seats", "count", default=0.0, **NONNEGATIVE)   # not used by the model
    _train_etcs(top, src)
    left_out = ["no auxiliary power", "no curve resistance",
                "constant efficiencies" if eta_given else "efficiencies not given: 100 %"]
    if top.has(ETCS):
        left_out.append(f"{ETCS} ignored")
    return Train(
        train_id=train_id,
        name=f"TTOBench {train_id} ({', '.join(left_out)})",
        mass_kg=mass, rotating_mass_factor=1.0 + rho,
        length_m=_scalar(top, "length", "length", default=0.0, maximum=MAX_TRAIN_LENGTH_M,
                         **NONNEGATIVE),   # 0: a point mass
        cars=int(cars),
        davis=Davis(_scalar(top, "rolling resistance r0", "force", **NONNEGATIVE),
                    _scalar(top, "rolling resistance r1", "linear resistance", **NONNEGATIVE),
                    _scalar(top, "rolling resistance r2", "quadratic resistance", **NONNEGATIVE)),
        traction=Capacity(traction_force, _scalar(top, "max traction power", "power", **POSITIVE)),
        electric_brake=Capacity(ebrake_force, _scalar(top, "max reg braking power", "power", **NONNEGATIVE)),
        pneumatic_brake_force_n=pn_force,
        traction_efficiency=LinearEfficiency(0.0, eta_t), recovery_efficiency=LinearEfficiency(0.0, eta_r),
        aux_power_w=0.0, curve_resistance_k_m=0.0,
        max_speed_mps=vmax, tunnel_resistance=tuple(tunnel), source=src,
    )


TIMING_COLUMNS = {"position": "length", "lower time constraint": "time", "upper time constraint": "time",
                  "lower speed constraint": "speed", "upper speed constraint": "speed"}


def load_ttobench_journey(path: str | Path):
    """A TTOBench journey: timing points ``[position, lower time, upper time, lower speed, upper
    speed]`` (m or km, s, s, km/h or m/s; null = unbounded). A point with both speeds 0 is a stop;
    two rows at the same position are the arrival and the departure windows of a stop with dwell.
    Returns a :class:`~train_advisory.model.journey.MultiStopJourney` split into legs between stops."""
    from train_advisory.model.journey import Leg, MultiStopJourney, TimingWindow

    path = Path(path)
    src = str(path)
    top, check = _read(path)
    top.no_unknown_keys(JOURNEY_KEYS)
    meta = _metadata(top, ("id", "associated track"))
    rows, factors = _rows(top, "timing points", TIMING_COLUMNS)
    units = list(top.data["timing points"]["units"][c] for c in TIMING_COLUMNS)

    def num(value, i, j, what):
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            check.fail(f"timing points.values[{i}][{j}]", f"{what} must be a number or null, got {shown(value)}")
        return float(value) * factors[j]

    points = []
    for i, row in enumerate(rows):
        pos = num(row[0], i, 0, "position")
        if pos is None:
            check.fail(f"timing points.values[{i}][0]", "position is required")
        if pos < 0:
            check.fail(f"timing points.values[{i}][0]", f"position must be >= 0, got {row[0]:g}")
        t_lo, t_hi = num(row[1], i, 1, "lower time"), num(row[2], i, 2, "upper time")
        v_lo, v_hi = num(row[3], i, 3, "lower speed"), num(row[4], i, 4, "upper speed")
        if t_lo is not None and t_hi is not None and t_hi < t_lo:
            check.fail(f"timing points.values[{i}]", f"upper time {row[2]:g} s is before lower {row[1]:g} s")
        if v_lo is not None and v_hi is not None and v_hi < v_lo:
            check.fail(f"timing points.values[{i}]",
                       f"upper speed {row[4]:g} {units[4]} is under lower {row[3]:g} {units[3]}")
        if v_lo is not None and v_lo < 0:
            check.fail(f"timing points.values[{i}][3]", f"lower speed must be >= 0, got {row[3]:g}")
        if points and pos < points[-1][0]:
            check.fail(f"timing points.values[{i}][0]", "positions must not decrease")
        points.append((pos, t_lo, t_hi, v_lo, v_hi, i))

    def is_stop(pt):
        return pt[3] == 0.0 and pt[4] == 0.0

    if not points or not is_stop(points[0]) or not is_stop(points[-1]):
        check.fail("timing points.values", "the first and last timing points must be stops (speed 0)")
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
            check.fail(f"timing points.values[{pt[5]}]", "a stop at the origin position of its leg")
        else:
            windows.append(TimingWindow(pt[0], pt[1], pt[2], pt[3], pt[4]))
        k += 1
    return MultiStopJourney(journey_id=meta["id"] or path.stem, track_id=meta["associated track"] or "",
                            legs=tuple(legs), source=src)
