"""Line and train YAML files: load, validate, convert to SI at the edge (and write back).

The formats are a contract other people write to; they are documented in ``config/README.md``.
Every problem raises :class:`~train_advisory.errors.InputError` naming the file, the key (dotted,
with list indices in brackets) and what is wrong.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from train_advisory.io.atomic import write_text
from train_advisory.io.checker import Checker, dump_yaml_text, read_input
from train_advisory.model.line import MAX_LINE_LENGTH_M, CurveSection, Line, Station, StepProfile, Tunnel
from train_advisory.model.train import (
    MAX_CARS,
    MAX_TRAIN_LENGTH_M,
    Capacity,
    Davis,
    LinearEfficiency,
    ModelEffects,
    Train,
    TunnelResistance,
)
from train_advisory.model.zones import MAX_ZONES, LineZones, PowerLimit, Span
from train_advisory.units import kmh_to_mps, mps_to_kmh, permil_to_ratio

MIN_CURVE_RADIUS_M = 100.0
MAX_GRADIENT_PERMIL = 100.0


def _step_rows(check: Checker, rows: list, key: str, length_m: float, value_key: str, *,
               value_min: float | None, value_exclusive: bool, value_max: float | None):
    starts, values = [], []
    for i, (start, value) in enumerate(rows):
        s = check.number(start, f"{key}[{i}][0] (start_m)", minimum=0.0)
        if s >= length_m:
            check.fail(f"{key}[{i}][0] (start_m)", f"position {s:g} m is beyond length_m {length_m:g}")
        if starts and s <= starts[-1]:
            check.fail(f"{key}[{i}][0] (start_m)",
                       f"positions must be strictly increasing: {s:g} after {starts[-1]:g}")
        v = check.number(value, f"{key}[{i}][1] ({value_key})", minimum=value_min, exclusive=value_exclusive,
                         maximum=value_max)
        starts.append(s)
        values.append(v)
    if starts[0] != 0.0:
        check.fail(f"{key}[0][0] (start_m)", f"the first row must start at 0, got {starts[0]:g}")
    return np.array(starts), np.array(values)


def _interval_rows(check: Checker, rows: list, key: str, length_m: float):
    """Validate [start_m, end_m, ...] rows: inside the line, positive length, sorted, disjoint."""
    previous_end = -math.inf
    out = []
    for i, row in enumerate(rows):
        start = check.number(row[0], f"{key}[{i}][0] (start_m)", minimum=0.0)
        end = check.number(row[1], f"{key}[{i}][1] (end_m)", minimum=0.0)
        if end <= start:
            check.fail(f"{key}[{i}]", f"end_m {end:g} must be greater than start_m {start:g} (negative or zero length)")
        if end > length_m:
            check.fail(f"{key}[{i}][1] (end_m)", f"position {end:g} m is beyond length_m {length_m:g}")
        if start < previous_end:
            check.fail(f"{key}[{i}]",
                       f"overlaps or is not sorted after the previous row (which ends at {previous_end:g} m)")
        previous_end = end
        out.append((start, end, row[2:]))
    return out


LINE_KEYS = {"line_id", "name", "length_m", "gradients", "curves", "speed_limits", "tunnels", "stations",
             "start_altitude_m", "neutral_sections", "regeneration_off", "power_limits"}


def _line_zones(check: Checker, data: dict, length_m: float) -> LineZones:
    """The line's neutral sections, regeneration-off zones and power limits (chainage, m; kW)."""
    spans = {}
    for key in ("neutral_sections", "regeneration_off"):
        rows = check.rows(data.get(key) or [], key, (2,), False)
        spans[key] = tuple(Span(a, b) for a, b, _ in _interval_rows(check, rows, key, length_m))
        if len(spans[key]) > MAX_ZONES:
            check.fail(key, f"{len(spans[key])} rows: at most {MAX_ZONES}")
    limits = []
    rows = check.rows(data.get("power_limits") or [], "power_limits", (3,), False)
    for i, (a, b, rest) in enumerate(_interval_rows(check, rows, "power_limits", length_m)):
        kw = check.number(rest[0], f"power_limits[{i}][2] (max_power_kw)", minimum=0.0, exclusive=True)
        limits.append(PowerLimit(a, b, kw * 1e3))
    if len(limits) > MAX_ZONES:
        check.fail("power_limits", f"{len(limits)} rows: at most {MAX_ZONES}")
    return LineZones(neutral_sections=spans["neutral_sections"], regeneration_off=spans["regeneration_off"],
                     power_limits=tuple(limits))


