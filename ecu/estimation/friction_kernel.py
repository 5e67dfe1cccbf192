"""Compiled kernels of the friction layer's Bayes step and of the GRNN (numba, dbc.runtime.jit).

Why: a Bayes step of the friction layer was ~65 numpy calls on arrays of at most
4 × 2 × 19 elements — hypothesis curves and Gaussian log-likelihoods of the large-class
wheels (`HypothesisCurves.wheel_loglik`), the axle-pair likelihood
(`HypothesisCurves.lateral_pair_loglik`), the sums per group, the log-domain recursion
(`BayesMu.update_rows`) and the posterior means — at 2-4 µs each in the 10 ms step, and every
step at or above the estimator's p99 was such a step (docs/estimation-performance.md,
session 5). `bayes_step` does all of it in one call on plain loops.

Equivalence with the numpy reference (which stays, as the tests' oracle): the same IEEE
operations on the same numbers in the same order — elementwise chains as written in the
reference, numpy's pairwise summation for the normalising sums (`_pairwise_sum`), the group
sums as the literal membership products (so 0 · NaN poisons a sum exactly as `block @ ll`
does). What differs: `exp`, `log`, `atan`, `asin`, `tan` come from the C library here and
from numpy's AVX-512 loops there, which round differently by at most 1 ulp in 0.05-8 % of
arguments (`sin`, `cos` agree; measured over 2·10⁵ arguments on this box), and the
posterior mean is a sequential dot product where numpy calls BLAS. The kernels and the
reference agree to ≤ 1e-12 relative (tests/test_est_kernel_friction.py says how close).

All arrays must be C-contiguous float64 (int64 for indices): the signatures are explicit,
so anything else raises TypeError instead of compiling a second specialisation.
"""

from __future__ import annotations

import math

import numpy as np

import dbc.runtime.jit as jit  # sets numba's environment before numba is imported

# Columns of the per-wheel input rows of `bayes_step` / `wheel_loglik`.
W_SLIP, W_TAN_ALPHA, W_FZ, W_YX, W_YY, W_SIGMA_Y = range(6)
N_WHEEL_INPUTS = 6
# Entries of the axle-pair input vector.
P_Y_FRONT, P_Y_REAR, P_D_ALPHA, P_FZ_FRONT, P_FZ_REAR, P_SIGMA = range(6)
N_PAIR_INPUTS = 6


@jit.kernel("float64(float64[::1], int64)")
def _pairwise_sum(a: np.ndarray, n: int) -> float:
    """Σ a[:n] in numpy's order (`pairwise_sum_DOUBLE`, numpy/_core/src/umath/loops_utils
    .h.src): sequential below 8 elements, eight interleaved partial sums up to 128, halves
    (at a multiple of 8) above; np.add.reduce adds the result to its identity 0."""
    if n < 8:
        s = 0.0
        for i in range(n):
            s += a[i]
        return 0.0 + s
    if n <= 128:
        r0, r1, r2, r3 = a[0], a[1], a[2], a[3]
        r4, r5, r6, r7 = a[4], a[5], a[6], a[7]
        i = 8
        end = n - n % 8
        while i < end:
            r0 += a[i]
            r1 += a[i + 1]
            r2 += a[i + 2]
            r3 += a[i + 3]
            r4 += a[i + 4]
            r5 += a[i + 5]
            r6 += a[i + 6]
            r7 += a[i + 7]
            i += 8
        s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            s += a[i]
            i += 1
        return 0.0 + s
    n2 = n // 2
    n2 -= n2 % 8
    return _pairwise_sum(a[:n2], n2) + _pairwise_sum(a[n2:], n - n2)


@jit.kernel("float64(float64, float64[::1], float64[::1])")
def _grid_index(x: float, xp: np.ndarray, fp: np.ndarray) -> float:
    """np.interp(x, xp, fp) for one x (numpy's arr_interp: ends clamp, NaN passes,
    an exact grid point returns its value, slope · (x − x_j) + f_j otherwise)."""
    n = xp.size
    if x != x:
        return x
    if x > xp[n - 1]:
        return fp[n - 1]
    if x < xp[0]:
        return fp[0]
    j = 0
    while j + 1 < n and xp[j + 1] <= x:
        j += 1
    if j == n - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    v = slope * (x - xp[j]) + fp[j]
    if v != v:
        v = slope * (x - xp[j + 1]) + fp[j + 1]
        if v != v and fp[j] == fp[j + 1]:
            v = fp[j]
    return v


@jit.kernel("void(float64[:, ::1], float64, float64[:, :, :, ::1], float64[::1], "
            "float64[::1], float64[:, ::1], float64[:, ::1])")
