"""The compiled UKF and planar model (ukf_kernel.py, planar_kernel.py) against their numpy
references (ukf.py, planar.py) on random states, covariances and inputs.

Oracle: the reference implementation, which the golden vectors and the linear-KF test pin.
The kernels sum in fixed loop order where BLAS may reorder or fuse, so agreement is to
rounding: each output within TOL of the largest magnitude of the same quantity (an array
compared as a whole, as tests/test_est_golden.py does per component over time).
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from ecu.estimation import load_estimation_params
from ecu.estimation.planar import ModelInputs, PlanarModel
from ecu.estimation.planar_kernel import PlanarKernels
from ecu.estimation.ukf import UnscentedKalmanFilter, robust_cholesky
from ecu.estimation.ukf_kernel import CompiledUnscentedKalmanFilter, robust_cholesky_into

Array = NDArray[np.float64]
TOL = 1e-11
N = 7


def _close(a: Array, b: Array, tol: float = TOL, scale: float = 0.0) -> None:
    """a = b to tol of b's largest magnitude (or of `scale` if larger); same NaN / inf."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    ok = np.isfinite(b)
    np.testing.assert_array_equal(a[~ok], b[~ok])  # ±inf where the reference has them
    scale = max(float(np.max(np.abs(b[ok]), initial=0.0)), scale)
    err = float(np.max(np.abs(a[ok] - b[ok]), initial=0.0))
    assert err <= tol * max(scale, 1e-300), f"max error {err:.3g} of scale {scale:.3g}"


@pytest.fixture(scope="module")
def model() -> PlanarModel:
    return PlanarModel(load_estimation_params())


@pytest.fixture(scope="module")
def kernels(model: PlanarModel) -> PlanarKernels:
    return PlanarKernels(model)


def _raw_inputs(model: PlanarModel, rng: np.random.Generator, vx: float, unknown: int = 0
                ) -> dict[str, object]:
    """Random but plausible inputs; `unknown` wheel speeds NaN (the fallback slip); loads
    from specific forces up to 1.5 g, so a wheel can lift (Fz = 0)."""
    ax, ay = rng.uniform(-6.0, 6.0), rng.uniform(-15.0, 15.0)
    fz = model.vertical_loads_list(float(ax), float(ay))
    omega = (vx / model.R * (1.0 + rng.uniform(-0.15, 0.15, 4))).tolist()
    for i in rng.choice(4, size=unknown, replace=False):
        omega[int(i)] = float("nan")
    return dict(delta=float(rng.uniform(-0.2, 0.2)), delta_rear=float(rng.uniform(-0.01, 0.01)),
                fx=rng.uniform(-3000.0, 3000.0, 4).tolist(), fz=fz,
                mu=rng.uniform(0.2, 1.1, 4).tolist(), wheel_speed=omega)


def _inputs(model: PlanarModel, rng: np.random.Generator, vx: float,
            unknown: int = 0) -> ModelInputs:
    """The reference ModelInputs of `_raw_inputs` with the estimator's nominal stiffness."""
    raw = _raw_inputs(model, rng, vx, unknown)
    fz = raw["fz"]
    return model.inputs(**raw, c_alpha=model.cornering_stiffness_list(fz, 1.0, 1.0),
                        c_x=model.slip_stiffness_list(fz),
                        slip_offset=model.zero_force_slip_list(fz))


_ARRAYS = ("rows", "f_map", "f_offset", "h_map", "h_offset", "tan_d", "rw", "rw_den",
           "slip_fallback", "slip_fallback_abs", "mu_fz_half", "c_x", "c_alpha")
_LISTS = ("cos_l", "sin_l", "tan_l", "rw_l", "rw_den_l", "known_l", "slip_fallback_l",
          "speed_gain_l", "fx_l", "fz_l", "mu_l", "wheel_speed_l")


