"""The inverse method (Nespoulous et al. 2021, §2.3): the driver command from measured kinematics.

The command is not recorded. From the measured position and speed we rebuild the command that
makes the model follow the measured trajectory: the kinematics are smoothed and resampled on a
uniform grid (:func:`smooth_kinematics`), then at each instant the model's force balance gives the
force the driver must have asked for,

    F = m (1 + rho) a + R(s, v) - W(s),

traction when ``F > 0`` (``u = F / F_T,max(v)``), braking otherwise (electric first, pneumatic for
the rest, ``u = -F / (F_Be,max(v) + F_Bp,max)``). With that command the simulated trajectory *is*
the measured one (up to the smoothing), so the model's energy can be compared with the meter's on
the same trajectory: the comparison measures the energy model and the forces, not the driver.
Where the measured acceleration needs more traction than the model has (``shortfall_n``), ``u`` is
capped at 1 and the shortfall is reported, but the energy is that of the force actually needed: a
train at full traction has measurement noise on both sides of its capacity, and cutting one side
would bias the energy low (by 0.8 % on runs driven mostly at full power).

:func:`check_forward` runs the reconstructed command through the RK4 simulator to show how well it
reproduces the measured speed (Figs. 3-5 of the paper show exactly that).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from train_advisory._jit import jit, jit_inline
from train_advisory.io.measured_run import MeasuredRun
from train_advisory.model.forces import brake_split_n
from train_advisory.model.track_profile import cell_at, load_cell
from train_advisory.sim.kernel import brake_capacity_n, pantograph_power_w, resistance_n, traction_capacity_n
from train_advisory.sim.simulator import Simulator, Trajectory

DT_S = 0.5                 # the paper's integration step, also the reconstruction grid
SMOOTHING_S = 1.5          # standard deviation of the Gaussian kernel smoothing the kinematics
STANDING_MPS = 0.05        # below this the train is standing: brakes hold it, only auxiliaries draw

I_U, I_TRACTION, I_EBRAKE, I_PBRAKE, I_POWER, I_SHORTFALL = range(6)
N_OUT = 6


@dataclass(frozen=True)
class Kinematics:
    """Smoothed kinematics on a uniform time grid (s from the first measured state)."""

    t_s: np.ndarray
    position_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray

    @property
    def dt_s(self) -> float:
        return float(self.t_s[1] - self.t_s[0])


@dataclass(frozen=True)
class InverseResult:
    """The reconstructed command and what the model says it cost, per grid instant."""

    kinematics: Kinematics
    u: np.ndarray
    traction_n: np.ndarray
    electric_brake_n: np.ndarray
    pneumatic_brake_n: np.ndarray
    power_w: np.ndarray            # electric, at the pantograph, + drawn
    shortfall_n: np.ndarray        # traction the model lacks to follow the measurement
    net_j: np.ndarray              # cumulative net electric energy

    @property
    def consumed_j(self) -> np.ndarray:
        return _cumulative(np.maximum(self.power_w, 0.0), self.kinematics.dt_s)

    @property
    def regenerated_j(self) -> np.ndarray:
        return _cumulative(np.maximum(-self.power_w, 0.0), self.kinematics.dt_s)


def _cumulative(power_w: np.ndarray, dt_s: float) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(0.5 * (power_w[1:] + power_w[:-1]) * dt_s)])


def _gaussian_smooth(x: np.ndarray, sigma_samples: float) -> np.ndarray:
    if sigma_samples <= 0:
        return x.copy()
    half = int(np.ceil(4 * sigma_samples))
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma_samples) ** 2)
    k /= k.sum()
    padded = np.concatenate([np.full(half, x[0]), x, np.full(half, x[-1])])
    return np.convolve(padded, k, mode="valid")


def smooth_kinematics(run: MeasuredRun, dt_s: float = DT_S, smoothing_s: float = SMOOTHING_S) -> Kinematics:
    """Resample the measured states on a uniform grid and smooth them (Gaussian kernel); the
    acceleration is the derivative of the smoothed speed. Standing phases stay at exactly 0."""
    t = np.arange(0.0, run.duration_s + 1e-9, dt_s)
    v = np.interp(t, run.state_t_s, run.speed_mps)
    s = np.interp(t, run.state_t_s, run.position_m)
    sigma = smoothing_s / dt_s
    v_s = np.maximum(_gaussian_smooth(v, sigma), 0.0)
    s_s = _gaussian_smooth(s, sigma)
    standing = _gaussian_smooth((v < STANDING_MPS).astype(float), sigma) > 0.99
    v_s[standing] = 0.0
    a = np.gradient(v_s, dt_s)
    return Kinematics(t, s_s, v_s, a)


@jit_inline
def _needed_forces(p, fx, cells, s, v, a):
    """The forces that make the model follow (s, v, a): (u, traction, electric brake, pneumatic
    brake, traction shortfall), all >= 0 but u."""
    speed = v if v > 0.0 else 0.0
    if speed <= STANDING_MPS and a <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    cell = load_cell(cells, cell_at(cells, s))
    resist, weight = resistance_n(p, fx, cell, s, speed)
    need = p.mass_kg * p.rotating_mass_factor * a + resist - weight
    if need > 0.0:
        # not capped: noise on a train at full traction would bias the energy low
        cap = traction_capacity_n(p, fx, cell, speed)
        if cap <= 0.0:      # no traction here (a neutral section): all of it is shortfall
            return 1.0, 0.0, 0.0, 0.0, need
        if need > cap:
            return 1.0, need, 0.0, 0.0, need - cap
        return need / cap, need, 0.0, 0.0, 0.0
    e_cap, total = brake_capacity_n(p, cell, speed)
    demand = -need if -need < total else total
    ebrake, pbrake = brake_split_n(demand, e_cap)
    return -demand / total, 0.0, ebrake, pbrake, 0.0


@jit
def reconstruct(p, fx, cells, s, v, a, out):
    """Fill ``out`` (n, N_OUT) with [u, traction, electric brake, pneumatic brake, power, shortfall]."""
    for i in range(s.shape[0]):
        u, traction, ebrake, pbrake, short = _needed_forces(p, fx, cells, s[i], v[i], a[i])
        out[i, I_U] = u
        out[i, I_TRACTION] = traction
        out[i, I_EBRAKE] = ebrake
        out[i, I_PBRAKE] = pbrake
        cell = load_cell(cells, cell_at(cells, s[i]))
        out[i, I_POWER] = pantograph_power_w(p, fx, cell, traction, ebrake, v[i] if v[i] > 0.0 else 0.0)
        out[i, I_SHORTFALL] = short


@jit
def net_energy_at(p, fx, cells, s, v, a, dt, idx, frac, out):
    """Cumulative net electric energy of the reconstructed run at the sample instants
    ``t_k = (idx[k] + frac[k]) dt`` into ``out`` (power linear over each step): the fast path of
    calibration, no arrays kept."""
    energy = 0.0
    prev = 0.0
    k = 0
    m = idx.shape[0]
    for i in range(s.shape[0]):
        _, traction, ebrake, _, _ = _needed_forces(p, fx, cells, s[i], v[i], a[i])
        power = pantograph_power_w(p, fx, load_cell(cells, cell_at(cells, s[i])), traction, ebrake,
                                   v[i] if v[i] > 0.0 else 0.0)
        if i > 0:
            step = 0.5 * (power + prev) * dt
            while k < m and idx[k] == i - 1:
                out[k] = energy + frac[k] * step - 0.5 * frac[k] * (1.0 - frac[k]) * (power - prev) * dt
                k += 1
            energy += step
        prev = power
    while k < m:
        out[k] = energy
        k += 1


def invert(run: MeasuredRun, sim: Simulator, kinematics: Kinematics | None = None) -> InverseResult:
    """Reconstruct the command of ``run`` for the model in ``sim`` (its train, line and wind)."""
    kin = kinematics or smooth_kinematics(run)
    out = np.zeros((len(kin.t_s), N_OUT))
    reconstruct(sim.params, sim.effects, sim.profile.cells, kin.position_m, kin.speed_mps, kin.accel_mps2, out)
    power = out[:, I_POWER].copy()
    return InverseResult(kin, out[:, I_U].copy(), out[:, I_TRACTION].copy(), out[:, I_EBRAKE].copy(),
                         out[:, I_PBRAKE].copy(), power, out[:, I_SHORTFALL].copy(), _cumulative(power, kin.dt_s))


def check_forward(result: InverseResult, sim: Simulator, gain_per_mps: float = 0.5) -> Trajectory:
    """Run the reconstructed command through the RK4 simulator from the measured start.

    The command is applied as a function of time, with a small proportional correction on the
    speed error (``gain_per_mps``) so integration differences do not accumulate into a drift;
    the correction is what a real driver does too, and it stays small when the model fits."""
    kin = result.kinematics

    def policy(s: float, v: float, t: float) -> float:
        u = float(np.interp(t, kin.t_s, result.u))
        return u + gain_per_mps * (float(np.interp(t, kin.t_s, kin.speed_mps)) - v)

    return sim.run(policy, start_m=float(kin.position_m[0]), start_speed_mps=float(kin.speed_mps[0]),
                   time_limit_s=float(kin.t_s[-1]))
