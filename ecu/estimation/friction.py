"""Hybrid tyre-road friction estimator (algorithms.md §2.4-§2.6).

Per wheel: excitation class (none / small / large). Per *group* of wheels that share a
road patch — each wheel alone, left side, right side, front axle, rear axle — one μ̂:

* large excitation in the group -> recursive Bayes over μ hypotheses, likelihoods of the
  group's large-class wheels summed in the log domain;
* small excitation only -> GRNN mean over the group's small-class wheels, first-order
  filtered;
* none -> hold.

The chosen source drives a first-order, rate-limited, clipped output. Sides make a split-μ
road visible; axles show a change of surface under the front wheels first; per-wheel values
feed the UKF's tyre model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from ecu.estimation.bayes import BayesMu, gaussian_loglik
from ecu.estimation.excitation import _LARGE, _NONE, _SMALL, ExcitationClassifier
from ecu.estimation.friction_data import FrictionModel
from ecu.estimation.grnn import features
from ecu.estimation.params import FrictionTuning

Array = NDArray[np.float64]

GROUP_NAMES = ("FL", "FR", "RL", "RR", "left", "right", "front", "rear")
# Membership of wheels (FL, FR, RL, RR) in each group.
MEMBERSHIP = np.array([
    [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1],
    [1, 0, 1, 0], [0, 1, 0, 1], [1, 1, 0, 0], [0, 0, 1, 1],
], dtype=float)
WHEELS = slice(0, 4)
SIDES = slice(4, 6)
AXLES = slice(6, 8)


class Source(IntEnum):
    HOLD = 0
    GRNN = 1
    BAYES = 2


_HOLD, _GRNN, _BAYES = int(Source.HOLD), int(Source.GRNN), int(Source.BAYES)  # for numpy


@dataclass(frozen=True)
class FrictionInputs:
    """Per-wheel quantities from the upper layer (FL, FR, RL, RR)."""

    slip: Array  # 1
    tan_alpha: Array  # 1
    fx: Array  # N (wheel frame)
    fy: Array  # N (wheel frame)
    fy_std: Array  # N, 1-sigma uncertainty of fy (UKF posterior)
    fz: Array  # N
    valid: NDArray[np.bool_]  # wheel usable this step (speed valid, load > 0, finite)


@dataclass(frozen=True)
class AxlePair:
    """Vehicle-level lateral data that need no side-slip estimate (see
    HypothesisCurves.lateral_pair_loglik)."""

    y_front: float  # 1, front axle lateral force / front axle load
    y_rear: float  # 1
    d_alpha: float  # rad, δ − L γ / v_x
    fz_front: float  # N, per wheel (mean of the axle)
    fz_rear: float  # N, per wheel


@dataclass(frozen=True)
class FrictionEstimate:
    mu: Array  # (8,) per group, GROUP_NAMES order
    excitation: NDArray[np.int_]  # (8,) Excitation per group (max over its wheels)
    source: NDArray[np.int_]  # (8,) Source per group
    wheel_excitation: NDArray[np.int_]  # (4,)


class FrictionEstimator:
    """`step(inputs, now_ns, dt) -> FrictionEstimate`; pure apart from its own state."""

    def __init__(self, model: FrictionModel, tuning: FrictionTuning) -> None:
        self.model = model
        self.t = tuning
        self.classifier = ExcitationClassifier(tuning)
        n_groups = MEMBERSHIP.shape[0]
        self.bayes = BayesMu(model.curves.mu, tuning.bayes_forgetting, tuning.bayes_floor,
                             n_groups=n_groups)
        self.mu = np.full(n_groups, tuning.mu_initial)
        self.grnn_state = self.mu.copy()
        self.source = np.full(n_groups, int(Source.HOLD))

    def step(self, inp: FrictionInputs, now_ns: int, dt: float,
             pair: AxlePair | None = None) -> FrictionEstimate:
        fz = np.where(inp.valid, np.maximum(inp.fz, 1.0), 1.0)
        fxn = inp.fx / fz
        fyn = inp.fy / fz
        kappa = np.hypot(inp.slip, inp.tan_alpha)
        rho = np.hypot(fxn, fyn)
        finite = np.isfinite(kappa) & np.isfinite(rho) & inp.valid
        slip, tan_a = inp.slip, inp.tan_alpha
        if not finite.all():  # sanitise once; unusable wheels count as not excited
            kappa = np.where(finite, kappa, np.nan)
            rho = np.where(finite, rho, np.nan)
            slip, tan_a = np.where(finite, slip, 0.0), np.where(finite, tan_a, 0.0)
            fxn, fyn = np.where(finite, fxn, 0.0), np.where(finite, fyn, 0.0)
        wheel_cls = self.classifier.step(kappa, rho, now_ns)
        wheel_cls[~finite] = _NONE
        large = (wheel_cls == _LARGE).astype(float)
        small = (wheel_cls == _SMALL).astype(float)
        n_large = MEMBERSHIP @ large
        n_small = MEMBERSHIP @ small
        group_cls = np.where(n_large > 0, _LARGE, np.where(n_small > 0, _SMALL, _NONE))
        fxa, fya = np.abs(fxn), np.abs(fyn)

        target = self.mu.copy()
        use_bayes = n_large > 0
        if use_bayes.any():
            px, py = self.model.curves.predict(slip, tan_a, fz)
            # The UKF splits the well-observed axle lateral force between left and right
            # mostly through its tyre model; its posterior std says how far to trust each
            # wheel's Fy, so it widens that wheel's lateral likelihood.
            sig_y = np.sqrt(self.t.bayes_noise_y ** 2 + (inp.fy_std / fz) ** 2)
            ll = gaussian_loglik(fxa, fya, px, py, self.t.bayes_noise_x, sig_y)
            group_ll = (MEMBERSHIP * large) @ ll
            if pair is not None and max(abs(pair.y_front), abs(pair.y_rear)) >= self.t.force_large:
                # Break the β–μ loop for the axles: the wheel likelihoods above use slip
                # angles from the UKF's β, which itself comes from the tyre model at μ̂; the
                # axle pair needs only measured signals. Added to both axle groups.
                pl = self.model.curves.lateral_pair_loglik(
                    pair.y_front, pair.y_rear, pair.d_alpha, pair.fz_front, pair.fz_rear,
                    self.t.pair_noise)
                group_ll[AXLES] += pl
            self.bayes.update(group_ll, use_bayes)
            target = np.where(use_bayes, self.bayes.mmse(), target)

        use_grnn = (~use_bayes) & (n_small > 0)
        entering = use_grnn & (self.source != _GRNN)
        # A GRNN episode starts from the current output so the switch is bumpless.
        self.grnn_state = np.where(entering, self.mu, self.grnn_state)
        if use_grnn.any():
            sel = small > 0.0  # only these rows enter g_group (the others are × 0)
            g_wheel = np.zeros(small.shape[0])
            g_wheel[sel] = self.model.grnn.predict(features(slip[sel], tan_a[sel], fxa[sel],
                                                            fya[sel]))
            g_group = ((MEMBERSHIP * small) @ g_wheel) / np.maximum(n_small, 1.0)
            a = _lowpass_gain(dt, self.t.grnn_time_constant)
            self.grnn_state = np.where(use_grnn,
                                       self.grnn_state + a * (g_group - self.grnn_state),
                                       self.grnn_state)
            target = np.where(use_grnn, self.grnn_state, target)

        self.source = np.where(use_bayes, _BAYES, np.where(use_grnn, _GRNN, _HOLD))
        a = _lowpass_gain(dt, self.t.output_time_constant)
        lim = self.t.output_rate_limit * dt
        step = np.minimum(np.maximum(a * (target - self.mu), -lim), lim)
        self.mu = np.minimum(np.maximum(self.mu + step, self.t.mu_min), self.t.mu_max)
        return FrictionEstimate(self.mu.copy(), group_cls.astype(int), self.source.copy(),
                                wheel_cls.astype(int))


def _lowpass_gain(dt: float, tau: float) -> float:
    """Exact discrete gain of a first-order lag (1 for τ = 0)."""
    return 1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau)
