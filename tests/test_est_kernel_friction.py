"""The compiled Bayes step of the friction layer (ecu/estimation/friction_kernel.py) against
its numpy reference: HypothesisCurves.wheel_loglik / lateral_pair_loglik, and the whole
branch (likelihoods, group sums, axle pair, BayesMu recursion, posterior means) against
FrictionEstimator._bayes_reference, state carried over hundreds of steps.

Not bitwise: exp, log, atan, asin, tan of the C library (the kernel) and of numpy's AVX-512
loops round differently by ≤ 1 ulp, and the posterior mean is a sequential dot product where
numpy calls BLAS. Tolerance 1e-12 relative — of the largest magnitude of the row for
log-likelihoods (a log-likelihood near 0 is a difference of nearly equal forces, whose own
relative rounding says nothing), elementwise for posteriors and posterior means."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from test_est_float_paths import pair_cases

from ecu.estimation import friction_kernel as fk
from ecu.estimation.friction import AxlePair, FrictionEstimator, FrictionInputs
from ecu.estimation.friction_data import FrictionModel, load_friction_model
from ecu.estimation.params import load_estimation_params

TUN = load_estimation_params().friction
_SHIPPED_MODEL = Path(__file__).resolve().parents[1] / "ecu" / "data" / "grnn_pac2002_v1.npz"
REL = 1e-12


@pytest.fixture(scope="module")
def model() -> FrictionModel:
    return load_friction_model(_SHIPPED_MODEL)


def _row_rel(got: np.ndarray, want: np.ndarray) -> float:
    """Largest |got − want| per row over the row's largest |want|; NaN where want is NaN
    must be NaN in got (else inf)."""
    got, want = np.atleast_2d(got), np.atleast_2d(want)
    if not np.array_equal(np.isnan(got), np.isnan(want)):
        return math.inf
    worst = 0.0
    for g, w in zip(got, want, strict=True):
        ok = ~np.isnan(w)
        if ok.any():
            scale = max(float(np.max(np.abs(w[ok]))), 1e-300)
            worst = max(worst, float(np.max(np.abs(g[ok] - w[ok]))) / scale)
    return worst


def _curve_args(fe: FrictionEstimator) -> tuple[np.ndarray, ...]:
    return fe._k_curves


def _wheel_cases(rng: np.random.Generator, c_loads: np.ndarray) -> list[np.ndarray]:
    """(k, 6) rows: 1-4 wheels, signed slips/angles, loads off both grid ends and on grid
    points, forces beyond every hypothesis' peak, NaN rows."""
    cases = []
    for trial in range(400):
        k = 1 + trial % 4
        win = np.column_stack([
            rng.uniform(-0.3, 0.3, k), rng.uniform(-0.3, 0.3, k),
            rng.uniform(300.0, 9000.0, k), rng.uniform(0.0, 1.6, k), rng.uniform(0.0, 1.6, k),
            rng.uniform(0.02, 0.2, k)])
        if trial % 7 == 3:
            win[0, fk.W_FZ] = float(c_loads[trial % c_loads.size])  # exactly a grid point
        if trial % 50 == 7:
            win[-1, trial % 6] = math.nan
        cases.append(np.ascontiguousarray(win))
    return cases


def test_wheel_loglik_kernel_matches_the_reference(model: FrictionModel) -> None:
    c = model.curves
    fe = FrictionEstimator(model, TUN)
    by_load, loads, load_index, g_bc = _curve_args(fe)
    worst = 0.0
    for win in _wheel_cases(np.random.default_rng(21), c.loads):
        want = c.wheel_loglik(*(win[:, j].tolist() for j in range(5)), 0.04,
                              win[:, fk.W_SIGMA_Y].tolist())
        got = np.full((win.shape[0], c.mu.size), -1.0)
        fk.wheel_loglik(win, 0.04, by_load, loads, load_index, g_bc, got)
        worst = max(worst, _row_rel(got, want))
    assert worst <= REL, worst


def test_pair_loglik_kernel_matches_the_reference(model: FrictionModel) -> None:
    c = model.curves
    fe = FrictionEstimator(model, TUN)
    by_load, loads, load_index, _ = _curve_args(fe)
    worst, n_excess = 0.0, 0
    for yf, yr, da, ff, fr in pair_cases(c, 22):
        want = c.lateral_pair_loglik(yf, yr, da, ff, fr, TUN.pair_noise)
        got = np.full(c.mu.size, -1.0)
        fk.pair_loglik(np.array([yf, yr, da, ff, fr, TUN.pair_noise]), by_load, loads,
                       load_index, got)
        worst = max(worst, _row_rel(got, want))
        n_excess += bool(abs(yr) > float(np.min(c.dy)))
    assert worst <= REL, worst
    assert n_excess > 50  # the over-peak branch was exercised


