"""Excitation classifier (algorithms.md §2.4): none / small / large per wheel.

Inputs are the resultant slip κ = sqrt(s² + tan²α) and the utilised friction
ρ = sqrt(Fx² + Fy²)/Fz. The raw class uses the thresholds; a change of class needs the
raw class to clear the boundary by the hysteresis margin *and* to persist for the dwell
time, so noise near a boundary does not make the estimator chatter between GRNN and Bayes.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from ecu.estimation.params import FrictionTuning

Array = NDArray[np.float64]


class Excitation(IntEnum):
    NONE = 0
    SMALL = 1
    LARGE = 2


# Plain ints for numpy calls: an IntEnum argument costs numpy ~7x more (measured ~55 µs
# instead of ~8 µs for two nested np.where on the shared box).
_NONE, _SMALL, _LARGE = int(Excitation.NONE), int(Excitation.SMALL), int(Excitation.LARGE)


def raw_class(kappa: Array, rho: Array, tun: FrictionTuning, margin: float) -> NDArray[np.int_]:
    """Class per wheel with the boundaries moved by `margin` (fraction, ±)."""
    lo = 1.0 + margin
    none = (kappa < tun.slip_none * lo) | (rho < tun.force_none * lo)
    large = (kappa >= tun.slip_large * lo) | (rho >= tun.force_large * lo)
    return np.where(large, _LARGE, np.where(none, _NONE, _SMALL))


class ExcitationClassifier:
    """Per-wheel class with hysteresis and minimum dwell; `step(kappa, rho, now_ns)`."""

    def __init__(self, tuning: FrictionTuning, n_wheels: int = 4) -> None:
        self.t = tuning
        self.state = np.full(n_wheels, int(Excitation.NONE))
        self._candidate = self.state.copy()
        self._since_ns = np.zeros(n_wheels, dtype=np.int64)

    def step(self, kappa: Array, rho: Array, now_ns: int) -> NDArray[np.int_]:
        h = self.t.hysteresis
        up = raw_class(kappa, rho, self.t, +h)  # stricter when moving up
        down = raw_class(kappa, rho, self.t, -h)  # ... and when moving down
        # A wheel moves up only if even the raised boundary is cleared, down only if even the
        # lowered one is; otherwise it stays.
        target = np.where(up > self.state, up, np.where(down < self.state, down, self.state))
        target[~(np.isfinite(kappa) & np.isfinite(rho))] = _NONE
        changed = target != self._candidate
        self._candidate = np.where(changed, target, self._candidate)
        self._since_ns = np.where(changed, now_ns, self._since_ns)
        dwell_ns = round(self.t.dwell * 1e9)
        ripe = (now_ns - self._since_ns) >= dwell_ns
        self.state = np.where(ripe, self._candidate, self.state)
        return self.state.copy()
