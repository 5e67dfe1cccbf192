"""Estimator.step reproduces its golden vectors (tests/data/estimation_golden_*.npz).

The vectors are the inputs the ECU fed its estimator in lockstep DLCs (immc / kkt, μ = 1.0
and 0.5) and a segment with injected NaN / inf / spikes / bad time stamps, with the outputs
of the estimator as it was when they were recorded (tests/data/make_estimation_golden.py).
They pin the numbers through speed work: an optimisation must not change them.

Tolerance: 1e-9 of each component's largest magnitude over the sequence (a per-element
relative error is meaningless for signals that cross zero, e.g. vy or a lateral force).
Integer outputs (counters, classes, sources) must match exactly. A deliberate change of the
estimator's behaviour regenerates the outputs with
`python tests/data/make_estimation_golden.py --replay`.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "data"))

from make_estimation_golden import (
    CASES,
    path_of,
    replay,
    unpack_inputs,
)

REL = 1e-9


@pytest.fixture(scope="module", params=[*CASES, "faults"])
def golden(request: pytest.FixtureRequest) -> tuple[Any, dict[str, np.ndarray]]:
    with np.load(path_of(request.param)) as z:
        ref = {k: z[k] for k in z.files}
    return ref, replay(unpack_inputs(ref))


def test_outputs_match_golden(golden: tuple[dict[str, np.ndarray], dict[str, np.ndarray]]
                              ) -> None:
    ref, got = golden
    keys = sorted(k for k in ref if k.startswith("out_"))
    assert keys == sorted(got)
    for k in keys:
        r, g = ref[k], got[k]
        assert g.shape == r.shape, k
        if r.dtype.kind in "iub":
            np.testing.assert_array_equal(g, r, err_msg=k)
            continue
        assert np.array_equal(np.isfinite(g), np.isfinite(r)), k
        scale = np.nanmax(np.abs(np.where(np.isfinite(r), r, np.nan)), axis=0)
        tol = REL * np.maximum(scale, 1e-300)
        err = np.abs(np.where(np.isfinite(r), g - r, 0.0))
        worst = float(np.max(err / tol))
        assert worst <= 1.0, f"{k}: error {worst:.3g} x the tolerance {REL:g} x max|value|"


def test_golden_data_exercise_the_paths() -> None:
    """The vectors are only worth something if they cover the branches: all three friction
    sources, both excitation levels, rejected samples and gated innovations."""
    with np.load(path_of("dlc_mu05")) as z:
        assert set(np.unique(z["out_mu_source"])) == {0, 1, 2}
        assert set(np.unique(z["out_excitation"])) == {0, 1, 2}
    with np.load(path_of("faults")) as z:
        for k in ("ax", "ay", "yaw_rate", "steering", "wheel_speed", "motor_torque", "time",
                  "innovation_gated"):
            assert z[f"out_rejected_{k}"][-1] > 0, k
        assert np.all(np.isfinite(z["out_ukf_x"])) and np.all(np.isfinite(z["out_ukf_P"]))
