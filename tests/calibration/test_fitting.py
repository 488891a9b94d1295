"""The calibration's least-squares fitter (scipy's trust-region reflective) and its covariance."""

from __future__ import annotations

import numpy as np
import pytest

from train_advisory.calibration.fitting import correlation, least_squares, standard_deviations


def rosenbrock(x):
    return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


@pytest.mark.parametrize("lower, upper, x0, optimum", [
    ([-2.0, -2.0], [0.5, 2.0], [-1.2, 1.0], [0.5, 0.25]),     # x1 <= 0.5 active
    ([1.2, -2.0], [3.0, 3.0], [2.0, 2.0], [1.2, 1.44]),       # x1 >= 1.2 active
    ([-2.0, -2.0], [2.0, 2.0], [-1.2, 1.0], [1.0, 1.0]),      # inside: the free optimum
])
def test_bounded_rosenbrock_converges(lower, upper, x0, optimum):
    # the hand-written projected Levenberg-Marquardt this replaced stopped at its 40 iterations,
    # not converged, on the first two (cost 0.250085 for 0.25, 0.040006 for 0.04)
    fit = least_squares(rosenbrock, x0, lower, upper, max_iter=40)
    assert fit.converged, fit.message
    assert fit.x == pytest.approx(optimum, abs=1e-6)
    assert fit.cost == pytest.approx(float(np.sum(rosenbrock(np.array(optimum)) ** 2)), abs=1e-10)
    assert np.all(fit.x >= np.array(lower)) and np.all(fit.x <= np.array(upper))
    at_bound = [i for i in range(2) if optimum[i] in (lower[i], upper[i])]
    assert [i for i in range(2) if fit.active[i] != 0] == at_bound


def test_standard_deviations_are_those_of_linear_least_squares():
    """y = a + b t + noise: the fitted std of a and b are the textbook s sqrt((X^T X)^-1)."""
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 10.0, 200)
    y = 2.0 + 0.5 * t + rng.normal(0.0, 0.3, t.size)
    fit = least_squares(lambda x: x[0] + x[1] * t - y, [0.0, 0.0], [-10.0, -10.0], [10.0, 10.0])
    assert fit.converged
    X = np.column_stack([np.ones_like(t), t])
    coef, rss, *_ = np.linalg.lstsq(X, y, rcond=None)
    s2 = float(rss[0]) / (t.size - 2)
    cov = s2 * np.linalg.inv(X.T @ X)
    assert fit.x == pytest.approx(coef, rel=1e-6)
    sd = standard_deviations(fit.covariance())
    assert sd == pytest.approx(np.sqrt(np.diag(cov)), rel=1e-4)
    # closed form for the slope: s / sqrt(sum (t - mean t)^2)
    assert sd[1] == pytest.approx(np.sqrt(s2 / np.sum((t - t.mean()) ** 2)), rel=1e-4)
    # intercept and slope trade (t > 0): rho = -mean(t) / sqrt(mean(t^2))
    rho = correlation(fit.covariance())
    assert rho[0, 1] == pytest.approx(-t.mean() / np.sqrt(np.mean(t ** 2)), rel=1e-4)
    # a given residual variance scales it
    assert standard_deviations(fit.covariance(4 * s2)) == pytest.approx(2 * sd, rel=1e-9)


def test_a_parameter_the_data_do_not_see_is_undetermined_not_perfectly_known():
    t = np.linspace(0.0, 1.0, 50)
    y = 2.0 * t + np.random.default_rng(1).normal(0.0, 0.01, t.size)
    fit = least_squares(lambda x: x[0] * t - y, [0.0, 0.0], [-5.0, -5.0], [5.0, 5.0])   # x[1] not used
    sd = standard_deviations(fit.covariance())
    assert np.isfinite(sd[0]) and sd[0] > 0 and sd[1] == np.inf
    rho = correlation(fit.covariance())
    assert rho[0, 0] == 1.0 and np.isnan(rho[0, 1]) and np.isnan(rho[1, 1])
