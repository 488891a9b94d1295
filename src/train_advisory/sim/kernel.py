"""The compiled simulation engine: RK4 over the longitudinal model (paper eq. 6), event-aware.

State (``N_STATE`` values, indices ``I_*``): position ``s`` (m), speed ``v`` (m/s), time ``t``
(s) and seven running integrals (J): energy drawn from and fed back to the catenary, traction
work, electric and pneumatic braking work, resistance work (Davis, tunnel, curves) and work of the
weight. Integrating the work terms with the same RK4 steps gives an energy balance that closes to
the integration error.

**Event rules.** RK4 is fourth order only where the right-hand side is smooth. It is not at: a
change of the driver command (segment boundaries where ``u`` changes), a breakpoint of the track
terms (the cell table of :mod:`train_advisory.model.track_profile`: a car centre crossing a gradient
change, a curve end, a tunnel portal, a wind point; a change of the whole-train speed limit), a
checkpoint whose passing time is wanted, the end of the line, and the stop (``v = 0``, where the
brakes and resistances stop acting). So one step of :func:`step` never crosses one: every step
integrates one cell's smooth formula with one ``u``, and a step that would cross an event ends on
it exactly. Three kinds of RK4 step share one implementation (:func:`rk4`), along whichever state
component is the independent variable:

- a **time step** of ``h <= dt``, when nothing happens within it;
- a **position step** from ``s`` to the event position ``K`` (``ds/ds = 1``, ``dt/ds = 1/v``),
  when the step would reach ``K`` (predicted from the acceleration at the step's start, checked
  after the step); the state lands on ``K`` exactly;
- a **speed step** from ``v`` to 0 (``dt/dv = 1/a``), when the train comes to a stand within the
  step; the stop position and time are those of the integrated trajectory, not an interpolation.

Below ``V_POSITION_MIN_MPS`` a position step is ill-conditioned (``1/v``); there a time step is
cut to the predicted crossing time instead, and the few millimetres it may miss at walking pace
are accepted. The maximum overspeed of a step is the maximum of the step's cubic Hermite
interpolant of ``v(t)`` (from the speeds and accelerations at its ends) above the cell's limit, so
a peak inside a step is seen.

Driver inputs: ``DRIVE_SEGMENTS`` (``u`` piecewise constant over position segments), or
``DRIVE_TARGET`` (a speed-target tracker that chooses ``u`` at the start of each step, held for
the step). Python-side drivers (a policy, the simulated train node) call :func:`advance`, the same
stepper held for one control period.

Effects beyond the paper (``EffectParams``) are an argument that is ``None`` for a train without
them; numba compiles a separate variant for ``None`` with the effect terms removed, so a nominal
train runs at the bare cost.

This module is the hot path; plain-Python wrappers live in :mod:`train_advisory.sim.simulator`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from train_advisory._jit import FUSED_MULTIPLY_ADD, jit, jit_inline
from train_advisory.model.energy import electric_power_w
from train_advisory.model.forces import (
    brake_split_n,
    capacity_force_n,
    curve_force_n,
    davis_force_n,
    gradient_force_n,
    tunnel_drag_n,
)
from train_advisory.model.track_profile import cell_at, cell_end_m, cell_limit_mps, cell_terms, load_cell, n_cells

DRIVE_SEGMENTS = 0
DRIVE_TARGET = 1

STATUS_STOPPED = 0      # the train came to a stand (v = 0)
STATUS_TIME_LIMIT = 1   # still running at the time limit (the paper's "stopped at t_f")
STATUS_END_OF_LINE = 2  # the head passed the end of the line (plus END_OF_LINE_OVERRUN_M)
STATUS_PAUSED = 3       # internal: reached s_pause (see run)
STATUS_NAMES = ("stopped", "time_limit", "end_of_line", "paused")

# what one step did (step / advance)
STEP_TIME = 0        # a full time step; no event reached
STEP_EVENT = 1       # the step ended on the event position it was given
STEP_KNOT = 2        # the step ended on a track breakpoint (the cell changed)
STEP_STOPPED = 3     # the train came to a stand

N_STATE = 10
I_S, I_V, I_T, I_E_CONS, I_E_REGEN, I_W_TRACTION, I_W_EBRAKE, I_W_PBRAKE, I_W_RESIST, I_W_WEIGHT = range(N_STATE)
N_STATE_ENERGY = 5   # the state without the work integrals: what a batch of the optimiser needs
STOP_OVERSHOOT_MPS = 0.5
STOP_TOLERANCE_M = 0.1         # stop adaptation: accept a stop this close to the destination
V_POSITION_MIN_MPS = 1.0       # below this, position steps give way to cut time steps
EVENT_SNAP_M = 1e-3            # a cut time step this close to an event counts as on it
END_OF_LINE_OVERRUN_M = 5.0    # a stop this far past the last metre is still a stop on the line


class TrainParams(NamedTuple):
    """The paper's train parameters in the flat form the kernel takes (all SI)."""

    mass_kg: float
    rotating_mass_factor: float
    davis_a_n: float
    davis_b_n_per_mps: float
    davis_c_n_per_mps2: float
    traction_max_force_n: float
    traction_max_power_w: float
    ebrake_max_force_n: float
    ebrake_max_power_w: float
    pneumatic_max_force_n: float
    eta_t_a_per_w: float
    eta_t_b: float
    eta_t_factor: float
    eta_r_c_per_w: float
    eta_r_d: float
    eta_r_factor: float
    aux_power_w: float
    curve_k_m: float
    inverse_inertia_per_kg: float   # 1 / (mass_kg rotating_mass_factor): a product per stage, not a division


class EffectParams(NamedTuple):
    """``ModelEffects`` (model/train.py) in kernel form; ``None`` instead when all are neutral."""

    tunnel_extra_c_n_per_mps2: float
    wind_offset_mps: float
    aux_per_traction_power: float
    regen_max_power_w: float
    adhesion_max_force_n: float
    eta_t_per_mps: float


