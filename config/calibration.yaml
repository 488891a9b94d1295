# Settings of `train-advisory calibrate` (format: config/README.md).
identification:
  # relative prior spread of each calibration parameter: how far from the nominal value it may
  # plausibly be; the fit pays `regularisation` per spread squared (paper §2.3: the compromise
  # between fitting the runs and staying physically plausible)
  prior:
    a_n: 0.3
    b_n_per_mps: 0.3
    c_n_per_mps2: 0.2
    a_eta: 0.5
    b_eta: 0.05
    c_eta: 0.5
    d_eta: 0.1
    aux_power_w: 0.3
  regularisation: 1.0e-5   # in units of (relative energy error)^2 summed over runs
  bound_sd: 3.0            # no parameter leaves nominal * (1 +- bound_sd * prior)
effects:
  min_reduction_pct: 25.0   # held-out error must drop at least this much
  min_consistency: 0.75     # ... on at least this share of held-out runs
  max_effects: 3
  noise_floor_factor: 3.0   # unexplained: held-out error above this many times the noise floor estimated from the data
  # explained_error_pct: 0.5  # uncomment to fix the threshold instead (%)
  kinematics: true          # use the kinematic evidence (braking, acceleration ceilings, coasting)
  determined_sd: 2.0        # a selected effect's parameter lies this many std from its neutral value
