"""Where the estimator's 10 ms step spends its time: thread CPU per part, on recorded calls.

    python benchmarks/estimation_parts.py --calls DIR [--passes 1] [--tail]

DIR holds the calls recorded by `benchmarks/estimation_step.py --calls DIR`. Each part
(a method of the estimator, the UKF, the planar model, the friction layer) is wrapped with
a thread-CPU timer and the calls are replayed into a fresh `Estimator`; printed per part:
calls, mean, p50 and p99 in µs. Nested parts are inside their callers (`ukf.predict`
contains `model.f`), and the wrappers add ~1 µs per wrapped call, so read the figures as
shares, not as the step cost (that is `estimation_step.py`). For another source tree run it
with `PYTHONPATH=/path/to/tree`. Timings on a shared box are noisy: the load average is
printed on the last line.

`--tail` prints instead, per part, the mean thread CPU per step in the steps below the
median of the whole step and in those at or above its 90th percentile: what makes the p99.

`--paths` (use with `--passes 3` or more) sorts the steps by which friction-layer parts ran
in them (B: hypothesis curves of large-class wheels — since jit6fric the compiled Bayes
kernel, which also does the pair and the recursion —, P: axle-pair likelihood (a 0 entry
where the kernel got a pair), G: GRNN of small-class wheels, -: none) and prints per path
the share of steps, the p50 / p99 of the step and the mean of each part, all on each
step's floor (the pass in which that step cost least: load only adds time), and how many
of the steps at or above the overall p99 took each path: which parts run on exactly the
p99 steps.
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from estimation_step import machine

import ecu.estimation.bayes as bayes
import ecu.estimation.cornering as cornering
import ecu.estimation.estimator as estimator
import ecu.estimation.excitation as excitation
import ecu.estimation.friction as friction
import ecu.estimation.friction_data as friction_data
import ecu.estimation.grnn as grnn
import ecu.estimation.planar as planar
import ecu.estimation.ukf as ukf
from ecu.controller import FRICTION_MODEL_FILE
from ecu.estimation import Estimator, load_estimation_params, load_friction_model

PARTS: list[tuple[Any, str, str]] = [
    (estimator.Estimator, "step", "Estimator.step"),
    (estimator.Estimator, "_screen", "  input screening"),
    (planar.PlanarModel, "inputs", "  model inputs"),
    (ukf.UnscentedKalmanFilter, "predict", "  ukf.predict"),
    (planar.PlanarModel, "f", "    model.f"),
    (ukf.UnscentedKalmanFilter, "measurement_points", "  ukf.measurement_points"),
    (planar.PlanarModel, "h", "    model.h"),
    (ukf.UnscentedKalmanFilter, "update_points", "  ukf.update_points"),
    (friction.FrictionEstimator, "step", "  friction step"),
    (excitation.ExcitationClassifier, "step", "    excitation classifier"),
    (grnn.Grnn, "predict", "    GRNN predict"),
    (friction_data.HypothesisCurves, "predict", "    hypothesis curves"),
    # curves + per-wheel likelihoods in one pass (est5perf; predict before it)
    (friction_data.HypothesisCurves, "wheel_loglik", "    wheel likelihoods"),
    (friction_data.HypothesisCurves, "lateral_pair_loglik", "    axle-pair likelihood"),
    (bayes.BayesMu, "update", "    Bayes update"),
    (bayes.BayesMu, "update_rows", "    Bayes update (rows)"),  # the hot path since estperf4
    # curves + pair + recursion + means in one compiled call (jit6fric)
    (friction.FrictionEstimator, "_bayes_compiled", "    Bayes kernel"),
    (cornering.CorneringStiffnessRls, "step", "  cornering RLS"),
    (planar.PlanarModel, "wheel_slips_list", "  posterior wheel slips"),
]
try:  # the compiled UKF and planar model (jit6ukf); older trees have only the numpy path
    import ecu.estimation.planar_kernel as planar_kernel
    import ecu.estimation.ukf_kernel as ukf_kernel
    _K, _U = planar_kernel.PlanarKernels, ukf_kernel.CompiledUnscentedKalmanFilter
    PARTS[3:3] = [(_K, "inputs", "  model inputs (kernel)")]
    PARTS[5:5] = [(_U, "predict", "  ukf.predict (kernels)"), (_K, "f", "    model f (kernel)")]
    PARTS[10:10] = [(_U, "measurement_points", "  ukf.measurement_points (kernels)"),
                    (_K, "h", "    model h (kernel)"),
                    (_U, "update_points", "  ukf.update_points (kernels)")]
    PARTS.append((_K, "wheel_slips", "  posterior wheel slips (kernel)"))
except ImportError:
    pass


def wrap(fn: Callable[..., Any], acc: list[int]) -> Callable[..., Any]:
    def timed(*args: Any, **kwargs: Any) -> Any:
        c0 = time.thread_time_ns()
        out = fn(*args, **kwargs)
        acc.append(time.thread_time_ns() - c0)
        return out
    return timed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=Path, required=True, metavar="DIR")
    ap.add_argument("--mu", type=float, nargs="+", default=[1.0, 0.5])
    ap.add_argument("--passes", type=int, default=1)
    ap.add_argument("--tail", action="store_true",
                    help="per part: mean per step below the step's p50 and from its p90")
    ap.add_argument("--paths", action="store_true",
                    help="per friction-layer path: step p50/p99 and parts, on per-step floors")
    args = ap.parse_args()
    params = load_estimation_params()
    model = load_friction_model(FRICTION_MODEL_FILE)
    acc: dict[str, list[int]] = defaultdict(list)
    for cls, name, label in PARTS:
        if hasattr(cls, name):  # an older tree may lack a part
            setattr(cls, name, wrap(getattr(cls, name), acc[label]))
    if hasattr(friction.FrictionEstimator, "_bayes_compiled"):
        # The axle pair runs inside the kernel: mark the steps that pass one (a 0 entry), so
        # that --paths still tells P from B.
        kernel, pair_marks = friction.FrictionEstimator._bayes_compiled, acc[_PAIR]

        def with_pair_mark(self: Any, *args: Any) -> Any:
            if args[-1] is not None:
                pair_marks.append(0)
            return kernel(self, *args)
        friction.FrictionEstimator._bayes_compiled = with_pair_mark  # type: ignore[method-assign]
    n_steps = 0
    per_step: list[dict[str, int]] = []  # per replayed call: label -> thread CPU ns
    floors: list[dict[str, int]] = []  # per recorded call: the parts of its cheapest pass
    for mu in args.mu:
        stored = args.calls / f"calls_mu{mu:g}.pickle"
        if not stored.exists():
            raise SystemExit(f"{stored}: record it first with benchmarks/estimation_step.py "
                             f"--calls {args.calls}")
        with stored.open("rb") as f:
            est_calls = pickle.load(f)[0]  # only files estimation_step.py wrote
        first = len(floors)
        for _ in range(args.passes):
            est = Estimator(params, model)
            for k, (inputs, now_ns) in enumerate(est_calls):
                mark = {label: len(v) for label, v in acc.items()}
                est.step(inputs, now_ns)
                # A part that did not run in this step has no entry (not a 0 entry).
                d = {label: sum(v[mark.get(label, 0):]) for label, v in acc.items()
                     if len(v) > mark.get(label, 0)}
                per_step.append(d)
                j = first + k
                if j == len(floors):
                    floors.append(d)
                elif d["Estimator.step"] < floors[j]["Estimator.step"]:
                    floors[j] = d
            n_steps += len(est_calls)
    if args.paths:
        return print_paths(floors[5:] if len(args.mu) == 1 else floors)
    if args.tail:
        total = np.array([d.get("Estimator.step", 0) for d in per_step], dtype=float) / 1e3
        lo, hi = np.percentile(total, 50), np.percentile(total, 90)
        groups = (("below p50", total < lo), ("p90 and above", total >= hi))
        print(f"{n_steps} replayed estimator calls, mean thread CPU per step [us] of each part "
              f"in the steps " + " / ".join(f"{name} (n={int(sel.sum())})" for name, sel in groups))
        for _, _, label in PARTS:
            means = [np.mean([per_step[i].get(label, 0) for i in np.flatnonzero(sel)]) / 1e3
                     for _, sel in groups]
            print(f"  {label:28s} " + "  ".join(f"{m:7.1f}" for m in means))
        print(machine())
        return 0
    print(f"{n_steps} replayed estimator calls (mu {' '.join(f'{m:g}' for m in args.mu)}, "
          f"{args.passes} passes), thread CPU per call of each part:")
    for _, _, label in PARTS:
        us = np.asarray(acc[label], dtype=float) / 1e3
        if us.size:
            print(f"  {label:28s} n={us.size:6d}  mean {us.mean():7.1f}  p50 "
                  f"{np.percentile(us, 50):7.1f}  p99 {np.percentile(us, 99):7.1f} us")
    print(machine())
    return 0


_PAIR = "    axle-pair likelihood"
_PATH_PARTS = (("B", ("    hypothesis curves", "    wheel likelihoods", "    Bayes kernel")),
               ("P", (_PAIR,)), ("G", ("    GRNN predict",)))


def print_paths(floors: list[dict[str, int]]) -> int:
    """The `--paths` table (see the module docstring)."""
    def path(d: dict[str, int]) -> str:
        return "".join(k for k, labels in _PATH_PARTS if any(x in d for x in labels)) or "-"
    total = np.array([d["Estimator.step"] for d in floors], dtype=float) / 1e3
    paths = [path(d) for d in floors]
    p99 = np.percentile(total, 99)
    names = sorted(set(paths), key=lambda p: (len(p), p))
    print(f"{len(floors)} steps, per-step floor of thread CPU [us]; overall p50 "
          f"{np.percentile(total, 50):.0f}, p99 {p99:.0f}")
    print("  path   share  step p50  step p99  in >= p99  | mean per part: " +
          "  ".join(label.strip() for _, _, label in PARTS[1:]))
    for name in names:
        sel = [i for i, p in enumerate(paths) if p == name]
        t = total[sel]
        parts = [np.mean([floors[i].get(label, 0) for i in sel]) / 1e3
                 for _, _, label in PARTS[1:]]
        print(f"  {name:5s} {len(sel) / len(floors):6.1%} {np.percentile(t, 50):9.0f} "
              f"{np.percentile(t, 99):9.0f} {int(np.sum(t >= p99)):10d}  | " +
              "  ".join(f"{m:.0f}" for m in parts))
    print(machine())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
