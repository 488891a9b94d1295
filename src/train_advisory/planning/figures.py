"""The paper's figures as PNG files (matplotlib, Agg backend; imported only when plotting)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from train_advisory.model.line import Chainage, Direction, Line  # noqa: E402
from train_advisory.model.track_profile import TrackProfile  # noqa: E402
from train_advisory.sim.simulator import Trajectory  # noqa: E402
from train_advisory.units import J_PER_KWH, KMH_PER_MPS  # noqa: E402

CONSTRAINT_LABELS = ("final position over (scaled)", "final position short (scaled)", "final speed (scaled)",
                     "arrival too early (scaled)", "overspeed (scaled)")


def fig6_population(history, path: str | Path, max_boxes: int = 40) -> None:
    """Cost and constraints of the population per iteration, as box plots (paper Fig. 6)."""
    if not history:
        return
    step = max(1, int(np.ceil(len(history) / max_boxes)))
    picked = history[::step]
    labels = [str(i * step) for i in range(len(picked))]
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True)
    axes[0].boxplot([h.energy_kwh for h in picked], showfliers=False)
    axes[0].set_ylabel("energy (kWh)")
    axes[0].set_title("CMA-ES population per iteration (cost and constraints; feasible when <= 0)")
    axes[1].boxplot([np.max(h.constraints[:, :2], axis=1) for h in picked], showfliers=False)
    axes[1].set_ylabel("final position |error|\n(units of half tol.)")
    axes[2].boxplot([np.max(h.constraints[:, 2:], axis=1) for h in picked], showfliers=False)
    axes[2].set_ylabel("speed, time, overspeed\n(max, units of half tol.)")
    for ax in axes[1:]:
        ax.axhline(0.0, color="k", lw=0.8)
    axes[2].set_xticks(range(1, len(picked) + 1), labels, rotation=90, fontsize=7)
    axes[2].set_xlabel("iteration (all stages)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _km(chainage: Chainage, position_m) -> np.ndarray:
    """Run positions as the line's chainage in km (the x axis of every figure)."""
    return np.asarray(chainage.chainage_m(np.asarray(position_m, dtype=float))) / 1e3


def _chainage_axes(chainage: Chainage, *axes) -> None:
    """Label the x axes as chainage; a run towards decreasing chainage still reads left to right."""
    for ax in axes:
        ax.set_xlabel("chainage (km)" + (", decreasing" if chainage.direction is Direction.DECREASING else ""))
        if chainage.direction is Direction.DECREASING:
            ax.invert_xaxis()


def fig7_compare(runs: dict[str, Trajectory], profile: TrackProfile, path: str | Path,
                 chainage: Chainage = Chainage()) -> None:
    """Speed and cumulative energy vs position for the optimised run and others (paper Fig. 7)."""
    fig, (ax_v, ax_e) = plt.subplots(1, 2, figsize=(13, 4.8))
    first = next(iter(runs.values()))
    lo, hi = first.position_m[0], first.position_m[-1]
    for traj in runs.values():
        lo, hi = min(lo, traj.position_m[0]), max(hi, traj.position_m[-1])
    s = np.linspace(lo, hi, 3000)
    ax_v.plot(_km(chainage, s), profile.speed_limit_mps(s) * KMH_PER_MPS, "k--", lw=1, label="speed limit")
    for name, traj in runs.items():
        ax_v.plot(_km(chainage, traj.position_m), traj.speed_mps * KMH_PER_MPS, label=name)
        ax_e.plot(_km(chainage, traj.position_m), traj.net_energy_j_series / J_PER_KWH,
                  label=f"{name}: {traj.net_energy_j / J_PER_KWH:.0f} kWh")
    _chainage_axes(chainage, ax_v, ax_e)
    ax_v.set_ylabel("speed (km/h)")
    ax_v.legend(fontsize=8)
    ax_e.set_ylabel("cumulative net energy (kWh)")
    ax_e.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig8_altitude(traj: Trajectory, line: Line, profile: TrackProfile, path: str | Path) -> None:
    """Optimised speed with the track's altitude (paper Fig. 8)."""
    fig, (ax_v, ax_h) = plt.subplots(1, 2, figsize=(13, 4.8))
    s = np.linspace(traj.position_m[0], traj.position_m[-1], 3000)
    ax_v.plot(_km(line.chainage, s), profile.speed_limit_mps(s) * KMH_PER_MPS, "k--", lw=1, label="speed limit")
    ax_v.plot(_km(line.chainage, traj.position_m), traj.speed_mps * KMH_PER_MPS, label="optimised")
    ax_v.set_ylabel("speed (km/h)")
    ax_v.legend(fontsize=8)
    ax_h.plot(_km(line.chainage, s), line.altitude_m(s), color="tab:brown")
    _chainage_axes(line.chainage, ax_v, ax_h)
    ax_h.set_ylabel("altitude (m)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