class Drive(NamedTuple):
    """The driver input of a run."""

    mode: int                    # DRIVE_SEGMENTS or DRIVE_TARGET
    u_seg: np.ndarray            # segment commands (DRIVE_SEGMENTS)
    seg_origin_m: float
    seg_length_m: float
    target_mps: np.ndarray       # target speeds on a grid of target_step_m (DRIVE_TARGET)
    target_step_m: float
    u_min: float
    u_max: float


class Record(NamedTuple):
    """Per-step rows of a recorded run (state at each step start, and the final state)."""

    t_s: np.ndarray
    position_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    u: np.ndarray
    power_w: np.ndarray
    consumed_j: np.ndarray
    regenerated_j: np.ndarray


class BatchOut(NamedTuple):
    """Final values of each run of a batch."""

    status: np.ndarray
    t_s: np.ndarray
    position_m: np.ndarray
    speed_mps: np.ndarray
    max_overspeed_mps: np.ndarray
    overspeed_integral_m: np.ndarray
    consumed_j: np.ndarray
    regenerated_j: np.ndarray
    steps: np.ndarray


def new_record(n: int) -> Record:
    return Record(*(np.zeros(n) for _ in Record._fields))


def new_batch_out(n: int) -> BatchOut:
    return BatchOut(np.zeros(n, dtype=np.int64), *(np.zeros(n) for _ in BatchOut._fields[1:-1]),
                    np.zeros(n, dtype=np.int64))


# -- the model at one point ---------------------------------------------------------------------
@jit_inline
def resistance_n(p, fx, cell, s, v):
    """Davis + tunnel + curve resistance, and the weight force, at (s, v) with ``cell``'s terms."""
    sin_slope, curvature, wind, tunnel_c, tunnel_fraction = cell_terms(cell, s)
    if fx is not None:
        wind += fx.wind_offset_mps
        tunnel_c += fx.tunnel_extra_c_n_per_mps2 * tunnel_fraction
    resist = (davis_force_n(p.davis_a_n, p.davis_b_n_per_mps, p.davis_c_n_per_mps2, v, wind)
              + tunnel_drag_n(tunnel_c, v) + curve_force_n(p.mass_kg, p.curve_k_m, curvature))
    return resist, gradient_force_n(p.mass_kg, sin_slope)


@jit_inline
def resistance_at(p, fx, cells, s, v):
    """:func:`resistance_n` at any position (finds the cell)."""
    return resistance_n(p, fx, load_cell(cells, cell_at(cells, s)), s, v)


@jit_inline
def speed_limit_at(cells, s):
    return cell_limit_mps(cells, cell_at(cells, s))


@jit_inline
def traction_capacity_n(p, fx, cell, v):
    """The most traction force at speed v in ``cell``: motors (force, power), the line's power
    limit (no power in a neutral section) and adhesion (the train's, the stretch's)."""
    power = p.traction_max_power_w
    if cell.traction_power_cap_w < power:
        power = cell.traction_power_cap_w
    cap = capacity_force_n(p.traction_max_force_n, power, v)
    if cap > cell.adhesion_force_n:
        cap = cell.adhesion_force_n
    if fx is not None:
        if cap > fx.adhesion_max_force_n:
            cap = fx.adhesion_max_force_n
    return cap


@jit_inline
def ebrake_capacity_n(p, v):
    return capacity_force_n(p.ebrake_max_force_n, p.ebrake_max_power_w, v)


@jit_inline
def brake_capacity_n(p, cell, v):
    """(electric brake capacity, total braking capacity) at speed v in ``cell``: the electric
    brake (force, power) and the pneumatic, the total capped by the stretch's adhesion."""
    e_cap = ebrake_capacity_n(p, v)
    total = e_cap + p.pneumatic_max_force_n
    if total > cell.adhesion_force_n:
        total = cell.adhesion_force_n
    return e_cap, total


@jit_inline
def brake_forces_n(p, cell, u, v):
    """(electric, pneumatic) braking force under a braking command ``u < 0`` at speed v: the
    demand ``-u`` times the total capacity, the electric brake first."""
    e_cap, total = brake_capacity_n(p, cell, v)
    return brake_split_n(-u * total, e_cap)


@jit
def traction_capacity_at(p, fx, cells, s, v):
    """:func:`traction_capacity_n` at head position ``s`` (finds the cell; for Python callers)."""
    return traction_capacity_n(p, fx, load_cell(cells, cell_at(cells, s)), v)


@jit
def brake_capacity_at(p, cells, s, v):
    """The total braking capacity of :func:`brake_capacity_n` at head position ``s``."""
    return brake_capacity_n(p, load_cell(cells, cell_at(cells, s)), v)[1]


@jit_inline
def pantograph_power_w(p, fx, cell, traction_n, ebrake_n, speed):
    """Electric power at the pantograph for these forces at this speed (+ drawn): the one place
    the engine computes it (``model.energy.electric_power_w``, inlined; a regeneration cap there
    acts on what is fed to the catenary, after the auxiliaries). In a neutral section nothing
    flows (``cell.supply_on`` 0); where regeneration is off the electric brake is rheostatic."""
    regen_n = ebrake_n * cell.regen_on
    if fx is None:
        return cell.supply_on * electric_power_w(traction_n * speed, regen_n * speed, p.aux_power_w, p.eta_t_a_per_w,
                                                 p.eta_t_b, p.eta_t_factor, p.eta_r_c_per_w, p.eta_r_d, p.eta_r_factor)
    return cell.supply_on * electric_power_w(traction_n * speed, regen_n * speed, p.aux_power_w, p.eta_t_a_per_w,
                                             p.eta_t_b + fx.eta_t_per_mps * speed, p.eta_t_factor, p.eta_r_c_per_w,
                                             p.eta_r_d, p.eta_r_factor, fx.aux_per_traction_power,
                                             fx.regen_max_power_w)


