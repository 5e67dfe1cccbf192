"""Pieces every plant CAN node uses: cyclic transmit timing and saturation to DBC ranges."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from dbc.network import Network


class Cyclic:
    """Release times of one cyclic message: due at start, start + T, start + 2T, ...

    If the caller falls behind by more than a period, the missed transmissions are not sent
    in a burst (a late status frame is worse than none); the schedule moves on from now."""

    def __init__(self, period_ns: int) -> None:
        if period_ns <= 0:
            raise ValueError(f"cyclic period {period_ns} ns must be positive")
        self.period_ns = period_ns
        self._next_ns: int | None = None
        self.missed = 0

    def due(self, now_ns: int) -> bool:
        # ~11 calls per plant ms: the attributes read once each.
        next_ns = self._next_ns
        if next_ns is None:
            next_ns = now_ns
        elif now_ns < next_ns:
            return False
        period = self.period_ns
        behind = (now_ns - next_ns) // period
        if behind:
            self.missed += behind
        self._next_ns = next_ns + (behind + 1) * period
        return True


class Saturator:
    """Clamps physical values to a message's DBC signal ranges before encoding.

    The codec refuses out-of-range values (it never clamps); a plant sensor or status
    signal, like a real one, saturates at its range instead of stopping the node. Each
    clamp is counted per signal so a run summary can show it."""

    def __init__(self, net: Network, message: str) -> None:
        ct = net.message(message).ct
        self.message = message
        self._ranges = {s.name: (float(s.minimum), float(s.maximum)) for s in ct.signals
                        if s.minimum is not None and s.maximum is not None}
        self.clamped: dict[str, int] = {}

    def __call__(self, values: dict[str, float]) -> dict[str, float]:
        ranges = self._ranges
        for name, value in values.items():
            lo, hi = ranges[name]
            if lo <= value <= hi:       # the common case; NaN fails it too
                continue
            # Out of range saturates; a non-finite value (bad runtime data) must not reach
            # the bus as a number: it becomes 0 clamped into the range. Both are counted.
            clamped = (lo if value < lo else hi) if math.isfinite(value) else min(max(0.0, lo),
                                                                                  hi)
            values[name] = clamped
            self.clamped[name] = self.clamped.get(name, 0) + 1
        return values

    def builder(self, names: Sequence[str]) -> Callable[..., dict[str, float]]:
        """A function of len(names) positional values returning `self({name: value...})`.

        The common case (every value inside its range) is one generated chained comparison
        per value against the ranges written in as literals, and the dict built once;
        anything else (out of range, NaN) goes through `__call__`, which clamps and counts
        exactly as before. A status frame is built every 1-10 ms, and the loop over the
        dict items with a range lookup each was most of its cost."""
        ranges = self._ranges
        missing = [n for n in names if n not in ranges]
        if missing or len(set(names)) != len(names):
            raise ValueError(f"{self.message}: signals {missing or list(names)} have no DBC "
                             "range or repeat")
        env: dict[str, object] = {"_saturate": self}
        args = [f"v{i}" for i in range(len(names))]
        checks = []
        for i, name in enumerate(names):
            lo, hi = ranges[name]
            env[f"_lo{i}"], env[f"_hi{i}"] = lo, hi
            # repr() of a finite float reads back as the same double.
            lo_s = repr(lo) if math.isfinite(lo) else f"_lo{i}"
            hi_s = repr(hi) if math.isfinite(hi) else f"_hi{i}"
            checks.append(f"{lo_s} <= v{i} <= {hi_s}")
        body = "{" + ", ".join(f"{n!r}: v{i}" for i, n in enumerate(names)) + "}"
        src = (f"def build({', '.join(args)}):\n"
               f"    if {' and '.join(checks) or 'True'}:\n"
               f"        return {body}\n"
               f"    return _saturate({body})\n")
        exec(compile(src, f"<saturate {self.message}>", "exec"), env)
        build: Callable[..., dict[str, float]] = env["build"]  # type: ignore[assignment]
        return build
