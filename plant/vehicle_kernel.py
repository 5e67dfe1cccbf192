"""Compiled kernels of the plant's physics step and truth (numba, dbc.runtime.jit).

Why: the 1 ms plant step (`VehicleModel.derivatives` with four scalar tyre evaluations, the
AB2 / exact-lag / linearly implicit wheel update) cost ~61 µs of interpreter time per
simulated millisecond in the lockstep closed loop, the truth row ~14 µs more and the extra
truth evaluation of the sensor instants ~11 µs (docs/runtime.md, "Where the time goes"):
a few hundred float operations, each a bytecode dispatch. Here they are one call per step.

Equivalence with the Python reference (`Vehicle(..., compiled=False)`, which stays as the
tests' oracle) is **bitwise**: every expression is written in the reference's operation
order (Python evaluates `a * b * c` as `(a * b) * c`, and so does this code), the same libm
functions are called (`sin`, `cos`, `atan`, `tan`, `exp` from the C library in both; `sqrt`
and `abs` are exact), numba's generic CPU target has no FMA and fastmath is off, so LLVM may
neither contract nor reassociate. Constants are computed in Python by the same expressions
as the reference (`pack_constants`), never re-derived here. What stays in Python: the input
checks and error messages, the brake delay line, the road friction under the wheels, and
the two row columns that need `math.hypot` / `math.atan2` (CPython has its own hypot, not
libm's) — see `Vehicle` in plant/vehicle.py.

Layout: a Vehicle owns one float64 array: the work area (`W_*` offsets: state, previous
derivative, scratch, inputs, held inputs, the two truth rows) and behind it, from N_WORK, the
constants (`C_*` offsets, packed once). One array is one argument: numba's dispatch costs
~0.15 µs per argument, more than the arithmetic of a wheel. The step takes the inputs that
change every step (steering, dt, motor torques) as arguments; the brake requests and μ are
written into the array by the Vehicle only when they change. All arrays must be C-contiguous
float64: the signatures are explicit, so anything else raises TypeError instead of compiling
a second specialisation.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

import dbc.runtime.jit as jit  # sets numba's environment before numba is imported
from plant.tyre.base import FZ_MIN_N
from plant.tyre.dugoff import _SLIP_EPS, DugoffTyre
from plant.tyre.pac2002 import MU_MIN, Pac2002Tyre

if TYPE_CHECKING:
    from plant.vehicle import VehicleModel

FloatArray = npt.NDArray[np.float64]

N_STATES = 26
N_AUX = 24
N_ROW = 50  # len(plant.vehicle.TRUTH_COLUMNS), checked by Vehicle

# Layout of the aux vector (as plant.vehicle.AUX_*).
_AUX_AX, _AUX_AY, _AUX_DELTA_F = 0, 1, 2
_AUX_FZ, _AUX_FT, _AUX_FS, _AUX_SLIP, _AUX_ALPHA = 4, 8, 12, 16, 20

# -- constants array ---------------------------------------------------------------------
# [0, 23): VehicleModel._constants() in its order.
(C_INV_RATIO, C_K_RF, C_K_RR, C_LONG_TRANSFER, C_M_HG, C_MSH_G, C_LAT_F, C_LAT_R, C_RADIUS,
 C_VEPS, C_W_EPS, C_INV_IW, C_IG, C_INV_TAU_M, C_INV_TAU_B, C_INV_SIGMA, C_D_RR, C_K_PHI,
 C_C_PHI, C_DRAG, C_INV_M, C_INV_TAU_LT, C_MSH) = range(23)
C_FZ_STATIC = 23  # 4 values
C_XS = 27  # 4
C_YS = 31  # 4
C_TB_MAX = 35  # 4
C_MINV = 39  # 6: (00, 01, 02, 11, 12, 22) of the inverse mass matrix
C_T_PEAK, C_P_PEAK, C_W_BASE, C_W_MAX = 45, 46, 47, 48  # motor envelope
C_J_SCALE = 49  # R² kx_per_n / Iw
# Vehicle._step_k and the step's own radius (1 / (1 / R), as the reference computes it).
C_TAU_M, C_TAU_B, C_INV_R, C_STEP_W_EPS, C_STEP_D_RR, C_STEP_IG, C_STEP_RADIUS = range(50, 57)
# MotorModel.loss_w and the row's gear ratio.
C_IRON, C_WINDAGE, C_CONST_LOSS, C_COPPER, C_IDLE_TORQUE, C_IDLE_FACTOR, C_ROW_IG = range(57, 64)
C_TYRE_KIND = 64  # TYRE_PAC2002 or TYRE_DUGOFF
C_TYRE = 65  # the tyre's constants from here
# PAC2002: Pac2002Tyre._c (47 values), then 1/fz0 and the combined-curvature flag.
N_PAC = 47
C_PAC_INV_FZ0 = C_TYRE + N_PAC
C_PAC_CURVATURE = C_PAC_INV_FZ0 + 1
# Dugoff: Cx, Cα, friction coefficient, velocity factor.
C_DUG_CX, C_DUG_CA, C_DUG_MU, C_DUG_VEL = C_TYRE, C_TYRE + 1, C_TYRE + 2, C_TYRE + 3
N_CONSTANTS = C_PAC_CURVATURE + 1

TYRE_PAC2002 = 0.0
TYRE_DUGOFF = 1.0

# -- work array ----------------------------------------------------------------------------
W_X = 0  # state (26), the Vehicle's x
W_FP = W_X + N_STATES  # derivative of the last step (the AB2 history)
W_XN = W_FP + N_STATES  # scratch: the new state
W_F = W_XN + N_STATES  # scratch: this step's derivative
W_AUX = W_F + N_STATES  # scratch: this step's aux (24)
W_STIFF = W_AUX + N_AUX  # scratch: wheel Jacobian estimates (8)
W_U = W_STIFF + 8  # scratch: this step's inputs tm[4], tb[4], mu[4]
W_HELD = W_U + 12  # inputs of the last step: tm[4], tb[4], mu[4] (truth evaluation)
W_STEER = W_HELD + 12  # steering wheel angle of the last step
W_DT_PREV = W_STEER + 1  # size of the last step (0: none since reset)
W_HAS_PREV = W_DT_PREV + 1  # 1 once the AB2 history exists
W_TF = W_HAS_PREV + 1  # scratch of the truth evaluation: derivative (26)
W_TSTIFF = W_TF + N_STATES  # its stiffness (8)
W_TAUX = W_TSTIFF + 8  # its aux (24)
W_ROW_START = W_TAUX + N_AUX  # truth row at the start of the last step (N_ROW)
W_ROW_NOW = W_ROW_START + N_ROW  # truth row at the current state (N_ROW)
N_WORK = W_ROW_NOW + N_ROW

#: Bit set in `step`'s return value when the new state would not be finite (the low bits
#: count the lifted wheels of the step).
STEP_REFUSED = 8


def pack_constants(model: VehicleModel, step_k: tuple[float, ...]) -> FloatArray:
    """The constants array for a `VehicleModel` (with its tyre and motor) and `Vehicle._step_k`.

    Every value is taken from the reference objects (never recomputed differently), so the
    kernel sees the very numbers the Python code uses. Raises TypeError for a tyre that is
    neither Pac2002Tyre nor DugoffTyre (the kernel has no code for it)."""
    m = model
    tyre = m.tyre
    tau_m, tau_b, inv_r, w_eps, d_rr, ig = step_k
    mp = m.motor.params
    values: list[float] = [
        *m._k, *m.fz_static, *m.xs, *m.ys, *m.tb_max, *m._minv, *m._envelope,
        m.params.wheel.wheel_radius * m.params.wheel.wheel_radius * m.tyre.kx_per_n
        * m._k[C_INV_IW],
        tau_m, tau_b, inv_r, w_eps, d_rr, ig, 1.0 / inv_r,
        mp.iron_loss, mp.windage_loss, mp.constant_loss, mp.copper_loss, mp.idle_torque,
        mp.idle_loss_factor, m.params.motor.reduction_ratio,
    ]
    if isinstance(tyre, Pac2002Tyre):
        c = tyre._c
        assert len(c) == N_PAC
        curvature = any(v != 0.0 for v in (c[30], c[31], c[37], c[38]))  # REX1,2, REY1,2
        values += [TYRE_PAC2002, *c, 1.0 / c[0], 1.0 if curvature else 0.0]
    elif isinstance(tyre, DugoffTyre):
        p = tyre.params
        values += [TYRE_DUGOFF, p.longitudinal_stiffness, p.cornering_stiffness,
                   p.friction_coefficient, p.velocity_factor]
    else:
        raise TypeError(f"no compiled kernel for tyre {type(tyre).__name__}")
    out = np.zeros(N_CONSTANTS)
    out[:len(values)] = values
    return out


@jit.kernel("UniTuple(float64, 2)(float64[::1], float64, float64, float64, float64, float64)")
def pac2002_forces(c: FloatArray, kappa: float, alpha_ours: float, fz_n: float, mu: float,
                   speed_mps: float) -> tuple[float, float]:
    """plant.tyre.pac2002 `forces_scalar`, expression by expression."""
    o = C_TYRE
    fz0 = c[o]
    phx1 = c[o + 1]
    phx2 = c[o + 2]
    cx = c[o + 3]
    pdx1 = c[o + 4]
    pdx2 = c[o + 5]
    pex1 = c[o + 6]
    pex2 = c[o + 7]
    pex3 = c[o + 8]
    pex4 = c[o + 9]
    pkx1 = c[o + 10]
    pkx2 = c[o + 11]
    pkx3 = c[o + 12]
    pvx1 = c[o + 13]
    pvx2 = c[o + 14]
    phy1 = c[o + 15]
    phy2 = c[o + 16]
    cy = c[o + 17]
    pdy1 = c[o + 18]
    pdy2 = c[o + 19]
    pey1 = c[o + 20]
    pey2 = c[o + 21]
    pey3 = c[o + 22]
    ky_max = c[o + 23]
    pky2_fz0 = c[o + 24]
    pvy1 = c[o + 25]
    pvy2 = c[o + 26]
    rbx1 = c[o + 27]
    rbx2 = c[o + 28]
    rcx1 = c[o + 29]
    rex1 = c[o + 30]
    rex2 = c[o + 31]
    rhx1 = c[o + 32]
    rby1 = c[o + 33]
    rby2 = c[o + 34]
    rby3 = c[o + 35]
    rcy1 = c[o + 36]
    rey1 = c[o + 37]
    rey2 = c[o + 38]
    rhy1 = c[o + 39]
    rhy2 = c[o + 40]
    rvy1 = c[o + 41]
    rvy2 = c[o + 42]
    rvy4 = c[o + 43]
    rvy5 = c[o + 44]
    rvy6 = c[o + 45]
    inv_fade = c[o + 46]
    inv_fz0 = c[C_PAC_INV_FZ0]

    fade = abs(speed_mps) * inv_fade
    if fade > 1.0:
        fade = 1.0
    # clamp_load
    if fz_n >= FZ_MIN_N:
        fz = fz_n
        load_scale = 1.0
    else:
        fz = FZ_MIN_N
        load_scale = fz_n / FZ_MIN_N if fz_n > 0.0 else 0.0
    if mu < MU_MIN:
        mu = MU_MIN
    alpha = -alpha_ours
    dfz = (fz - fz0) * inv_fz0

    kx = kappa + (phx1 + phx2 * dfz) * fade
    dx = (pdx1 + pdx2 * dfz) * mu * fz
    ex = pex1 + pex2 * dfz + pex3 * dfz * dfz
    if kx > 0.0:
        ex *= 1.0 - pex4
    elif kx < 0.0:
        ex *= 1.0 + pex4
    if ex > 1.0:
        ex = 1.0
    bxk = fz * (pkx1 + pkx2 * dfz) * math.exp(pkx3 * dfz) / (cx * dx) * kx
    fx0 = (dx * math.sin(cx * math.atan(bxk - ex * (bxk - math.atan(bxk))))
           + fz * (pvx1 + pvx2 * dfz) * mu * fade)

    ay = alpha + (phy1 + phy2 * dfz) * fade
    dy = (pdy1 + pdy2 * dfz) * mu * fz
    ey = pey1 + pey2 * dfz
    if ay > 0.0:
        ey *= 1.0 - pey3
    elif ay < 0.0:
        ey *= 1.0 + pey3
    if ey > 1.0:
        ey = 1.0
    z = fz / pky2_fz0
    bya = ky_max * (2.0 * z / (1.0 + z * z)) / (cy * dy) * ay
    fy0 = (dy * math.sin(cy * math.atan(bya - ey * (bya - math.atan(bya))))
           + fz * (pvy1 + pvy2 * dfz) * mu * fade)

    q = rbx2 * kappa
    bxa = rbx1 / math.sqrt(1.0 + q * q)
    t1 = bxa * (alpha + rhx1)
    t0 = bxa * rhx1
    shyk = rhy1 + rhy2 * dfz
    q = rby2 * (alpha - rby3)
    byk = rby1 / math.sqrt(1.0 + q * q)
    u1 = byk * (kappa + shyk)
    u0 = byk * shyk
    if c[C_PAC_CURVATURE] != 0.0:
        exa = rex1 + rex2 * dfz
        if exa > 1.0:
            exa = 1.0
        eyk = rey1 + rey2 * dfz
        if eyk > 1.0:
            eyk = 1.0
        t1 -= exa * (t1 - math.atan(t1))
        t0 -= exa * (t0 - math.atan(t0))
        u1 -= eyk * (u1 - math.atan(u1))
        u0 -= eyk * (u0 - math.atan(u0))
    gxa = math.cos(rcx1 * math.atan(t1)) / math.cos(rcx1 * math.atan(t0))
    gyk = math.cos(rcy1 * math.atan(u1)) / math.cos(rcy1 * math.atan(u0))
    q = rvy4 * alpha
    svyk = (dy * (rvy1 + rvy2 * dfz) / math.sqrt(1.0 + q * q)
            * math.sin(rvy5 * math.atan(rvy6 * kappa)))
    return gxa * fx0 * load_scale, (gyk * fy0 + svyk) * load_scale


@jit.kernel("UniTuple(float64, 2)(float64[::1], float64, float64, float64, float64, float64)")
def dugoff_forces(c: FloatArray, slip_ratio: float, slip_angle_rad: float, fz_n: float,
                  mu: float, speed_mps: float) -> tuple[float, float]:
    """plant.tyre.dugoff `DugoffTyre.forces_scalar`, expression by expression."""
    cx = c[C_DUG_CX]
    ca = c[C_DUG_CA]
    if fz_n >= FZ_MIN_N:
        fz = fz_n
        load_scale = 1.0
    else:
        fz = FZ_MIN_N
        load_scale = fz_n / FZ_MIN_N if fz_n > 0.0 else 0.0
    lam = slip_ratio
    tan_a = math.tan(slip_angle_rad)
    one_m = 1.0 - abs(lam)
    if one_m < 0.0:
        one_m = 0.0
    stiff = math.sqrt(cx * cx * lam * lam + ca * ca * tan_a * tan_a)
    if stiff < _SLIP_EPS:
        return 0.0, 0.0
    vel = 1.0 - c[C_DUG_VEL] * abs(speed_mps) * math.sqrt(lam * lam + tan_a * tan_a)
    if vel < 0.0:
        vel = 0.0
    s_prime = c[C_DUG_MU] * mu * fz * vel / (2.0 * stiff)
    s = s_prime * one_m
    gain = s_prime * (2.0 - s) if s < 1.0 else 1.0 / one_m
    return cx * lam * gain * load_scale, ca * tan_a * gain * load_scale


@jit.kernel("void(float64[::1], float64[::1], float64, float64[::1], float64[::1], "
            "float64[::1], float64[::1])")
def derivatives(c: FloatArray, x: FloatArray, steer_wheel_rad: float, u: FloatArray,
                dx: FloatArray, stiff: FloatArray, aux: FloatArray) -> None:
    """`VehicleModel.derivatives` with `u` = (tm_cmd[4], tb_cmd[4], mu[4]); fills `dx`
    (26), `stiff` (8) and `aux` (24) as the reference does."""
    inv_ratio = c[C_INV_RATIO]
    k_rf = c[C_K_RF]
    k_rr = c[C_K_RR]
    radius = c[C_RADIUS]
    veps = c[C_VEPS]
    w_eps = c[C_W_EPS]
    inv_iw = c[C_INV_IW]
    ig = c[C_IG]
    inv_tau_m = c[C_INV_TAU_M]
    inv_tau_b = c[C_INV_TAU_B]
    inv_sigma = c[C_INV_SIGMA]
    d_rr = c[C_D_RR]
    msh_g = c[C_MSH_G]
    t_peak = c[C_T_PEAK]
    p_peak = c[C_P_PEAK]
    w_base = c[C_W_BASE]
    w_max = c[C_W_MAX]
    j_scale = c[C_J_SCALE]
    pac = c[C_TYRE_KIND] == TYRE_PAC2002
    vx = x[3]
    vy = x[4]
    r = x[5]
    phi = x[6]
    roll_rate = x[7]
    sin_phi = math.sin(phi)

    delta_f = steer_wheel_rad * inv_ratio + k_rf * phi
    delta_r = k_rr * phi
    cf = math.cos(delta_f)
    sf = math.sin(delta_f)
    cr = math.cos(delta_r)
    sr = math.sin(delta_r)

    long_t = c[C_LONG_TRANSFER] * x[24]
    m_lat = c[C_M_HG] * x[25] + msh_g * sin_phi
    lat_f = c[C_LAT_F] * m_lat
    lat_r = c[C_LAT_R] * m_lat
    fzs = C_FZ_STATIC
    fz4_0 = c[fzs] - long_t - lat_f
    fz4_1 = c[fzs + 1] - long_t + lat_f
    fz4_2 = c[fzs + 2] + long_t - lat_r
    fz4_3 = c[fzs + 3] + long_t + lat_r

    sum_fx = 0.0
    sum_fy = 0.0
    mz = 0.0
    co = cf
    s = sf
    for i in range(4):
        if i == 2:
            co = cr
            s = sr
        xi = c[C_XS + i]
        yi = c[C_YS + i]
        uu = vx - r * yi
        w = vy + r * xi
        vw = uu * co + w * s
        vs = w * co - uu * s
        avw = vw if vw >= 0.0 else -vw
        if i == 0:
            fz = fz4_0
        elif i == 1:
            fz = fz4_1
        elif i == 2:
            fz = fz4_2
        else:
            fz = fz4_3
        if fz < 0.0:
            fz = 0.0
        om = x[8 + i]
        rw = radius * om
        vref = avw if avw > veps else veps
        arw = rw if rw >= 0.0 else -rw
        den = arw if arw > vref else vref
        lam = (rw - vw) / den
        alpha = -math.atan(vs / vref)
        if pac:
            ft, fs_ss = pac2002_forces(c, lam, alpha, fz, u[8 + i], avw)
        else:
            ft, fs_ss = dugoff_forces(c, lam, alpha, fz, u[8 + i], avw)
        fs = x[20 + i]
        dx[20 + i] = (fs_ss - fs) * vref * inv_sigma
        fxv = ft * co - fs * s
        fyv = ft * s + fs * co
        sum_fx += fxv
        sum_fy += fyv
        mz += xi * fyv - yi * fxv

        tm = x[12 + i]
        tb = x[16 + i]
        fric = tb + d_rr * fz
        if om > w_eps:
            t_fric = fric
        elif om < -w_eps:
            t_fric = -fric
        else:
            t_fric = fric * om / w_eps
        dx[8 + i] = (ig * tm - radius * ft - t_fric) * inv_iw
        w_m = ig * om if om >= 0.0 else -ig * om
        if w_m <= w_base:
            t_lim = t_peak
        elif w_m <= w_max:
            t_lim = p_peak / w_m
        else:
            t_lim = 0.0
        cmd = u[i]
        if cmd > t_lim:
            cmd = t_lim
        elif cmd < -t_lim:
            cmd = -t_lim
        dx[12 + i] = (cmd - tm) * inv_tau_m
        bcmd = u[4 + i]
        tb_max = c[C_TB_MAX + i]
        if bcmd < 0.0:
            bcmd = 0.0
        elif bcmd > tb_max:
            bcmd = tb_max
        dx[16 + i] = (bcmd - tb) * inv_tau_b
        j_tyre = -j_scale * fz / den
        if -w_eps <= om and om <= w_eps:
            j = j_tyre - fric * inv_iw / w_eps
            stiff[i] = j
            stiff[4 + i] = j_tyre / j if j < 0.0 else 1.0
        else:
            stiff[i] = j_tyre
            stiff[4 + i] = 1.0
        aux[_AUX_FZ + i] = fz
        aux[_AUX_FT + i] = ft
        aux[_AUX_FS + i] = fs
        aux[_AUX_SLIP + i] = lam
        aux[_AUX_ALPHA + i] = alpha

    m_roll = msh_g * sin_phi - c[C_K_PHI] * phi - c[C_C_PHI] * roll_rate
    mi = C_MINV
    acc_y = c[mi] * sum_fy + c[mi + 1] * m_roll + c[mi + 2] * mz
    p_dot = c[mi + 1] * sum_fy + c[mi + 3] * m_roll + c[mi + 4] * mz
    r_dot = c[mi + 2] * sum_fy + c[mi + 4] * m_roll + c[mi + 5] * mz
    acc_x = (sum_fx - c[C_DRAG] * vx * (vx if vx >= 0.0 else -vx)
             + c[C_MSH] * roll_rate * r) * c[C_INV_M]
    psi = x[2]
    cpsi = math.cos(psi)
    spsi = math.sin(psi)
    inv_tau_lt = c[C_INV_TAU_LT]
    dx[0] = vx * cpsi - vy * spsi
    dx[1] = vx * spsi + vy * cpsi
    dx[2] = r
    dx[3] = acc_x + vy * r
    dx[4] = acc_y - vx * r
    dx[5] = r_dot
    dx[6] = roll_rate
    dx[7] = p_dot
    dx[24] = (acc_x - x[24]) * inv_tau_lt
    dx[25] = (acc_y - x[25]) * inv_tau_lt
    aux[_AUX_AX] = acc_x
    aux[_AUX_AY] = acc_y
    aux[_AUX_DELTA_F] = delta_f
    aux[3] = delta_r


@jit.kernel("void(float64[::1], float64[::1], float64[::1], float64, float64[::1], "
            "float64[::1])")
def fill_row(c: FloatArray, x: FloatArray, aux: FloatArray, steer_wheel_rad: float,
             u: FloatArray, row: FloatArray) -> None:
    """`Vehicle._row` without the columns the Python side sets (t_s, beta): state, aux,
    steering, μ = u[8:12] and the motors' electrical power (`MotorModel.electrical_power_w`
    summed FL..RR from 0.0 as the reference does)."""
    row[0] = 0.0
    row[1] = x[0]
    row[2] = x[1]
    row[3] = x[2]
    row[4] = x[3]
    row[5] = x[4]
    row[6] = x[5]
    row[7] = 0.0
    row[8] = aux[_AUX_AX]
    row[9] = aux[_AUX_AY]
    row[10] = x[6]
    row[11] = steer_wheel_rad
    row[12] = aux[_AUX_DELTA_F]
    ig = c[C_ROW_IG]
    iron = c[C_IRON]
    windage = c[C_WINDAGE]
    constant = c[C_CONST_LOSS]
    copper = c[C_COPPER]
    idle_torque = c[C_IDLE_TORQUE]
    idle_factor = c[C_IDLE_FACTOR]
    power = 0.0
    for i in range(4):
        row[13 + i] = x[8 + i]
        row[17 + i] = x[12 + i]
        row[21 + i] = x[16 + i]
        row[25 + i] = aux[_AUX_FZ + i]
        row[29 + i] = aux[_AUX_FT + i]
        row[33 + i] = aux[_AUX_FS + i]
        row[37 + i] = aux[_AUX_SLIP + i]
        row[41 + i] = aux[_AUX_ALPHA + i]
        row[45 + i] = u[8 + i]
        torque = x[12 + i]
        speed = ig * x[8 + i]
        w = abs(speed)
        spin = iron * w + windage * w * w * w + constant
        loss = (copper * torque * torque + spin if abs(torque) > idle_torque
                else idle_factor * spin)
        power += torque * speed + loss
    row[49] = power


@jit.kernel("int64(float64[::1], float64, float64, float64, float64, float64, float64)")
def step(w: FloatArray, steer_wheel_rad: float, dt_s: float, tm0: float, tm1: float,
         tm2: float, tm3: float) -> int:
    """`Vehicle.step` after its input checks, brake delay and road friction: one RHS
    evaluation, AB2, exact actuator lags, linearly implicit wheel speeds, stuck wheels.
    The (delayed) brake requests and μ are in w[W_U + 4:W_U + 12] (the caller writes them).

    Returns the number of wheel-steps with lift (0-4), plus STEP_REFUSED if the new state
    would not be finite; then the state, history, held inputs and rows are untouched and
    the candidate state is in w[W_XN:W_XN + 26]. On success the step-start truth row is in
    w[W_ROW_START:...], and the new state in w[W_X:...]."""
    c = w[N_WORK:]
    u = w[W_U:W_U + 12]
    u[0] = tm0
    u[1] = tm1
    u[2] = tm2
    u[3] = tm3
    x = w[W_X:W_X + N_STATES]
    f = w[W_F:W_F + N_STATES]
    xn = w[W_XN:W_XN + N_STATES]
    aux = w[W_AUX:W_AUX + N_AUX]
    stiff = w[W_STIFF:W_STIFF + 8]
    derivatives(c, x, steer_wheel_rad, u, f, stiff, aux)
    # Adams-Bashforth 2; the first step after a reset has no history: explicit Euler.
    f_prev = w[W_FP:W_FP + N_STATES] if w[W_HAS_PREV] != 0.0 else f
    dt_prev = w[W_DT_PREV]
    ratio = 0.5 * dt_s / (dt_prev if dt_prev > 0.0 else dt_s)
    c1 = dt_s * (1.0 + ratio)
    c0 = dt_s * ratio
    for k in range(N_STATES):
        xn[k] = x[k] + c1 * f[k] - c0 * f_prev[k]
    # Exact first-order lags of the actuators (Vehicle._lag_factors).
    tau_m = c[C_TAU_M]
    tau_b = c[C_TAU_B]
    e_m = math.exp(-dt_s / tau_m)
    e_b = math.exp(-dt_s / tau_b)
    for k in range(12, 16):
        target = x[k] + tau_m * f[k]
        xn[k] = target + (x[k] - target) * e_m
    for k in range(16, 20):
        target = x[k] + tau_b * f[k]
        xn[k] = target + (x[k] - target) * e_b
    # Wheel speeds: linearly implicit Euler about the moving slip equilibrium, stuck wheels.
    inv_r = c[C_INV_R]
    w_eps = c[C_STEP_W_EPS]
    d_rr = c[C_STEP_D_RR]
    ig = c[C_STEP_IG]
    radius = c[C_STEP_RADIUS]
    lifted = 0
    for i in range(4):
        k = 8 + i
        w_star = (f[3] - f[5] * c[C_YS + i]) * inv_r * stiff[4 + i]
        om = x[k] + dt_s * w_star + dt_s * (f[k] - w_star) / (1.0 - dt_s * stiff[i])
        fz = aux[_AUX_FZ + i]
        if (-w_eps <= om and om <= w_eps) or om * x[k] < 0.0:
            drive = ig * xn[12 + i] - radius * aux[_AUX_FT + i]
            if abs(drive) <= xn[16 + i] + d_rr * fz:
                om = 0.0
        xn[k] = om
        if fz <= 0.0:
            lifted += 1
    # The reference tests math.isfinite(sum(x_new)) (CPython 3.11: a plain left-to-right
    # float sum from 0), so a finite state whose sum overflows is refused there too.
    total = 0.0
    for k in range(N_STATES):
        total += xn[k]
    if not math.isfinite(total):
        return lifted + STEP_REFUSED
    fill_row(c, x, aux, steer_wheel_rad, u, w[W_ROW_START:W_ROW_START + N_ROW])
    fp = w[W_FP:W_FP + N_STATES]
    for k in range(N_STATES):
        fp[k] = f[k]
        x[k] = xn[k]
    for k in range(12):
        w[W_HELD + k] = u[k]
    w[W_STEER] = steer_wheel_rad
    w[W_DT_PREV] = dt_s
    w[W_HAS_PREV] = 1.0
    return lifted


@jit.kernel("void(float64[::1])")
def truth_now(w: FloatArray) -> None:
    """`Vehicle._aux_now` + `_row` at the current state with the held inputs: the truth row
    (without t_s and beta) into w[W_ROW_NOW:...], the aux into w[W_TAUX:...]."""
    c = w[N_WORK:]
    held = w[W_HELD:W_HELD + 12]
    aux = w[W_TAUX:W_TAUX + N_AUX]
    x = w[W_X:W_X + N_STATES]
    steer = w[W_STEER]
    derivatives(c, x, steer, held, w[W_TF:W_TF + N_STATES], w[W_TSTIFF:W_TSTIFF + 8], aux)
    fill_row(c, x, aux, steer, held, w[W_ROW_NOW:W_ROW_NOW + N_ROW])