def wheel_loglik(win: np.ndarray, sigma_x: float, by_load: np.ndarray, loads: np.ndarray,
                 load_index: np.ndarray, g_bc: np.ndarray, out: np.ndarray) -> None:
    """`HypothesisCurves.wheel_loglik` for the k wheels of `win` (k, 6) (columns W_*):
    their Gaussian log-likelihood per hypothesis into out[:k] (k, n_mu).

    by_load (n_load, 2, 3, n_mu): per load, x then y curve, (B, C, D); g_bc (2, 2): B_g of
    the x, y weightings, then their C_g (the reference's cached arrays)."""
    n_load = loads.size
    n_mu = by_load.shape[3]
    for j in range(win.shape[0]):
        # Load-grid index and fraction (_split_index: truncation, clipped to the grid).
        w = _grid_index(win[j, W_FZ], loads, load_index)
        i0 = min(int(w), n_load - 1)
        i1 = min(i0 + 1, n_load - 1)
        f = w - i0
        w0 = 1.0 - f
        s = abs(win[j, W_SLIP])
        t = abs(win[j, W_TAN_ALPHA])
        # Combined-slip weights: Fx by the slip angle (atan t), Fy by the slip ratio s.
        gx = math.cos(g_bc[1, 0] * math.atan(g_bc[0, 0] * math.atan(t)))
        gy = math.cos(g_bc[1, 1] * math.atan(g_bc[0, 1] * s))
        yx, yy = win[j, W_YX], win[j, W_YY]
        sy = win[j, W_SIGMA_Y]
        for m in range(n_mu):
            bx = by_load[i0, 0, 0, m] * w0 + by_load[i1, 0, 0, m] * f
            cx = by_load[i0, 0, 1, m] * w0 + by_load[i1, 0, 1, m] * f
            dx = by_load[i0, 0, 2, m] * w0 + by_load[i1, 0, 2, m] * f
            by = by_load[i0, 1, 0, m] * w0 + by_load[i1, 1, 0, m] * f
            cy = by_load[i0, 1, 1, m] * w0 + by_load[i1, 1, 1, m] * f
            dy = by_load[i0, 1, 2, m] * w0 + by_load[i1, 1, 2, m] * f
            px = dx * math.sin(cx * math.atan(bx * s)) * gx
            py = dy * math.sin(cy * math.atan(by * t)) * gy
            rx = (yx - px) / sigma_x
            ry = (yy - py) / sy
            out[j, m] = (rx * rx + ry * ry) * -0.5


@jit.kernel("void(float64[::1], float64[:, :, :, ::1], float64[::1], float64[::1], "
            "float64[::1])")
def pair_loglik(pair: np.ndarray, by_load: np.ndarray, loads: np.ndarray,
                load_index: np.ndarray, out: np.ndarray) -> None:
    """`HypothesisCurves.lateral_pair_loglik` for `pair` (entries P_*) into out (n_mu,)."""
    n_load = loads.size
    n_mu = by_load.shape[3]
    wf = _grid_index(pair[P_FZ_FRONT], loads, load_index)
    wr = _grid_index(pair[P_FZ_REAR], loads, load_index)
    i0f = min(int(wf), n_load - 1)
    i0r = min(int(wr), n_load - 1)
    i1f = min(i0f + 1, n_load - 1)
    i1r = min(i0r + 1, n_load - 1)
    ff = wf - i0f
    fr = wr - i0r
    y_front, y_rear, d_alpha = pair[P_Y_FRONT], pair[P_Y_REAR], pair[P_D_ALPHA]
    sigma = pair[P_SIGMA]
    dr_min = math.inf
    for m in range(n_mu):
        dr_min = min(dr_min, by_load[i0r, 1, 2, m] * (1.0 - fr) + by_load[i1r, 1, 2, m] * fr)
    # The reference adds the over-peak excess only when some hypothesis has one (else
    # exact zeros); `not <=` also takes NaN.
    excess = not abs(y_rear) <= dr_min
    for m in range(n_mu):
        bf = by_load[i0f, 1, 0, m] * (1.0 - ff) + by_load[i1f, 1, 0, m] * ff
        cf = by_load[i0f, 1, 1, m] * (1.0 - ff) + by_load[i1f, 1, 1, m] * ff
        df = by_load[i0f, 1, 2, m] * (1.0 - ff) + by_load[i1f, 1, 2, m] * ff
        br = by_load[i0r, 1, 0, m] * (1.0 - fr) + by_load[i1r, 1, 0, m] * fr
        cr = by_load[i0r, 1, 1, m] * (1.0 - fr) + by_load[i1r, 1, 1, m] * fr
        dr = by_load[i0r, 1, 2, m] * (1.0 - fr) + by_load[i1r, 1, 2, m] * fr
        # Pre-peak inversion of the rear curve, clipped to [-1, 1] as np.maximum /
        # np.minimum do (a NaN stays NaN), then the front curve at α_r + d_alpha.
        x = y_rear / dr
        if x < -1.0:
            x = -1.0
        if x > 1.0:
            x = 1.0
        x = math.tan(math.asin(x) / cr) / br + d_alpha
        x = df * math.sin(cf * math.atan(bf * x))
        r = (y_front - x) / sigma
        r = r * r
        if excess:
            e = abs(y_rear) - dr
            if not e >= 0.0:  # np.maximum(e, 0): NaN stays NaN
                e = e if e != e else 0.0
            e = e / sigma
            r = r + e * e
        out[m] = r * -0.5


