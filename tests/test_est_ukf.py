"""UKF oracles: weights, equality with the linear Kalman filter, covariance repair.

The filter tests run on both implementations: the numpy reference (ukf.py) and the
compiled kernels the estimator uses (ukf_kernel.py), so the oracle "UKF on a linear model =
linear Kalman filter" holds for exactly the sigma-point / update code of production."""

from __future__ import annotations

import numpy as np
import pytest

from dbc.errors import ConfigError
from ecu.estimation.ukf import UnscentedKalmanFilter, robust_cholesky, sigma_weights
from ecu.estimation.ukf_kernel import CompiledUnscentedKalmanFilter

Filter = type[UnscentedKalmanFilter]
FILTERS = pytest.mark.parametrize(
    "ukf_cls", [UnscentedKalmanFilter, CompiledUnscentedKalmanFilter], ids=["numpy", "compiled"])


def test_weights_for_seven_states_alpha_one() -> None:
    w = sigma_weights(7, alpha=1.0, beta=2.0, kappa=0.0)
    assert w.lam == 0.0
    assert w.wm[0] == 0.0
    assert w.wc[0] == pytest.approx(2.0, abs=1e-15)
    np.testing.assert_allclose(w.wm[1:], 1.0 / 14.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(w.wc[1:], 1.0 / 14.0, rtol=0, atol=1e-15)
    assert w.wm.sum() == pytest.approx(1.0, abs=1e-14)


@FILTERS
@pytest.mark.parametrize(("n", "alpha", "kappa"), [(3, 1e-3, 0.0), (7, 0.5, 0.0), (4, 1.0, 2.0)])
def test_mean_weights_sum_to_one_and_reproduce_mean_and_covariance(
        n: int, alpha: float, kappa: float, ukf_cls: Filter) -> None:
    w = sigma_weights(n, alpha, 2.0, kappa)
    assert w.wm.sum() == pytest.approx(1.0, abs=1e-9)
    rng = np.random.default_rng(1)
    A = rng.normal(size=(n, n))
    P = A @ A.T + n * np.eye(n)
    x = rng.normal(size=n)
    ukf = ukf_cls(x, P, alpha, 2.0, kappa)
    chi = ukf.sigma_points(x, P)
    mean = w.wm @ chi
    d = chi - mean
    # The unscented transform of the identity must return x and P; with alpha = 1e-3 the
    # centre weight is -1e6, so cancellation costs ~1e-10 of absolute accuracy.
    np.testing.assert_allclose(mean, x, atol=1e-8)
    np.testing.assert_allclose((d.T * w.wm) @ d, P, rtol=1e-6)


def test_invalid_scaling_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="n \\+ lambda"):
        sigma_weights(3, alpha=1.0, beta=2.0, kappa=-3.0)


def _linear_kf(x, P, F, Q, H, R, z):
    x = F @ x
    P = F @ P @ F.T + Q
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x = x + K @ (z - H @ x)
    P = P - K @ S @ K.T
    return x, P


