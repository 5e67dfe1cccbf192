"""Golden vectors of `Estimator.step` for tests/test_est_golden.py.

    python tests/data/make_estimation_golden.py            # capture inputs + replay (~1 min)
    python tests/data/make_estimation_golden.py --replay   # stored inputs, new outputs (~10 s)

Capture: a lockstep closed loop (`ddev-hil run dlc --bus lockstep --dyc immc --allocation kkt`
at μ = 1.0 and 0.5, default seed) records the `EstimatorInputs` and `now_ns` the ECU feeds
its estimator; the first `STEPS` steps are kept. A third case, `faults`, is the first
`FAULT_STEPS` steps of the μ = 1.0 inputs with NaN, inf, a 10× spike, invalid flags, a
repeated and a backwards time stamp and a long gap injected (`_inject_faults`).

Replay: each input sequence goes through a fresh `Estimator` (nominal parameters, the
shipped friction model ecu/data/grnn_pac2002_v1.npz); every field of the `Estimates` plus
the UKF state and covariance after each step are stored. The capture checks that the replay
reproduces the closed-loop outputs exactly (the estimator is a pure function of its input
sequence).

A deliberate change of the estimator's *behaviour* (parameters, algorithm) changes the
outputs: regenerate with `--replay` (inputs stay, so the test still pins the same
sequences) and say so in the commit. Pure speed work must pass the test unchanged.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ecu.controller import FRICTION_MODEL_FILE
from ecu.estimation import Estimator, load_estimation_params, load_friction_model
from ecu.estimation.types import Estimates, EstimatorInputs, RejectCounters

HERE = Path(__file__).resolve().parent
CASES = {"dlc_mu10": 1.0, "dlc_mu05": 0.5}
STEPS = 600
FAULT_STEPS = 300
SCALARS = ("ax", "ay", "yaw_rate", "steering_wheel_angle")
QUADS = ("wheel_speed", "motor_torque", "brake_torque")
FLAGS = ("ax_valid", "ay_valid", "yaw_rate_valid", "steering_valid")
QUAD_FLAGS = ("wheel_speed_valid", "motor_torque_valid", "brake_torque_valid")
EST_FIELDS = tuple(f.name for f in dataclasses.fields(Estimates) if f.name != "rejected")
COUNTER_FIELDS = tuple(f.name for f in dataclasses.fields(RejectCounters))


def path_of(case: str) -> Path:
    return HERE / f"estimation_golden_{case}.npz"


def pack_inputs(seq: list[tuple[EstimatorInputs, int]]) -> dict[str, np.ndarray]:
    d: dict[str, np.ndarray] = {"in_now_ns": np.array([t for _, t in seq], dtype=np.int64)}
    for k in SCALARS + QUADS:
        d[f"in_{k}"] = np.array([getattr(i, k) for i, _ in seq], dtype=float)
    for k in FLAGS + QUAD_FLAGS:
        d[f"in_{k}"] = np.array([getattr(i, k) for i, _ in seq], dtype=bool)
    return d


def unpack_inputs(d: Any) -> list[tuple[EstimatorInputs, int]]:
    """Inverse of `pack_inputs` (d: dict or NpzFile)."""
    out = []
    for k in range(d["in_now_ns"].shape[0]):
        kw: dict[str, Any] = {n: float(d[f"in_{n}"][k]) for n in SCALARS}
        kw.update({n: tuple(float(v) for v in d[f"in_{n}"][k]) for n in QUADS})
        kw.update({n: bool(d[f"in_{n}"][k]) for n in FLAGS})
        kw.update({n: tuple(bool(v) for v in d[f"in_{n}"][k]) for n in QUAD_FLAGS})
        out.append((EstimatorInputs(**kw), int(d["in_now_ns"][k])))
    return out


def new_estimator() -> Estimator:
    return Estimator(load_estimation_params(), load_friction_model(FRICTION_MODEL_FILE))


def replay(seq: list[tuple[EstimatorInputs, int]]) -> dict[str, np.ndarray]:
    """Outputs of a fresh estimator over `seq`: out_<Estimates field>, out_rejected_<counter>,
    out_ukf_x (k, 7), out_ukf_P (k, 7, 7)."""
    est = new_estimator()
    rows: dict[str, list[Any]] = {k: [] for k in EST_FIELDS + COUNTER_FIELDS + ("x", "P")}
    for inp, now_ns in seq:
        e = est.step(inp, now_ns)
        for k in EST_FIELDS:
            rows[k].append(np.array(getattr(e, k)))
        for k in COUNTER_FIELDS:
            rows[k].append(getattr(e.rejected, k))
        assert est.ukf is not None
        rows["x"].append(est.ukf.x.copy())
        rows["P"].append(est.ukf.P.copy())
    d = {f"out_{k}": np.array(rows[k]) for k in EST_FIELDS}
    d.update({f"out_rejected_{k}": np.array(rows[k], dtype=np.int64) for k in COUNTER_FIELDS})
    d["out_ukf_x"] = np.array(rows["x"])
    d["out_ukf_P"] = np.array(rows["P"])
    return d


def capture(mu: float) -> tuple[list[tuple[EstimatorInputs, int]], list[Estimates]]:
    """Inputs and outputs of the ECU's estimator in a lockstep DLC (immc / kkt)."""
    from tools.cli import main

    seq: list[tuple[EstimatorInputs, int]] = []
    outs: list[Estimates] = []
    original = Estimator.step

    def recording(self: Estimator, inp: EstimatorInputs, now_ns: int) -> Estimates:
        e = original(self, inp, now_ns)
        if len(seq) < STEPS:
            seq.append((inp, now_ns))
            outs.append(e)
        return e

    Estimator.step = recording  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory() as d:
            rc = main(["run", "dlc", "--bus", "lockstep", "--dyc", "immc", "--allocation", "kkt",
                       "--mu", str(mu), "--duration", str(STEPS * 0.01 + 0.5),
                       "--out", str(Path(d) / "run")])
    finally:
        Estimator.step = original  # type: ignore[method-assign]
    if rc != 0 or len(seq) < STEPS:
        raise SystemExit(f"capture at mu {mu}: rc {rc}, {len(seq)} steps")
    return seq, outs