@jit.kernel("void(int64[::1], float64[:, ::1], float64, float64[::1], boolean, "
            "float64[:, :, :, ::1], float64[::1], float64[::1], float64[:, ::1], "
            "float64[:, ::1], int64[::1], float64[::1], float64, float64, float64[::1], "
            "float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[::1], float64[:, ::1])")
def bayes_step(wheels: np.ndarray, win: np.ndarray, sigma_x: float, pair: np.ndarray,
               use_pair: bool, by_load: np.ndarray, loads: np.ndarray,
               load_index: np.ndarray, g_bc: np.ndarray, membership: np.ndarray,
               pair_groups: np.ndarray, log_prior: np.ndarray, rho: float, floor: float,
               mu: np.ndarray, log_post: np.ndarray, post: np.ndarray,
               group_ll: np.ndarray, mmse: np.ndarray, scratch: np.ndarray) -> None:
    """The whole Bayes branch of `FrictionEstimator.step` for the large-class `wheels`
    (increasing wheel indices, rows of `win` (k, 6) in that order): wheel likelihoods,
    sums per group (membership (n_groups, 4)), the axle pair added to the `pair_groups`
    when `use_pair`, the recursion of `BayesMu` on `log_post` / `post` (n_groups, n_mu, in
    place) for every group with one of the wheels, and their posterior means into `mmse`
    (n_groups,; other entries untouched). A group whose summed likelihood is not finite
    keeps its belief (as `BayesMu.update_rows`). group_ll (n_groups, n_mu) receives the
    summed log-likelihoods (only the active groups' rows are written); scratch
    (≥ max(k, 1) + 1, n_mu) is work space."""
    n_groups = membership.shape[0]
    n_mu = mu.size
    k = wheels.size
    wheel_loglik(win, sigma_x, by_load, loads, load_index, g_bc, scratch)
    pl = scratch[k]
    if use_pair:
        pair_loglik(pair, by_load, loads, load_index, pl)
    for g in range(n_groups):
        active = False
        for r in range(k):
            if membership[g, wheels[r]] != 0.0:
                active = True
        if not active:
            continue
        ll = group_ll[g]
        # = (membership block @ ll)[g]: every row's product, 0 · NaN included.
        for m in range(n_mu):
            acc = 0.0
            for r in range(k):
                acc += membership[g, wheels[r]] * scratch[r, m]
            ll[m] = acc
        if use_pair:
            for a in range(pair_groups.size):
                if pair_groups[a] == g:
                    for m in range(n_mu):
                        ll[m] += pl[m]
        finite = True
        for m in range(n_mu):
            if not math.isfinite(ll[m]):
                finite = False
        if not finite:
            continue
        # BayesMu._fold on one row, the reference's operations in its order.
        lp = log_post[g]
        p = post[g]
        top = -math.inf
        for m in range(n_mu):
            v = rho * (lp[m] - log_prior[m])
            v += log_prior[m]
            v += ll[m]
            p[m] = v
            top = max(top, v)
        for m in range(n_mu):
            p[m] = math.exp(p[m] - top)
        s = _pairwise_sum(p, n_mu)
        for m in range(n_mu):
            p[m] = max(p[m] / s, floor)
        s = _pairwise_sum(p, n_mu)
        for m in range(n_mu):
            p[m] /= s
            lp[m] = math.log(p[m])
    # Posterior means of the active groups, updated or not (BayesMu.mmse; a sequential dot
    # product where numpy calls BLAS).
    for g in range(n_groups):
        active = False
        for r in range(k):
            if membership[g, wheels[r]] != 0.0:
                active = True
        if active:
            total = 0.0
            for m in range(n_mu):
                total += post[g, m] * mu[m]
            mmse[g] = total
