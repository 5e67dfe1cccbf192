"""Clocks and bounded duration statistics."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from dbc.errors import ConfigError
from dbc.runtime.clock import Clock, VirtualClock, WallClock
from dbc.runtime.stats import BINS_PER_OCTAVE, DurationStats

RESOLUTION = 2.0 ** (1.0 / BINS_PER_OCTAVE)


def test_histogram_percentiles_bracket_numpy_nearest_rank() -> None:
    rng = np.random.default_rng(7)
    samples = rng.lognormal(mean=11.0, sigma=1.2, size=20_000).astype(np.int64)
    ordered = np.sort(samples)
    stats = DurationStats(ring_size=512)
    for value in samples:
        stats.record(int(value))
    for q in (0.5, 0.9, 0.99, 0.999):
        # Nearest rank by its definition (numpy's inverted_cdf rounds q·n differently when
        # q·n is an integer in exact arithmetic but not in floating point).
        exact = float(ordered[math.ceil(q * samples.size) - 1])
        got = stats.percentile_ns(q)
        assert exact * (1 - 1e-12) <= got <= exact * RESOLUTION * (1 + 1e-12), (q, exact, got)
    qs = (0.5, 0.9, 0.99, 0.999)
    assert stats.percentiles_ns(qs) == [stats.percentile_ns(q) for q in qs]
    assert stats.max_ns == samples.max()
    assert stats.min_ns == samples.min()
    assert stats.count == samples.size
    assert stats.mean_ns() == pytest.approx(samples.mean(), rel=1e-12)


def test_ring_window_is_exact_and_bounded() -> None:
    stats = DurationStats(ring_size=100)
    values = list(range(1000, 0, -1))  # decreasing, so the window differs from the lifetime
    for v in values:
        stats.record(v)
    window = stats.window()
    assert window == values[-100:]
    assert stats.window_percentile_ns(0.99) == 99  # nearest rank of 1..100 at 99 %
    assert stats.window_percentile_ns(0.5) == 50
    assert len(stats._ring) == 100  # memory stays fixed


def test_empty_and_zero_samples() -> None:
    stats = DurationStats()
    assert stats.percentile_ns(0.99) == 0.0
    assert stats.window_percentile_ns(0.99) == 0
    for _ in range(10):
        stats.record(0)
    stats.record(-5)  # clamped
    assert stats.percentile_ns(1.0) == 0.0
    assert stats.max_ns == 0
    summary = stats.summary_us("x")
    assert summary["x_p99_us"] == 0.0 and summary["x_max_us"] == 0.0


def test_histogram_bins_with_repeated_samples_match_the_bin_rule() -> None:
    """`record` reuses the bin of the previous sample when the value repeats (lockstep
    response times do); oracle: `_bin_of` per sample, counted independently."""
    from dbc.runtime.stats import _N_BINS, _bin_of

    rng = np.random.default_rng(7)
    base = [*rng.integers(0, 5_000_000, 300).tolist(), 0, 1, 2, 3, 2**40, 2**63 - 1]
    samples = [int(base[i]) for i in rng.integers(0, len(base), 5000)]
    samples += [samples[-1]] * 50 + [1, 1, 2, 2, 0, 2]  # runs, and a repeat after <= 1
    stats = DurationStats(ring_size=64)
    expected = [0] * _N_BINS
    for v in samples:
        stats.record(v)
        expected[_bin_of(v)] += 1
    assert stats._hist == expected
    assert stats.count == len(samples) and stats.window() == samples[-64:]


def test_virtual_clock_sleep_means_advance() -> None:
    clock = VirtualClock(start_ns=5)
    assert isinstance(clock, Clock)
    clock.sleep_until(1_000)
    assert clock.now_ns() == 1_000
    clock.sleep_until(10)  # past deadline: no movement
    assert clock.now_ns() == 1_000
    clock.advance(250)
    assert clock.now_ns() == 1_250
    with pytest.raises(ValueError, match="cannot go back"):
        clock.advance_to(1_000)
    with pytest.raises(ValueError, match="negative"):
        clock.advance(-1)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"time_scale": 0.5}, "time_scale=0.5"),
        ({"time_scale": float("nan")}, "time_scale=nan"),
        ({"spin_ns": -1}, "spin_ns=-1"),
    ],
)
def test_wall_clock_rejects_bad_options(kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        WallClock(**kwargs)


@pytest.mark.parametrize("scale", [3.0, 7.3, 1.0000001, 15.0])
def test_scaled_deadline_maps_back_to_at_least_the_deadline(scale: float) -> None:
    clock = WallClock(time_scale=scale)
    rng = np.random.default_rng(3)
    for deadline in rng.integers(10**11, 10**13, size=2_000):
        wall = clock.wall_deadline_ns(int(deadline))
        assert int(wall / scale) >= deadline  # now_ns() at the wake-up instant
        assert int((wall - 1) / scale) < deadline  # and it is the first such instant


def test_wall_clock_scaling_arithmetic() -> None:
    clock = WallClock(time_scale=4.0, epoch_ns=1_000)
    assert clock.wall_deadline_ns(250) == 1_000 + 1_000
    before = time.monotonic_ns()
    now = clock.now_ns()
    after = time.monotonic_ns()
    assert (before - 1_000) / 4 - 1 <= now <= (after - 1_000) / 4


@pytest.mark.realtime
def test_wall_clock_never_wakes_early_and_records_lateness() -> None:
    clock = WallClock(spin_ns=50_000)
    deadline = clock.now_ns() + 2_000_000
    for k in range(20):
        target = deadline + k * 1_000_000
        clock.sleep_until(target)
        assert time.monotonic_ns() >= target
    assert clock.lateness.count == 20
    assert clock.lateness.min_ns >= 0
    stats = clock.lateness_stats()
    assert stats["sleeps"] == 20
    late_before = clock.already_late  # a loaded box may have made some deadlines pass
    clock.sleep_until(0)  # long past: returns at once and counts it
    assert clock.already_late == late_before + 1
    # Only a gross error can break this: a shared 2-core VM under load 9 has shown a
    # 16 ms median lateness for this very test.
    assert stats["lateness_p50_us"] < 100_000


@pytest.mark.realtime
def test_wall_clock_time_scale_stretches_waits() -> None:
    clock = WallClock(time_scale=3.0, spin_ns=0)
    start_wall = time.monotonic_ns()
    clock.sleep_until(clock.now_ns() + 5_000_000)  # 5 ms scenario = 15 ms wall
    waited = time.monotonic_ns() - start_wall
    assert waited >= 15_000_000 - 3  # ceil/int rounding of the scaled origin
    assert waited < 15_000_000 + 500_000_000  # only a gross error; the box is shared


def test_machine_description_names_python_kernel_and_load() -> None:
    import os
    import platform

    from dbc.runtime.machine import describe_machine

    text = describe_machine()
    assert f"{os.cpu_count()} CPUs" in text
    assert f"Python {platform.python_version()}" in text
    assert platform.release() in text
    assert "load avg " in text
