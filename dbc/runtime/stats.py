"""Bounded-memory duration statistics for timing measurements that run for hours.

`DurationStats` keeps, for integer nanosecond samples,

- exact count, sum, min and max over the whole run,
- a fixed log-binned histogram (32 bins per octave, so any lifetime percentile it reports is
  within a factor 2**(1/32), i.e. +2.2 %, above the true nearest-rank value, and never below
  it), and
- a ring of the last `ring_size` samples for exact windowed percentiles.

Memory is fixed at construction (about 2 k histogram counters plus the ring), so a soak run
of many hours costs the same as a 10 s run. Recording is a handful of integer operations and
one `math.log2`, cheap enough for every task instance and every CAN frame.
"""

from __future__ import annotations

import bisect
import itertools
import math

BINS_PER_OCTAVE = 32
# 64 octaves cover every non-negative int64 nanosecond value; bin 0 holds samples <= 1 ns.
_N_BINS = 1 + 64 * BINS_PER_OCTAVE
_ceil = math.ceil  # module globals: one lookup each in `record`, not math + attribute
_log2 = math.log2
assert BINS_PER_OCTAVE == 32  # written as a literal in `record`


def _bin_of(value_ns: int) -> int:
    """Histogram bin of a sample; the same rule as the inlined code in `record`."""
    if value_ns <= 1:
        return 0
    return min(_N_BINS - 1, math.ceil(math.log2(value_ns) * BINS_PER_OCTAVE))


def _bin_upper_edge(index: int) -> float:
    return 2.0 ** (index / BINS_PER_OCTAVE) if index > 0 else 1.0


def nearest_rank(sorted_values: list[int], q: float) -> int:
    """Nearest-rank percentile (the smallest sample with at least q·n samples <= it)."""
    n = len(sorted_values)
    rank = max(1, math.ceil(q * n))
    return sorted_values[rank - 1]