def load_line(path: str | Path) -> Line:
    """Load ``config/lines/<line_id>.yaml`` (format: ``config/README.md``)."""
    path = Path(path)
    data, check = read_input(path, "yaml")
    check.no_unknown_keys(data, LINE_KEYS, "")
    line_id = check.string(check.get(data, "line_id", ""), "line_id")
    name = data.get("name") or line_id
    if not isinstance(name, str):
        check.fail("name", f"must be a string, got {name!r}")
    length_m = check.number(check.get(data, "length_m", ""), "length_m", minimum=0.0, exclusive=True,
                            maximum=MAX_LINE_LENGTH_M)
    altitude = data.get("start_altitude_m")
    altitude = 0.0 if altitude is None else check.number(altitude, "start_altitude_m")

    grad_rows = check.rows(check.get(data, "gradients", ""), "gradients", (2,), True)
    g_starts, g_permil = _step_rows(check, grad_rows, "gradients", length_m, "permil",
                                    value_min=-MAX_GRADIENT_PERMIL, value_exclusive=False,
                                    value_max=MAX_GRADIENT_PERMIL)
    lim_rows = check.rows(check.get(data, "speed_limits", ""), "speed_limits", (2,), True)
    l_starts, l_kmh = _step_rows(check, lim_rows, "speed_limits", length_m, "km/h",
                                 value_min=0.0, value_exclusive=True, value_max=None)

    curves = []
    curve_rows = check.rows(data.get("curves") or [], "curves", (3,), False)
    for i, (start, end, rest) in enumerate(_interval_rows(check, curve_rows, "curves", length_m)):
        radius = check.number(rest[0], f"curves[{i}][2] (radius_m)")
        if radius < MIN_CURVE_RADIUS_M:
            check.fail(f"curves[{i}][2] (radius_m)",
                       f"radius {radius:g} m is under {MIN_CURVE_RADIUS_M:g} m "
                       "(not a main line; give a positive radius)")
        curves.append(CurveSection(start, end, 1.0 / radius, 1.0 / radius))

    tunnels = []
    tunnel_rows = check.rows(data.get("tunnels") or [], "tunnels", (2, 3), False)
    for i, (start, end, rest) in enumerate(_interval_rows(check, tunnel_rows, "tunnels", length_m)):
        section = None
        if rest:
            section = check.number(rest[0], f"tunnels[{i}][2] (cross_section_m2)", minimum=0.0, exclusive=True)
        tunnels.append(Tunnel(start, end, section))

    stations = []
    station_rows = check.rows(data.get("stations") or [], "stations", (2,), False)
    seen = set()
    for i, (st_name, pos) in enumerate(station_rows):
        st_name = check.string(st_name, f"stations[{i}][0] (name)")
        if st_name.casefold() in seen:
            check.fail(f"stations[{i}][0] (name)", f"duplicate station name {st_name!r}")
        seen.add(st_name.casefold())
        p = check.number(pos, f"stations[{i}][1] (position_m)", minimum=0.0)
        if p > length_m:
            check.fail(f"stations[{i}][1] (position_m)", f"position {p:g} m is beyond length_m {length_m:g}")
        stations.append(Station(st_name, p))

    return Line(
        line_id=line_id, name=name, length_m=length_m,
        gradients=StepProfile(g_starts, permil_to_ratio(g_permil)),
        speed_limits=StepProfile(l_starts, kmh_to_mps(l_kmh)),
        curves=tuple(curves), tunnels=tuple(tunnels), stations=tuple(stations),
        start_altitude_m=altitude, source=str(path), zones=_line_zones(check, data, length_m),
    )


TRAIN_KEYS = {"train_id", "name", "mass_kg", "rotating_mass_factor", "length_m", "cars", "davis", "traction",
              "electric_brake", "pneumatic_brake", "efficiency", "aux_power_w", "curve_resistance_k_m",
              "max_speed_kmh", "tunnel_resistance", "efficiency_corrections", "effects", "pantograph_offsets_m",
              "adhesive_mass_kg"}
MAX_PANTOGRAPHS = 8

# effects: key -> (minimum, maximum) accepted; None = unbounded on that side. Units in the names.
EFFECT_KEYS = {
    "tunnel_extra_c_n_per_mps2": (0.0, None),
    "mass_offset_kg": (None, None),
    "aux_per_traction_power": (0.0, 1.0),
    "regen_max_power_w": (0.0, None),
    "wind_offset_mps": (-60.0, 60.0),
    "meter_delay_s": (-60.0, 60.0),
    "adhesion_max_force_n": (0.0, None),
    "traction_efficiency_per_mps": (-0.01, 0.01),
}


