"""Linear cornering-stiffness estimation per axle (algorithms.md §3.5), for the DYC
feedforward.

Side slip β is not measured, so the per-axle regressions F_y = C α of §3.5 would need the
UKF's β — which itself comes from the tyre model with the nominal stiffness (circular).
Eliminating β between the axles gives a regression that needs only measured signals:

    α_f − α_r = δ − L γ / v_x = F_yf / C_f − F_yr / C_r

with the axle forces from the inertial balance (algorithms.md §2.4 (ii)):

    Y_f = (b m a_y + I_z γ̇ − M_z,X)/L,   Y_r = (a m a_y − I_z γ̇ + M_z,X)/L,
    F_yf = (Y_f − ΣF_x,front sin δ)/cos δ,   F_yr = Y_r.

A two-parameter RLS with forgetting on the compliance ratios θ = (C_f,nom/C_f, C_r,nom/C_r)
estimates both axles. Steady cornering fixes only the understeer gradient (F_yf/F_yr = b/a);
the yaw-acceleration term of transients (weaving) separates the axles. Regressor and target
pass the same low-pass filter so the regression stays exact while differentiation noise of
γ̇ is removed. Updates are gated to the linear range; P is bounded so it cannot wind up
while the data are collinear.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ecu.estimation.params import CorneringTuning, VehicleCalibration

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CorneringInputs:
    ay: float  # m/s², measured
    yaw_rate: float  # rad/s, measured
    delta: float  # rad, front road-wheel angle
    vx: float  # m/s, estimated
    fx: Array  # N, longitudinal tyre forces FL, FR, RL, RR (wheel frame)


class _Lowpass2:
    """Two cascaded first-order lags (exact discretisation) on a vector."""

    def __init__(self, n: int, cutoff_hz: float) -> None:
        self.tau = 1.0 / (2.0 * np.pi * cutoff_hz)
        self.s1 = np.zeros(n)
        self.s2 = np.zeros(n)
        self.started = False

    def step(self, u: Array, dt: float) -> Array:
        if not self.started:
            self.s1 = u.copy()
            self.s2 = u.copy()
            self.started = True
        a = 1.0 - np.exp(-dt / self.tau)
        self.s1 = self.s1 + a * (u - self.s1)
        self.s2 = self.s2 + a * (self.s1 - self.s2)
        return self.s2.copy()


class CorneringStiffnessRls:
    """`step(inputs, dt)`; `front`, `rear` [N/rad] are the current axle estimates."""

    def __init__(self, vehicle: VehicleCalibration, tuning: CorneringTuning) -> None:
        self.v = vehicle
        self.t = tuning
        self.c_nom = np.array([vehicle.front_axle_cornering_stiffness,
                               vehicle.rear_axle_cornering_stiffness])
        self.theta = np.ones(2)
        self.P0 = np.eye(2) * tuning.initial_std_compliance ** 2
        self.P = self.P0.copy()
        self._trace0 = float(np.trace(self.P0))
        self.filter = _Lowpass2(6, tuning.filter_cutoff)
        self._hist: list[Array] = []
        self.updates = 0

    @property
    def scale(self) -> Array:
        """Estimated C / C_nom per axle (front, rear), clipped to the plausible band."""
        return np.minimum(np.maximum(1.0 / np.maximum(self.theta, 1e-6), self.t.stiffness_lo),
                          self.t.stiffness_hi)  # = np.clip, at a fifth of its call cost

    @property
    def front(self) -> float:
        return float(self.c_nom[0] * self.scale[0])

    @property
    def rear(self) -> float:
        return float(self.c_nom[1] * self.scale[1])

    def step(self, inp: CorneringInputs, dt: float) -> bool:
        """Fold in one sample; returns True if the RLS was updated (gates passed)."""
        v = self.v
        y_pos = np.array([v.track_front, -v.track_front, v.track_rear, -v.track_rear]) / 2.0
        cd = np.cos(inp.delta)
        mzx = -float(y_pos[:2] @ inp.fx[:2]) * cd - float(y_pos[2:] @ inp.fx[2:])
        fx_sin = float(inp.fx[0] + inp.fx[1]) * np.sin(inp.delta)
        vx = max(inp.vx, 1.0)
        raw = np.array([inp.ay, inp.yaw_rate, inp.delta, v.wheelbase * inp.yaw_rate / vx,
                        mzx, fx_sin])
        if not np.all(np.isfinite(raw)):
            return False
        filt = self.filter.step(raw, dt)
        self._hist.append(filt)
        if len(self._hist) < 3:
            return False
        f_prev, f_mid, f_now = self._hist[-3], self._hist[-2], self._hist[-1]
        self._hist.pop(0)
        # Central difference of the filtered yaw rate, everything else at the middle sample.
        yaw_acc = (f_now[1] - f_prev[1]) / (2.0 * dt)
        ay, _, delta, lr_v, mz, fxs = f_mid
        if not (inp.vx >= self.t.speed_min
                and self.t.lateral_accel_min <= abs(ay) <= self.t.lateral_accel_max):
            return False
        m, iz, a, b, L = v.mass, v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle, v.wheelbase
        fyf = ((b * m * ay + iz * yaw_acc - mz) / L - fxs) / np.cos(delta)
        fyr = (a * m * ay - iz * yaw_acc + mz) / L
        # Scaled by the regression noise so P is the parameter covariance (unit-variance
        # residual form of RLS).
        sig = self.t.regression_noise
        phi = np.array([fyf / self.c_nom[0], -fyr / self.c_nom[1]]) / sig
        y = (delta - lr_v) / sig
        lam = self.t.forgetting
        Pphi = self.P @ phi
        k = Pphi / (lam + phi @ Pphi)
        self.theta = self.theta + k * (y - phi @ self.theta)
        P = (self.P - np.outer(k, Pphi)) / lam
        P = 0.5 * (P + P.T)
        # Anti-windup: along directions the data do not excite, forgetting would grow P
        # without bound; cap it at the prior.
        tr = P[0, 0] + P[1, 1]  # = np.trace(P), without its call overhead
        if tr > self._trace0:
            P *= self._trace0 / tr
        self.P = P
        self.updates += 1
        return True
