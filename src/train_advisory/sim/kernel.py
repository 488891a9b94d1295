"""The compiled simulator kernel: RK4 in time over the longitudinal model (paper eq. 6).

State: ``s`` (m), ``v`` (m/s) and seven running integrals (J): energy drawn from and fed back to
the catenary, traction work, electric and pneumatic braking work, resistance work (Davis, tunnel,
curves) and work of the weight. Integrating the work terms with the same RK4 steps gives an
energy balance that closes to the integration error.

Driver input modes:

- ``MODE_SEGMENTS``: ``u`` piecewise constant over position segments ``seg_origin_m + k
  seg_length_m``; ``u`` is a function of position, evaluated at each RK4 stage.
- ``MODE_TARGET``: a speed-target tracker; at the start of each step ``u`` is chosen (and held for
  the step) to reach the target speed, tabulated on the track-profile grid, one step ahead.

This module is the hot path: plain-Python wrappers live in :mod:`train_advisory.sim.simulator`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from train_advisory._jit import jit, jit_inline
from train_advisory.model.energy import electric_power_w
from train_advisory.model.forces import (
    brake_split_n,
    capacity_force_n,
    curve_force_n,
    davis_force_n,
    gradient_force_n,
    tunnel_drag_n,
)

MODE_SEGMENTS = 0
MODE_TARGET = 1

STATUS_STOPPED = 0      # the train came to a stand (v = 0)
STATUS_TIME_LIMIT = 1   # still running at the time limit (the paper's "stopped at t_f")
STATUS_END_OF_LINE = 2  # the head passed the end of the line
STATUS_PAUSED = 3       # internal: reached s_pause (see run)
STATUS_NAMES = ("stopped", "time_limit", "end_of_line", "paused")

N_STATE = 9
BATCH_COLS = 13
STOP_OVERSHOOT_MPS = 0.5
STOP_TOLERANCE_M = 0.1  # stop adaptation: accept a stop this close to the destination
REC_COLS = 8
I_S, I_V, I_E_CONS, I_E_REGEN, I_W_TRACTION, I_W_EBRAKE, I_W_PBRAKE, I_W_RESIST, I_W_WEIGHT = range(N_STATE)


class ModelParams(NamedTuple):
    """Train parameters in the flat form the kernel takes (all SI)."""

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
    # ModelEffects (train.py); neutral values leave the paper's model unchanged
    tunnel_extra_c_n_per_mps2: float
    wind_offset_mps: float
    aux_per_traction_power: float
    regen_max_power_w: float
    adhesion_max_force_n: float
    eta_t_per_mps: float


@jit_inline
def _lookup(table, step_m, s):
    """Linear interpolation of the profile columns at head position s; limit from the cell."""
    x = s / step_m
    n = table.shape[0]
    if x <= 0.0:
        return table[0, 0], table[0, 1], table[0, 2], table[0, 3], table[0, 4], table[0, 5]
    i = int(x)
    if i >= n - 1:
        return (table[n - 1, 0], table[n - 1, 1], table[n - 1, 2], table[n - 1, 3], table[n - 1, 4],
                table[n - 1, 5])
    f = x - i
    g = 1.0 - f
    return (g * table[i, 0] + f * table[i + 1, 0], g * table[i, 1] + f * table[i + 1, 1],
            g * table[i, 2] + f * table[i + 1, 2], g * table[i, 3] + f * table[i + 1, 3], table[i, 4],
            g * table[i, 5] + f * table[i + 1, 5])


@jit
def speed_limit_at(table, step_m, s):
    return _lookup(table, step_m, s)[4]


@jit_inline
def resistance_n(p, table, step_m, s, v):
    """Davis + tunnel + curve resistance, and the weight force, at (s, v)."""
    sin_slope, curvature, wind, tunnel_c, _, tunnel_fraction = _lookup(table, step_m, s)
    resist = (davis_force_n(p.davis_a_n, p.davis_b_n_per_mps, p.davis_c_n_per_mps2, v, wind + p.wind_offset_mps)
              + tunnel_drag_n(tunnel_c + p.tunnel_extra_c_n_per_mps2 * tunnel_fraction, v)
              + curve_force_n(p.mass_kg, p.curve_k_m, curvature))
    return resist, gradient_force_n(p.mass_kg, sin_slope)


@jit_inline
def traction_capacity_n(p, v):
    """The most traction force at speed v: motors (force, power) and adhesion."""
    cap = capacity_force_n(p.traction_max_force_n, p.traction_max_power_w, v)
    return cap if cap < p.adhesion_max_force_n else p.adhesion_max_force_n


@jit_inline
def pantograph_power_w(p, traction_n, ebrake_n, speed):
    """Electric power at the pantograph for these forces at this speed (+ drawn)."""
    return electric_power_w(traction_n * speed, ebrake_n * speed, p.aux_power_w, p.eta_t_a_per_w,
                            p.eta_t_b + p.eta_t_per_mps * speed, p.eta_t_factor, p.eta_r_c_per_w, p.eta_r_d,
                            p.eta_r_factor, p.aux_per_traction_power, p.regen_max_power_w)


@jit_inline
def derivatives(p, table, step_m, s, v, u, out):
    """Fill ``out`` with the state derivative at (s, v) under command u; returns the acceleration."""
    speed = v if v > 0.0 else 0.0
    resist, weight = resistance_n(p, table, step_m, s, speed)
    traction = 0.0
    ebrake = 0.0
    pbrake = 0.0
    if u > 0.0:
        traction = u * traction_capacity_n(p, speed)
    elif u < 0.0:
        e_cap = capacity_force_n(p.ebrake_max_force_n, p.ebrake_max_power_w, speed)
        ebrake, pbrake = brake_split_n(-u * (e_cap + p.pneumatic_max_force_n), e_cap)
    accel = (traction - ebrake - pbrake - resist + weight) / (p.mass_kg * p.rotating_mass_factor)
    if speed <= 0.0 and accel < 0.0:
        accel = 0.0  # a standing train does not roll backwards under resistance or brakes
    power = pantograph_power_w(p, traction, ebrake, speed)
    out[I_S] = speed
    out[I_V] = accel
    out[I_E_CONS] = power if power > 0.0 else 0.0
    out[I_E_REGEN] = -power if power < 0.0 else 0.0
    out[I_W_TRACTION] = traction * speed
    out[I_W_EBRAKE] = ebrake * speed
    out[I_W_PBRAKE] = pbrake * speed
    out[I_W_RESIST] = resist * speed
    out[I_W_WEIGHT] = weight * speed
    return accel


@jit_inline
def _segment_u(u_seg, seg_origin_m, seg_length_m, s):
    k = int((s - seg_origin_m) / seg_length_m)
    if k < 0:
        k = 0
    n = u_seg.shape[0]
    if k >= n:
        k = n - 1
    return u_seg[k]


@jit_inline
def _target_u(p, table, step_m, target, s, v, dt, u_min, u_max):
    """Command that reaches the tabulated target speed at the position one step ahead."""
    s_ahead = s + v * dt
    x = s_ahead / step_m
    n = target.shape[0]
    if x <= 0.0:
        v_target = target[0]
    elif x >= n - 1:
        v_target = target[n - 1]
    else:
        # the lower of the two neighbours, not an interpolation: a limit step must not be smeared
        # over the cell in front of it
        i = int(x)
        v_target = target[i] if target[i] < target[i + 1] else target[i + 1]
    if v_target < STOP_OVERSHOOT_MPS:
        # aim below zero near a stop, else the approach to v = 0 is only asymptotic
        v_target -= STOP_OVERSHOOT_MPS
    # forces at the middle of the step predict the step better on a changing gradient
    resist, weight = resistance_n(p, table, step_m, s + 0.5 * v * dt, v)
    need = p.mass_kg * p.rotating_mass_factor * (v_target - v) / dt + resist - weight
    if need >= 0.0:
        u = need / traction_capacity_n(p, v)
    else:
        e_cap = capacity_force_n(p.ebrake_max_force_n, p.ebrake_max_power_w, v)
        u = need / (e_cap + p.pneumatic_max_force_n)
    if u > u_max:
        u = u_max
    if u < u_min:
        u = u_min
    return u


@jit
def rk4_step(p, table, step_m, mode, u_seg, seg_origin_m, seg_length_m, u_hold, x, dt, k1, k2, k3, k4, tmp, out):
    """One RK4 step of length dt from state x into out. In MODE_TARGET u_hold is used at every
    stage; in MODE_SEGMENTS u follows the stage position. Returns the acceleration at the start."""
    u = u_hold if mode == MODE_TARGET else _segment_u(u_seg, seg_origin_m, seg_length_m, x[I_S])
    a0 = derivatives(p, table, step_m, x[I_S], x[I_V], u, k1)
    for j in range(N_STATE):
        tmp[j] = x[j] + 0.5 * dt * k1[j]
    if mode != MODE_TARGET:
        u = _segment_u(u_seg, seg_origin_m, seg_length_m, tmp[I_S])
    derivatives(p, table, step_m, tmp[I_S], tmp[I_V], u, k2)
    for j in range(N_STATE):
        tmp[j] = x[j] + 0.5 * dt * k2[j]
    if mode != MODE_TARGET:
        u = _segment_u(u_seg, seg_origin_m, seg_length_m, tmp[I_S])
    derivatives(p, table, step_m, tmp[I_S], tmp[I_V], u, k3)
    for j in range(N_STATE):
        tmp[j] = x[j] + dt * k3[j]
    if mode != MODE_TARGET:
        u = _segment_u(u_seg, seg_origin_m, seg_length_m, tmp[I_S])
    derivatives(p, table, step_m, tmp[I_S], tmp[I_V], u, k4)
    for j in range(N_STATE):
        out[j] = x[j] + dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    return a0


@jit
def settle_stop(x, y, h):
    """If the step x -> y (length h) ends at or below zero speed, move y back to the instant the
    train came to a stand (linear in v) and return that shorter step length; else return h."""
    if y[I_V] > 0.0:
        return h
    theta = x[I_V] / (x[I_V] - y[I_V]) if x[I_V] > 0.0 else 0.0
    for j in range(N_STATE):
        y[j] = x[j] + theta * (y[j] - x[j])
    y[I_V] = 0.0
    return theta * h


@jit
def run(p, table, step_m, mode, u_seg, seg_origin_m, seg_length_m, target, u_min, u_max,
        x_init, t0, dt, t_limit, s_end, record, rec, cp_pos, cp_out, s_pause=np.inf):
    """Integrate from state ``x_init`` at ``t0`` until the train stops, passes ``s_end`` or
    reaches ``t_limit`` — or, with ``s_pause``, until a step would end at or past ``s_pause``:
    then the state at that step's start is returned with STATUS_PAUSED.

    ``rec`` is a (n_max, REC_COLS) array [t, s, v, a, u, power, E_cons, E_regen] filled when
    ``record``. ``cp_out[j]`` receives [time, speed] when the head passes checkpoint
    ``cp_pos[j]`` (sorted; rows already filled, i.e. not NaN, are kept at the start). Returns
    (status, n_records, t_final, max_overspeed_mps, overspeed_integral_m, final state).
    """
    x = x_init.copy()
    y = np.zeros(N_STATE)
    k1 = np.zeros(N_STATE)
    k2 = np.zeros(N_STATE)
    k3 = np.zeros(N_STATE)
    k4 = np.zeros(N_STATE)
    tmp = np.zeros(N_STATE)
    t = t0
    max_over = x[I_V] - speed_limit_at(table, step_m, x[I_S])
    over_int = 0.0
    for j in range(cp_pos.shape[0]):
        if cp_pos[j] <= x[I_S] and np.isnan(cp_out[j, 0]):
            cp_out[j, 0] = t0
            cp_out[j, 1] = x[I_V]
    n_rec = 0
    n_max = rec.shape[0]
    status = STATUS_TIME_LIMIT
    while True:
        if t >= t_limit - 1e-9:
            status = STATUS_TIME_LIMIT
            break
        h = dt if t + dt <= t_limit else t_limit - t
        u = 0.0
        if mode == MODE_TARGET:
            u = _target_u(p, table, step_m, target, x[I_S], x[I_V], h, u_min, u_max)
        else:
            u = _segment_u(u_seg, seg_origin_m, seg_length_m, x[I_S])
        a0 = rk4_step(p, table, step_m, mode, u_seg, seg_origin_m, seg_length_m, u, x, h, k1, k2, k3, k4, tmp, y)
        if y[I_S] >= s_pause:
            status = STATUS_PAUSED
            break
        if record and n_rec < n_max:
            rec[n_rec, 0] = t
            rec[n_rec, 1] = x[I_S]
            rec[n_rec, 2] = x[I_V]
            rec[n_rec, 3] = a0
            rec[n_rec, 4] = u
            rec[n_rec, 5] = k1[I_E_CONS] - k1[I_E_REGEN]
            rec[n_rec, 6] = x[I_E_CONS]
            rec[n_rec, 7] = x[I_E_REGEN]
            n_rec += 1
        stopped = y[I_V] <= 0.0
        h = settle_stop(x, y, h)
        over = y[I_V] - speed_limit_at(table, step_m, y[I_S])
        if over > max_over:
            max_over = over
        if over > 0.0:
            over_int += over * h
        for j in range(cp_pos.shape[0]):
            if x[I_S] < cp_pos[j] <= y[I_S]:
                f = (cp_pos[j] - x[I_S]) / (y[I_S] - x[I_S])
                cp_out[j, 0] = t + f * h
                cp_out[j, 1] = x[I_V] + f * (y[I_V] - x[I_V])
        t += h
        for j in range(N_STATE):
            x[j] = y[j]
        if stopped:
            status = STATUS_STOPPED
            break
        if x[I_S] >= s_end:
            status = STATUS_END_OF_LINE
            break
    if record and n_rec < n_max:
        rec[n_rec, 0] = t
        rec[n_rec, 1] = x[I_S]
        rec[n_rec, 2] = x[I_V]
        rec[n_rec, 3] = 0.0
        rec[n_rec, 4] = rec[n_rec - 1, 4] if n_rec > 0 else 0.0
        rec[n_rec, 5] = p.aux_power_w if x[I_V] <= 0.0 else rec[n_rec - 1, 5]
        rec[n_rec, 6] = x[I_E_CONS]
        rec[n_rec, 7] = x[I_E_REGEN]
        n_rec += 1
    return status, n_rec, t, max_over, over_int, x


@jit
def _stop_error(p, table, step_m, u, base, k0, delta, seg_origin_m, seg_length_m, x, t, dt, t_limit, s_end, dest,
                rec, cp_pos, cp_out):
    for k in range(k0, u.shape[0]):
        v = base[k - k0] + delta
        u[k] = 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)
    status, _, t_end, max_over, over_int, y = run(p, table, step_m, MODE_SEGMENTS, u, seg_origin_m, seg_length_m,
                                                  np.zeros(1), -1.0, 1.0, x, t, dt, t_limit, s_end, False, rec,
                                                  cp_pos, cp_out)
    if status == STATUS_STOPPED:
        err = y[I_S] - dest
    else:
        err = 1e6  # still running at the time limit or past the end: too far
    return err, status, t_end, max_over, over_int, y


@jit
def run_stop_at(p, table, step_m, u, seg_origin_m, seg_length_m, x0, t0, dt, t_limit, s_end, dest, n_adapt,
                cp_pos, cp_out):
    """Run a segment command whose last ``n_adapt`` segments are adapted to stop at ``dest``.

    The run pauses at the start of the step that enters the first adapted segment; from there an
    offset ``delta`` added to those segments' ``u`` (clipped to [-1, 1]) is found by bisection so
    the train stops at ``dest`` — the paper's adaptation of trajectories, extended to the stop
    position. ``u`` is overwritten with the adapted command. A run that stops or times out before
    the adapted segments is returned as it is."""
    rec = np.zeros((1, REC_COLS))
    n = u.shape[0]
    k0 = n - n_adapt if n_adapt < n else 1
    pause_at = seg_origin_m + k0 * seg_length_m
    status, _, t, max_over, over_int, x = run(p, table, step_m, MODE_SEGMENTS, u, seg_origin_m, seg_length_m,
                                              np.zeros(1), -1.0, 1.0, x0, t0, dt, t_limit, s_end, False, rec,
                                              cp_pos, cp_out, pause_at)
    if status != STATUS_PAUSED:
        return status, t, max_over, over_int, x
    # checkpoints past the pause are filled by each try; keep only those reached before it
    cp_before = cp_out.copy()
    scratch = cp_out.copy()
    base = u[k0:].copy()
    # a try that runs 50 m past the destination has overshot: cut it there, it only needs a sign
    s_end = min(s_end, dest + 50.0)
    # root of err(delta) (stop position minus dest, increasing in delta): bisection while a
    # bracket end has not stopped (err = 1e6), then the Illinois variant of regula falsi
    lo = -2.0
    hi = 2.0
    scratch[:] = cp_before
    err_lo, st, t1, mo1, oi1, y1 = _stop_error(p, table, step_m, u, base, k0, lo, seg_origin_m, seg_length_m, x, t,
                                               dt, t_limit, s_end, dest, rec, cp_pos, scratch)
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
            err, st_m, t_m, mo_m, oi_m, y_m = _stop_error(p, table, step_m, u, base, k0, mid, seg_origin_m,
                                                          seg_length_m, x, t, dt, t_limit, s_end, dest, rec,
                                                          cp_pos, scratch)
            if abs(err) < abs(best_err):
                best_err, best_delta, st, t1, mo1, oi1, y1 = err, mid, st_m, t_m, mo_m, oi_m, y_m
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
    _stop_error(p, table, step_m, u, base, k0, best_delta, seg_origin_m, seg_length_m, x, t, dt, t_limit, s_end,
                dest, rec, cp_pos, cp_out)  # sets u to the chosen command and fills the checkpoints
    return st, t1, max(max_over, mo1), over_int + oi1, y1


@jit(parallel=True)
def run_batch(p, table, step_m, u_batch, seg_origin_m, seg_length_m, s0, v0, t0, dt, t_limit, s_end, dest,
              n_adapt, cp_pos, out, cp_out):
    """Run every row of ``u_batch`` (n_pop, n_segments); ``out`` (n_pop, BATCH_COLS) receives
    [status, t, s, v, max_overspeed, overspeed_integral, E_cons, E_regen, W_T, W_Be, W_Bp, W_res,
    W_weight]. With ``dest`` finite, each run's last ``n_adapt`` segments are adapted to stop
    there (:func:`run_stop_at`) and ``u_batch`` is overwritten with the commands as run.
    ``cp_out`` (n_pop, n_checkpoints, 2) receives the passing [time, speed] at ``cp_pos`` (NaN:
    not reached)."""
    n_pop = u_batch.shape[0]
    for i in prange(n_pop):
        x0 = np.zeros(N_STATE)
        x0[I_S] = s0
        x0[I_V] = v0
        cp_i = cp_out[i]
        cp_i[:] = np.nan
        if np.isfinite(dest):
            status, t, max_over, over_int, x = run_stop_at(p, table, step_m, u_batch[i], seg_origin_m, seg_length_m,
                                                           x0, t0, dt, t_limit, s_end, dest, n_adapt, cp_pos, cp_i)
        else:
            rec = np.zeros((1, REC_COLS))
            status, _, t, max_over, over_int, x = run(p, table, step_m, MODE_SEGMENTS, u_batch[i], seg_origin_m,
                                                      seg_length_m, np.zeros(1), -1.0, 1.0, x0, t0, dt, t_limit,
                                                      s_end, False, rec, cp_pos, cp_i)
        out[i, 0] = status
        out[i, 1] = t
        out[i, 2] = x[I_S]
        out[i, 3] = x[I_V]
        out[i, 4] = max_over
        out[i, 5] = over_int
        for j in range(2, N_STATE):
            out[i, 4 + j] = x[j]