def load_train(path: str | Path) -> Train:
    """Load ``config/trains/<train_id>.yaml`` (format: ``config/README.md``)."""
    path = Path(path)
    data, check = read_input(path, "yaml")
    check.no_unknown_keys(data, TRAIN_KEYS, "")

    def sub(key: str, allowed: set[str], parent: dict = data, path_: str = "") -> dict:
        full = f"{path_}.{key}" if path_ else key
        m = check.mapping(check.get(parent, key, path_), full)
        check.no_unknown_keys(m, allowed, full)
        return m

    def num(mapping: dict, key: str, path_: str, **kw) -> float:
        full = f"{path_}.{key}" if path_ else key
        return check.number(check.get(mapping, key, path_), full, **kw)

    train_id = check.string(check.get(data, "train_id", ""), "train_id")
    name = data.get("name") or train_id
    if not isinstance(name, str):
        check.fail("name", f"must be a string, got {name!r}")
    mass = num(data, "mass_kg", "", minimum=0.0, exclusive=True)
    k_corr = num(data, "rotating_mass_factor", "", minimum=1.0, maximum=1.5)
    length = num(data, "length_m", "", minimum=0.0, exclusive=True, maximum=MAX_TRAIN_LENGTH_M)
    cars = check.integer(check.get(data, "cars", ""), "cars", 1, MAX_CARS)
    davis_m = sub("davis", {"a_n", "b_n_per_mps", "c_n_per_mps2"})
    davis = Davis(num(davis_m, "a_n", "davis", minimum=0.0), num(davis_m, "b_n_per_mps", "davis", minimum=0.0),
                  num(davis_m, "c_n_per_mps2", "davis", minimum=0.0))
    tr_m = sub("traction", {"max_force_n", "max_power_w"})
    traction = Capacity(num(tr_m, "max_force_n", "traction", minimum=0.0, exclusive=True),
                        num(tr_m, "max_power_w", "traction", minimum=0.0, exclusive=True))
    eb_m = sub("electric_brake", {"max_force_n", "max_power_w"})
    ebrake = Capacity(num(eb_m, "max_force_n", "electric_brake", minimum=0.0),
                      num(eb_m, "max_power_w", "electric_brake", minimum=0.0))
    pb_m = sub("pneumatic_brake", {"max_force_n"})
    pneumatic = num(pb_m, "max_force_n", "pneumatic_brake", minimum=0.0)
    if ebrake.max_force_n + pneumatic <= 0.0:
        check.fail("pneumatic_brake.max_force_n", "the train has no braking capacity at all")
    eff_m = sub("efficiency", {"traction", "recovery"})
    et_m = sub("traction", {"a_per_w", "b"}, eff_m, "efficiency")
    er_m = sub("recovery", {"c_per_w", "d"}, eff_m, "efficiency")
    eta_t = LinearEfficiency(num(et_m, "a_per_w", "efficiency.traction"), num(et_m, "b", "efficiency.traction"))
    eta_r = LinearEfficiency(num(er_m, "c_per_w", "efficiency.recovery"), num(er_m, "d", "efficiency.recovery"))
    for label, eta, p_max, low in (("traction", eta_t, traction.max_power_w, 0.0),
                                   ("recovery", eta_r, ebrake.max_power_w, -1e-12)):
        for p in (0.0, p_max):
            e = eta(p)
            if not (low < e <= 1.0):
                check.fail(f"efficiency.{label}",
                           f"efficiency {e:.3f} at {p / 1e3:.0f} kW is outside (0, 1] over the power range")
    aux = num(data, "aux_power_w", "", minimum=0.0)
    k_curve = num(data, "curve_resistance_k_m", "", minimum=0.0)
    vmax = data.get("max_speed_kmh")
    vmax_mps = None
    if vmax is not None:
        vmax_mps = kmh_to_mps(check.number(vmax, "max_speed_kmh", minimum=0.0, exclusive=True))
    tunnel = []
    rows = check.rows(data.get("tunnel_resistance") or [], "tunnel_resistance", (2,), False)
    for i, (section, c) in enumerate(rows):
        tunnel.append(TunnelResistance(
            check.number(section, f"tunnel_resistance[{i}][0] (cross_section_m2)", minimum=0.0, exclusive=True),
            check.number(c, f"tunnel_resistance[{i}][1] (c_n_per_mps2)", minimum=0.0)))
    corr = data.get("efficiency_corrections") or {}
    check.mapping(corr, "efficiency_corrections")
    check.no_unknown_keys(corr, {"traction", "recovery"}, "efficiency_corrections")
    f_t, f_r = (1.0 if corr.get(k) is None else
                check.number(corr[k], f"efficiency_corrections.{k}", minimum=0.0, exclusive=True)
                for k in ("traction", "recovery"))
    effects = _load_effects(data.get("effects") or {}, check, mass)
    offsets = []
    raw_offsets = data.get("pantograph_offsets_m")
    if raw_offsets is not None:
        if not isinstance(raw_offsets, list) or not raw_offsets or len(raw_offsets) > MAX_PANTOGRAPHS:
            check.fail("pantograph_offsets_m", f"must be a list of 1 to {MAX_PANTOGRAPHS} distances from the head (m), "
                                               f"got {raw_offsets!r}")
        for i, value in enumerate(raw_offsets):
            offsets.append(check.number(value, f"pantograph_offsets_m[{i}]", minimum=0.0, maximum=length))
    adhesive = data.get("adhesive_mass_kg")
    if adhesive is not None:
        adhesive = check.number(adhesive, "adhesive_mass_kg", minimum=0.0, exclusive=True, maximum=mass)
    return Train(
        train_id=train_id, name=str(name), mass_kg=mass, rotating_mass_factor=k_corr, length_m=length, cars=cars,
        davis=davis, traction=traction, electric_brake=ebrake, pneumatic_brake_force_n=pneumatic,
        traction_efficiency=eta_t, recovery_efficiency=eta_r, aux_power_w=aux, curve_resistance_k_m=k_curve,
        max_speed_mps=vmax_mps, tunnel_resistance=tuple(tunnel), traction_efficiency_factor=f_t,
        recovery_efficiency_factor=f_r, effects=effects, source=str(path),
        pantograph_offsets_m=tuple(sorted(offsets)), adhesive_mass_kg=adhesive,
    )


