"""Numba for the rig's compiled numeric kernels: one place for its options and environment.

Why a compiler at all: the ECU's 10 ms estimation step is bound by CPython / numpy call
overhead, not arithmetic — ~250 numpy calls per step on arrays of 4 to 15 × 7 elements at
2-4 µs each in context (docs/estimation-performance.md); four sessions of tuning the numpy
code left it at ~2× issue 5's 500 µs p99. Why numba: it compiles plain Python loops over
float64 when first called, needs no build step in the package (manylinux wheels on PyPI,
numpy 1.22-2.5), and the kernel stays readable Python next to the numpy reference that it
must reproduce (the reference stays as the tests' oracle).

Every kernel is built by `kernel(signature)`:

- **explicit signature, compiled at import**: the cost is paid (or the cache loaded) when the
  module is imported, never in the first 10 ms step; a wrong argument type raises a
  TypeError instead of silently compiling a second specialisation.
- **cache=True**: the machine code is stored in the module's __pycache__ (or numba's
  user-wide cache where that is read-only); a later process loads it in milliseconds
  instead of compiling for seconds. Stale entries are keyed on the source file's stamp.
- **NUMBA_CPU_NAME=generic** (set below, before numba is imported, unless the user set it):
  code for the architecture's baseline ISA with no host feature string, so one cache entry
  serves this host and the microVM guest (an emulated Nehalem: compiling there under
  software emulation would cost minutes per process). The kernels are short scalar loops;
  AVX would buy nothing (measured in the kernels' benchmarks).
- **fastmath off, error_model="numpy"**: IEEE semantics like numpy's (x/0 → ±inf or NaN,
  no ZeroDivisionError, no reassociation), so a kernel can match its reference to rounding.
- **nogil**: a kernel called from a thread (the ECU's `--slow-task thread`) lets the 1 ms
  thread run meanwhile.

`import dbc.runtime.jit` before numba is imported anywhere else in the process, i.e. import
kernels only through modules that import this one first.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar, cast

os.environ.setdefault("NUMBA_CPU_NAME", "generic")

import numba  # after the environment it reads at import

F = TypeVar("F", bound=Callable[..., Any])


def kernel(signature: str) -> Callable[[F], F]:
    """Decorator: compile `fn` for `signature` now (or load it from the cache)."""

    def build(fn: F) -> F:
        compiled = numba.njit(signature, cache=True, nogil=True, fastmath=False,
                              error_model="numpy")(fn)
        return cast(F, compiled)

    return build


def cpu_target() -> tuple[str, str, str]:
    """(triple, CPU name, features) the kernels are compiled for — the cache's key."""
    from numba.core.registry import cpu_target as target

    triple, name, features = target.target_context.codegen().magic_tuple()
    return str(triple), str(name), str(features)
