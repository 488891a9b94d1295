"""Bounded nonlinear least squares (Levenberg-Marquardt), for calibration.

Calibration problems here are small (8-12 parameters), smooth almost everywhere and cheap to
evaluate (a few ms), with a residual vector of a few thousand samples: a Gauss-Newton method with
a finite-difference Jacobian converges in tens of evaluations where a derivative-free search (CMA-ES,
used by the paper for the command) needs thousands. Parameters are in scaled units (``x ~ 1`` is a
plausible change) so one finite-difference step fits all of them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FitResult:
    x: np.ndarray
    cost: float               # sum of squared residuals at x
    iterations: int
    evaluations: int
    converged: bool


def least_squares(fun: Callable[[np.ndarray], np.ndarray], x0, lower, upper, *, max_iter: int = 40,
                  diff_step: float = 1e-3, tol: float = 1e-9) -> FitResult:
    """Minimise ``|fun(x)|^2`` for ``lower <= x <= upper`` (Levenberg-Marquardt, projected steps)."""
    lower = np.asarray(lower, float)
    upper = np.asarray(upper, float)
    x = np.clip(np.asarray(x0, float), lower, upper)
    r = fun(x)
    cost = float(r @ r)
    evals = 1
    mu = 1e-3
    converged = False
    it = 0
    while it < max_iter:
        it += 1
        jac = np.empty((len(r), len(x)))
        for j in range(len(x)):
            h = diff_step if x[j] + diff_step <= upper[j] else -diff_step
            xj = x.copy()
            xj[j] += h
            jac[:, j] = (fun(xj) - r) / h
            evals += 1
        g = jac.T @ r
        hess = jac.T @ jac
        damp = np.maximum(np.diag(hess), 1e-12)
        improved = False
        for _ in range(12):
            step = np.linalg.solve(hess + mu * np.diag(damp), -g)
            x_new = np.clip(x + step, lower, upper)
            r_new = fun(x_new)
            evals += 1
            c_new = float(r_new @ r_new)
            if c_new < cost:
                improved = True
                break
            mu *= 4.0
        if not improved:
            converged = True  # no descent direction left at this resolution
            break
        decrease = cost - c_new
        moved = float(np.max(np.abs(x_new - x)))
        x, r, cost = x_new, r_new, c_new
        mu = max(mu / 3.0, 1e-9)
        if decrease <= tol * max(cost, 1e-30) or moved < 1e-7:
            converged = True
            break
    return FitResult(x=x, cost=cost, iterations=it, evaluations=evals, converged=converged)