@jit_inline
def _rhs(p, fx, cell, s, v, u, clamp, works):
    """The time derivative of the state at (s, v) under command u with ``cell``'s track terms.

    Returns (acceleration, derivative as a state tuple). With ``clamp``, a standing train does not
    roll back (at v <= 0 a negative acceleration is 0); a speed step to the stand needs the
    acceleration just before it, unclamped. With ``works`` None the work integrals' derivatives
    are 0 (numba compiles that variant without them: a batch of the optimiser needs only the
    energies)."""
    speed = v if v > 0.0 else 0.0
    resist, weight = resistance_n(p, fx, cell, s, speed)
    traction = 0.0
    ebrake = 0.0
    pbrake = 0.0
    if u > 0.0:
        traction = u * traction_capacity_n(p, fx, cell, speed)
    elif u < 0.0:
        ebrake, pbrake = brake_forces_n(p, cell, u, speed)
    accel = (traction - ebrake - pbrake - resist + weight) * p.inverse_inertia_per_kg
    if clamp and v <= 0.0 and accel < 0.0:
        accel = 0.0
    power = pantograph_power_w(p, fx, cell, traction, ebrake, speed)
    if works is None:
        return accel, (speed, accel, 1.0, power if power > 0.0 else 0.0, -power if power < 0.0 else 0.0,
                       0.0, 0.0, 0.0, 0.0, 0.0)
    return accel, (speed, accel, 1.0, power if power > 0.0 else 0.0, -power if power < 0.0 else 0.0,
                   traction * speed, ebrake * speed, pbrake * speed, resist * speed, weight * speed)


@jit
def forces_along(p, fx, cells, s, v, u, out):
    """The driving forces at each row (s, v, u) of a run into ``out`` (n, 3): traction, electric
    brake, pneumatic brake (N, >= 0), by the same formulas as the steps (for ``simulate --csv``
    and the checks that a run obeys the zones)."""
    for j in range(s.shape[0]):
        cell = load_cell(cells, cell_at(cells, s[j]))
        speed = v[j] if v[j] > 0.0 else 0.0
        out[j, 0] = 0.0
        out[j, 1] = 0.0
        out[j, 2] = 0.0
        if u[j] > 0.0:
            out[j, 0] = u[j] * traction_capacity_n(p, fx, cell, speed)
        elif u[j] < 0.0:
            e, pn = brake_forces_n(p, cell, u[j], speed)
            out[j, 1] = e
            out[j, 2] = pn


@jit_inline
def derivatives(p, fx, cells, i, s, v, u, out):
    """The time derivative of the state (into the array ``out``, as long as the state) at (s, v)
    under command u with cell ``i``'s track terms; returns the acceleration (a standing train does
    not roll back)."""
    accel, d = _rhs(p, fx, load_cell(cells, i), s, v, u, True, True)
    for j in range(out.shape[0]):
        out[j] = d[j]
    return accel


# -- the state as a tuple of N_STATE floats: what one step reads and writes -------------------------
# Inside a step the state and the RK4 stages are plain tuples of floats (registers to the
# compiler): numba counts references on every array passed to an inlined function, at every
# stage, which cost the engine more than its physics (299 ns per step with arrays, 80 ns without,
# in a micro-benchmark). For the same reason the step takes no array at all: the track table
# handed to the inlined step left two atomic reference-count calls in every step of the compiled
# loop (seen in its assembly), so the step returns the position that decides its cell and the
# loop calls the cell search (:func:`_next_cell`, a called function, not inlined).
@jit_inline
def load_state(x):
    """The state array ``x`` (``N_STATE`` or ``N_STATE_ENERGY`` long) as a state tuple."""
    if x.shape[0] > N_STATE_ENERGY:
        return (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9])
    return (x[0], x[1], x[2], x[3], x[4], 0.0, 0.0, 0.0, 0.0, 0.0)


@jit_inline
def store_state(xs, x):
    """Write the state tuple ``xs`` into the array ``x`` (as many components as it holds)."""
    for j in range(x.shape[0]):
        x[j] = xs[j]


@jit_inline
def _axpy(x, h, k):
    return (x[0] + h * k[0], x[1] + h * k[1], x[2] + h * k[2], x[3] + h * k[3], x[4] + h * k[4],
            x[5] + h * k[5], x[6] + h * k[6], x[7] + h * k[7], x[8] + h * k[8], x[9] + h * k[9])


@jit_inline
def _scaled(d, f):
    return (d[0] * f, d[1] * f, d[2] * f, d[3] * f, d[4] * f, d[5] * f, d[6] * f, d[7] * f, d[8] * f, d[9] * f)


@jit_inline
def _rk4_sum(x, w, k1, k2, k3, k4, works):
    if works is None:   # the work integrals are not integrated (their derivatives are 0)
        return (x[0] + w * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]), x[1] + w * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
                x[2] + w * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]), x[3] + w * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
                x[4] + w * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]), x[5], x[6], x[7], x[8], x[9])
    return (x[0] + w * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]), x[1] + w * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
            x[2] + w * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]), x[3] + w * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
            x[4] + w * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]), x[5] + w * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
            x[6] + w * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]), x[7] + w * (k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7]),
            x[8] + w * (k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8]), x[9] + w * (k1[9] + 2.0 * (k2[9] + k3[9]) + k4[9]))


@jit_inline
def _set(x, j, value):
    """``x`` with component ``j`` replaced by ``value``."""
    return (value if j == 0 else x[0], value if j == 1 else x[1], value if j == 2 else x[2],
            value if j == 3 else x[3], value if j == 4 else x[4], value if j == 5 else x[5],
            value if j == 6 else x[6], value if j == 7 else x[7], value if j == 8 else x[8],
            value if j == 9 else x[9])


