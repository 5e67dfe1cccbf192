"""Item 6's CPU-time instrumentation: thread CPU time per call, the class restored after."""
from __future__ import annotations

import math
import time

import pytest

from tools.campaign.allocation import cpu_stats, cpu_timed


class _Work:
    def spin(self, cpu_s: float) -> str:
        t0 = time.thread_time()
        while time.thread_time() - t0 < cpu_s:
            pass
        return "spun"

    def sleep(self, wall_s: float) -> str:
        time.sleep(wall_s)
        return "slept"


def test_cpu_timed_counts_cpu_not_waiting_and_restores_the_class() -> None:
    spin, sleep = _Work.spin, _Work.sleep
    got: list[int] = []
    idle: list[int] = []
    with cpu_timed([(_Work, "spin", got), (_Work, "sleep", idle)]):
        w = _Work()
        assert w.spin(0.02) == "spun" and w.sleep(0.05) == "slept"   # results pass through
    assert _Work.spin is spin and _Work.sleep is sleep
    # >= the CPU it spun; the upper margin is the spin's own overshoot, which a loaded VM
    # stretches (26.6 ms measured once against a 25 ms limit: its CPU clock ticks coarsely).
    assert len(got) == 1 and 0.02e9 <= got[0] < 0.04e9
    assert len(idle) == 1 and idle[0] < 5e6                           # 50 ms asleep: ~0 CPU


def test_cpu_timed_restores_after_an_exception_and_stats() -> None:
    spin = _Work.spin
    with pytest.raises(RuntimeError), cpu_timed([(_Work, "spin", [])]):
        raise RuntimeError("boom")
    assert _Work.spin is spin
    s = cpu_stats([1000 * k for k in range(1, 101)])        # 1..100 us
    assert s["p50"] == pytest.approx(50.5) and s["max"] == 100.0 and s["n"] == 100
    assert s["p99"] == pytest.approx(99.01)
    assert math.isnan(cpu_stats([])["p99"])