class DurationStats:
    """Statistics of non-negative integer durations in nanoseconds, in bounded memory."""

    __slots__ = ("_hist", "_last_bin", "_last_ns", "_pos", "_ring", "_ring_size", "count",
                 "max_ns", "min_ns", "sum_ns")

    def __init__(self, ring_size: int = 4096) -> None:
        if ring_size < 1:
            raise ValueError(f"ring_size={ring_size}: must be >= 1")
        self._hist = [0] * _N_BINS
        self._ring = [0] * ring_size
        self._ring_size = ring_size
        self._pos = 0
        self._last_ns = 1  # (value, bin) of the last sample binned by log2; 1 is never looked up
        self._last_bin = 0
        self.count = 0
        self.sum_ns = 0
        self.min_ns = 0
        self.max_ns = 0

    def record(self, value_ns: int) -> None:
        """Add one sample (negative values are clamped to 0; they can only be clock noise)."""
        if value_ns < 0:
            value_ns = 0
        if self.count == 0:
            self.min_ns = self.max_ns = value_ns
        elif value_ns > self.max_ns:
            self.max_ns = value_ns
        elif value_ns < self.min_ns:
            self.min_ns = value_ns
        self.count += 1
        self.sum_ns += value_ns
        # Bin i >= 1 holds values in (2**((i-1)/B), 2**(i/B)]; ceil puts exact powers of two
        # in the lower bin, so the reported upper edge is never below the sample. Inlined:
        # this runs for every task instance and every frame. The bin of the previous sample
        # is kept: a lockstep bus's response times repeat exactly (same frame, same queue),
        # and a dict-free equality test is far cheaper than log2 and ceil.
        if value_ns <= 1:
            self._hist[0] += 1
        elif value_ns == self._last_ns:
            self._hist[self._last_bin] += 1
        else:
            index = _ceil(_log2(value_ns) * 32)  # 32 = BINS_PER_OCTAVE
            index = index if index < _N_BINS else _N_BINS - 1
            self._hist[index] += 1
            self._last_ns = value_ns
            self._last_bin = index
        pos = self._pos
        self._ring[pos] = value_ns
        pos += 1
        self._pos = 0 if pos == self._ring_size else pos

    def percentile_ns(self, q: float) -> float:
        """Lifetime nearest-rank percentile from the histogram (0 <= q <= 1).

        Returns the upper edge of the bin holding the rank, clamped to [min, max]: at most
        2.2 % above the exact value and never below it. 0.0 when there are no samples.
        """
        return self.percentiles_ns((q,))[0]

    def percentiles_ns(self, qs: tuple[float, ...]) -> list[float]:
        """`percentile_ns` for several q at once (one pass over the histogram)."""
        for q in qs:
            if not 0.0 <= q <= 1.0:
                raise ValueError(f"percentile q={q}: must be in [0, 1]")
        if self.count == 0:
            return [0.0] * len(qs)
        # Only the bins between those of min and max can be occupied: scan just those.
        lo, hi = _bin_of(self.min_ns), _bin_of(self.max_ns)
        cumulative = list(itertools.accumulate(self._hist[lo : hi + 1]))
        out = []
        for q in qs:
            rank = max(1, math.ceil(q * self.count))
            edge = _bin_upper_edge(lo + bisect.bisect_left(cumulative, rank))
            out.append(float(min(max(edge, self.min_ns), self.max_ns)))
        return out

    def window(self) -> list[int]:
        """The last min(count, ring_size) samples, oldest first."""
        if self.count < self._ring_size:
            return self._ring[: self.count]
        return self._ring[self._pos :] + self._ring[: self._pos]

    def window_percentile_ns(self, q: float) -> int:
        """Exact nearest-rank percentile over the ring window; 0 when there are no samples."""
        values = sorted(self.window())
        return nearest_rank(values, q) if values else 0

    def histogram_us(self, bins_per_octave: int = 4) -> dict[str, list[float] | list[int]]:
        """Lifetime histogram `{edges_us, counts}` (len(edges) = len(counts) + 1) over the
        occupied bin range, merged to `bins_per_octave` (a divisor of 32): exact counts of
        every sample since construction, in the same bounded memory. Empty lists when there
        are no samples. Bin 0 (samples <= 1 ns) starts at edge 0."""
        if BINS_PER_OCTAVE % bins_per_octave:
            raise ValueError(f"bins_per_octave={bins_per_octave}: must divide {BINS_PER_OCTAVE}")
        if self.count == 0:
            return {"edges_us": [], "counts": []}
        group = BINS_PER_OCTAVE // bins_per_octave
        # Group g holds bins (g-1)*group+1 .. g*group, i.e. values in
        # (2**((g-1)/bpo), 2**(g/bpo)] ns; group 0 is bin 0 alone.
        lo = (_bin_of(self.min_ns) + group - 1) // group
        hi = (_bin_of(self.max_ns) + group - 1) // group
        counts = [0] * (hi - lo + 1)
        for index in range(_bin_of(self.min_ns), _bin_of(self.max_ns) + 1):
            counts[(index + group - 1) // group - lo] += self._hist[index]
        edges = [0.0 if g == 0 else 2.0 ** ((g - 1) / bins_per_octave) / 1000.0
                 for g in range(lo, hi + 1)]
        edges.append(2.0 ** (hi / bins_per_octave) / 1000.0 if hi > 0 else 0.001)
        if lo == 0 and len(edges) > 1 and edges[1] <= edges[0]:
            edges[1] = edges[0] + 1e-9
        return {"edges_us": [round(e, 6) for e in edges], "counts": counts}

    def mean_ns(self) -> float:
        return self.sum_ns / self.count if self.count else 0.0

    def summary_us(self, prefix: str) -> dict[str, float | int]:
        """Plain dict with `<prefix>_p50_us`, `_p99_us`, `_p999_us`, `_max_us`, `_mean_us`,
        `_p99_window_us` (last `ring_size` samples), in microseconds rounded to 0.001."""

        def us(value_ns: float) -> float:
            return round(value_ns / 1000.0, 3)

        p50, p99, p999 = self.percentiles_ns((0.50, 0.99, 0.999))
        return {
            f"{prefix}_p50_us": us(p50),
            f"{prefix}_p99_us": us(p99),
            f"{prefix}_p999_us": us(p999),
            f"{prefix}_max_us": us(self.max_ns),
            f"{prefix}_mean_us": us(self.mean_ns()),
            f"{prefix}_p99_window_us": us(self.window_percentile_ns(0.99)),
        }
