"""Cyclic scheduler: exact overrun, skip and jitter accounting on a fake clock."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import pytest

from dbc.errors import ConfigError
from dbc.runtime.clock import VirtualClock
from dbc.runtime.scheduler import LATE_WAKEUP, SELF, CyclicScheduler, OverrunPolicy, Task

US = 1_000  # ns


def busy_task(
    clock: VirtualClock, durations_ns: Iterable[int], calls: list[int]
) -> Callable[[int], None]:
    """A task whose k-th execution advances the fake clock by durations_ns[k] (last repeats)."""
    plan = list(durations_ns)

    def fn(release_ns: int) -> None:
        calls.append(release_ns)
        k = len(calls) - 1
        clock.advance(plan[min(k, len(plan) - 1)])

    return fn


def window_jitters(sched: CyclicScheduler, name: str) -> list[int]:
    return sched.recent_samples(name)[1]


def test_self_overrun_skip_policy_exact() -> None:
    clock = VirtualClock()
    calls: list[int] = []
    task = Task("t", 1000 * US, busy_task(clock, [300 * US, 2500 * US, 300 * US], calls))
    sched = CyclicScheduler([task], policy=OverrunPolicy.SKIP)
    sched.run(clock, until_ns=6000 * US)
    # 0: 0-300; 1000: 1000-3500 (misses 2000); at 3500 release 2000 is stale (3000 passed):
    # dropped, release 3000 served with 500 µs jitter; then 4000, 5000 on time.
    assert calls == [0, 1000 * US, 3000 * US, 4000 * US, 5000 * US]
    s = sched.stats()["t"]
    assert s["cycles"] == 5
    assert s["overruns"] == 2  # the late completion of 1000 and the dropped 2000
    assert s["skipped"] == 1
    assert s["overrun_causes"] == {SELF: 2}
    assert window_jitters(sched, "t") == [0, 0, 500 * US, 0, 0]
    assert s["jitter_max_us"] == 500.0
    assert s["exec_max_us"] == 2500.0
    assert s["exec_p50_us"] == pytest.approx(300.0, rel=0.022)
    assert sched.recent_samples("t")[0] == [300 * US, 2500 * US, 300 * US, 300 * US, 300 * US]
    with pytest.raises(ConfigError, match="no task named 'u'"):
        sched.recent_samples("u")
    # The cheap accessor agrees with the full statistics.
    assert sched.overruns("t") == 2
    with pytest.raises(ConfigError, match="no task named 'u'"):
        sched.overruns("u")


def test_self_overrun_catch_up_policy_exact() -> None:
    clock = VirtualClock()
    calls: list[int] = []
    task = Task("t", 1000 * US, busy_task(clock, [300 * US, 2500 * US, 300 * US], calls))
    sched = CyclicScheduler([task], policy=OverrunPolicy.CATCH_UP)
    sched.run(clock, until_ns=6000 * US)
    # Every release is served: 2000 at 3500 (ends 3800 > 3000), 3000 at 3800 (ends 4100 >
    # 4000), 4000 at 4100 (ends 4400, on time), 5000 on time.
    assert calls == [0, 1000 * US, 2000 * US, 3000 * US, 4000 * US, 5000 * US]
    s = sched.stats()["t"]
    assert s["cycles"] == 6
    assert s["overruns"] == 3
    assert s["skipped"] == 0
    assert s["overrun_causes"] == {SELF: 3}
    assert window_jitters(sched, "t") == [0, 0, 1500 * US, 800 * US, 100 * US, 0]


@pytest.mark.parametrize(
    ("policy", "fast_calls", "fast_jitter", "skipped"),
    [
        # fast 1000 misses: its deadline 2000 falls inside slow's 100-2600.
        (OverrunPolicy.SKIP, [0, 2000, *range(3000, 10000, 1000)], [0, 600] + [0] * 7, 1),
        (OverrunPolicy.CATCH_UP, list(range(0, 10000, 1000)), [0, 1600, 700] + [0] * 7, 0),
    ],
)
def test_long_low_priority_task_is_blamed_not_the_fast_task(
    policy: OverrunPolicy, fast_calls: list[int], fast_jitter: list[int], skipped: int
) -> None:
    clock = VirtualClock()
    fast: list[int] = []
    slow: list[int] = []
    sched = CyclicScheduler(
        [
            # Registered slow first: rate-monotonic order must still put fast first.
            Task("slow", 10_000 * US, busy_task(clock, [2500 * US], slow)),
            Task("fast", 1000 * US, busy_task(clock, [100 * US], fast)),
        ],
        policy=policy,
    )
    sched.run(clock, until_ns=10_000 * US)
    assert fast == [c * US for c in fast_calls]
    assert slow == [0]
    stats = sched.stats()
    assert stats["fast"]["overruns"] == 1
    assert stats["fast"]["skipped"] == skipped
    assert stats["fast"]["overrun_causes"] == {"slow": 1}
    assert stats["slow"]["overruns"] == 0
    assert stats["slow"]["caused_overruns"] == 1
    assert window_jitters(sched, "fast") == [j * US for j in fast_jitter]
    assert window_jitters(sched, "slow") == [100 * US]  # waited for fast at release 0


class OvershootingClock(VirtualClock):
    """A fake clock whose sleep to one given deadline wakes up late (an OS hiccup)."""

    def __init__(self, late_deadline_ns: int, overshoot_ns: int) -> None:
        super().__init__()
        self.late_deadline_ns = late_deadline_ns
        self.overshoot_ns = overshoot_ns

    def sleep_until(self, deadline_ns: int) -> None:
        super().sleep_until(deadline_ns)
        if deadline_ns == self.late_deadline_ns:
            self.advance(self.overshoot_ns)


def test_late_wakeup_is_blamed_on_the_loop() -> None:
    clock = OvershootingClock(late_deadline_ns=2000 * US, overshoot_ns=1500 * US)
    calls: list[int] = []
    sched = CyclicScheduler([Task("t", 1000 * US, busy_task(clock, [100 * US], calls))])
    sched.run(clock, until_ns=5000 * US)
    assert calls == [0, 1000 * US, 3000 * US, 4000 * US]
    s = sched.stats()["t"]
    assert s["overruns"] == 1 and s["skipped"] == 1
    assert s["overrun_causes"] == {LATE_WAKEUP: 1}
    assert window_jitters(sched, "t") == [0, 0, 500 * US, 0]


def test_late_wakeup_past_the_end_counts_only_releases_inside_the_run() -> None:
    clock = OvershootingClock(late_deadline_ns=4000 * US, overshoot_ns=10_000 * US)
    calls: list[int] = []
    sched = CyclicScheduler([Task("t", 1000 * US, busy_task(clock, [100 * US], calls))])
    sched.run(clock, until_ns=5000 * US)
    s = sched.stats()["t"]
    # Woke at 14 000 for release 4000; releases 5000..14 000 are outside the run.
    assert calls == [0, 1000 * US, 2000 * US, 3000 * US, 4000 * US]
    assert s["cycles"] + s["skipped"] == 5 and s["skipped"] == 0
    assert s["overruns"] == 1 and s["overrun_causes"] == {LATE_WAKEUP: 1}
    assert window_jitters(sched, "t")[-1] == 10_000 * US


def test_offsets_priorities_and_call_order() -> None:
    clock = VirtualClock()
    log: list[tuple[str, int]] = []

    def rec(name: str) -> Callable[[int], None]:
        return lambda release: log.append((name, release))

    sched = CyclicScheduler(
        [
            Task("ten", 10_000, rec("ten")),
            Task("one_b", 1_000, rec("one_b"), offset_ns=500),
            Task("one_a", 1_000, rec("one_a")),
            Task("urgent", 10_000, rec("urgent"), priority=0),
        ]
    )
    sched.start(0)
    sched.run(clock, until_ns=2_000)
    assert log == [
        ("urgent", 0),
        ("one_a", 0),
        ("ten", 0),
        ("one_b", 500),
        ("one_a", 1000),
        ("one_b", 1500),
    ]
    assert sched.next_release_ns() == 2_000
    assert all(s["overruns"] == 0 for s in sched.stats().values())


def test_lockstep_step_interface_no_jitter_real_cpu_time() -> None:
    calls: list[int] = []
    sched = CyclicScheduler(
        [Task("a", 1_000_000, calls.append), Task("b", 2_500_000, calls.append)]
    )
    sched.start(0)
    t = 0
    seen = []
    while t < 10_000_000:
        seen.append(t)
        assert sched.run_due(t) >= 1
        t = sched.next_release_ns()
    assert seen == [int(x * 1e6) for x in (0, 1, 2, 2.5, 3, 4, 5, 6, 7, 7.5, 8, 9)]
    s = sched.stats()
    assert s["a"]["cycles"] == 10 and s["b"]["cycles"] == 4
    assert s["a"]["jitter_max_us"] == 0.0
    assert s["a"]["exec_max_us"] > 0.0  # perf_counter_ns cost of list.append, not virtual 0
    assert sched.run_due(t - 1) == 0  # nothing due before the next release


def test_huge_jump_is_counted_exactly_and_fast() -> None:
    calls: list[int] = []
    sched = CyclicScheduler([Task("t", 1_000_000, calls.append)])
    sched.run_due(0)
    one_hour = 3_600 * 10**9
    sched.run_due(one_hour)
    s = sched.stats()["t"]
    assert calls == [0, one_hour]
    assert s["skipped"] == 3_600_000 - 1
    assert s["overrun_causes"] == {LATE_WAKEUP: 3_600_000 - 1}


@pytest.mark.parametrize(
    ("tasks", "message"),
    [
        ([], "no tasks"),
        ([Task("a", 0, print)], "period_ns=0"),
        ([Task("a", 10, print, offset_ns=-1)], "offset_ns=-1"),
        ([Task("a", 10, print), Task("a", 20, print)], "name='a'"),
        ([Task("self", 10, print)], "name='self'"),
    ],
)
def test_bad_task_sets_are_rejected(tasks: list[Task], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        CyclicScheduler(tasks)


def test_idle_hook_gets_the_exact_slack_before_each_sleep() -> None:
    clock = VirtualClock()
    slacks: list[int] = []
    calls: list[int] = []
    sched = CyclicScheduler(
        [
            Task("fast", 1000 * US, busy_task(clock, [300 * US], calls)),
            Task("slow", 2000 * US, busy_task(clock, [200 * US], [])),
        ]
    )
    sched.run(clock, until_ns=4000 * US, idle_hook=slacks.append)
    # t=0: fast 0-300, slow 300-500 -> slack 500 to 1000; fast 1000-1300 -> 700 to 2000;
    # t=2000: fast 2000-2300, slow 2300-2500 -> 500; fast 3000-3300 -> 700 to 4000 (the end).
    assert slacks == [500 * US, 700 * US, 500 * US]
    assert calls == [0, 1000 * US, 2000 * US, 3000 * US]


@pytest.mark.parametrize(
    ("policy", "fast_calls", "skipped"),
    [(OverrunPolicy.SKIP, [3000], 2), (OverrunPolicy.CATCH_UP, [1000, 2000, 3000], 0)],
)
def test_run_due_called_late_follows_the_policy_in_priority_order(
    policy: OverrunPolicy, fast_calls: list[int], skipped: int
) -> None:
    log: list[tuple[str, int]] = []
    sched = CyclicScheduler(
        [
            Task("slow", 2000 * US, lambda r: log.append(("slow", r))),
            Task("fast", 1000 * US, lambda r: log.append(("fast", r))),
        ],
        policy=policy,
    )
    sched.start(0)
    sched.run_due(0)
    log.clear()
    assert sched.run_due(3500 * US) == len(fast_calls) + 1
    # Fast's releases first (higher priority), then slow's 2000 (its next one is 4000).
    assert log == [("fast", c * US) for c in fast_calls] + [("slow", 2000 * US)]
    s = sched.stats()["fast"]
    assert s["skipped"] == skipped
    # Releases 1000 and 2000 missed their deadlines (2000, 3000) either way: dropped under
    # SKIP, served late under CATCH_UP; 3000 is served before its deadline 4000.
    assert s["overruns"] == 2
    assert s["overrun_causes"] == {LATE_WAKEUP: 2}
    assert sched.recent_samples("fast")[1][-len(fast_calls) :] == [
        3500 * US - c * US for c in fast_calls
    ]
    assert sched.next_release_ns() == 4000 * US
