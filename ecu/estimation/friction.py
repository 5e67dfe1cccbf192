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
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from ecu.estimation import friction_kernel
from ecu.estimation.bayes import BayesMu
from ecu.estimation.excitation import _LARGE, _NONE, _SMALL, ExcitationClassifier
from ecu.estimation.friction_data import FrictionModel
from ecu.estimation.params import FrictionTuning

Array = NDArray[np.float64]
FloatSeq = Sequence[float] | Array  # 4 values, FL, FR, RL, RR (lists on the ECU's hot path)

GROUP_NAMES = ("FL", "FR", "RL", "RR", "left", "right", "front", "rear")
# Membership of wheels (FL, FR, RL, RR) in each group.
MEMBERSHIP = np.array([
    [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1],
    [1, 0, 1, 0], [0, 1, 0, 1], [1, 1, 0, 0], [0, 0, 1, 1],
], dtype=float)
WHEELS = slice(0, 4)
SIDES = slice(4, 6)
AXLES = slice(6, 8)
# The same membership as wheel indices per group.
GROUPS: tuple[tuple[int, ...], ...] = tuple(
    tuple(int(i) for i in np.flatnonzero(row)) for row in MEMBERSHIP)
assert GROUPS == ((0,), (1,), (2,), (3,), (0, 2), (1, 3), (0, 1), (2, 3))  # _group_counts


class Source(IntEnum):
    HOLD = 0
    GRNN = 1
    BAYES = 2


_HOLD, _GRNN, _BAYES = int(Source.HOLD), int(Source.GRNN), int(Source.BAYES)  # for numpy


