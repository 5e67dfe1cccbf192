"""The 1 ms path's rewritten hot code (ecu/fastpath.py `step_measured`, ecu/supervision.py
`step`/`on_frame`/`valid_values`) against golden vectors of the code before it.

Seeded random input streams — torque requests with non-finite and out-of-range values,
excluded-wheel masks, modes with and without torque, inverter states, irregular time steps,
wheel speeds that spin and lock (slip limiter cuts), non-finite slip inputs; for the
supervision frames of every input message with every E2E status, sender-invalid and FAULT
states, implausible values and rates, gaps long enough for timeouts, and a latched
`invalidate` — are stepped through `FastPath.step` and `Supervisor`; every output (floats by
`float.hex`, so bit for bit) is hashed per block of steps. tests/data/ecu_fast_reference.json
holds the digests of the code before this rewrite (main at cc2a56c), written by

    PYTHONPATH=<that tree> python tests/test_ecu_fast_reference.py --write

so an assertion failure names the first block whose outputs differ. Alongside, the new
entry points are checked against the public forms they shortcut: `step_measured` equals
`step(SlipInputs)` and its slips equal `slip_ratios`; `valid_values` equals `group_values`
of the valid groups; `step()` returns a new verdict dict exactly when a verdict changed.
"""

from __future__ import annotations

import hashlib
import json
import math
import random
import sys
from pathlib import Path

from dbc.codec import Decoded
from dbc.e2e import E2EStatus
from dbc.network import load
from ecu.fastpath import FastPath, FastPathParams, SlipInputs
from ecu.modes import DegradedReason, EcuMode, ModeState
from ecu.supervision import Group, SupervisionParams, Supervisor
from ecu.tasks_io import ControlOutput

DATA = Path(__file__).resolve().parent / "data" / "ecu_fast_reference.json"
MS = 1_000_000
BLOCK = 250
FAST_STEPS = 4000
SUP_MS = 4000
NET = load()


def _h(x: object) -> str:
    """Exact text of a value: floats as float.hex (NaN and the sign of 0 included)."""
    if isinstance(x, float):
        return x.hex()
    if isinstance(x, (tuple, list)):
        return "(" + ",".join(_h(v) for v in x) + ")"
    if isinstance(x, dict):
        return "{" + ",".join(f"{k}:{_h(v)}" for k, v in sorted(x.items())) + "}"
    return repr(int(x)) if isinstance(x, bool | int) else repr(x)


def _torque(rng: random.Random) -> float:
    r = rng.random()
    if r < 0.03:
        return rng.choice([math.nan, math.inf, -math.inf])
    if r < 0.08:
        return rng.choice([-400.0, 400.0, 150.0, -150.0, 0.0, -0.0])
    return rng.uniform(-180.0, 180.0)


def _speed(rng: random.Random, base: float) -> float:
    r = rng.random()
    if r < 0.01:
        return rng.choice([math.nan, math.inf])
    if r < 0.15:
        return base * rng.uniform(1.2, 2.5)  # spinning: traction slip beyond the bound
    if r < 0.25:
        return base * rng.uniform(0.0, 0.7)  # locking: braking slip
    return base * rng.uniform(0.98, 1.02)


