# CMA-ES hyper-parameters of `train-advisory optimize` (train_advisory.planning.optimizer.OptimizerSettings).
# Chosen with benchmarks/bench_optimizer.py on the default journey and the whole line (2 cores);
# see README "Optimiser" for the measurements behind them.
#
# Each stage searches a deviation Δu around the best command so far; block_segments segments
# share one variable (coarse to fine); diagonal = separable CMA-ES for the high-dimensional stage.
popsize: null          # CMA-ES default 4 + 3 ln(n)
tol_sigma: 0.001       # a stage ends when its step size falls under this
time_budget_s: null    # no wall-clock cap for planning (the replanner sets its own)
seed: 1
stages:
  - {block_segments: 10, sigma0: 0.05, diagonal: false, max_iterations: 300}
  - {block_segments: 2, sigma0: 0.03, diagonal: true, max_iterations: 200}
# Driveable plans (planning/phases.py): CMA-ES over the phase switching points and the hold/brake
# levels, so that the plan changes kind (power, hold, coast, brake) at most max_changes_per_min
# times a minute on average and at most max_short_share of its phases last under min_phase_s (the
# final stop exempt). Remove the section for the free command (the stages above, as in the paper).
# reference_start (coarse | medium | fine | auto | null): a fresh plan starts that search from the
# independent reference DP's run under the same rule on this grid (planning/reference/; about a
# second on the coarse grid), and the free stages above run only when that gives no feasible
# driveable command; auto: the finest grid whose DP has at most 8e5 transitions (a metro leg: fine,
# a regional run: medium, a high-speed journey: coarse); null: the free stages first, then the
# search from their command and from the feasible start. restarts: searches from each start (other seeds). stall_iterations: a search
# also ends when its best feasible energy has not fallen by 0.01 % in that many iterations (null: off).
driveability: {min_phase_s: 10.0, max_short_share: 0.1, max_changes_per_min: 1.0, max_iterations: 150, restarts: 2,
               stall_iterations: 40, reference_start: auto}