@pytest.mark.parametrize("unknown", [0, 2])
def test_model_inputs_match_the_reference(model: PlanarModel, kernels: PlanarKernels,
                                          unknown: int) -> None:
    rng = np.random.default_rng(30 + unknown)
    for _ in range(40):
        raw = _raw_inputs(model, rng, float(rng.uniform(-5.0, 40.0)), unknown)
        fz = raw["fz"]
        ref = model.inputs(**raw, c_alpha=model.cornering_stiffness_list(fz, 1.0, 1.0),
                           c_x=model.slip_stiffness_list(fz),
                           slip_offset=model.zero_force_slip_list(fz))
        got = kernels.inputs(**raw)
        c_alpha = rng.uniform(1e4, 1e5, 4).tolist()
        c_x = rng.uniform(0.0, 2e5, 4).tolist()  # < 1: the guarded division
        c_x[0] = 0.5
        offset = rng.uniform(-0.01, 0.01, 4).tolist()
        ref2 = model.inputs(**raw, c_alpha=c_alpha, c_x=c_x, slip_offset=offset)
        got2 = kernels.inputs_with(**raw, c_alpha=c_alpha, c_x=c_x, slip_offset=offset)
        for r, g in ((ref, got), (ref2, got2)):
            assert g.all_known == r.all_known and g.delta == r.delta
            for name in _ARRAYS:
                _close(getattr(g, name), getattr(r, name))
                assert getattr(g, name).flags.c_contiguous or getattr(g, name).ndim == 1
            for name in _LISTS:
                _close(np.array(getattr(g, name), dtype=float),
                       np.array(getattr(r, name), dtype=float))


@pytest.mark.parametrize("vx", [25.0, 0.3, -4.0])  # 0.3: the u ≥ v_min guard
def test_posterior_wheel_slips_match(model: PlanarModel, kernels: PlanarKernels,
                                     vx: float) -> None:
    rng = np.random.default_rng(int(vx * 10) % 97)
    for _ in range(40):
        inp = _inputs(model, rng, vx, unknown=int(rng.integers(0, 3)))
        x = _points(rng, vx, 1)[0]
        t_ref, s_ref = model.wheel_slips_list(float(x[0]), float(x[1]), float(x[2]), inp)
        t, s = kernels.wheel_slips(float(x[0]), float(x[1]), float(x[2]), inp)
        _close(np.array(t), np.array(t_ref))
        _close(np.array(s), np.array(s_ref))


def _points(rng: np.random.Generator, vx: float, k: int = 15) -> Array:
    X = np.empty((k, N))
    X[:, 0] = vx + rng.normal(0.0, 0.5, k)
    X[:, 1] = rng.normal(0.0, 0.8, k)
    X[:, 2] = rng.normal(0.0, 0.4, k)
    X[:, 3:] = rng.normal(0.0, 3000.0, (k, 4))
    return X


@pytest.mark.parametrize("vx", [25.0, 8.0, 0.6, -3.0])  # 0.6, -3: the u ≥ v_min guard
@pytest.mark.parametrize("unknown", [0, 1, 4])
def test_planar_f_and_h_match_the_numpy_model(model: PlanarModel, kernels: PlanarKernels,
                                              vx: float, unknown: int) -> None:
    rng = np.random.default_rng(int(10 * abs(vx)) + unknown)
    for _ in range(20):
        inp = _inputs(model, rng, vx, unknown)
        X = _points(rng, vx)
        dt = float(rng.uniform(0.005, 0.05))
        _close(kernels.f(X, inp, dt), model.f(X, inp, dt))
        _close(kernels.h(X, inp), model.h(X, inp))


def test_planar_f_keeps_non_finite_points_non_finite(model: PlanarModel,
                                                     kernels: PlanarKernels) -> None:
    rng = np.random.default_rng(5)
    inp = _inputs(model, rng, 20.0)
    X = _points(rng, 20.0)
    X[3, 4] = np.nan
    X[7, 0] = np.inf
    with np.errstate(invalid="ignore"):  # the reference's NaN arithmetic warns
        ref = model.f(X, inp, 0.01)
    got = kernels.f(X, inp, 0.01)
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(ref))
    _close(got[np.isfinite(ref)], ref[np.isfinite(ref)])


def _pair(rng: np.random.Generator) -> tuple[UnscentedKalmanFilter,
                                             CompiledUnscentedKalmanFilter]:
    # Scaled over three decades (the estimator's P spans m²/s² to 1e5 N²), with a condition
    # number the filter meets; the harder cases are the repair / indefinite tests below.
    A = rng.normal(size=(N, N)) + 3.0 * np.eye(N)
    d = rng.uniform(0.0, 1.5, N)
    P = (10.0 ** d)[:, None] * (A @ A.T) * (10.0 ** d)[None, :]
    x = rng.normal(size=N) * 10.0
    return (UnscentedKalmanFilter(x, P, 1.0, 2.0, 0.0),
            CompiledUnscentedKalmanFilter(x, P, 1.0, 2.0, 0.0))


def _same_state(ref: UnscentedKalmanFilter, got: UnscentedKalmanFilter,
                P_prior: Array | None = None) -> None:
    """Same x̂, P and repair count. P is compared over the step, i.e. relative to the
    larger of prior and posterior: an update that shrinks a variance 1e4-fold leaves the
    operands' rounding (P⁻ − C Kᵀ) visible against the small posterior, as in
    test_est_golden (P_vx,vx at the first step)."""
    _close(got.x, ref.x)
    _close(got.P, ref.P, scale=0.0 if P_prior is None else float(np.abs(P_prior).max()))
    np.testing.assert_array_equal(got.P, got.P.T)  # exactly symmetric, as the invariant
    assert got.cholesky_repairs == ref.cholesky_repairs


