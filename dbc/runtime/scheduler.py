"""Cyclic, rate-monotonic, non-preemptive task scheduler with honest overrun accounting.

Tasks run at fixed periods against absolute releases `offset + k·period` from a start time
(the schedule never drifts: the next release is the previous one plus the period, whatever
the execution took). One thread runs everything; among the tasks that are due, the one with
the highest priority (shortest period unless given, ties by registration order) runs next
and runs to completion.

Definitions (all times on the scheduler's time base, integer ns):

- release r_k = start + offset + k·period; deadline of instance k = r_{k+1} (implicit
  deadline = period).
- start jitter = start − release of the instance that ran.
- overrun = a release whose instance did not complete by its deadline: either it ran and
  finished late, or it was dropped (SKIP policy). `skipped` counts the dropped ones.
- cause of an overrun = who held the CPU at the missed deadline: "self" (the task's own
  instance was executing — a long execution, or the OS preempting the process during it;
  exec_max tells which), the name of another task (a long lower-priority task blocking a
  short one in a non-preemptive loop), or "late_wakeup" (no task was running: the loop
  itself woke up late — sleep overshoot, preemption by the OS or the hypervisor). The
  blocking task counts it in its `caused_overruns`, so a long 10 ms task is never mistaken
  for a 1 ms miss.
- On a `WallClock` with time_scale K every figure is in scenario time (wall / K), so the
  ratio of execution time to period, which decides overruns, is what the scaled run has.

Overrun policies: SKIP (default) — when the task gets the CPU and later releases have
already passed, the stale ones are dropped and counted, and the newest is served (a control
task should act on current data, not replay history); CATCH_UP — every release is served,
late, one after the other until the schedule is met again.

Drive modes, same task objects: `run(clock, until_ns)` sleeps on a clock (real time, or a
`VirtualClock` for deterministic tests where task execution advances the clock), and
`run_due(now_ns)` / `next_release_ns()` for a lockstep runner that owns virtual time; there,
start jitter is zero by construction and execution time is the task's real CPU cost
(`time.perf_counter_ns`), which is what limits how much faster than real time a run goes.

Memory is bounded: per task two `DurationStats` (histogram + ring) and a fixed ring of the
last `history` executions for cause attribution.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from dbc.errors import ConfigError
from dbc.runtime.clock import Clock
from dbc.runtime.stats import DurationStats

__all__ = ["LATE_WAKEUP", "SELF", "CyclicScheduler", "OverrunPolicy", "Task"]

SELF = "self"
LATE_WAKEUP = "late_wakeup"
_perf_counter_ns = time.perf_counter_ns  # module global: one lookup, not time + attribute


class OverrunPolicy(enum.Enum):
    SKIP = "skip"
    CATCH_UP = "catch_up"


@dataclass(frozen=True)
class Task:
    """A periodic task. `fn(release_ns)` is called once per served release.

    `fn` gets the nominal release time, not the wall time of the call, so a pure step
    function sees the same time sequence in real time and lockstep; under SKIP a dropped
    release shows up as a gap of several periods between consecutive calls.
    `priority`: smaller runs first; None = rate-monotonic (the period).
    """

    name: str
    period_ns: int
    fn: Callable[[int], object]
    offset_ns: int = 0
    priority: int | None = None


_SKIP = OverrunPolicy.SKIP  # plain global (no enum class attribute lookup per call)


class _TaskState:
    __slots__ = (
        "caused_overruns",
        "causes",
        "cycles",
        "exec",
        "jitter",
        "next_release_ns",
        "overruns",
        "period_ns",
        "skipped",
        "task",
    )

    def __init__(self, task: Task, ring_size: int) -> None:
        self.task = task
        self.period_ns = task.period_ns
        self.next_release_ns = 0
        self.cycles = 0
        self.overruns = 0
        self.skipped = 0
        self.caused_overruns = 0
        self.causes: dict[str, int] = {}
        self.exec = DurationStats(ring_size)
        self.jitter = DurationStats(ring_size)


class CyclicScheduler:
    """Runs `tasks` at their periods; see the module docstring for the exact semantics."""

    def __init__(
        self,
        tasks: Sequence[Task],
        policy: OverrunPolicy = OverrunPolicy.SKIP,
        ring_size: int = 1024,
        history: int = 256,
    ) -> None:
        if not tasks:
            raise ConfigError("CyclicScheduler: no tasks given")
        names: set[str] = set()
        for task in tasks:
            if task.name in names or task.name in (SELF, LATE_WAKEUP):
                raise ConfigError(f"scheduler task name={task.name!r}: duplicate or reserved")
            names.add(task.name)
            if not isinstance(task.period_ns, int) or task.period_ns <= 0:
                raise ConfigError(f"task {task.name!r} period_ns={task.period_ns!r}: must be > 0")
            if not isinstance(task.offset_ns, int) or task.offset_ns < 0:
                raise ConfigError(f"task {task.name!r} offset_ns={task.offset_ns!r}: must be >= 0")
        if not isinstance(policy, OverrunPolicy):
            raise ConfigError(f"scheduler policy={policy!r}: must be one of skip, catch_up")
        order = sorted(
            range(len(tasks)),
            key=lambda i: (
                tasks[i].period_ns if tasks[i].priority is None else tasks[i].priority,
                i,
            ),
        )
        self.policy = policy
        self._states = [_TaskState(tasks[i], ring_size) for i in order]
        self._by_name = {s.task.name: s for s in self._states}
        # Ring of the last executions as (state, start_ns, end_ns) for cause attribution.
        self._history: list[tuple[_TaskState, int, int] | None] = [None] * history
        self._hpos = 0
        self._start_ns: int | None = None
        self._next_min = 0  # cached min of next_release_ns over tasks (valid once started)

    # -- schedule ---------------------------------------------------------------------------

    def start(self, t0_ns: int) -> None:
        """Anchor the schedule: task releases are t0_ns + offset + k·period."""
        self._start_ns = t0_ns
        for state in self._states:
            state.next_release_ns = t0_ns + state.task.offset_ns
        self._next_min = min(s.next_release_ns for s in self._states)

    @property
    def started(self) -> bool:
        return self._start_ns is not None

    def next_release_ns(self) -> int:
        """Earliest pending release of any task (the schedule must have been started)."""
        if self._start_ns is None:
            raise RuntimeError("CyclicScheduler.start(t0_ns) has not been called")
        return self._next_min

    # -- drive modes ------------------------------------------------------------------------

    def run(
        self,
        clock: Clock,
        until_ns: int,
        idle_hook: Callable[[int], None] | None = None,
    ) -> None:
        """Serve every release before `until_ns`, sleeping on `clock` in between.

        Starts the schedule at clock.now_ns() unless `start()` was called. `idle_hook(slack_ns)`
        is called before each sleep with the time left until the next release (used for
        explicit garbage collection outside deadlines, see `dbc.runtime.realtime`).
        """
        if self._start_ns is None:
            self.start(clock.now_ns())
        now_ns = clock.now_ns
        while True:
            release = self._next_min
            if release >= until_ns:
                return
            if idle_hook is not None:
                slack = release - now_ns()
                if slack > 0:
                    idle_hook(slack)
            clock.sleep_until(release)
            self._dispatch(now_ns, until_ns)

    def run_due(self, now_ns: int) -> int:
        """Lockstep: run every task due at virtual time `now_ns`; returns instances run."""
        if self._start_ns is None:
            self.start(now_ns)
        if now_ns < self._next_min:
            return 0  # the common case in a runner that steps several schedulers
        # Time stands still, so "highest priority due task first, then rescan" is simply
        # each task in priority order, all its due releases (SKIP: only the newest), with
        # execution timed by perf_counter_ns. No history: a zero-width execution can never
        # be the cause of a miss.
        ran = 0
        perf_ns = _perf_counter_ns
        skip = self.policy is _SKIP
        next_min: int | None = None  # min of the new next releases, kept here (no list)
        for state in self._states:
            release = state.next_release_ns
            period = state.period_ns
            while release <= now_ns:
                if skip and now_ns >= release + period:
                    dropped = (now_ns - release) // period
                    state.skipped += dropped
                    self._charge(state, release + period, dropped)
                    release += dropped * period
                t0 = perf_ns()
                state.task.fn(release)
                state.exec.record(perf_ns() - t0)
                state.jitter.record(now_ns - release)
                state.cycles += 1
                ran += 1
                release += period
                if now_ns > release:  # CATCH_UP served it after its deadline
                    self._charge(state, release, 1)
            state.next_release_ns = release
            if next_min is None or release < next_min:
                next_min = release
        assert next_min is not None  # there is at least one task
        self._next_min = next_min
        return ran

    # -- core -------------------------------------------------------------------------------

    def _dispatch(self, clock_now: Callable[[], int], stop_ns: int) -> int:
        """Run due tasks until none is due, reading the clock before and after each
        instance (the `run()` path; `run_due` has its own loop for standing time)."""
        ran = 0
        states = self._states
        skip = self.policy is OverrunPolicy.SKIP
        history = self._history
        while True:
            now = clock_now()
            chosen = None
            for state in states:
                release = state.next_release_ns
                if release <= now and release < stop_ns:
                    chosen = state
                    break
            if chosen is None:
                self._next_min = min([s.next_release_ns for s in states])
                return ran
            period = chosen.period_ns
            if skip and now >= release + period:
                # Serve the newest release that is due and inside the run (< stop_ns): a
                # late wake-up after the end must not count releases beyond it.
                dropped = (min(now, stop_ns - 1) - release) // period
                if dropped:
                    chosen.skipped += dropped
                    self._charge(chosen, release + period, dropped)
                    release += dropped * period
            chosen.task.fn(release)
            end = clock_now()
            chosen.exec.record(end - now)
            chosen.jitter.record(now - release)
            chosen.cycles += 1
            ran += 1
            deadline = release + period
            chosen.next_release_ns = deadline
            history[self._hpos] = (chosen, now, end)
            self._hpos = (self._hpos + 1) % len(history)
            if end > deadline:
                self._charge(chosen, deadline, 1)

    def _charge(self, victim: _TaskState, first_deadline_ns: int, n: int) -> None:
        """Count `n` overruns of `victim` with deadlines first + j·period, j < n, and charge
        each to whoever ran over that deadline (interval (start, end] contains it)."""
        victim.overruns += n
        period = victim.task.period_ns
        last_deadline = first_deadline_ns + (n - 1) * period
        unexplained = n
        hist = self._history
        size = len(hist)
        # Newest first; executions are chronological and disjoint, so stop once they end
        # before the first deadline.
        for k in range(1, size + 1):
            entry = hist[(self._hpos - k) % size]
            if entry is None:
                break
            state, start, end = entry
            if end < first_deadline_ns:
                break
            if start >= last_deadline:
                continue
            j_lo = max(0, (start - first_deadline_ns) // period + 1)
            j_hi = min(n - 1, (end - first_deadline_ns) // period)
            count = j_hi - j_lo + 1
            if count > 0:
                unexplained -= count
                cause = SELF if state is victim else state.task.name
                victim.causes[cause] = victim.causes.get(cause, 0) + count
                if state is not victim:
                    state.caused_overruns += count
        if unexplained > 0:
            victim.causes[LATE_WAKEUP] = victim.causes.get(LATE_WAKEUP, 0) + unexplained

    # -- reporting --------------------------------------------------------------------------

    def stats(self) -> dict[str, dict[str, object]]:
        """Per task, a plain dict: period_ms, cycles, overruns, skipped, overrun_causes,
        caused_overruns, exec_{p50,p99,p999,max,mean,p99_window}_us and the same for jitter."""
        out: dict[str, dict[str, object]] = {}
        for state in self._states:
            entry: dict[str, object] = {
                "period_ms": state.task.period_ns / 1e6,
                "policy": self.policy.value,
                "cycles": state.cycles,
                "overruns": state.overruns,
                "skipped": state.skipped,
                "overrun_causes": dict(sorted(state.causes.items())),
                "caused_overruns": state.caused_overruns,
            }
            entry.update(state.exec.summary_us("exec"))
            entry.update(state.jitter.summary_us("jitter"))
            out[state.task.name] = entry
        return out

    def _state(self, name: str) -> _TaskState:
        if name not in self._by_name:
            raise ConfigError(f"scheduler has no task named {name!r}")
        return self._by_name[name]

    def overruns(self, name: str) -> int:
        """Overruns of task `name` so far (the `stats()[name]["overruns"]` figure without
        building the percentiles of every task: cheap enough to call from a task);
        ConfigError for an unknown name."""
        return self._state(name).overruns

    def task_stats(self, name: str) -> dict[str, object]:
        """`stats()[name]`, with a ConfigError naming the task if it does not exist."""
        self._state(name)
        return self.stats()[name]

    def histograms_us(self, name: str, bins_per_octave: int = 4) -> dict[str, object]:
        """Lifetime execution-time and start-jitter histograms of a task:
        `{"exec_hist_us": {edges_us, counts}, "jitter_hist_us": {...}}` (DurationStats)."""
        state = self._state(name)
        return {"exec_hist_us": state.exec.histogram_us(bins_per_octave),
                "jitter_hist_us": state.jitter.histogram_us(bins_per_octave)}

    def recent_samples(self, name: str) -> tuple[list[int], list[int]]:
        """(execution times, start jitters) in ns of the task's last `ring_size` instances,
        oldest first, for exact windowed percentiles and timing histograms."""
        state = self._state(name)
        return state.exec.window(), state.jitter.window()
