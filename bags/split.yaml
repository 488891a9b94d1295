# The bundled runs (bags/runs/, made by `train-advisory generate-runs` from bags/generator.yaml): which
# calibrate fits on (identification), which it only checks (validation), and which are unlike the
# fitted runs and help choose the effects, never fitted (extrapolation). Identification: every
# journey and driver style of the timetable drivers, all towards increasing chainage; validation:
# one run of each journey, and one in the other direction (r11); extrapolation: the eco-driver
# following the project's own plan (r12) and a return run (r13).
identification: [r01_bes_bel_sporty, r02_bes_bel_steady, r03_bes_bel_coaster, r04_vil_bes_sporty,
                 r05_vil_bes_relaxed, r06_vil_bel_steady, r07_bes_bel_relaxed]
validation: [r08_vil_bel_coaster, r09_vil_bes_steady, r10_bes_bel_sporty, r11_bel_vil_steady]
extrapolation: [r12_bes_bel_eco, r13_bel_bes_sporty]