@jit_inline
def _stage(d, c):
    """An RK4 stage along the independent component ``c``: the time derivative ``d`` divided by
    that component's (time: ``d`` itself)."""
    if c == I_T:
        return d
    return _scaled(d, 1.0 / (d[I_S] if c == I_S else d[I_V]))


@jit_inline
def rk4(p, fx, cell, u, x, c, delta, d0, works):
    """One RK4 step of ``delta`` along state component ``c`` (``I_T``, ``I_S`` or ``I_V``) from
    the state tuple ``x``; ``d0`` is the time derivative at ``x`` (already computed). The stages
    are the time derivatives divided by the independent component's. Returns (state after the
    step, acceleration at the last stage: an estimate of the acceleration at the step's end)."""
    clamp = c != I_V
    k1 = _stage(d0, c)
    _, d = _rhs(p, fx, cell, x[I_S] + 0.5 * delta * k1[I_S], x[I_V] + 0.5 * delta * k1[I_V], u, clamp, works)
    k2 = _stage(d, c)
    _, d = _rhs(p, fx, cell, x[I_S] + 0.5 * delta * k2[I_S], x[I_V] + 0.5 * delta * k2[I_V], u, clamp, works)
    k3 = _stage(d, c)
    a_end, d = _rhs(p, fx, cell, x[I_S] + delta * k3[I_S], x[I_V] + delta * k3[I_V], u, clamp, works)
    k4 = _stage(d, c)
    y = _rk4_sum(x, delta / 6.0, k1, k2, k3, k4, works)
    # the independent component lands exactly (x[c] by a static index: a tuple indexed at run
    # time goes through memory)
    x_c = x[I_S] if c == I_S else (x[I_V] if c == I_V else x[I_T])
    return _set(y, c, x_c + delta), a_end


@jit_inline
def peak_speed(v0, a0, v1, a1, h):
    """The maximum over the step of the cubic Hermite interpolant of v(t) through (v0, a0) at 0
    and (v1, a1) at h."""
    top = v0 if v0 > v1 else v1
    if not (a0 > 0.0 and a1 < 0.0) or h <= 0.0:
        return top
    # v(tau) = v0 + a0 tau + c2 tau^2 + c3 tau^3
    c2 = (3.0 * (v1 - v0) / h - 2.0 * a0 - a1) / h
    c3 = (a0 + a1 - 2.0 * (v1 - v0) / h) / (h * h)
    # v'(tau) = a0 + 2 c2 tau + 3 c3 tau^2 = 0
    qa = 3.0 * c3
    qb = 2.0 * c2
    for r in range(2):
        tau = -1.0
        if abs(qa) < 1e-300:
            if qb != 0.0:
                tau = -a0 / qb
        else:
            disc = qb * qb - 4.0 * qa * a0
            if disc >= 0.0:
                sq = np.sqrt(disc)
                tau = (-qb + sq) / (2.0 * qa) if r == 0 else (-qb - sq) / (2.0 * qa)
        if 0.0 < tau < h:
            v = v0 + tau * (a0 + tau * (c2 + tau * c3))
            if v > top:
                top = v
    return top


@jit_inline
def _nearer_kink(best, v0, force_n, power_w, lo, hi):
    """``best`` or the corner speed ``power_w / force_n`` if it lies in (lo, hi) and is nearer to
    ``v0`` (compared without dividing: the common step has no corner in its range)."""
    if force_n > 0.0 and lo * force_n < power_w < hi * force_n:
        vk = power_w / force_n
        if abs(vk - v0) > 1e-9 and (best < 0.0 or abs(vk - v0) < abs(best - v0)):
            return vk
    return best


@jit_inline
def _speed_breakpoint(p, fx, cell, u, v0, v_pred):
    """The nearest speed between ``v0`` and ``v_pred`` (exclusive of v0) where the forces under
    command ``u`` in ``cell`` have a kink: ``min(F, P/v)`` of traction or electric brake turning
    from force to power limit, the brake demand starting to need the pneumatic brake, or (on a
    low-adhesion stretch) the braking capacity reaching the adhesion cap. -1 if none."""
    lo = v0 if v0 < v_pred else v_pred
    hi = v0 if v0 > v_pred else v_pred
    best = -1.0
    if u > 0.0:
        f = p.traction_max_force_n
        if cell.adhesion_force_n < f:
            f = cell.adhesion_force_n
        if fx is not None:
            if fx.adhesion_max_force_n < f:
                f = fx.adhesion_max_force_n
        power = p.traction_max_power_w
        if cell.traction_power_cap_w < power:
            power = cell.traction_power_cap_w
        best = _nearer_kink(best, v0, f, power, lo, hi)
    elif u < 0.0:
        best = _nearer_kink(best, v0, p.ebrake_max_force_n, p.ebrake_max_power_w, lo, hi)
        adhesion = cell.adhesion_force_n
        if adhesion < p.ebrake_max_force_n + p.pneumatic_max_force_n:
            # the total capacity P_D / v + F_pn reaching the cap, and the electric capacity meeting
            # the capped demand -u F_adh (either may lie outside its regime: a step onto a speed
            # that is no kink costs one step, no accuracy)
            best = _nearer_kink(best, v0, adhesion - p.pneumatic_max_force_n, p.ebrake_max_power_w, lo, hi)
            best = _nearer_kink(best, v0, -u * adhesion, p.ebrake_max_power_w, lo, hi)
        if u > -1.0 and p.pneumatic_max_force_n > 0.0:
            # the electric capacity at which the split changes: -u Fp / (1 + u), below its maximum
            e_split_num = -u * p.pneumatic_max_force_n
            if e_split_num < p.ebrake_max_force_n * (1.0 + u):
                best = _nearer_kink(best, v0, e_split_num, p.ebrake_max_power_w * (1.0 + u), lo, hi)
    return best


