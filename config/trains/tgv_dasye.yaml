# TGV Duplex Dasye (Alstom), the train of Nespoulous et al. (2021), in SI units.
#
# Real (public data): 9 280 kW at 25 kV; 200.19 m; M+8R+M (2 power cars, 8 double-deck trailers,
# so 10 cars); about 380-390 t empty; rotating-mass factor k_corr = 1.04 (paper §2.2); Davis
# coefficients identified in the paper (§2.3): A = 2680, B = 31.2, C = 0.427.
# Synthetic (plausible, not published): mass_kg (loaded), the force limits, the electric-brake
# capacity, the efficiency lines (chosen around the paper's "about 87 %" traction and "about 82 %"
# recovery), the auxiliary power and the curve coefficient.
#
# Units of the paper's B and C. The paper prints B in N s/m and C in N s^2/m^2, but read as SI
# they give 2680 + 31.2*83.3 + 0.427*83.3^2 = 8.2 kN at 300 km/h, and
#  - a full-power balancing speed (9.28 MW at the wheel against that resistance) near 900 km/h, absurd
#    for a train whose top service speed is 320 km/h;
#  - 2.3 kWh/km mechanical (4.1 kWh/km electric with aux) at a 300 km/h cruise, while the paper's Figs. 3-5 show a few
#    hundred to a thousand kWh for 50-60 km journeys and TGV operators quote about 15-20 kWh per
#    train-km at 300 km/h.
# Read per km/h (B in N/(km/h), C in N/(km/h)^2, the form SNCF publishes Davis laws in, e.g.
# TGV Atlantique 2.5 kN + 32.5 N/(km/h) V + 0.519 N/(km/h)^2 V^2), they give 50.5 kN at 300 km/h:
# 14.0 kWh/km mechanical, 17.6 kWh/km electric with aux at a 300 km/h cruise, and a full-power
# balancing speed near 400 km/h. Decision: per km/h. Stored in SI:
#   B = 31.2 N/(km/h) * 3.6 = 112.32 N/(m/s);  C = 0.427 N/(km/h)^2 * 3.6^2 = 5.53392 N/(m/s)^2.
train_id: tgv_dasye
name: TGV Duplex Dasye (M+8R+M)
mass_kg: 424000             # about 385 t empty + passengers and luggage (synthetic load)
rotating_mass_factor: 1.04  # k_corr, paper eq. 1
length_m: 200.19
cars: 10
max_speed_kmh: 320
davis:
  a_n: 2680.0
  b_n_per_mps: 112.32
  c_n_per_mps2: 5.53392
traction:
  max_force_n: 220000.0      # starting tractive effort (synthetic, typical of a TGV Duplex)
  max_power_w: 9280000.0     # 9 280 kW at 25 kV (real)
electric_brake:
  max_force_n: 160000.0      # synthetic
  max_power_w: 7000000.0     # synthetic
pneumatic_brake:
  max_force_n: 250000.0      # synthetic: about 0.75 m/s^2 total service braking at 300 km/h
efficiency:
  traction: {a_per_w: 8.6e-9, b: 0.80}   # eta_T: 0.80 at 0 W, 0.88 at 9.28 MW (synthetic)
  recovery: {c_per_w: 1.0e-8, d: 0.75}   # eta_R: 0.75 at 0 W, 0.82 at 7 MW (synthetic)
aux_power_w: 450000.0        # comfort and cooling, assumed constant (synthetic)
curve_resistance_k_m: 0.65   # F_curve = m g k / R per car, paper eq. 4