def test_sigma_points_and_time_update_match(model: PlanarModel,
                                             kernels: PlanarKernels) -> None:
    rng = np.random.default_rng(11)
    for _ in range(30):
        ref, got = _pair(rng)
        inp = _inputs(model, rng, 15.0, unknown=int(rng.integers(0, 2)))
        Q = np.diag(rng.uniform(1e-4, 100.0, N))
        ref.predict(lambda X, inp=inp: model.f(X, inp, 0.01), Q)
        got.predict(lambda X, inp=inp: kernels.f(X, inp, 0.01), Q)
        _same_state(ref, got)
        _close(got.sigma_points(got.x, got.P), ref.sigma_points(ref.x, ref.P))


def _masked_update(rng: np.random.Generator, mask: NDArray[np.bool_], gate: Array,
                   z_scale: float = 1.0, R_diag: Array | None = None
                   ) -> tuple[UnscentedKalmanFilter, UnscentedKalmanFilter, object, object,
                              Array]:
    ref, got = _pair(rng)
    # A measurement map that mixes all states but keeps S's condition number moderate (the
    # solve's rounding, and so the NIS's, grows with cond(S); a random Gaussian 7×7 map
    # reaches cond(S) ~ 1e6, the estimator's S stays far below that).
    H = np.eye(7, N) + 0.4 * rng.normal(size=(7, N))
    R = np.diag(rng.uniform(0.01, 1.0, 7) if R_diag is None else R_diag)
    z = H @ ref.x + z_scale * rng.normal(size=7) * np.sqrt(np.diag(H @ ref.P @ H.T))
    # The update alone: both get the reference's sigma points and deviations (the draw is
    # compared in the time-update test); otherwise the two draws' roundings of x̂ + c·Lᵢ,
    # amplified by |Z| / sqrt(S) in Z − ẑ, would be what is compared.
    chi, Z = ref.measurement_points(lambda X, H=H: X @ H.T)
    got._draw_chi, got._draw_dev = chi, ref._draw_dev
    _close(got.predicted_measurement(Z), ref.predicted_measurement(Z))
    P_prior = ref.P
    results = [f.update_points(chi, Z, z.copy(), R, mask=mask.copy(), gate=gate)
               for f in (ref, got)]
    return ref, got, results[0], results[1], P_prior


def _same_result(r: object, g: object) -> None:
    np.testing.assert_array_equal(g.used, r.used)  # type: ignore[attr-defined]
    _close(g.innovation, r.innovation)  # type: ignore[attr-defined]
    _close(g.innovation_cov, r.innovation_cov)  # type: ignore[attr-defined]
    _close(np.array([g.nis]), np.array([r.nis]))  # type: ignore[attr-defined]


@pytest.mark.parametrize("case", ["all", "masked", "gated", "gate_per_component"])
def test_measurement_update_matches(case: str) -> None:
    rng = np.random.default_rng(["all", "masked", "gated", "gate_per_component"].index(case))
    for _ in range(30):
        mask = np.ones(7, dtype=bool)
        gate: float | Array = np.inf
        z_scale = 1.0
        if case == "masked":
            mask = rng.random(7) < 0.6
        elif case == "gated":
            gate, z_scale = 1.0, 2.0  # about half the components fail the gate
        elif case == "gate_per_component":
            gate = np.where(rng.random(7) < 0.5, np.inf, 0.8)
            mask = rng.random(7) < 0.8
        ref, got, r, g, P_prior = _masked_update(rng, mask, gate, z_scale)
        _same_result(r, g)
        _same_state(ref, got, P_prior)


def test_all_components_masked_or_gated_leave_the_state() -> None:
    rng = np.random.default_rng(2)
    for mask, gate in ((np.zeros(7, dtype=bool), np.inf), (np.ones(7, dtype=bool), 1e-9)):
        ref, got, r, g, _ = _masked_update(rng, mask, gate, 3.0)
        _same_result(r, g)
        assert not g.used.any()  # type: ignore[attr-defined]
        _same_state(ref, got)