@jit
def _next_cell(cells, i, s):
    """The cell after crossing to ``s`` from cell ``i`` (forward only). A called function, not
    inlined: an array handed to an inlined function with a loop costs numba reference counts (two
    runtime calls) at every step, even when it is not used."""
    n = n_cells(cells)
    while i + 1 < n and cell_end_m(cells, i) <= s + 1e-9:
        i += 1
    return i


@jit_inline
def step(p, fx, cell, u, x, h, s_event, works):
    """One event-aware step from the state tuple ``x`` (in the cell whose :class:`Cell` is
    ``cell``) with command ``u`` held: a time step of ``h``, or shorter when the train reaches
    ``s_event``, the end of the cell or a stand first.

    Returns (kind, position that decides the cell after the step, acceleration at the start,
    acceleration at the end, state after the step, time derivative at the start: its power, for
    records). The position is -inf when the step stays in its cell; else the caller finds the cell
    with :func:`_next_cell` (the step takes no array: see there)."""
    s0 = x[I_S]
    v0 = x[I_V]
    a0, d0 = _rhs(p, fx, cell, s0, v0, u, True, works)
    knot = cell.end_m
    target = s_event if s_event < knot else knot
    kind_at_target = STEP_EVENT if s_event <= knot else STEP_KNOT
    if v0 <= 0.0 and a0 <= 0.0:          # standing, and nothing pulls it away: time passes
        y = _set(_set(_axpy(x, h, d0), I_S, s0), I_V, 0.0)
        return STEP_STOPPED, -np.inf, 0.0, 0.0, y, d0
    gap = target - s0
    # where the step would end, from the acceleration at its start
    if a0 < 0.0 and v0 + a0 * h <= 0.0:
        reach = s0 + v0 * v0 / (-2.0 * a0)
        stops = True
    else:
        reach = s0 + v0 * h + 0.5 * a0 * h * h
        stops = False
    margin = 0.02 * (reach - s0) + 1e-9
    # the first try: a speed step onto a kink of the forces or to a stand before the event, a
    # position step onto the event, or a time step (cut at the predicted crossing at walking pace)
    c = I_T
    delta = h
    v_pred = v0 + a0 * h
    v_kink = _speed_breakpoint(p, fx, cell, u, v0, v_pred + 0.02 * (v_pred - v0)) if v0 > 0.0 else -1.0
    # (v_kink - v0) / a0 < 1.2 gap / v0, without dividing (a0 and v_kink - v0 share their sign)
    kink_first = False
    if v_kink > 0.05:
        lhs = (v_kink - v0) * v0
        kink_first = lhs < 1.2 * gap * a0 if a0 > 0.0 else lhs > 1.2 * gap * a0
    if kink_first:
        c = I_V
        delta = v_kink - v0
    elif stops and reach < target - margin and v0 > 0.0:
        c = I_V
        delta = -v0
    elif reach >= target - margin and v0 >= V_POSITION_MIN_MPS and v0 * v0 + 2.0 * a0 * gap > 0.25 * v0 * v0:
        c = I_S
        delta = gap
    elif reach >= target and v0 < V_POSITION_MIN_MPS:
        if abs(a0) > 1e-12:
            disc = v0 * v0 + 2.0 * a0 * gap
            if disc > 0.0:
                hc = (-v0 + np.sqrt(disc)) / a0
                if 0.0 < hc < delta:
                    delta = hc
        elif v0 > 0.0 and gap / v0 < delta:
            delta = gap / v0
    tried_speed = c == I_V
    tried_position = c == I_S
    snap = EVENT_SNAP_M if (c == I_T and delta < h) else 0.0   # only a cut step may land a hair short
    y = x
    a_end = 0.0
    for _ in range(4):
        # one inlined copy per kind of step, the independent component a constant in each: a time
        # step then has no division and no selection between the stage formulas
        if c == I_T:
            y, a_end = rk4(p, fx, cell, u, x, I_T, delta, d0, works)
        elif c == I_S:
            y, a_end = rk4(p, fx, cell, u, x, I_S, delta, d0, works)
        else:
            y, a_end = rk4(p, fx, cell, u, x, I_V, delta, d0, works)
        if c == I_V:
            if (x[I_T] < y[I_T] <= x[I_T] + 1.5 * h and s0 <= y[I_S] < target
                    and a_end * delta > 0.0 and a0 * delta > 0.0):
                if x[I_V] + delta <= 0.0:       # to the stand
                    return STEP_STOPPED, y[I_S], a0, a_end, _set(y, I_V, 0.0), d0
                return STEP_TIME, -np.inf, a0, a_end, y, d0     # on a speed breakpoint of the forces
            c = I_T          # not where predicted: a time step decides
            delta = h
            tried_speed = True
            continue
        if c == I_S:
            if y[I_V] > 0.0 and x[I_T] < y[I_T] <= x[I_T] + 2.0 * h:
                return kind_at_target, target, a0, a_end, _set(y, I_S, target), d0
            c = I_T
            delta = h
            continue
        # a time step
        if y[I_V] <= 0.0 and v0 > 0.0:
            if not tried_speed:
                tried_speed = True
                c = I_V
                delta = -v0
                continue
            theta = v0 / (v0 - y[I_V]) if v0 - y[I_V] > 0.0 else 0.0   # last resort: interpolate
            y = _set(_axpy(x, theta, _axpy(y, -1.0, x)), I_V, 0.0)
            return STEP_STOPPED, y[I_S], a0, a_end, y, d0
        if y[I_S] > target + EVENT_SNAP_M and v0 >= V_POSITION_MIN_MPS and not tried_position:
            tried_position = True       # crossed it after all (the prediction was short)
            c = I_S
            delta = gap
            continue
        if y[I_S] >= target - snap:
            return kind_at_target, y[I_S] if y[I_S] > target else target, a0, a_end, y, d0
        return STEP_TIME, -np.inf, a0, a_end, y, d0
    return STEP_TIME, y[I_S], a0, a_end, y, d0


