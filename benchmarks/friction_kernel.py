"""The friction layer's compiled Bayes kernel (ecu/estimation/friction_kernel.py): cost,
start-up, and how far it moves the estimator from the numpy reference.

    python benchmarks/friction_kernel.py [--calls N]     # all four parts below

1. Bayes branch, warm: `FrictionEstimator._bayes_reference` (numpy) vs `_bayes_compiled`
   (one kernel call) for 1-4 large-class wheels with the axle pair, thread CPU min / p50.
2. GRNN: `Grnn.predict` (numpy: one product, AVX-512 exp over k × 1500 centres) vs the same
   arithmetic as a numba loop (defined here, through dbc.runtime.jit: it is not shipped,
   this is the measurement that decided it), k = 1, 2, 4 query wheels.
3. Start-up: CPU time of a fresh process importing ecu.estimation.friction with an empty
   numba cache (NUMBA_CACHE_DIR = a new directory: the first compile) and with the cache
   filled (the normal case), against importing numba alone and (`--base TREE`) the same
   import from another source tree.
4. Equivalence: the golden input sequences (tests/data/estimation_golden_*.npz) replayed
   through the estimator with the kernel and with the reference; per output the largest
   difference over the output's largest magnitude (the golden test's measure).

Timings on a shared box are noisy: the load average is printed on the last line.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "data"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from estimation_step import machine  # noqa: E402

import dbc.runtime.jit as jit  # noqa: E402  (before numba anywhere)
from ecu.controller import FRICTION_MODEL_FILE  # noqa: E402
from ecu.estimation import Estimator, load_estimation_params, load_friction_model  # noqa: E402
from ecu.estimation.friction import AxlePair, FrictionEstimator  # noqa: E402


@jit.kernel("void(float64[:, ::1], float64[::1], float64[::1], float64[:, ::1], "
            "float64[::1], float64[::1], float64[::1])")
def grnn_predict(x: np.ndarray, lo: np.ndarray, span: np.ndarray, gain: np.ndarray,
                 bias: np.ndarray, targets: np.ndarray, out: np.ndarray) -> None:
    """`Grnn.predict` at the trained σ as loops: clip-normalise, exponent x·gain + bias,
    shift to a row maximum of 0, clamp at −700, weighted mean of the targets."""
    d, n = gain.shape
    xn = np.empty(d)
    e = np.empty(n)
    for q in range(x.shape[0]):
        for c in range(d):
            xn[c] = min(max((x[q, c] - lo[c]) / span[c], 0.0), 1.0)
        top = -math.inf
        for j in range(n):
            v = 0.0
            for c in range(d):
                v += xn[c] * gain[c, j]
            v += bias[j]
            e[j] = v
            top = max(top, v)
        num = 0.0
        den = 0.0
        for j in range(n):
            w = math.exp(max(e[j] - top, -700.0))
            num += w * targets[j]
            den += w
        out[q] = num / den


def timed(fn: Callable[[], object], n: int) -> tuple[float, float]:
    """(min, p50) thread CPU in µs over n calls."""
    ts = []
    for _ in range(n):
        t0 = time.thread_time_ns()
        fn()
        ts.append(time.thread_time_ns() - t0)
    return min(ts) / 1e3, statistics.median(ts) / 1e3


def bayes_branch(n: int) -> None:
    model = load_friction_model(FRICTION_MODEL_FILE)
    tun = load_estimation_params().friction
    fe = FrictionEstimator(model, tun)
    rng = np.random.default_rng(5)
    pair = AxlePair(0.45, 0.4, 0.01, 4200.0, 3300.0)
    print("Bayes branch (wheel curves + likelihoods, group sums, axle pair, recursion, means), "
          "thread CPU [us] min / p50:")
    for k in (1, 2, 4):
        rows = list(range(k))
        args = (rows, rng.uniform(-0.1, 0.1, k).tolist(), rng.uniform(-0.1, 0.1, k).tolist(),
                rng.uniform(2500.0, 6000.0, k).tolist(), rng.uniform(0.2, 0.9, k).tolist(),
                rng.uniform(0.2, 0.9, k).tolist(), rng.uniform(0.05, 0.2, k).tolist(), pair)
        ref = timed(partial(fe._bayes_reference, *args), n)
        ker = timed(partial(fe._bayes_compiled, *args), n)
        print(f"  k={k} wheels + pair: numpy {ref[0]:6.1f} / {ref[1]:6.1f}   "
              f"kernel {ker[0]:6.1f} / {ker[1]:6.1f}")


def grnn(n: int) -> None:
    g = load_friction_model(FRICTION_MODEL_FILE).grnn
    rng = np.random.default_rng(6)
    print(f"GRNN predict ({g.centres.shape[0]} centres), thread CPU [us] min / p50, and the "
          "largest relative difference:")
    for k in (1, 2, 4):
        x = np.abs(rng.normal(0.0, 0.05, (k, g.centres.shape[1])))
        out = np.empty(k)
        args = (x, g.lo, g._span, np.ascontiguousarray(g._exp_gain),
                np.ascontiguousarray(g._exp_bias), np.ascontiguousarray(g.targets), out)
        grnn_predict(*args)
        diff = float(np.max(np.abs(out - g.predict(x)) / np.abs(g.predict(x))))
        ref = timed(partial(g.predict, x), n)
        ker = timed(partial(grnn_predict, *args), n)
        print(f"  k={k}: numpy {ref[0]:6.1f} / {ref[1]:6.1f}   numba {ker[0]:6.1f} / "
              f"{ker[1]:6.1f}   rel diff {diff:.1e}")


def startup(repeats: int, base: Path | None) -> None:
    def run(code: str, env: dict[str, str]) -> float:
        """CPU seconds (user + sys) of a fresh interpreter running `code`: on a shared box
        the wall time is mostly other processes."""
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run([sys.executable, "-c", code], env=env, check=True, cwd=ROOT)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        return (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)

    env = dict(os.environ)
    print(f"Start-up, CPU s of a fresh process (least of {repeats}; the first compile "
          "once per run):")
    with tempfile.TemporaryDirectory() as cache:
        cold = run("import ecu.estimation.friction", {**env, "NUMBA_CACHE_DIR": cache})
        warm = [run("import ecu.estimation.friction", {**env, "NUMBA_CACHE_DIR": cache})
                for _ in range(repeats)]
    numba_only = [run("import dbc.runtime.jit", env) for _ in range(repeats)]
    # The kernel module alone after numpy + numba, loaded by file (importing it by name
    # would import the whole ecu.estimation package first): its cache loads, including
    # numba's one-off code-generator set-up that the first kernel of a process pays.
    probe = ("import time, importlib.util, numpy, dbc.runtime.jit; t = time.process_time(); "
             "s = importlib.util.spec_from_file_location('fk', 'ecu/estimation/"
             "friction_kernel.py'); s.loader.exec_module(importlib.util.module_from_spec(s)); "
             "print(time.process_time() - t)")
    alone = [float(subprocess.run([sys.executable, "-c", probe], env=env, check=True,
                                  cwd=ROOT, capture_output=True, text=True).stdout)
             for _ in range(repeats)]
    print(f"  import ecu.estimation.friction, empty cache (compiles): {cold:.2f}")
    print(f"  import ecu.estimation.friction, cache filled:          {min(warm):.2f}")
    print(f"  import numba alone (dbc.runtime.jit):                  {min(numba_only):.2f}")
    print(f"  the kernel module after numpy + numba, cache filled:   {min(alone):.2f}")
    if base is not None:
        before = [run("import ecu.estimation.friction", {**env, "PYTHONPATH": str(base)})
                  for _ in range(repeats)]
        # (a read-only tree also compiles every .py: it cannot store its .pyc files)
        print(f"  import ecu.estimation.friction from {base}: {min(before):.2f}")


def _estimator(make: Callable[[], Estimator], compiled: bool) -> Estimator:
    est = make()
    est.friction.compiled = compiled
    return est


def equivalence() -> None:
    import make_estimation_golden as golden
    from make_estimation_golden import CASES, path_of, unpack_inputs

    print("Golden inputs, kernel vs numpy reference: largest |difference| / max |reference| "
          "per output (the golden test allows 1e-9):")
    for case in [*CASES, "faults"]:
        with np.load(path_of(case)) as z:
            seq = unpack_inputs({k: z[k] for k in z.files})
        original = golden.new_estimator
        outs = []
        for compiled in (True, False):
            golden.new_estimator = partial(_estimator, original, compiled)
            try:
                outs.append(golden.replay(seq))
            finally:
                golden.new_estimator = original
        ker, ref = outs
        worst = {}
        for key, r in ref.items():
            g = ker[key]
            if r.dtype.kind in "iub":
                worst[key] = 0.0 if np.array_equal(g, r) else math.inf
                continue
            fin = np.isfinite(r)
            if not np.array_equal(fin, np.isfinite(g)):
                worst[key] = math.inf
                continue
            scale = np.nanmax(np.abs(np.where(fin, r, np.nan)), axis=0)
            err = np.abs(np.where(fin, g - r, 0.0)) / np.maximum(scale, 1e-300)
            worst[key] = float(np.max(err))
        top = sorted(worst.items(), key=lambda kv: -kv[1])[:3]
        print(f"  {case:10s} " + ", ".join(f"{k[4:]} {v:.1e}" for k, v in top)
              + "; " + ", ".join(f"{k} {worst['out_' + k]:.1e}"
                                 for k in ("mu_wheel", "mu_side", "mu_axle")))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=3000, help="timed calls per variant")
    ap.add_argument("--repeats", type=int, default=3, help="fresh processes per start-up case")
    ap.add_argument("--only", choices=("bayes", "grnn", "startup", "equivalence"))
    ap.add_argument("--base", type=Path, help="start-up: also import from this source tree "
                    "(e.g. a git archive of the commit before the kernels)")
    args = ap.parse_args()
    parts: dict[str, Callable[[], None]] = {
        "bayes": lambda: bayes_branch(args.calls), "grnn": lambda: grnn(args.calls),
        "startup": lambda: startup(args.repeats, args.base), "equivalence": equivalence}
    for name, fn in parts.items():
        if args.only in (None, name):
            fn()
    print(machine())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
