# CMA-ES hyper-parameters of `train-advisory optimize` (train_advisory.optimizer.OptimizerSettings).
# Chosen with benchmarks/bench_optimizer.py on the default journey and the whole line (2 cores);
# see README "Optimiser" for the measurements behind them.
#
# Each phase searches a deviation Δu around the best command so far; block_segments segments
# share one variable (coarse to fine); diagonal = separable CMA-ES for the high-dimensional phase.
popsize: null          # CMA-ES default 4 + 3 ln(n)
tol_sigma: 0.001       # a phase ends when its step size falls under this
time_budget_s: null    # no wall-clock cap for planning (the replanner sets its own)
seed: 1
phases:
  - {block_segments: 10, sigma0: 0.05, diagonal: false, max_iterations: 300}
  - {block_segments: 2, sigma0: 0.03, diagonal: true, max_iterations: 200}