@jit_inline
def _target_u(p, fx, cell, drive, s, v, dt):
    """Command that reaches the tabulated target speed at the position one step ahead."""
    target = drive.target_mps
    s_ahead = s + v * dt
    x = s_ahead / drive.target_step_m
    n = target.shape[0]
    if x <= 0.0:
        v_target = target[0]
    elif x >= n - 1:
        v_target = target[n - 1]
    else:
        # the lower of the two neighbours, not an interpolation: a limit step must not be smeared
        # over the cell in front of it
        k = int(x)
        v_target = target[k] if target[k] < target[k + 1] else target[k + 1]
    if v_target < STOP_OVERSHOOT_MPS:
        # aim below zero near a stop, else the approach to v = 0 is only asymptotic
        v_target -= STOP_OVERSHOOT_MPS
    accel = (v_target - v) / dt
    # and never above the target at any grid point the step may reach: a step that ends early
    # (on a track breakpoint, a limit change) must not be above the target there either
    k_first = int(s / drive.target_step_m) + 1
    k_last = int(s_ahead / drive.target_step_m) + 1
    if k_first < 0:
        k_first = 0
    if k_last > n - 1:
        k_last = n - 1
    for k in range(k_first, k_last + 1):
        gap = k * drive.target_step_m - s
        if gap > 0.0:
            a_k = (target[k] * target[k] - v * v) / (2.0 * gap)
            if a_k < accel:
                accel = a_k
    # forces at the middle of the step predict the step better on a changing gradient
    resist, weight = resistance_n(p, fx, cell, s + 0.5 * v * dt, v)
    need = p.mass_kg * p.rotating_mass_factor * accel + resist - weight
    if need >= 0.0:
        capacity = traction_capacity_n(p, fx, cell, v)
        u = need / capacity if capacity > 0.0 else drive.u_max
    else:
        u = need / brake_capacity_n(p, cell, v)[1]
    if u > drive.u_max:
        u = drive.u_max
    if u < drive.u_min:
        u = drive.u_min
    return u


@jit_inline
def _segment_index(drive, s):
    k = int(np.floor((s - drive.seg_origin_m) / drive.seg_length_m))
    n = drive.u_seg.shape[0]
    if k < 0:
        k = 0
    if k >= n:
        k = n - 1
    return k


@jit
def _next_change(drive, k):
    """(index, position) of the next segment after ``k`` whose command differs (n, inf: none)."""
    n = drive.u_seg.shape[0]
    j = k + 1
    while j < n and drive.u_seg[j] == drive.u_seg[k]:
        j += 1
    if j >= n:
        return n, np.inf
    return j, drive.seg_origin_m + j * drive.seg_length_m


# ``contract``: the compiler may fuse a product and a sum into one fused multiply-add (one rounding
# instead of two; nothing else of fast-math: no reassociation, infinities and NaN kept). RK4's
# stages are a chain of such operations, and the fused form shortens it.
@jit(fastmath=FUSED_MULTIPLY_ADD)
def run(p, fx, cells, drive, x_init, dt, t_limit, s_end, s_pause, rec, cp_pos, cp_out):
    """Integrate from state ``x_init`` until the train stops, passes ``s_end`` (plus
    ``END_OF_LINE_OVERRUN_M``) or reaches ``t_limit`` — or reaches ``s_pause``: then the state
    there is returned with STATUS_PAUSED.

    ``rec`` (a :class:`Record`) receives the steps, and the state's work integrals are integrated;
    ``rec`` None: neither (numba compiles that variant without them, for batches). ``cp_out[j]``
    receives [time, speed]
    when the head passes checkpoint ``cp_pos[j]`` (sorted; rows already filled, i.e. not NaN, are
    kept). Returns (status, n_records, max_overspeed_mps, overspeed_integral_m, steps, final
    state)."""
    x = load_state(x_init)
    i = cell_at(cells, x[I_S])
    cell = load_cell(cells, i)
    max_over = x[I_V] - cell.speed_limit_mps
    over_int = 0.0
    n_cp = cp_pos.shape[0]
    jcp = 0
    while jcp < n_cp and cp_pos[jcp] <= x[I_S]:
        if np.isnan(cp_out[jcp, 0]):
            cp_out[jcp, 0] = x[I_T]
            cp_out[jcp, 1] = x[I_V]
        jcp += 1
    segments = drive.mode == DRIVE_SEGMENTS
    u_seg = drive.u_seg
    k = _segment_index(drive, x[I_S]) if segments else 0
    k_change, s_change = _next_change(drive, k) if segments else (0, np.inf)
    s_stop_line = s_end + END_OF_LINE_OVERRUN_M
    n_rec = 0
    n_max = 0
    if rec is not None:
        n_max = rec.t_s.shape[0]
    steps = 0
    status = STATUS_TIME_LIMIT
    while True:
        t = x[I_T]
        if t >= t_limit - 1e-9:
            status = STATUS_TIME_LIMIT
            break
        h = dt if t + dt <= t_limit else t_limit - t
        if segments:
            u = u_seg[k]
        else:
            u = _target_u(p, fx, cell, drive, x[I_S], x[I_V], h)
        ev = s_pause if s_pause < s_stop_line else s_stop_line
        if s_change < ev:
            ev = s_change
        if jcp < n_cp and cp_pos[jcp] < ev:
            ev = cp_pos[jcp]
        limit = cell.speed_limit_mps
        i_old = i
        if rec is None:
            kind, s_cell, a0, a1, y, d0 = step(p, fx, cell, u, x, h, ev, None)
        else:
            kind, s_cell, a0, a1, y, d0 = step(p, fx, cell, u, x, h, ev, True)
        if s_cell + 1e-9 >= cell.end_m:     # the step left its cell
            i = _next_cell(cells, i, s_cell)
        if i != i_old:
            cell = load_cell(cells, i)
        steps += 1
        if rec is not None and n_rec < n_max:
            rec.t_s[n_rec] = t
            rec.position_m[n_rec] = x[I_S]
            rec.speed_mps[n_rec] = x[I_V]
            rec.accel_mps2[n_rec] = a0
            rec.u[n_rec] = u
            rec.power_w[n_rec] = d0[I_E_CONS] - d0[I_E_REGEN]
            rec.consumed_j[n_rec] = x[I_E_CONS]
            rec.regenerated_j[n_rec] = x[I_E_REGEN]
            n_rec += 1
        h_done = y[I_T] - t
        over = peak_speed(x[I_V], a0, y[I_V], a1, h_done) - limit
        if over > max_over:
            max_over = over
        over_end = y[I_V] - limit
        if over_end > 0.0:
            over_int += over_end * h_done
        x = y
        if kind == STEP_STOPPED:
            status = STATUS_STOPPED
            break
        if kind == STEP_EVENT:
            s = x[I_S]
            while jcp < n_cp and cp_pos[jcp] <= s + EVENT_SNAP_M:
                cp_out[jcp, 0] = x[I_T]
                cp_out[jcp, 1] = x[I_V]
                jcp += 1
            if s >= s_pause - EVENT_SNAP_M:
                status = STATUS_PAUSED
                break
            if s >= s_stop_line - EVENT_SNAP_M:
                status = STATUS_END_OF_LINE
                break
            if segments and s >= s_change - EVENT_SNAP_M:
                k = k_change
                k_change, s_change = _next_change(drive, k)
    if rec is not None and n_rec < n_max:
        rec.t_s[n_rec] = x[I_T]
        rec.position_m[n_rec] = x[I_S]
        rec.speed_mps[n_rec] = x[I_V]
        rec.accel_mps2[n_rec] = 0.0
        rec.u[n_rec] = rec.u[n_rec - 1] if n_rec > 0 else 0.0
        rec.power_w[n_rec] = p.aux_power_w if x[I_V] <= 0.0 else rec.power_w[n_rec - 1]
        rec.consumed_j[n_rec] = x[I_E_CONS]
        rec.regenerated_j[n_rec] = x[I_E_REGEN]
        n_rec += 1
    x_final = x_init.copy()
    store_state(x, x_final)
    return status, n_rec, max_over, over_int, steps, x_final