def test_nan_measurement_is_rejected_and_counted() -> None:
    # A NaN in a used component passes the gate (the comparison is False) and makes the
    # posterior non-finite: both keep the prior and count a repair.
    rng = np.random.default_rng(4)
    ref, got = _pair(rng)
    H = rng.normal(size=(7, N))
    R = np.eye(7) * 0.1
    z = H @ ref.x
    z[2] = np.nan
    for f in (ref, got):
        x0 = f.x.copy()
        res = f.update(z, lambda X, H=H: X @ H.T, R, gate=3.0)
        np.testing.assert_array_equal(f.x, x0)
        assert res.used[2]
        assert np.isnan(res.nis)
        assert f.cholesky_repairs == 1
    _same_state(ref, got)


def test_indefinite_innovation_covariance_takes_the_inverse_path() -> None:
    # R with a negative diagonal entry larger than that component's spread makes S
    # indefinite: the Cholesky solve fails in both, and both fall back to the inverse.
    rng = np.random.default_rng(6)
    tested = 0
    for _ in range(30):
        ref, got = _pair(rng)
        H = rng.normal(size=(7, N))
        spread = np.diag(H @ ref.P @ H.T)
        R_diag = rng.uniform(0.01, 1.0, 7)
        j = int(rng.integers(7))
        R_diag[j] = -2.0 * float(spread[j])
        R = np.diag(R_diag)
        S = H @ ref.P @ H.T + R
        assert np.linalg.eigvalsh(S).min() < 0.0
        if np.linalg.cond(S) > 1e4:  # the inverse's rounding grows with it: a fair case
            continue
        z = H @ ref.x + rng.normal(size=7)
        chi, Z = ref.measurement_points(lambda X, H=H: X @ H.T)
        got._draw_chi, got._draw_dev = chi, ref._draw_dev  # the update alone (see above)
        P_prior = ref.P
        with np.errstate(invalid="ignore"):  # the reference's sqrt of a negative S_jj
            rs = [f.update_points(chi, Z, z, R) for f in (ref, got)]
        _same_result(rs[0], rs[1])
        _same_state(ref, got, P_prior)
        tested += 1
    assert tested >= 5


@pytest.mark.parametrize("kind", ["indefinite", "jitter"])
def test_non_positive_definite_covariance_is_repaired_alike(kind: str) -> None:
    rng = np.random.default_rng(8)
    for _ in range(10):
        V, _ = np.linalg.qr(rng.normal(size=(N, N)))
        w = rng.uniform(0.5, 50.0, N)
        # -2: only eigenvalue clipping repairs it (2 repairs); -1e-9: the first jitter
        # (1e-9 of the mean diagonal, ~1e-8) does (1 repair).
        w[0] = -2.0 if kind == "indefinite" else -1e-9
        repairs = 2 if kind == "indefinite" else 1
        P = (V * w) @ V.T
        P = 0.5 * (P + P.T)
        L_ref, rep_ref = robust_cholesky(P)
        L = np.zeros((N, N))
        assert robust_cholesky_into(P, L) == rep_ref == repairs
        # The factor of a nearly singular matrix is ill-conditioned in its last columns;
        # what both must reproduce to rounding is the matrix they factorised.
        _close(L @ L.T, L_ref @ L_ref.T)
        # The filter's own path: P⁻ not positive definite when the points are drawn.
        ref, got = _pair(rng)
        ref.P, got.P = P.copy(), P.copy()
        H = rng.normal(size=(7, N))
        Q = np.eye(N) * 0.1
        ref.predict(lambda X: X.copy(), Q)
        got.predict(lambda X: X.copy(), Q)
        assert got.cholesky_repairs == ref.cholesky_repairs == repairs
        _same_state(ref, got)
        z = H @ ref.x + rng.normal(size=7)
        _same_result(ref.update(z, lambda X, H=H: X @ H.T, np.eye(7)),
                     got.update(z, lambda X, H=H: X @ H.T, np.eye(7)))
        _same_state(ref, got)


def test_every_kernel_is_compiled_at_import_and_cannot_compile_later() -> None:
    # dbc.runtime.jit.kernel compiles the one explicit signature when the module is imported
    # (or loads it from the cache); numba then disables compilation, so a call with other
    # argument types raises TypeError instead of compiling in a 10 ms step.
    from numba.core.registry import CPUDispatcher

    import ecu.estimation.planar_kernel as pk
    import ecu.estimation.ukf_kernel as uk

    found = [d for mod in (pk, uk) for d in vars(mod).values() if isinstance(d, CPUDispatcher)]
    assert len(found) >= 15
    for d in found:
        assert len(d.signatures) == 1, d.__name__
        assert not d._can_compile, d.__name__
    with pytest.raises(TypeError, match="No matching definition"):
        uk.cholesky_into(np.eye(3, dtype=np.float32), np.zeros((3, 3), dtype=np.float32))