def test_bayes_step_kernel_matches_the_reference_over_a_sequence(model: FrictionModel) -> None:
    """Two estimators with the same state, one per path, fed the same Bayes inputs for 600
    steps: every set of large-class wheels, pair on / off / over the peak, NaN rows and
    likelihoods so sharp that the posterior hits the floor."""
    ref = FrictionEstimator(model, TUN, compiled=False)
    ker = FrictionEstimator(model, TUN)
    rng = np.random.default_rng(23)
    patterns = [list(r) for n in range(1, 5) for r in itertools.combinations(range(4), n)]
    worst_post = worst_log = worst_mmse = 0.0
    n_nan = n_floor = 0
    for step in range(600):
        rows = patterns[step % len(patterns)]
        k = len(rows)
        mu_true = 0.3 + 0.6 * (step // 150 % 2)  # a road change: the floor gets revived
        slip = rng.uniform(-0.15, 0.15, k)
        tan_a = rng.uniform(-0.15, 0.15, k)
        fz = rng.uniform(1500.0, 7000.0, k)
        fxa = np.minimum(np.abs(slip) * 12.0, mu_true) + rng.normal(0.0, 0.02, k)
        fya = np.minimum(np.abs(tan_a) * 10.0, mu_true) + rng.normal(0.0, 0.02, k)
        sig_y = rng.uniform(0.05, 0.3, k)
        if step % 41 == 5:
            fxa[0] = math.nan
            n_nan += 1
        if step % 29 == 11:
            fya[-1] = 5.0  # far beyond every hypothesis: floor on most of them
        pair = None
        if step % 3 != 0:
            pair = AxlePair(y_front=float(rng.uniform(-1.3, 1.3)),
                            y_rear=float(rng.uniform(-1.3, 1.3)),
                            d_alpha=float(rng.uniform(-0.05, 0.05)),
                            fz_front=float(rng.uniform(2500.0, 6500.0)),
                            fz_rear=float(rng.uniform(2500.0, 6500.0)))
        args = (rows, slip.tolist(), tan_a.tolist(), fz.tolist(), fxa.tolist(), fya.tolist(),
                sig_y.tolist(), pair)
        want = ref._bayes_reference(*args)
        got = ker._bayes_compiled(*args)
        active = [g for g in range(8) if ref._bayes_plan(tuple(rows))[0].count(g)]
        worst_post = max(worst_post, float(np.max(
            np.abs(ker.bayes._post - ref.bayes._post) / ref.bayes._post)))
        worst_log = max(worst_log, _row_rel(ker.bayes.log_post, ref.bayes.log_post))
        worst_mmse = max(worst_mmse, max(abs(got[g] - want[g]) / abs(want[g]) for g in active))
        n_floor += int(np.sum(ref.bayes._post <= 1.01 * TUN.bayes_floor) > 0)
    assert worst_post <= REL, worst_post
    assert worst_log <= REL, worst_log
    assert worst_mmse <= REL, worst_mmse
    assert n_nan > 10 and n_floor > 50  # the non-finite and floor paths were taken


def test_friction_step_compiled_matches_reference(model: FrictionModel) -> None:
    """The whole FrictionEstimator.step on random inputs that walk through all classes:
    μ̂ per group to 1e-12, sources and classes identical."""
    ref = FrictionEstimator(model, TUN, compiled=False)
    ker = FrictionEstimator(model, TUN)
    rng = np.random.default_rng(24)
    slip = np.zeros(4)
    tan_a = np.zeros(4)
    n_bayes = 0
    for step in range(400):
        slip = np.clip(slip + rng.normal(0.0, 0.01, 4), -0.2, 0.2)
        tan_a = np.clip(tan_a + rng.normal(0.0, 0.01, 4), -0.2, 0.2)
        fz = rng.uniform(2500.0, 6000.0, 4)
        fx = np.sign(slip) * np.minimum(np.abs(slip) * 12.0, 0.7) * fz
        fy = np.sign(tan_a) * np.minimum(np.abs(tan_a) * 10.0, 0.7) * fz
        inp = FrictionInputs(slip=slip.tolist(), tan_alpha=tan_a.tolist(), fx=fx.tolist(),
                             fy=fy.tolist(), fy_std=rng.uniform(50.0, 500.0, 4).tolist(),
                             fz=fz.tolist(), valid=[True] * 4)
        pair = AxlePair(float(fy[0] + fy[1]) / float(fz[0] + fz[1]),
                        float(fy[2] + fy[3]) / float(fz[2] + fz[3]), 0.01,
                        float(fz[0] + fz[1]) / 2, float(fz[2] + fz[3]) / 2)
        now = (step + 1) * 10_000_000
        a = ref.step(inp, now, 0.01, pair)
        b = ker.step(inp, now, 0.01, pair)
        assert np.array_equal(a.source, b.source) and np.array_equal(a.excitation, b.excitation)
        assert np.allclose(b.mu, a.mu, rtol=REL, atol=0.0), step
        n_bayes += int(np.any(a.source == 2))
    assert n_bayes > 50


def test_kernels_refuse_other_types(model: FrictionModel) -> None:
    """Explicit signatures: a float32 or non-contiguous array is a TypeError, not a second
    compilation in the 10 ms step."""
    fe = FrictionEstimator(model, TUN)
    by_load, loads, load_index, g_bc = _curve_args(fe)
    out = np.zeros((1, model.curves.mu.size))
    win = np.ones((1, 6))
    with pytest.raises(TypeError):
        fk.wheel_loglik(win.astype(np.float32), 0.04, by_load, loads, load_index, g_bc, out)
    with pytest.raises(TypeError):
        fk.wheel_loglik(np.ones((1, 12))[:, ::2], 0.04, by_load, loads, load_index, g_bc, out)