@FILTERS
def test_ukf_equals_linear_kalman_filter_on_linear_model(ukf_cls: Filter) -> None:
    rng = np.random.default_rng(7)
    n, m = 7, 3
    F = np.eye(n) + 0.01 * rng.normal(size=(n, n))
    H = rng.normal(size=(m, n))
    Q = np.diag(rng.uniform(0.01, 0.1, n))
    R = np.diag(rng.uniform(0.05, 0.2, m))
    x0 = rng.normal(size=n)
    P0 = np.eye(n)
    ukf = ukf_cls(x0, P0, 1.0, 2.0, 0.0)
    x, P = x0.copy(), P0.copy()
    truth = rng.normal(size=n)
    for _ in range(200):
        truth = F @ truth + rng.multivariate_normal(np.zeros(n), Q)
        z = H @ truth + rng.multivariate_normal(np.zeros(m), R)
        x, P = _linear_kf(x, P, F, Q, H, R, z)
        ukf.predict(lambda X: X @ F.T, Q)
        ukf.update(z, lambda X: X @ H.T, R)
        np.testing.assert_allclose(ukf.x, x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(ukf.P, P, rtol=0, atol=1e-9)
    assert ukf.cholesky_repairs == 0


@FILTERS
def test_masked_update_equals_kalman_filter_on_the_present_rows(ukf_cls: Filter) -> None:
    rng = np.random.default_rng(3)
    n = 4
    H = rng.normal(size=(3, n))
    R = np.diag([0.1, 0.2, 0.3])
    ukf = ukf_cls(np.zeros(n), np.eye(n), 1.0, 2.0, 0.0)
    z = np.array([1.0, 2.0, 3.0])
    mask = np.array([True, False, True])
    res = ukf.update(z, lambda X: X @ H.T, R, mask=mask)
    Hm, Rm = H[mask], R[np.ix_(mask, mask)]
    S = Hm @ Hm.T + Rm
    K = Hm.T @ np.linalg.inv(S)
    np.testing.assert_allclose(ukf.x, K @ z[mask], atol=1e-12)
    assert res.nis == pytest.approx(float(z[mask] @ np.linalg.solve(S, z[mask])), rel=1e-12)


@FILTERS
def test_gate_drops_only_the_outlying_component(ukf_cls: Filter) -> None:
    n = 2
    ukf = ukf_cls(np.zeros(n), np.eye(n), 1.0, 2.0, 0.0)
    R = np.eye(2) * 0.01
    res = ukf.update(np.array([0.5, 100.0]), lambda X: X.copy(), R, gate=5.0)
    assert list(res.used) == [True, False]
    assert ukf.x[1] == 0.0  # the outlier component did not move its state
    assert ukf.x[0] == pytest.approx(0.5 / 1.01, rel=1e-12)


def test_robust_cholesky_repairs_an_indefinite_matrix() -> None:
    P = np.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3, -1
    L, repairs = robust_cholesky(P)
    assert repairs == 2
    assert np.all(np.isfinite(L))
    assert np.all(np.linalg.eigvalsh(L @ L.T) > 0.0)
    L2, repairs2 = robust_cholesky(np.diag([1.0, 0.0]))  # semidefinite: jitter suffices
    assert repairs2 == 1
    np.testing.assert_allclose(L2 @ L2.T, np.diag([1.0, 0.0]), atol=1e-6)


@FILTERS
def test_non_finite_model_output_keeps_last_good_state(ukf_cls: Filter) -> None:
    ukf = ukf_cls(np.ones(2), np.eye(2), 1.0, 2.0, 0.0)
    ukf.predict(lambda X: X * np.nan, np.eye(2))
    np.testing.assert_array_equal(ukf.x, np.ones(2))
    assert ukf.cholesky_repairs == 1


@FILTERS
def test_update_with_indefinite_innovation_covariance_uses_the_general_inverse(
        ukf_cls: Filter) -> None:
    # S = P + R = [[1.1, 2], [2, 1.1]] (eigenvalues 3.1, -0.9) is not positive definite, so
    # the Cholesky solve of the gain fails; the fallback must still give the Kalman formulas
    # K = P S⁻¹, P - K S Kᵀ.
    ukf = ukf_cls(np.zeros(2), np.eye(2), 1.0, 2.0, 0.0)
    R = np.array([[0.1, 2.0], [2.0, 0.1]])
    z = np.array([1.0, 2.0])
    res = ukf.update(z, lambda X: X.copy(), R)
    S = np.eye(2) + R
    K = np.linalg.inv(S)
    np.testing.assert_allclose(res.innovation_cov, S, atol=1e-12)
    np.testing.assert_allclose(ukf.x, K @ z, rtol=1e-12)
    np.testing.assert_allclose(ukf.P, np.eye(2) - K @ S @ K.T, rtol=1e-12, atol=1e-12)
    assert res.nis == pytest.approx(float(z @ np.linalg.solve(S, z)), rel=1e-12)
