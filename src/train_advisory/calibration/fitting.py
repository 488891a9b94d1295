"""Bounded nonlinear least squares for calibration: scipy's trust-region reflective method, with the
parameters' covariance from the Jacobian at the optimum.

Calibration problems here are small (8-12 parameters), smooth almost everywhere and cheap to
evaluate (a few ms), with a residual vector of a few thousand samples: a Gauss-Newton type method
with a finite-difference Jacobian converges in tens of evaluations where a derivative-free search
(CMA-ES, used by the paper for the command) needs thousands. Parameters are in scaled units
(``x ~ 1`` is a plausible change) so one finite-difference step fits all of them.

``scipy.optimize.least_squares(method="trf")`` replaced a hand-written Levenberg-Marquardt with
projected steps: projecting a step on the box stalls when a bound is active (on Rosenbrock with
``x1 <= 0.5``, from (-1.2, 1), the projected LM ran out of its 40 iterations, not converged, at a
cost 0.250085 against the optimum's 0.25; trf converges to (0.5, 0.25):
``tests/calibration/test_fitting.py``), and it gave no covariance. Trust-region reflective keeps
the iterates strictly inside the box, scales the step near an active bound, and reports which
bounds are active at the solution.

Covariance (:meth:`FitResult.covariance`): ``s^2 (J^T J)^-1`` at the optimum, ``J`` the Jacobian of
the whole residual (the regularisation rows included: with them it is the covariance of the
regularised estimate, finite for a base parameter the data hardly see) and ``s^2`` the
residual variance per independent sample; the inverse is a pseudo-inverse (singular values below
``rcond`` of the largest dropped), as in ``scipy.optimize.curve_fit``, except that a parameter with
a part in a dropped direction gets an infinite variance: the data do not determine it (a cap that
never bites, a column of zeros), and 0 would read as perfectly known.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares as _scipy_least_squares
from threadpoolctl import ThreadpoolController

_blas = None


def _one_blas_thread():
    """A context with BLAS/LAPACK on one thread (threadpoolctl): the trust-region step takes an SVD
    of the tall Jacobian (thousands of rows, 8-12 columns) every iteration, which OpenBLAS splits
    over its threads; on the project's 2-core machines, beside the residual's own compiled loop,
    that SVD took 50-90 ms instead of 2 ms, and a whole calibration 53 s instead of 16 s."""
    global _blas
    if _blas is None:
        _blas = ThreadpoolController()
    return _blas.limit(limits=1, user_api="blas")


@dataclass(frozen=True)
class FitResult:
    x: np.ndarray
    cost: float               # sum of squared residuals at x
    iterations: int           # trust-region iterations (scipy's njev: one Jacobian each)
    evaluations: int          # residual evaluations, the finite-difference Jacobian's included
    converged: bool           # a tolerance was met (not the evaluation limit)
    jac: np.ndarray           # d residual / dx at x, (m, n)
    residual: np.ndarray      # at x, (m,)
    active: np.ndarray        # per parameter: -1 at its lower bound, +1 at its upper, 0 inside
    message: str = ""

    def covariance(self, residual_variance: float | None = None, rcond: float = 1e-10) -> np.ndarray:
        """Covariance of x: ``s^2 (J^T J)^+``; ``s^2`` is ``residual_variance`` when given, else
        ``cost / (m - n)`` (independent residuals of equal variance). An undetermined parameter:
        infinite variance, NaN covariances."""
        m, n = self.jac.shape
        s2 = residual_variance if residual_variance is not None else self.cost / max(m - n, 1)
        with _one_blas_thread():
            _, sv, vt = np.linalg.svd(self.jac, full_matrices=m < n)
        sv = np.concatenate([sv, np.zeros(n - sv.size)])   # m < n: the missing directions are singular
        keep = sv > rcond * (sv[0] if sv.size else 0.0)
        cov = s2 * ((vt[keep].T / sv[keep] ** 2) @ vt[keep])
        blind = np.any(np.abs(vt[~keep]) > 1e-8, axis=0)
        cov[blind, :] = np.nan
        cov[:, blind] = np.nan
        cov[blind, blind] = np.inf
        return cov


def standard_deviations(cov: np.ndarray) -> np.ndarray:
    """sqrt of the variances (inf for an undetermined parameter)."""
    return np.sqrt(np.maximum(np.diag(cov), 0.0))


def correlation(cov: np.ndarray) -> np.ndarray:
    """The correlation matrix of ``cov``; NaN in the row and column of an undetermined parameter
    (infinite variance), 0 where a variance is 0."""
    sd = standard_deviations(cov)
    finite = np.isfinite(sd)
    scale = np.where((sd > 0) & finite, sd, 1.0)
    with np.errstate(invalid="ignore"):
        rho = np.clip(cov / np.outer(scale, scale), -1.0, 1.0)
    rho[sd == 0, :] = 0.0
    rho[:, sd == 0] = 0.0
    rho[~finite, :] = np.nan
    rho[:, ~finite] = np.nan
    np.fill_diagonal(rho, np.where(finite, np.where(sd > 0, 1.0, 0.0), np.nan))
    return rho


def least_squares(fun: Callable[[np.ndarray], np.ndarray], x0, lower, upper, *, max_iter: int = 40,
                  diff_step: float = 1e-3, tol: float = 1e-9) -> FitResult:
    """Minimise ``|fun(x)|^2`` for ``lower <= x <= upper`` (scipy's trust-region reflective).

    ``max_iter`` bounds the residual evaluations outside the Jacobian (scipy's ``max_nfev``: one
    per trust-region iteration, more when a step is rejected); ``diff_step`` is the forward
    finite-difference step at ``|x| <= 1``; ``tol`` is the relative decrease of the cost and the
    relative step below which the fit has converged (scipy's ``ftol`` and ``xtol``)."""
    lower = np.asarray(lower, float)
    upper = np.asarray(upper, float)
    # trf keeps its iterates strictly inside the box: start a hair inside
    span = upper - lower
    x0 = np.clip(np.asarray(x0, float), lower + 1e-10 * span, upper - 1e-10 * span)
    evaluations = 0

    def counted(x):
        nonlocal evaluations
        evaluations += 1
        return np.asarray(fun(x), float)

    with _one_blas_thread():
        res = _scipy_least_squares(counted, x0, bounds=(lower, upper), method="trf", jac="2-point",
                                   diff_step=diff_step, x_scale=1.0, ftol=tol, xtol=tol, gtol=tol * 1e-2,
                                   max_nfev=max_iter)
    r = res.fun
    return FitResult(x=res.x, cost=float(r @ r), iterations=int(res.njev or res.nfev), evaluations=evaluations,
                     converged=bool(res.status > 0), jac=np.asarray(res.jac, float), residual=r,
                     active=np.asarray(res.active_mask, int), message=str(res.message))
