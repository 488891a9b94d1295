"""Figures and the Markdown report of a calibration (matplotlib, Agg; imported only to plot).

- ``run_<id>.png``: speed and cumulative net energy along the position, measured vs the nominal,
  calibrated and with-effects models (the paper's Figs. 3-5). The simulated speed is the RK4 run
  of the command reconstructed by the inverse method.
- ``residual.png``: what the calibrated model leaves, along the line (as a force: the slope of the
  energy residual, J/m = N, at the pantograph) and along time, before and after the effects, with
  the tunnels and the selected effects marked.
- ``sensitivity.png``: the ±10 % table as bars.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from train_advisory.calibration.identification import DESCRIPTIONS, RunModel  # noqa: E402
from train_advisory.calibration.inverse import check_forward, invert  # noqa: E402
from train_advisory.calibration.report import CalibrationReport  # noqa: E402
from train_advisory.model.line import Direction  # noqa: E402
from train_advisory.units import J_PER_KWH, KMH_PER_MPS  # noqa: E402

COLORS = {"measured": "k", "nominal": "tab:red", "calibrated": "tab:blue", "with_effects": "tab:green"}
MAX_RUN_FIGURES = 4


def _energy_along(model: RunModel, train) -> tuple[np.ndarray, np.ndarray]:
    return model.sample_position_m, model.simulated_at(train)


def run_figure(report: CalibrationReport, model: RunModel, path: Path) -> None:
    fig, (ax_v, ax_e) = plt.subplots(2, 1, figsize=(11, 7.5), sharex=True)
    run = model.run
    ax_v.plot(run.position_m / 1e3, run.speed_mps * KMH_PER_MPS, color=COLORS["measured"], lw=1.2, label="measured")
    meas = model.measured_at(0.0)
    ax_e.plot(model.sample_position_m / 1e3, meas / J_PER_KWH, color=COLORS["measured"], lw=1.4, label="measured")
    for name, train in report.models().items():
        tr = model.train_for(train)
        sim = model.sim.with_train(tr)
        traj = check_forward(invert(run, sim, model.kin), sim)
        err = 100 * model.error(train)
        ax_v.plot(traj.position_m / 1e3, traj.speed_mps * KMH_PER_MPS, color=COLORS[name], lw=0.8, alpha=0.8,
                  label=f"{name} (simulated)")
        pos, e = _energy_along(model, train)
        ax_e.plot(pos / 1e3, e / J_PER_KWH, color=COLORS[name], lw=1.0, label=f"{name}: error {err:.2f} %")
    _mark_tunnels(ax_e, run.line)
    ax_v.set_ylabel("speed (km/h)")
    ax_e.set_ylabel("cumulative net energy (kWh)")
    ax_e.set_xlabel("position (km)")
    role = next(split for split, runs in report.sets().items() if model in runs)
    ax_v.set_title(f"run {model.run_id} ({role}): measured vs simulated")
    ax_v.legend(fontsize=8, loc="lower center")
    ax_e.legend(fontsize=8, loc="upper left")
    for ax in (ax_v, ax_e):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _mark_tunnels(ax, line, label=True) -> None:
    for i, t in enumerate(line.tunnels):
        ax.axvspan(t.start_m / 1e3, t.end_m / 1e3, color="0.6", alpha=0.3,
                   label="tunnel" if (i == 0 and label) else None)


def _residual_force(model: RunModel, train, window_m: float = 1000.0) -> tuple[np.ndarray, np.ndarray]:
    """Slope of (measured - simulated) energy along the position, smoothed: the force (at the
    pantograph) the model lacks, N."""
    r = model.measured_at(train.effects.meter_delay_s) - model.simulated_at(train)
    ds = model.sample_position_m[1] - model.sample_position_m[0]
    w = max(int(window_m / ds), 1)
    slope = np.gradient(r, ds)
    kernel = np.ones(w) / w
    return model.sample_position_m, np.convolve(slope, kernel, mode="same")


def residual_figure(report: CalibrationReport, path: Path) -> None:
    models = report.identification + report.validation + report.extrapolation
    line = models[0].run.line.in_direction(Direction.INCREASING)   # plotted along the line's chainage
    grid = np.arange(0.0, line.length_m, 250.0)
    fig, axes = plt.subplots(3, 1, figsize=(11, 10))
    for ax, (name, train) in zip(axes[:2], (("calibrated", report.calibrated.train),
                                            ("with_effects", report.with_effects))):
        stack = []
        for m in models:
            pos, f = _residual_force(m, train)
            pos = np.asarray(m.run.line.chainage.chainage_m(pos), dtype=float)
            if len(pos) > 1 and pos[-1] < pos[0]:
                pos, f = pos[::-1], f[::-1]
            ax.plot(pos / 1e3, f / 1e3, lw=0.6, alpha=0.5)
            stack.append(np.where((grid >= pos[0]) & (grid <= pos[-1]), np.interp(grid, pos, f), np.nan))
        arr = np.array(stack)
        covered = np.isfinite(arr).any(axis=0)
        mean = np.full(len(grid), np.nan)
        mean[covered] = np.nanmean(arr[:, covered], axis=0)
        ax.plot(grid / 1e3, mean / 1e3, color="k", lw=1.6, label="mean over runs")
        _mark_tunnels(ax, line)
        ax.axhline(0, color="k", lw=0.6)
        sel = ", ".join(e.id for e in report.search.selected) or "none"
        title = ("residual of the calibrated model (no effect)" if name == "calibrated"
                 else f"residual with the selected effects: {sel}")
        ax.set_title(title)
        ax.set_ylabel("missing force at the\npantograph (kN)")
        ax.set_xlabel("chainage (km)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    ax = axes[2]
    for m in models:
        for name, style in (("calibrated", "-"), ("with_effects", ":")):
            train = report.calibrated.train if name == "calibrated" else report.with_effects
            r = m.measured_at(train.effects.meter_delay_s) - m.simulated_at(train)
            ax.plot(m.sample_t_s / 60, r / J_PER_KWH, style, lw=0.8,
                    label=f"{m.run_id} ({name})" if len(models) <= 4 else None)
    ax.set_xlabel("time from departure (min)")
    ax.set_ylabel("measured - simulated\nenergy (kWh)")
    ax.set_title("energy residual along time (solid: calibrated; dotted: with effects)")
    ax.grid(alpha=0.3)
    if len(models) <= 4:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sensitivity_figure(report: CalibrationReport, path: Path) -> None:
    rows = report.sensitivity
    fig, ax = plt.subplots(figsize=(9, 4.5))
    y = np.arange(len(rows))
    ax.barh(y - 0.2, [r.minus_pct for r in rows], height=0.4, label="-10 %")
    ax.barh(y + 0.2, [r.plus_pct for r in rows], height=0.4, label="+10 %")
    ax.set_yticks(y, [DESCRIPTIONS[r.parameter] for r in rows], fontsize=8)
    ax.set_xlabel("change of the simulated energy of the identification runs (%)")
    ax.axvline(0, color="k", lw=0.6)
    ax.legend()
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(report: CalibrationReport, out: Path) -> dict[str, Path]:
    files = {"residual_plot": out / "residual.png", "sensitivity_plot": out / "sensitivity.png"}
    residual_figure(report, files["residual_plot"])
    sensitivity_figure(report, files["sensitivity_plot"])
    chosen = (report.extrapolation + report.validation + report.identification)[:MAX_RUN_FIGURES]
    for m in chosen:
        files[f"run_{m.run_id}"] = out / f"run_{m.run_id}.png"
        run_figure(report, m, files[f"run_{m.run_id}"])
    return files


def write_markdown(report: CalibrationReport, out: Path, files: dict[str, Path]) -> Path:
    d = report.to_dict()
    err = d["error_pct"]

    def f(x):
        return "–" if x is None else f"{x:.2f}"

    def sd(x):
        return "–" if x is None or not np.isfinite(x) else f"{x:.2g}"

    lines = ["# Calibration report", "",
             f"Identification runs: {', '.join(d['runs']['identification'])}  ",
             f"Validation runs: {', '.join(d['runs']['validation']) or 'none'}  ",
             f"Extrapolation runs (never fitted; they help choose the effects): "
             f"{', '.join(d['runs']['extrapolation']) or 'none'}", ""]
    if d["runs"]["rejected"]:
        lines += ["Rejected bags:", ""] + [f"- `{r['bag']}`: {r['field'] or ''} {r['problem']}"
                                          for r in d["runs"]["rejected"]] + [""]
    lines += ["## Energy error (mean over runs, % — the paper's relative L2 norm)", "",
              "| model | identification | validation | extrapolation |", "|---|---|---|---|"]
    for name in ("nominal", "calibrated", "with_effects"):
        lines.append(f"| {name} | {f(err[name]['identification'])} | {f(err[name]['validation'])} | "
                     f"{f(err[name]['extrapolation'])} |")
    total = d["total_energy_error_pct"]
    lines += ["", "## Error on each run's total energy (%, + the model draws more)", "",
              "| run | set | nominal | calibrated | with effects |", "|---|---|---|---|---|"]
    for split in ("identification", "validation", "extrapolation"):
        for run_id in d["runs"][split]:
            lines.append(f"| {run_id} | {split} | " + " | ".join(f"{total[name][run_id]:+.2f}" for name in
                                                               ("nominal", "calibrated", "with_effects")) + " |")
    fx = d["effects"]
    sel = fx["selected"]
    lines += ["", "## Effects", ""]
    if sel:
        for e in sel:
            params = ", ".join(f"{k} = {v:.4g}" for k, v in e["parameters"].items())
            ev = e["evidence"]
            lines.append(f"- **{e['id']}** selected: {params}; held-out error "
                         f"{ev['held_out_error_without_pct']:.3f} → {ev['held_out_error_pct']:.3f} % "
                         f"({ev['error_reduction_pct']:.1f} % lower, {ev['improved_runs']:.0%} "
                         f"of held-out runs better, ΔBIC {ev['delta_bic']:.0f})")
    else:
        lines.append("- no effect selected")
    lines.append(f"- residual unexplained: **{fx['unexplained']}** "
                 f"(structure ratio {fx['residual_structure_ratio']:.1f}) {' '.join(fx['notes'])}")
    lines += ["", "| candidate | held-out error reduction % | runs improved | extrapolation error % | ΔBIC | "
              "parameters (± std) | trades with (\\|ρ\\| ≥ 0.8) | verdict |", "|---|---|---|---|---|---|---|---|"]
    for c in fx["candidates"]:
        ev = c["evidence"]
        params = ", ".join(f"{k} = {v:.4g} ± {sd(ev['parameter_std'].get(k))}" for k, v in c["parameters"].items())
        trades = ", ".join(f"{t['b'] if t['a'] in c['parameters'] else t['a']} {t['rho']:+.2f}"
                           for t in ev["trades_with"]) or "–"
        verdict = "**selected**" if c["selected"] else c["reason"]
        ext = ev.get("extrapolation")
        ext_text = f"{ext['error_without_pct']:.3f} → {ext['error_pct']:.3f}" if ext else "–"
        lines.append(f"| {c['id']} | {c['error_reduction_pct']:.1f} | {ev['improved_runs']:.0%} | {ext_text} | "
                     f"{ev['delta_bic']:.0f} | {params} | {trades} | {verdict} |")
    lines += _kinematics_markdown(fx)
    par = d["parameters"]
    lines += ["", "## Parameters", "",
              "Standard deviations (±) from the Jacobian at the optimum, one independent residual per "
              "2 km of line; the efficiency lines are fitted within (0, 1] at zero and full power.", "",
              "| parameter | nominal | identified | ± | with effects | ± | sensitivity ±10 % |",
              "|---|---|---|---|---|---|---|"]
    for n in par["identified"]:
        lines.append(f"| {DESCRIPTIONS[n]} | {par['nominal'][n]:.5g} | {par['identified'][n]:.5g} | "
                     f"{sd(par['std'][n])} | {par['with_effects'][n]:.5g} | {sd(par['std_with_effects'].get(n))} | "
                     f"{d['sensitivity'][n]:.2f} % |")
    for n in ("curve_resistance_k_m", "traction_efficiency_factor", "recovery_efficiency_factor"):
        lines.append(f"| {DESCRIPTIONS[n]} | {d['sensitivity_detail'][n]['nominal']:.5g} | (not identified) | | | | "
                     f"{d['sensitivity'][n]:.2f} % |")
    for e in sel:
        for k, v in e["parameters"].items():
            lines.append(f"| effect {e['id']}: {k} | – | | | {v:.5g} | {sd(e['evidence']['parameter_std'].get(k))} | |")
    corr = par["correlations"]
    lines += ["", f"## Parameters that trade (|correlation| ≥ {corr['threshold']:g})", ""]
    for label in ("identified", "with_effects"):
        pairs = corr[label]
        text = ", ".join(f"{p['a']} / {p['b']} {p['rho']:+.2f}" for p in pairs) or "none"
        lines.append(f"- {label.replace('_', ' ')}: {text}")
    lines += ["", "## Figures", ""]
    for key, path in files.items():
        if path.suffix == ".png":
            lines.append(f"![{key}]({path.name})")
    lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def _kinematics_markdown(fx: dict) -> list[str]:
    """The kinematic evidence of the first round (the calibrated model) and the noise floor."""
    lines = []
    rounds = fx.get("kinematic_evidence") or []
    if rounds:
        lines += ["", "## Kinematic evidence (phases where the forces are known)", "",
                  "| effect | estimate ± std | statistic | named | runs and phases that carry it |",
                  "|---|---|---|---|---|"]
        for key, e in rounds[0]["evidence"].items():
            per_run: dict[str, list[str]] = {}
            for p in e["phases"]:
                per_run.setdefault(p["run"], []).append(f"{p['phase']} {p['duration_s']:.0f} s")
            where = "; ".join(f"{r}: {', '.join(v)}" for r, v in per_run.items()) or "–"
            std = "–" if e["std"] is None else f"{e['std']:.2g}"
            value = "–" if e["value"] is None else f"{e['value']:.4g} ± {std}"
            verdict = "**yes**" if e["named"] else e["reason"]
            stat = "–" if e["statistic_value"] is None else f"{e['statistic_value']:.3g}"
            lines.append(f"| {key} ({e['parameter']}) | {value} | {stat}: {e['statistic']} | {verdict} | {where} |")
    nf = fx.get("noise_floor") or {}
    if "components_pct" in nf:
        lines += ["", "## Noise floor (from the data)", ""]
        for k, v in nf["components_pct"].items():
            lines.append(f"- {k.replace('_', ' ')}: {'–' if v is None else f'{v:.3f} %'} — {nf['how'][k]}")
        lines.append(f"- floor {nf['floor_pct']:.3f} %, threshold {nf['threshold_pct']:.3f} % ({nf['rule']})")
    elif nf:
        lines += ["", f"Threshold for unexplained: {nf['threshold_pct']:.3g} % ({nf['rule']})"]
    return lines