@jit(fastmath=FUSED_MULTIPLY_ADD)
def advance(p, fx, cells, u, x_state, period, s_end, out):
    """Hold ``u`` for ``period`` seconds from the state array ``x_state`` (updated in place),
    through as many event-aware steps as the track needs, or until the train stands or passes
    ``s_end``.

    ``out`` receives [acceleration at the start, power at the start, max speed over the period,
    lowest speed limit met, steps]. Returns the status: STATUS_TIME_LIMIT when the period is
    over, STATUS_STOPPED, or STATUS_END_OF_LINE."""
    x = load_state(x_state)
    i = cell_at(cells, x[I_S])
    t_end = x[I_T] + period
    top = x[I_V]
    low_limit = cell_limit_mps(cells, i)
    first = True
    steps = 0
    status = STATUS_TIME_LIMIT
    while x[I_T] < t_end - 1e-9:
        h = t_end - x[I_T]
        limit = cell_limit_mps(cells, i)
        cell = load_cell(cells, i)
        kind, s_cell, a0, a1, y, d0 = step(p, fx, cell, u, x, h, s_end, True)
        if s_cell + 1e-9 >= cell.end_m:     # the step left its cell
            i = _next_cell(cells, i, s_cell)
        steps += 1
        if first:
            out[0] = a0
            out[1] = d0[I_E_CONS] - d0[I_E_REGEN]
            first = False
        peak = peak_speed(x[I_V], a0, y[I_V], a1, y[I_T] - x[I_T])
        if peak > top:
            top = peak
        if limit < low_limit:
            low_limit = limit
        x = y
        if kind == STEP_STOPPED:
            if x[I_T] < t_end - 1e-9:
                # standing for the rest of the period (auxiliaries only; no roll-back)
                a_rest, d_rest = _rhs(p, fx, load_cell(cells, i), x[I_S], 0.0, u, True, True)
                if a_rest <= 0.0:
                    x = _set(_set(_set(_axpy(x, t_end - x[I_T], d_rest), I_T, t_end), I_S, x[I_S]), I_V, 0.0)
                    status = STATUS_STOPPED
                    break
            else:
                status = STATUS_STOPPED
                break
        if kind == STEP_EVENT:
            status = STATUS_END_OF_LINE
            break
    store_state(x, x_state)
    out[2] = top
    out[3] = low_limit
    out[4] = steps
    return status


# -- runs with a stop at a destination and batches ------------------------------------------------
@jit
def _stop_error(p, fx, cells, drive, base, k0, delta, x, dt, t_limit, s_end, dest, cp_pos, cp_out):
    u = drive.u_seg
    for k in range(k0, u.shape[0]):
        v = base[k - k0] + delta
        u[k] = 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)
    status, _, max_over, over_int, steps, y = run(p, fx, cells, drive, x, dt, t_limit, s_end, np.inf, None,
                                                  cp_pos, cp_out)
    if status == STATUS_STOPPED:
        err = y[I_S] - dest
    else:
        err = 1e6  # still running at the time limit or past the end: too far
    return err, status, max_over, over_int, steps, y