def _inject_faults(seq: list[tuple[EstimatorInputs, int]]) -> list[tuple[EstimatorInputs, int]]:
    """Bad samples the estimator must reject and survive (issue 5 acceptance)."""
    out = list(seq[:FAULT_STEPS])
    rep = dataclasses.replace

    def edit(k: int, **kw: Any) -> None:
        out[k] = (rep(out[k][0], **kw), out[k][1])

    edit(150, ax=float("nan"))
    edit(151, ay=float("inf"), yaw_rate=float("nan"))
    edit(152, yaw_rate=10.0 * out[152][0].yaw_rate + 1.0)  # 10× spike (+1 rad/s if ~0)
    w = out[160][0].wheel_speed
    edit(160, wheel_speed=(10.0 * w[0], float("nan"), w[2], float("-inf")))
    edit(170, steering_wheel_angle=float("nan"))
    edit(171, steering_valid=False, steering_wheel_angle=123.0)
    t = out[180][0].motor_torque
    edit(180, motor_torque=(float("nan"), 1e6, t[2], t[3]))
    edit(181, brake_torque=(-5.0, float("inf"), 0.0, 0.0))
    edit(190, ax_valid=False, ay_valid=False, yaw_rate_valid=False)
    edit(191, wheel_speed_valid=(False, True, False, True))
    for k in range(200, 225):  # an in-range ay jump, held longer than gate_recovery_steps
        edit(k, ay=out[k][0].ay + 6.0)
    out[230] = (out[230][0], out[229][1])  # time stood still
    out[231] = (out[231][0], out[229][1] - 5_000_000)  # time went backwards
    shift = 200_000_000  # a 200 ms gap from step 240 on
    for k in range(240, len(out)):
        out[k] = (out[k][0], out[k][1] + shift)
    return out


def _exact(a: Estimates, b: Estimates) -> bool:
    return all(np.array_equal(np.asarray(getattr(a, f.name)), np.asarray(getattr(b, f.name)),
                              equal_nan=True) for f in dataclasses.fields(Estimates)
               if f.name != "rejected") and a.rejected == b.rejected


def save(case: str, seq: list[tuple[EstimatorInputs, int]]) -> None:
    data = pack_inputs(seq)
    data.update(replay(seq))
    np.savez_compressed(path_of(case), **data)
    print(f"{path_of(case)}: {len(seq)} steps, "
          f"repairs {int(data['out_rejected_covariance_repairs'][-1])}, "
          f"gated {int(data['out_rejected_innovation_gated'][-1])}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--replay", action="store_true",
                    help="reuse the stored inputs, recompute the outputs only")
    args = ap.parse_args()
    if args.replay:
        for case in CASES:
            with np.load(path_of(case)) as z:
                seq = unpack_inputs(z)
            save(case, seq)
            if case == "dlc_mu10":
                save("faults", _inject_faults(seq))
        return 0
    base = None
    for case, mu in CASES.items():
        seq, outs = capture(mu)
        est = new_estimator()
        for (inp, t), ref in zip(seq, outs, strict=True):
            if not _exact(est.step(inp, t), ref):
                raise SystemExit(f"{case}: replay differs from the closed-loop output at {t}")
        save(case, seq)
        if base is None:
            base = seq  # faults case: the first (mu 1.0) sequence
    assert base is not None
    save("faults", _inject_faults(base))
    return 0


if __name__ == "__main__":
    sys.exit(main())
