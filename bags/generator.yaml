# Settings of `train-advisory generate-runs` for the bundled runs (bags/runs/). Calibration never reads this
# file: it is the "truth" the calibration has to rediscover from the bags alone.
line_id: lgv_rhin_rhone_est
train_id: tgv_dasye
seed: 20260301
truth:
  relative:            # truth = nominal * (1 + x)
    a_n: 0.15
    b_n_per_mps: -0.10
    c_n_per_mps2: 0.08
    b_eta: -0.03
    d_eta: -0.05
    aux_power_w: 0.20
  effects:             # undeclared: the nominal train file has none of these
    tunnel_extra_c_n_per_mps2: 8.0   # extra drag in the Chavanne tunnel and the Bois de la Faye trench
recorder:
  state_period_s: 0.25
  state_jitter_s: 0.05
  position_noise_m: 0.3
  speed_noise_mps: 0.03
  meter_period_s: 1.0
  meter_quantum_j: 360000.0          # 0.1 kWh
drivers:               # styles (see DriverStyle)
  sporty:   {cruise_fraction: 0.99, traction_level: 1.0, brake_decel_mps2: 0.65, coast_m: 0.0}
  steady:   {cruise_fraction: 0.95, traction_level: 0.8, brake_decel_mps2: 0.5, coast_m: 3000.0}
  coaster:  {cruise_fraction: 0.90, traction_level: 0.7, brake_decel_mps2: 0.4, coast_m: 12000.0}
  relaxed:  {cruise_fraction: 0.85, traction_level: 0.6, brake_decel_mps2: 0.45, coast_m: 6000.0}
  # follows the DAS plan (the project's optimiser, nominal train file, minimum time + 10 %), 2 s late
  # on each phase change, holding speeds; the limit's braking curves at 0.6 m/s^2 as a ceiling
  eco:      {follows_plan: true, reaction_s: 2.0, running_time_margin_pct: 10.0, hold_gain_per_mps: 0.25,
             cruise_fraction: 0.99, traction_level: 1.0, brake_decel_mps2: 0.6}
runs:                  # mass a few % around 424 t; wind: forecast mean and swing along the line (+ tailwind)
  - {run_id: r01_bes_bel_sporty,  from: Besancon Franche-Comte TGV, to: Belfort-Montbeliard TGV, driver: sporty,  mass_kg: 424000, wind_mps: -3.0, wind_swing_mps: 1.0}
  - {run_id: r02_bes_bel_steady,  from: Besancon Franche-Comte TGV, to: Belfort-Montbeliard TGV, driver: steady,  mass_kg: 431000, wind_mps: 2.0,  wind_swing_mps: 2.0}
  - {run_id: r03_bes_bel_coaster, from: Besancon Franche-Comte TGV, to: Belfort-Montbeliard TGV, driver: coaster, mass_kg: 418000, wind_mps: -5.0, wind_swing_mps: 1.5}
  - {run_id: r04_vil_bes_sporty,  from: Villers-les-Pots,           to: Besancon Franche-Comte TGV, driver: sporty,  mass_kg: 436000, wind_mps: 1.0, wind_swing_mps: 0.5}
  - {run_id: r05_vil_bes_relaxed, from: Villers-les-Pots,           to: Besancon Franche-Comte TGV, driver: relaxed, mass_kg: 412000, wind_mps: -2.0, wind_swing_mps: 1.0}
  - {run_id: r06_vil_bel_steady,  from: Villers-les-Pots,           to: Belfort-Montbeliard TGV, driver: steady,  mass_kg: 427000, wind_mps: 0.0,  wind_swing_mps: 3.0}
  - {run_id: r07_bes_bel_relaxed, from: Besancon Franche-Comte TGV, to: Belfort-Montbeliard TGV, driver: relaxed, mass_kg: 421000, wind_mps: 4.0,  wind_swing_mps: 1.0}
  - {run_id: r08_vil_bel_coaster, from: Villers-les-Pots,           to: Belfort-Montbeliard TGV, driver: coaster, mass_kg: 433000, wind_mps: -1.0, wind_swing_mps: 2.0}
  - {run_id: r09_vil_bes_steady,  from: Villers-les-Pots,           to: Besancon Franche-Comte TGV, driver: steady,  mass_kg: 426000, wind_mps: 3.0, wind_swing_mps: 1.0}
  - {run_id: r10_bes_bel_sporty,  from: Besancon Franche-Comte TGV, to: Belfort-Montbeliard TGV, driver: sporty,  mass_kg: 415000, wind_mps: -4.0, wind_swing_mps: 2.0}
  # appended (the seed's draws for r01-r10 are unchanged): a return run, an eco run, a return sporty run
  - {run_id: r11_bel_vil_steady,  from: Belfort-Montbeliard TGV, to: Villers-les-Pots,           driver: steady,  mass_kg: 429000, wind_mps: 2.0,  wind_swing_mps: 1.5}
  - {run_id: r12_bes_bel_eco,     from: Besancon Franche-Comte TGV, to: Belfort-Montbeliard TGV, driver: eco,     mass_kg: 422000, wind_mps: -2.0, wind_swing_mps: 1.0}
  - {run_id: r13_bel_bes_sporty,  from: Belfort-Montbeliard TGV, to: Besancon Franche-Comte TGV, driver: sporty,  mass_kg: 430000, wind_mps: 3.0,  wind_swing_mps: 1.0}