@dataclass(frozen=True)
class FrictionInputs:
    """Per-wheel quantities from the upper layer (FL, FR, RL, RR)."""

    slip: FloatSeq  # 1
    tan_alpha: FloatSeq  # 1
    fx: FloatSeq  # N (wheel frame)
    fy: FloatSeq  # N (wheel frame)
    fy_std: FloatSeq  # N, 1-sigma uncertainty of fy (UKF posterior)
    fz: FloatSeq  # N
    valid: Sequence[bool] | NDArray[np.bool_]  # wheel usable (speed valid, load > 0, finite)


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
    """`step(inputs, now_ns, dt) -> FrictionEstimate`; pure apart from its own state.

    The per-wheel and per-group bookkeeping runs on Python floats and ints (the state
    `mu_list`, `grnn_state`, `source_list` in GROUP_NAMES order): on 4- and 8-element arrays a
    numpy call costs more than the arithmetic it does (`mu` and `source` are array views of
    the lists for callers and tests). The Bayes branch over the μ hypotheses (curves,
    likelihoods, axle pair, recursion, posterior means) is one compiled call
    (`friction_kernel.bayes_step`; `compiled=False` runs the numpy reference); the GRNN over
    its 1500 centres stays numpy (its AVX-512 exp beats a scalar loop:
    benchmarks/friction_kernel.py). Only the wheels that enter a result are evaluated (the
    others were multiplied by 0)."""

    def __init__(self, model: FrictionModel, tuning: FrictionTuning, *,
                 compiled: bool = True) -> None:
        """`compiled`: the Bayes branch in one call of `friction_kernel.bayes_step` (the
        production path); False runs the numpy reference it must reproduce (tests)."""
        self.model = model
        self.compiled = compiled
        self.t = tuning
        self.classifier = ExcitationClassifier(tuning)
        n_groups = MEMBERSHIP.shape[0]
        self.bayes = BayesMu(model.curves.mu, tuning.bayes_forgetting, tuning.bayes_floor,
                             n_groups=n_groups)
        self.mu_list: list[float] = [tuning.mu_initial] * n_groups
        self.grnn_state = list(self.mu_list)
        self.source_list: list[int] = [_HOLD] * n_groups
        self._n_mu = int(model.curves.mu.size)
        self._noise_y2 = tuning.bayes_noise_y ** 2
        # Per set of large-class wheels (at most 15): see _bayes_plan.
        self._plans: dict[tuple[int, ...], tuple[list[int], Array, slice | None]] = {}
        # The kernel's constant arguments and work arrays (C-contiguous, as its signature
        # demands), made once.
        c = model.curves
        self._k_curves = (np.ascontiguousarray(c._by_load),
                          np.ascontiguousarray(c.loads, dtype=float),
                          np.ascontiguousarray(c._load_index), np.ascontiguousarray(c._g_bc))
        self._k_membership = np.ascontiguousarray(MEMBERSHIP)
        self._k_pair_groups = np.arange(AXLES.start, AXLES.stop, dtype=np.int64)
        self._k_mu = np.ascontiguousarray(c.mu, dtype=float)
        self._k_group_ll = np.zeros((n_groups, self._n_mu))
        self._k_mmse = np.zeros(n_groups)
        self._k_scratch = np.zeros((5, self._n_mu))  # ≤ 4 wheel rows + the axle pair
        self._k_no_pair = np.zeros(friction_kernel.N_PAIR_INPUTS)
        self._k_wheels: dict[tuple[int, ...], NDArray[np.int64]] = {}

    def _bayes_plan(self, rows: tuple[int, ...]) -> tuple[list[int], Array, slice | None]:
        """For the large-class wheels `rows`: the groups with one of them (increasing), the
        membership block (groups × rows) and the slice of the axle groups among them."""
        plan = self._plans.get(rows)
        if plan is None:
            active = [g for g, members in enumerate(GROUPS) if any(i in rows for i in members)]
            block = np.ascontiguousarray(MEMBERSHIP[np.ix_(active, list(rows))])
            pos = [k for k, g in enumerate(active) if g in (AXLES.start, AXLES.start + 1)]
            # Axle groups are the last two, so those active form a contiguous tail.
            axle = slice(pos[0], pos[-1] + 1) if pos else None
            plan = self._plans[rows] = (active, block, axle)
        return plan

    def _bayes_reference(self, rows: list[int], slip: list[float], tan_a: list[float],
                         fz: list[float], fxa: list[float], fya: list[float],
                         sigma_y: list[float], pair: AxlePair | None) -> list[float]:
        """The Bayes branch in numpy (the oracle of `_bayes_compiled`): the large-class
        wheels `rows` with their inputs, the axle pair if given; the posterior mean of
        every group (those without a large-class wheel keep their belief)."""
        # The large-class wheels' curves and likelihoods in one pass (= predict, then
        # gaussian_loglik: the same operations, fewer numpy calls).
        ll = self.model.curves.wheel_loglik(slip, tan_a, fz, fxa, fya, self.t.bayes_noise_x,
                                            sigma_y)
        # Summed per group over its large-class wheels, for the groups with one (the
        # active ones) only: = MEMBERSHIP @ (ll in the large rows, 0 elsewhere), rows of
        # the active groups (sums of at most two rows, exact in any order).
        active, block, axle_rows = self._bayes_plan(tuple(rows))
        group_ll = block @ ll
        if pair is not None:
            pl = self.model.curves.lateral_pair_loglik(
                pair.y_front, pair.y_rear, pair.d_alpha, pair.fz_front, pair.fz_rear,
                self.t.pair_noise)
            if axle_rows is not None:
                group_ll[axle_rows] += pl
        self.bayes.update_rows(active, group_ll)
        return list(self.bayes.mmse().tolist())

    def _bayes_compiled(self, rows: list[int], slip: list[float], tan_a: list[float],
                        fz: list[float], fxa: list[float], fya: list[float],
                        sigma_y: list[float], pair: AxlePair | None) -> list[float]:
        """`_bayes_reference` in one kernel call (friction_kernel.bayes_step, the same
        numbers to ≤ 1e-12); entries of groups without a large-class wheel are not
        posterior means (the caller does not read them)."""
        key = tuple(rows)
        wheels = self._k_wheels.get(key)
        if wheels is None:
            wheels = self._k_wheels[key] = np.array(rows, dtype=np.int64)
        win = np.array([(s, t, f, yx, yy, sy) for s, t, f, yx, yy, sy
                        in zip(slip, tan_a, fz, fxa, fya, sigma_y, strict=True)])
        if pair is None:
            pin, use_pair = self._k_no_pair, False
        else:
            pin = np.array((pair.y_front, pair.y_rear, pair.d_alpha, pair.fz_front,
                            pair.fz_rear, self.t.pair_noise))
            use_pair = True
        b = self.bayes
        by_load, loads, load_index, g_bc = self._k_curves
        friction_kernel.bayes_step(
            wheels, win, self.t.bayes_noise_x, pin, use_pair, by_load, loads, load_index,
            g_bc, self._k_membership, self._k_pair_groups, b.log_prior, b.rho, b.floor,
            self._k_mu, b.log_post, b._post, self._k_group_ll, self._k_mmse,
            self._k_scratch)
        return list(self._k_mmse.tolist())

    @property
    def mu(self) -> Array:
        """μ̂ per group (8,), GROUP_NAMES order."""
        return np.array(self.mu_list)

    @property
    def source(self) -> NDArray[np.int_]:
        """Source per group (8,) of the last step."""
        return np.array(self.source_list)

    def step(self, inp: FrictionInputs, now_ns: int, dt: float,
             pair: AxlePair | None = None) -> FrictionEstimate:
        isfinite = math.isfinite
        slip, tan_a = _floats(inp.slip), _floats(inp.tan_alpha)
        valid = _flags(inp.valid)
        fz, fxn, fyn = [1.0] * 4, [0.0] * 4, [0.0] * 4
        for i, (f, fx, fy) in enumerate(zip(_floats(inp.fz), _floats(inp.fx),
                                            _floats(inp.fy), strict=True)):
            z = (f if f >= 1.0 or f != f else 1.0) if valid[i] else 1.0  # np.maximum keeps NaN
            fz[i] = z
            fxn[i] = fx / z
            fyn[i] = fy / z
        # One np.hypot for κ and ρ of all wheels (math.hypot rounds differently in ~1 % of
        # cases; these feed the classifier thresholds).
        hyp = np.hypot(slip + fxn, tan_a + fyn).tolist()
        kappa, rho = hyp[:4], hyp[4:]
        finite = [isfinite(k) and isfinite(r) and ok
                  for k, r, ok in zip(kappa, rho, valid, strict=True)]
        all_finite = all(finite)
        if not all_finite:  # sanitise once; unusable wheels count as not excited
            nan = math.nan
            for i, ok in enumerate(finite):
                if not ok:
                    kappa[i] = rho[i] = nan
                    slip[i] = tan_a[i] = fxn[i] = fyn[i] = 0.0
        wheel_cls = self.classifier.step(kappa, rho, now_ns)
        if not all_finite:
            wheel_cls = [c if ok else _NONE for c, ok in zip(wheel_cls, finite, strict=True)]
        large = [c == _LARGE for c in wheel_cls]
        small = [c == _SMALL for c in wheel_cls]
        n_large, n_small = _group_counts(large), _group_counts(small)
        group_cls = [_LARGE if nl else (_SMALL if ns else _NONE)
                     for nl, ns in zip(n_large, n_small, strict=True)]
        fxa = [abs(f) for f in fxn]
        fya = [abs(f) for f in fyn]

        target = list(self.mu_list)
        use_bayes = [nl > 0 for nl in n_large]
        if any(large):
            rows = [i for i in range(4) if large[i]]
            # The UKF splits the well-observed axle lateral force between left and right
            # mostly through its tyre model; its posterior std says how far to trust each
            # wheel's Fy, so it widens that wheel's lateral likelihood.
            fy_std, ny2 = _floats(inp.fy_std), self._noise_y2
            sigma_y = [math.sqrt(ny2 + (fy_std[i] / fz[i]) * (fy_std[i] / fz[i])) for i in rows]
            # Break the β–μ loop for the axles: the wheel likelihoods use slip angles from
            # the UKF's β, which itself comes from the tyre model at μ̂; the axle pair needs
            # only measured signals. Added to both axle groups when a force is large.
            use_pair = pair is not None and \
                max(abs(pair.y_front), abs(pair.y_rear)) >= self.t.force_large
            bayes = self._bayes_compiled if self.compiled else self._bayes_reference
            mmse = bayes(rows, [slip[i] for i in rows], [tan_a[i] for i in rows],
                         [fz[i] for i in rows], [fxa[i] for i in rows], [fya[i] for i in rows],
                         sigma_y, pair if use_pair else None)
            target = [m if b else t for m, b, t in zip(mmse, use_bayes, target, strict=True)]

        source, mu, grnn_state = self.source_list, self.mu_list, self.grnn_state
        use_grnn = [(not b) and ns > 0 for b, ns in zip(use_bayes, n_small, strict=True)]
        for g, ug in enumerate(use_grnn):
            if ug and source[g] != _GRNN:
                # A GRNN episode starts from the current output so the switch is bumpless.
                grnn_state[g] = mu[g]
        if any(use_grnn):
            sel = [i for i in range(4) if small[i]]
            pred = self.model.grnn.predict(np.array(
                [[abs(slip[i]), abs(tan_a[i]), fxa[i], fya[i]] for i in sel])).tolist()
            g_wheel = [0.0] * 4
            for i, m in zip(sel, pred, strict=True):
                g_wheel[i] = m
            a = _lowpass_gain(dt, self.t.grnn_time_constant)
            for g, members in enumerate(GROUPS):
                if use_grnn[g]:
                    # Mean over the group's small-class wheels (the others hold 0).
                    total = g_wheel[members[0]] + g_wheel[members[1]] if len(members) == 2 \
                        else g_wheel[members[0]]
                    s = grnn_state[g]
                    s = s + a * (total / max(float(n_small[g]), 1.0) - s)
                    grnn_state[g] = s
                    target[g] = s

        new_source = [_BAYES if b else (_GRNN if ug else _HOLD)
                      for b, ug in zip(use_bayes, use_grnn, strict=True)]
        # Both axles run on the same road, the rear L/v_x behind the front. An axle without
        # large excitation of its own cannot resolve μ (small-class identifiability, docs/
        # estimation.md: near ρ 0.25 on μ 0.3 the slip differs from a dry tyre's by 0.003,
        # 0.06 m/s of wheel speed, and the GRNN reads 0.48 even from the true inputs), so it
        # takes the other axle's Bayes estimate when that is lower. Lower only: a low value is
        # the safe side for the DYC bounds, and a dry reading on one axle says nothing about
        # a low-μ patch the other has just entered. A wheel does the same with the wheel on
        # its own track (FL with RL, FR with RR): the controller reads the wheel values, and
        # with the axle rule alone the front wheels stayed at 0.41-0.75 for 2 s after a
        # 0.9 -> 0.3 step while the front axle met it (campaign, estimation item). Left and
        # right are never mixed, so split μ stays visible; the sides keep their own values.
        for g, other in _TRACK_PAIRS:
            if not use_bayes[g] and use_bayes[other] and target[other] < target[g]:
                target[g] = target[other]
                new_source[g] = _BAYES  # the next GRNN episode starts from this output
        self.source_list = new_source
        a = _lowpass_gain(dt, self.t.output_time_constant)
        lim = self.t.output_rate_limit * dt
        lo, hi = self.t.mu_min, self.t.mu_max
        # min/max with the variable first propagate NaN like np.minimum / np.maximum.
        self.mu_list = [min(max(m + min(max(a * (t - m), -lim), lim), lo), hi)
                   for t, m in zip(target, mu, strict=True)]
        return FrictionEstimate(np.array(self.mu_list), np.array(group_cls),
                                np.array(self.source_list), np.array(wheel_cls))


# (group, its partner on the same track) in GROUP_NAMES order: the wheels FL-RL and FR-RR,
# the axles front-rear.
_TRACK_PAIRS = ((0, 2), (2, 0), (1, 3), (3, 1), (6, 7), (7, 6))


def _group_counts(flags: list[bool]) -> list[int]:
    """Members with the flag per group (= MEMBERSHIP @ flags, GROUPS spelt out)."""
    f0, f1, f2, f3 = flags
    return [f0, f1, f2, f3, f0 + f2, f1 + f3, f0 + f1, f2 + f3]


def _flags(a: Sequence[bool] | NDArray[np.bool_]) -> list[bool]:
    return a.tolist() if isinstance(a, np.ndarray) else [bool(v) for v in a]


def _floats(a: FloatSeq) -> list[float]:
    """A fresh list of the values (ndarray.tolist is the cheap conversion)."""
    return a.tolist() if isinstance(a, np.ndarray) else list(a)


def _lowpass_gain(dt: float, tau: float) -> float:
    """Exact discrete gain of a first-order lag (1 for τ = 0)."""
    return 1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau)