@jit
def run_stop_at(p, fx, cells, drive, x0, dt, t_limit, s_end, dest, n_adapt, cp_pos, cp_out):
    """Run a segment command whose last ``n_adapt`` segments are adapted to stop at ``dest``.

    The run pauses where the first adapted segment starts; from there an offset ``delta`` added to
    those segments' ``u`` (clipped to [-1, 1]) is found so the train stops at ``dest`` — the
    paper's adaptation of trajectories, extended to the stop position. ``drive.u_seg`` is
    overwritten with the adapted command. A run that stops or times out before the adapted
    segments is returned as it is."""
    u = drive.u_seg
    n = u.shape[0]
    k0 = n - n_adapt if n_adapt < n else 1
    pause_at = drive.seg_origin_m + k0 * drive.seg_length_m
    status, _, max_over, over_int, steps, x = run(p, fx, cells, drive, x0, dt, t_limit, s_end, pause_at, None,
                                                  cp_pos, cp_out)
    if status != STATUS_PAUSED:
        return status, max_over, over_int, steps, x
    # checkpoints past the pause are filled by each try; keep only those reached before it
    cp_before = cp_out.copy()
    scratch = cp_out.copy()
    base = u[k0:].copy()
    # a try that runs 50 m past the destination has overshot: cut it there, it only needs a sign
    s_cut = min(s_end, dest + 50.0)
    # root of err(delta) (stop position minus dest, increasing in delta): bisection while a
    # bracket end has not stopped (err = 1e6), then the Illinois variant of regula falsi
    lo = -2.0
    hi = 2.0
    scratch[:] = cp_before
    err_lo, st, mo1, oi1, n1, y1 = _stop_error(p, fx, cells, drive, base, k0, lo, x, dt, t_limit, s_cut, dest,
                                               cp_pos, scratch)
    steps += n1
    best_err = err_lo
    best_delta = lo
    if err_lo < 0.0:
        err_hi = 1e6
        side = 0
        for _ in range(40):
            if err_hi >= 1e5:
                mid = 0.5 * (lo + hi)
            else:
                mid = hi - err_hi * (hi - lo) / (err_hi - err_lo)
            scratch[:] = cp_before
            err, st_m, mo_m, oi_m, n_m, y_m = _stop_error(p, fx, cells, drive, base, k0, mid, x, dt, t_limit, s_cut,
                                                          dest, cp_pos, scratch)
            steps += n_m
            if abs(err) < abs(best_err):
                best_err, best_delta, st, mo1, oi1, y1 = err, mid, st_m, mo_m, oi_m, y_m
            if abs(err) < STOP_TOLERANCE_M or hi - lo < 1e-9:
                break
            if err < 0.0:
                lo, err_lo = mid, err
                if side == -1 and err_hi < 1e5:
                    err_hi *= 0.5
                side = -1
            else:
                hi, err_hi = mid, err
                if side == 1:
                    err_lo *= 0.5
                side = 1
    cp_out[:] = cp_before
    # sets u to the chosen command and fills the checkpoints
    _, _, _, _, n_f, _ = _stop_error(p, fx, cells, drive, base, k0, best_delta, x, dt, t_limit, s_cut, dest,
                                     cp_pos, cp_out)
    steps += n_f
    return st, max(max_over, mo1), over_int + oi1, steps, y1


@jit
def _run_one(p, fx, cells, u, seg_origin_m, seg_length_m, s0, v0, t0, dt, t_limit, s_end, dest, n_adapt, cp_pos,
             cp_i, final):
    """One run of a batch; ``final`` receives the final state. Returns (status, max_over,
    over_int, steps)."""
    x0 = np.zeros(N_STATE_ENERGY)
    x0[I_S] = s0
    x0[I_V] = v0
    x0[I_T] = t0
    cp_i[:] = np.nan
    drive = Drive(DRIVE_SEGMENTS, u, seg_origin_m, seg_length_m, np.zeros(1), 1.0, -1.0, 1.0)
    if np.isfinite(dest):
        status, max_over, over_int, steps, x = run_stop_at(p, fx, cells, drive, x0, dt, t_limit, s_end, dest, n_adapt,
                                                           cp_pos, cp_i)
    else:
        status, _, max_over, over_int, steps, x = run(p, fx, cells, drive, x0, dt, t_limit, s_end, np.inf, None,
                                                      cp_pos, cp_i)
    for j in range(N_STATE_ENERGY):
        final[j] = x[j]
    return status, max_over, over_int, steps


@jit(parallel=True)
def run_batch(p, fx, cells, u_batch, seg_origin_m, seg_length_m, s0, v0, t0, dt, t_limit, s_end, dest, n_adapt,
              cp_pos, out, cp_out):
    """Run every row of ``u_batch`` (n_pop, n_segments); ``out`` (a :class:`BatchOut`) receives
    each run's final values. With ``dest`` finite, each run's last ``n_adapt`` segments are
    adapted to stop there (:func:`run_stop_at`) and ``u_batch`` is overwritten with the commands
    as run. ``cp_out`` (n_pop, n_checkpoints, 2) receives the passing [time, speed] at ``cp_pos``
    (NaN: not reached)."""
    n_pop = u_batch.shape[0]
    finals = np.zeros((n_pop, N_STATE_ENERGY))
    o_status = out.status
    o_over = out.max_overspeed_mps
    o_over_int = out.overspeed_integral_m
    o_steps = out.steps
    for r in prange(n_pop):
        st, mo, oi, ns = _run_one(p, fx, cells, u_batch[r], seg_origin_m, seg_length_m, s0, v0, t0, dt, t_limit,
                                  s_end, dest, n_adapt, cp_pos, cp_out[r], finals[r])
        o_status[r] = st
        o_over[r] = mo
        o_over_int[r] = oi
        o_steps[r] = ns
    # the output arrays filled outside the parallel loop: numba's parfors lose writes made
    # through a tuple's fields
    out.t_s[:] = finals[:, I_T]
    out.position_m[:] = finals[:, I_S]
    out.speed_mps[:] = finals[:, I_V]
    out.consumed_j[:] = finals[:, I_E_CONS]
    out.regenerated_j[:] = finals[:, I_E_REGEN]
