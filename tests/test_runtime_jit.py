"""dbc.runtime.jit: the options every compiled kernel gets (docs in the module)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from dbc.runtime import jit


def test_kernels_target_the_generic_cpu_so_one_cache_serves_host_and_guest() -> None:
    triple, name, features = jit.cpu_target()
    assert triple.startswith(("x86_64", "aarch64"))
    # An explicit NUMBA_CPU_NAME set by the user wins; otherwise the portable target.
    expected = os.environ.get("NUMBA_CPU_NAME", "generic")
    assert name == expected
    if expected == "generic":
        assert features == ""


def _module(tmp_path: Path) -> Path:
    source = tmp_path / "kernel_mod.py"
    source.write_text(textwrap.dedent("""
        from dbc.runtime.jit import kernel

        @kernel("float64(float64[:], float64)")
        def ratio_sum(values, divisor):
            total = 0.0
            for v in values:
                total += v / divisor
            return total
    """))
    return source


def test_kernel_is_compiled_for_its_signature_with_numpy_float_semantics(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _module(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    import kernel_mod  # type: ignore[import-not-found]

    assert kernel_mod.ratio_sum(np.array([1.0, 2.0, 3.5]), 2.0) == 3.25
    # error_model="numpy": division by zero is IEEE (inf), not ZeroDivisionError.
    assert kernel_mod.ratio_sum(np.array([1.0]), 0.0) == np.inf
    assert np.isnan(kernel_mod.ratio_sum(np.array([0.0]), 0.0))
    # The explicit signature refuses other argument types instead of compiling again.
    with pytest.raises(TypeError, match="No matching definition"):
        kernel_mod.ratio_sum([1.0, 2.0], 2.0)


def test_a_second_process_loads_the_kernel_from_the_cache(tmp_path: Path) -> None:
    _module(tmp_path)
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{root}"}
    env.pop("NUMBA_CACHE_DIR", None)
    probe = ("import kernel_mod, numpy as np; "
             "print(kernel_mod.ratio_sum.stats.cache_hits.most_common(), "
             "kernel_mod.ratio_sum(np.ones(4), 4.0))")
    first = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                           text=True, check=True, timeout=120)
    assert list((tmp_path / "__pycache__").glob("kernel_mod.ratio_sum-*.nbi")), first.stderr
    second = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                            text=True, check=True, timeout=120)
    assert "[]" in first.stdout.split(" 1.0")[0]  # compiled, no cache hit
    assert "[]" not in second.stdout.split(" 1.0")[0], second.stdout  # loaded from the cache
    assert second.stdout.strip().endswith("1.0")
