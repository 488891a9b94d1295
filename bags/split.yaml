# The bundled runs (bags/runs/, made by bags/run_generator.py from bags/generator.yaml): which
# calibrate fits on and which it only checks. Every journey and driver style is in identification;
# validation has one run of each journey.
identification: [r01_bes_bel_sporty, r02_bes_bel_steady, r03_bes_bel_coaster, r04_vil_bes_sporty,
                 r05_vil_bes_relaxed, r06_vil_bel_steady, r07_bes_bel_relaxed]
validation: [r08_vil_bel_coaster, r09_vil_bes_steady, r10_bes_bel_sporty]
