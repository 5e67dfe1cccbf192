"""The float / compact hot paths of the estimator against the array formulations they
replace (benchmarks/estimation_step.py, docs/estimation-performance.md): the excitation
classifier against np.where on the thresholds, the cornering RLS against its matrix form,
BayesMu.update_rows against BayesMu.update, HypothesisCurves.wheel_loglik against predict +
gaussian_loglik and lateral_pair_loglik against its fancy-index form. The golden vectors
(test_est_golden.py) check the whole step; these pin each part on inputs the DLC replay does
not reach (NaN, all boundaries, indefinite data)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ecu.estimation.bayes import BayesMu, gaussian_loglik
from ecu.estimation.cornering import CorneringInputs, CorneringStiffnessRls
from ecu.estimation.excitation import ExcitationClassifier
from ecu.estimation.friction_data import HypothesisCurves, load_friction_model
from ecu.estimation.params import load_estimation_params

P = load_estimation_params()
TUN = P.friction


def _reference_classifier(kappa: np.ndarray, rho: np.ndarray, n_steps: int
                          ) -> list[list[int]]:
    """The array formulation: raw class per margin, np.where chain, dwell in int64."""
    def raw(margin: float) -> np.ndarray:
        lo = 1.0 + margin
        none = (kappa_k < TUN.slip_none * lo) | (rho_k < TUN.force_none * lo)
        large = (kappa_k >= TUN.slip_large * lo) | (rho_k >= TUN.force_large * lo)
        return np.where(large, 2, np.where(none, 0, 1))

    state = np.zeros(4, dtype=int)
    cand = state.copy()
    since = np.zeros(4, dtype=np.int64)
    dwell_ns = round(TUN.dwell * 1e9)
    out = []
    for k in range(n_steps):
        now = (k + 1) * 10_000_000
        kappa_k, rho_k = kappa[k], rho[k]
        up, down = raw(+TUN.hysteresis), raw(-TUN.hysteresis)
        target = np.where(up > state, up, np.where(down < state, down, state))
        target[~(np.isfinite(kappa_k) & np.isfinite(rho_k))] = 0
        changed = target != cand
        cand = np.where(changed, target, cand)
        since = np.where(changed, now, since)
        state = np.where((now - since) >= dwell_ns, cand, state)
        out.append(state.tolist())
    return out


def test_classifier_matches_the_array_formulation() -> None:
    rng = np.random.default_rng(11)
    n = 3000
    # Slow random walks across all three classes, values exactly on every boundary, and
    # non-finite samples.
    kappa = np.abs(np.cumsum(rng.normal(0.0, 0.004, (n, 4)), axis=0)) % 0.15
    rho = np.abs(np.cumsum(rng.normal(0.0, 0.03, (n, 4)), axis=0)) % 1.0
    h = TUN.hysteresis
    edges = [TUN.slip_none, TUN.slip_large]
    for j, e in enumerate(edges * 2):
        kappa[100 + 40 * j: 120 + 40 * j, j % 4] = e * (1.0 + (h if j < 2 else -h))
    kappa[500:505, 1] = np.nan
    rho[700:703, 2] = np.inf
    c = ExcitationClassifier(TUN)
    got = [c.step(kappa[k], rho[k], (k + 1) * 10_000_000) for k in range(n)]
    ref = _reference_classifier(kappa, rho, n)
    assert got == ref
    assert {v for row in ref for v in row} == {0, 1, 2}  # every class visited


def test_cornering_rls_matches_the_matrix_form() -> None:
    v = P.vehicle
    rls = CorneringStiffnessRls(v, P.cornering)
    rng = np.random.default_rng(3)
    theta = np.ones(2)
    Pm = np.eye(2) * P.cornering.initial_std_compliance ** 2
    trace0 = float(np.trace(Pm))
    c_nom = np.array([v.front_axle_cornering_stiffness, v.rear_axle_cornering_stiffness])
    y_pos = np.array([v.track_front, -v.track_front, v.track_rear, -v.track_rear]) / 2.0
    tau = 1.0 / (2.0 * np.pi * P.cornering.filter_cutoff)
    s1 = s2 = None
    hist: list[np.ndarray] = []
    dt, n_upd = 0.01, 0
    for k in range(1500):
        t = k * dt
        ay = 4.0 * math.sin(2 * math.pi * 0.4 * t) + rng.normal(0.0, 0.05)
        r = 0.3 * math.sin(2 * math.pi * 0.4 * t - 0.3) + rng.normal(0.0, 0.002)
        delta = 0.03 * math.sin(2 * math.pi * 0.4 * t + 0.1)
        fx = rng.normal(300.0, 50.0, 4)
        inp = CorneringInputs(ay=ay, yaw_rate=r, delta=delta, vx=20.0, fx=fx.tolist())
        updated = rls.step(inp, dt)
        # The matrix form (the code before the float rewrite).
        cd = np.cos(delta)
        mzx = -float(y_pos[:2] @ fx[:2]) * cd - float(y_pos[2:] @ fx[2:])
        raw = np.array([ay, r, delta, v.wheelbase * r / 20.0, mzx,
                        float(fx[0] + fx[1]) * np.sin(delta)])
        if s1 is None:
            s1, s2 = raw.copy(), raw.copy()
        a = 1.0 - np.exp(-dt / tau)
        s1 = s1 + a * (raw - s1)
        s2 = s2 + a * (s1 - s2)
        hist.append(s2.copy())
        ref_updated = False
        if len(hist) >= 3:
            f_prev, f_mid, f_now = hist[-3], hist[-2], hist[-1]
            hist.pop(0)
            yaw_acc = (f_now[1] - f_prev[1]) / (2.0 * dt)
            ay_m, _, d_m, lr_v, mz, fxs = f_mid
            if P.cornering.lateral_accel_min <= abs(ay_m) <= P.cornering.lateral_accel_max:
                L = v.wheelbase
                fyf = ((v.cg_to_rear_axle * v.mass * ay_m + v.yaw_inertia * yaw_acc - mz) / L
                       - fxs) / np.cos(d_m)
                fyr = (v.cg_to_front_axle * v.mass * ay_m - v.yaw_inertia * yaw_acc + mz) / L
                sig = P.cornering.regression_noise
                phi = np.array([fyf / c_nom[0], -fyr / c_nom[1]]) / sig
                y = (d_m - lr_v) / sig
                lam = P.cornering.forgetting
                Pphi = Pm @ phi
                kk = Pphi / (lam + phi @ Pphi)
                theta = theta + kk * (y - phi @ theta)
                Pm = (Pm - np.outer(kk, Pphi)) / lam
                Pm = 0.5 * (Pm + Pm.T)
                tr = Pm[0, 0] + Pm[1, 1]
                if tr > trace0:
                    Pm *= trace0 / tr
                ref_updated = True
        assert updated == ref_updated
        n_upd += updated
        # Same operations up to the dot products' rounding (BLAS vs explicit sums).
        np.testing.assert_allclose(rls.theta, theta, rtol=1e-12, atol=0.0)
        np.testing.assert_allclose(rls.P, Pm, rtol=1e-10, atol=1e-15 * trace0)
    assert n_upd > 500


@pytest.mark.parametrize("active", [
    [0, 6], [1, 3, 4, 5, 7], list(range(8)), [2],
])
def test_bayes_update_rows_is_update_on_the_active_groups(active: list[int]) -> None:
    mu = np.linspace(0.1, 1.0, 19)
    rng = np.random.default_rng(len(active))
    full, rows = BayesMu(mu, 0.98, 1e-3, n_groups=8), BayesMu(mu, 0.98, 1e-3, n_groups=8)
    mask = np.zeros(8, dtype=bool)
    mask[active] = True
    for k in range(60):
        ll = -rng.uniform(0.0, 40.0, (8, 19))
        if k % 17 == 5:  # a non-finite row keeps its belief in both
            ll[active[0], 3] = np.nan if k % 2 else -np.inf
        full.update(ll, mask)
        rows.update_rows(list(active), ll[active].copy())
        np.testing.assert_array_equal(rows.log_post, full.log_post)
        np.testing.assert_array_equal(rows.posterior, full.posterior)
    assert not np.allclose(full.posterior, full.posterior[[0]])  # the groups moved apart


_SHIPPED_MODEL = Path(__file__).resolve().parents[1] / "ecu" / "data" / "grnn_pac2002_v1.npz"


def _curves() -> HypothesisCurves:
    return load_friction_model(_SHIPPED_MODEL).curves


def _reference_pair(c: HypothesisCurves, y_front: float, y_rear: float, d_alpha: float,
                    fz_front: float, fz_rear: float, sigma: float) -> np.ndarray:
    """lateral_pair_loglik as it was before est5perf (fancy index over both axles)."""
    w = np.interp((fz_front, fz_rear), c.loads, np.arange(c.loads.size, dtype=float))
    i0 = np.minimum(w.astype(int), c.loads.size - 1)
    i1 = np.minimum(i0 + 1, c.loads.size - 1)
    fr = w - i0
    lat = np.stack([c.by, c.cy, c.dy])
    p = lat[:, :, i0] * (1.0 - fr) + lat[:, :, i1] * fr
    bf, cf, df = p[0, :, 0], p[1, :, 0], p[2, :, 0]
    br, cr, dr = p[0, :, 1], p[1, :, 1], p[2, :, 1]
    ratio = np.clip(y_rear / dr, -1.0, 1.0)
    excess = np.maximum(abs(y_rear) - dr, 0.0)
    x_r = np.tan(np.arcsin(ratio) / cr) / br
    pred = df * np.sin(cf * np.arctan(bf * (x_r + d_alpha)))
    r = (y_front - pred) / sigma
    e = excess / sigma
    return np.asarray(-0.5 * (r * r + e * e))


def pair_cases(c: HypothesisCurves, seed: int) -> list[tuple[float, ...]]:
    """(y_front, y_rear, d_alpha, fz_front, fz_rear): forces below and beyond every
    hypothesis' peak, loads off and on the grid ends, NaN forces (also
    test_est_kernel_friction.py)."""
    rng = np.random.default_rng(seed)
    cases = [(float(rng.uniform(-1.3, 1.3)), float(rng.uniform(-1.3, 1.3)),
              float(rng.uniform(-0.1, 0.1)), float(rng.uniform(500.0, 9000.0)),
              float(rng.uniform(500.0, 9000.0))) for _ in range(400)]
    cases += [(0.4, 0.35, 0.01, float(c.loads[0]), float(c.loads[-1])),
              (0.4, 1.2, -0.02, float(c.loads[-1]) * 2.0, 1.0),
              (0.4, math.nan, 0.0, 4000.0, 4000.0), (math.nan, 0.3, 0.0, 4000.0, 4000.0)]
    return cases


def test_lateral_pair_loglik_is_the_fancy_index_form() -> None:
    """Bitwise, on forces below and beyond every hypothesis' peak, loads off and on the
    grid ends, and a NaN force (which must stay NaN, not be skipped as 'no excess')."""
    c = _curves()
    cases = pair_cases(c, 11)
    n_excess = 0
    for yf, yr, da, ff, fr in cases:
        got = c.lateral_pair_loglik(yf, yr, da, ff, fr, 0.05)
        want = _reference_pair(c, yf, yr, da, ff, fr, 0.05)
        assert np.array_equal(got, want, equal_nan=True), (yf, yr, da, ff, fr)
        n_excess += bool(abs(yr) > float(np.min(c.dy)))
    assert n_excess > 50  # the excess branch was exercised


def test_wheel_loglik_is_predict_then_gaussian_loglik() -> None:
    """Bitwise for 1-4 wheels, signed slips and angles, loads off the grid, NaN inputs."""
    c = _curves()
    rng = np.random.default_rng(12)
    for trial in range(300):
        k = 1 + trial % 4
        slip = rng.uniform(-0.3, 0.3, k)
        tan_a = rng.uniform(-0.3, 0.3, k)
        fz = rng.uniform(300.0, 9000.0, k)
        yx, yy = rng.uniform(0.0, 1.2, k), rng.uniform(0.0, 1.2, k)
        sig_y = rng.uniform(0.02, 0.2, k)
        if trial % 50 == 7:
            slip[0] = math.nan
        px, py = c.predict(slip, tan_a, fz)
        want = gaussian_loglik(yx, yy, px, py, 0.05, sig_y)
        got = c.wheel_loglik(slip.tolist(), tan_a.tolist(), fz.tolist(), yx.tolist(),
                             yy.tolist(), 0.05, sig_y.tolist())
        assert got.shape == (k, c.mu.size)
        assert np.array_equal(got, want, equal_nan=True), trial