def fast_blocks(record: list[object] | None = None) -> list[str]:
    """Digest per BLOCK steps of a seeded random FastPath run (via the public `step`)."""
    rng = random.Random(20261214)
    fp = FastPath(FastPathParams.load(), MS)
    out: ControlOutput | None = None
    now = 0
    mask = 0
    allowed = True
    blocks: list[str] = []
    h = hashlib.sha256()
    for k in range(FAST_STEPS):
        now += rng.choice((MS, MS, MS, MS, MS, 0, MS // 2, 3 * MS, 40 * MS))
        if rng.random() < 0.3:  # a new 10 ms output (sometimes for another mask, stale)
            t4 = (_torque(rng), _torque(rng), _torque(rng), _torque(rng))
            out = ControlOutput(now - rng.choice((0, 0, 5 * MS, 35 * MS)), t4, (0.0,) * 4,
                                rng.choice((0, 0, 0, mask, 1, 4)), 0, 0)
        elif rng.random() < 0.01:
            out = None
        if rng.random() < 0.02:
            mask = rng.choice((0, 0, 1, 2, 4, 8, 5, 3, 15))
        if rng.random() < 0.02:
            allowed = not allowed if rng.random() < 0.5 else True
        mode = ModeState(EcuMode.NORMAL if allowed else EcuMode.STANDBY, DegradedReason.NONE,
                         mask, 0, allowed, allowed, True, 1.0)
        states = tuple(rng.choice((2.0, 2.0, 2.0, 2.0, 1.0, 3.0, None)) if rng.random() < 0.05
                       else 2.0 for _ in range(4))
        base = rng.uniform(0.0, 90.0)
        vx = base * 0.31 * rng.uniform(0.9, 1.1)
        slip = None if rng.random() < 0.05 else SlipInputs(
            tuple(_speed(rng, base) for _ in range(4)),
            rng.choice((math.nan, vx)) if rng.random() < 0.01 else vx,
            rng.uniform(-1.0, 1.0))
        cmd = fp.step(out, mode, states, now, slip)
        line = _h((cmd.torque_nm, cmd.enable, [int(x) for x in cmd.handshake], cmd.stale,
                   cmd.rejected_nonfinite, cmd.slip, fp.limit_drive, fp.limit_brake,
                   fp.nonfinite_total, fp.slip_unavailable, fp.handshakes_completed))
        if record is not None:
            record.append((out, mode, states, now, slip, line))
        h.update(line.encode())
        if (k + 1) % BLOCK == 0:
            blocks.append(h.hexdigest()[:16])
            h = hashlib.sha256()
    return blocks


_STATUSES = (E2EStatus.OK, E2EStatus.OK, E2EStatus.OK, E2EStatus.OK, E2EStatus.OK,
             E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL, E2EStatus.CRC_ERROR,
             E2EStatus.WRONG_SEQUENCE, E2EStatus.REPEATED, None)


def _values(rng: random.Random, name: str, k: int) -> dict[str, float]:
    """Plausible values that drift, sometimes an invalid bit, a FAULT state or a jump."""
    msg = NET.message(name)
    vals: dict[str, float] = {}
    for s in msg.ct.signals:
        lo = s.minimum if s.minimum is not None else -10.0
        hi = s.maximum if s.maximum is not None else 10.0
        mid = 0.5 * (lo + hi)
        span = 0.02 * (hi - lo)
        x = mid + span * math.sin(0.01 * k + len(s.name))
        if "Valid" in s.name:
            x = 0.0 if rng.random() < 0.01 else 1.0
        elif s.name in ("State", "BMS_State", "EMB_State"):
            x = rng.choice((3.0, 4.0, 5.0)) if rng.random() < 0.01 else 2.0
        elif rng.random() < 0.01:
            x = rng.choice((hi, lo, math.nan))
        vals[s.name] = x
    return vals


def supervision_blocks() -> list[str]:
    """Digest per BLOCK ms of a seeded random frame stream through a Supervisor."""
    rng = random.Random(71)
    sup = Supervisor(SupervisionParams.load(), 0, NET)
    names = list(sup.messages)
    periods = {n: NET.message(n).cycle_time_ns // MS for n in names}
    silent: dict[str, int] = {}  # message -> ms until which it is not sent (timeouts)
    blocks: list[str] = []
    h = hashlib.sha256()
    for k in range(SUP_MS):
        now = k * MS
        frames = []
        for n in names:
            if k % periods[n] != 0 or silent.get(n, -1) > k:
                continue
            if rng.random() < 0.002:
                silent[n] = k + rng.choice((15, 30, 80, 200))
            burst_status = E2EStatus.CRC_ERROR if 1500 <= k < 1530 and n == "SNS_IMU" else None
            frames.append((n, burst_status))
        rng.shuffle(frames)
        if k == 2500:
            sup.invalidate(Group.STEERING)
        for n, forced in frames:
            status = forced if forced is not None else rng.choice(_STATUSES)
            if NET.message(n).e2e is None:
                status = None
            elif status is None:
                status = E2EStatus.OK
            t = now if rng.random() < 0.5 else now + rng.randrange(0, MS)
            accepted = sup.on_frame(
                Decoded(n, NET.message(n).frame_id, _values(rng, n, k), status), t)
            h.update(f"{n}:{accepted};".encode())
        verdicts = sup.step(now + MS)
        line = _h(([(int(g), v.valid, int(v.reason)) for g, v in verdicts.items()],
                   [sup.group_values(g) if verdicts[g].valid else None for g in Group],
                   [sup.values_of(n) for n in names], sup.bus_silent(now + MS),
                   sup.implausible_frames, sup.timeouts()))
        h.update(line.encode())
        if (k + 1) % BLOCK == 0:
            blocks.append(h.hexdigest()[:16])
            h = hashlib.sha256()
    return blocks


def _first_difference(got: list[str], want: list[str]) -> str:
    for i, (a, b) in enumerate(zip(got, want, strict=True)):
        if a != b:
            return f"first differing block {i} (steps {i * BLOCK}-{(i + 1) * BLOCK - 1})"
    return "same"


def test_fast_path_outputs_bit_identical_to_the_code_before() -> None:
    want = json.loads(DATA.read_text())["fast_path"]
    got = fast_blocks()
    assert got == want, _first_difference(got, want)


def test_supervision_outputs_bit_identical_to_the_code_before() -> None:
    want = json.loads(DATA.read_text())["supervision"]
    got = supervision_blocks()
    assert got == want, _first_difference(got, want)


def test_step_measured_is_step_with_slip_inputs_and_its_slips_are_slip_ratios() -> None:
    from ecu.control.params import load_vehicle
    from ecu.fastpath import slip_ratios

    veh = load_vehicle()
    rec: list[object] = []
    fast_blocks(rec)
    fp = FastPath(FastPathParams.load(), MS)
    cut = 0
    for out, mode, states, now, slip, line in rec:  # type: ignore[misc]
        ws = None if slip is None else slip.wheel_speed_radps
        vx = 0.0 if slip is None else slip.vx_mps
        yaw = 0.0 if slip is None else slip.yaw_rate_radps
        cmd = fp.step_measured(out, mode, states, now, ws, vx, yaw)
        assert _h((cmd.torque_nm, cmd.enable, [int(x) for x in cmd.handshake], cmd.stale,
                   cmd.rejected_nonfinite, cmd.slip, fp.limit_drive, fp.limit_brake,
                   fp.nonfinite_total, fp.slip_unavailable, fp.handshakes_completed)) == line
        if not math.isnan(cmd.slip[0]):
            assert _h(cmd.slip) == _h(slip_ratios(veh, ws, vx, yaw, fp.p.slip_speed_eps_mps))
        cut += any(x < fp.p.motor_peak_torque_nm for x in fp.limit_drive + fp.limit_brake)
    assert cut > 100  # the stream did exercise the slip limiter's cuts


def test_valid_values_and_verdict_dict_identity() -> None:
    sup = Supervisor(SupervisionParams.load(), 0, NET)
    rng = random.Random(3)
    prev = None
    new_dicts = changes = 0
    for k in range(600):
        now = k * MS
        for n in sup.messages:
            if k % (NET.message(n).cycle_time_ns // MS) == 0 and not 200 <= k < 260:
                sup.on_frame(Decoded(n, NET.message(n).frame_id, _values(rng, n, k),
                                     E2EStatus.OK if NET.message(n).e2e else None), now)
        v = sup.step(now + MS)
        assert sup.valid_values == [sup.group_values(g) if v[g].valid else None
                                    for g in Group]
        if prev is not None:
            changed = [(x.valid, x.reason) for x in v.values()] != [
                (x.valid, x.reason) for x in prev.values()]
            changes += changed
            new_dicts += v is not prev
            assert (v is not prev) == changed
        prev = v
    assert changes >= 2 and new_dicts == changes  # went invalid in the gap and recovered


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit(f"usage: PYTHONPATH=<reference tree> python {sys.argv[0]} --write")
    DATA.write_text(json.dumps({"fast_path": fast_blocks(),
                                "supervision": supervision_blocks()}, indent=1) + "\n")
    import ecu

    print(f"wrote {DATA} from {Path(ecu.__file__).parent}")