def _load_effects(section, check: Checker, mass_kg: float) -> ModelEffects:
    check.mapping(section, "effects")
    check.no_unknown_keys(section, set(EFFECT_KEYS), "effects")
    values = {}
    for key, (low, high) in EFFECT_KEYS.items():
        if section.get(key) is None:
            continue
        values[key] = check.number(section[key], f"effects.{key}", minimum=low, maximum=high)
    if mass_kg + values.get("mass_offset_kg", 0.0) <= 0.0:
        check.fail("effects.mass_offset_kg", f"offset {values['mass_offset_kg']:g} kg leaves no mass")
    return ModelEffects(**values)


def train_to_dict(train: Train) -> dict:
    """The train as the YAML mapping :func:`load_train` reads (SI, km/h only for max speed)."""
    out = {
        "train_id": train.train_id, "name": train.name, "mass_kg": train.mass_kg,
        "rotating_mass_factor": train.rotating_mass_factor, "length_m": train.length_m, "cars": train.cars,
        "davis": {"a_n": train.davis.a_n, "b_n_per_mps": train.davis.b_n_per_mps,
                  "c_n_per_mps2": train.davis.c_n_per_mps2},
        "traction": {"max_force_n": train.traction.max_force_n, "max_power_w": train.traction.max_power_w},
        "electric_brake": {"max_force_n": train.electric_brake.max_force_n,
                           "max_power_w": train.electric_brake.max_power_w},
        "pneumatic_brake": {"max_force_n": train.pneumatic_brake_force_n},
        "efficiency": {
            "traction": {"a_per_w": train.traction_efficiency.slope_per_w, "b": train.traction_efficiency.intercept},
            "recovery": {"c_per_w": train.recovery_efficiency.slope_per_w, "d": train.recovery_efficiency.intercept},
        },
        "aux_power_w": train.aux_power_w,
        "curve_resistance_k_m": train.curve_resistance_k_m,
    }
    if train.max_speed_mps is not None:
        out["max_speed_kmh"] = mps_to_kmh(train.max_speed_mps)
    if train.tunnel_resistance:
        out["tunnel_resistance"] = [[r.cross_section_m2, r.c_n_per_mps2] for r in train.tunnel_resistance]
    if (train.traction_efficiency_factor, train.recovery_efficiency_factor) != (1.0, 1.0):
        out["efficiency_corrections"] = {"traction": train.traction_efficiency_factor,
                                         "recovery": train.recovery_efficiency_factor}
    if train.pantograph_offsets_m:
        out["pantograph_offsets_m"] = [float(o) for o in train.pantograph_offsets_m]
    if train.adhesive_mass_kg is not None:
        out["adhesive_mass_kg"] = float(train.adhesive_mass_kg)
    effects = train.effects.non_neutral()
    if effects:
        out["effects"] = {k: float(v) for k, v in effects.items()}
    return out


def save_train(train: Train, path: str | Path, header: str = "") -> None:
    text = dump_yaml_text(train_to_dict(train))
    comment = "".join(f"# {line}\n" for line in header.splitlines())
    write_text(path, comment + text)   # atomically: a failed write leaves the previous file
