"""Campaign item 7: energy, EETA vs CTA on NEDC and WLTC class 3b (algorithms.md 5.5).

Per cycle and allocation one lockstep run (scenarios `nedc`, `wltc`; the same driver model
for both allocations, so the speed traces agree). From truth.csv:

* battery (DC-link) power P_b = `battery_power_w` (the four inverters' electrical power):
  traction energy = integral of max(P_b, 0), regenerated energy = integral of max(-P_b, 0),
  net = integral of P_b (trapezoid, split exactly at the sign changes);
* motor-shaft mechanical power per wheel, T_m,i * i_g * omega_i: positive (drive) and
  negative (regenerative braking) parts, summed over the wheels, for the loss balance
  (drive loss = traction - positive shaft energy, ...);
* distance = integral of v_x; net Wh/km overall and per phase of the cycle (NEDC urban
  0-780 s / extra-urban 780-1180 s; WLTC low 0-589, medium 589-1022, high 1022-1477,
  extra-high 1477-1800 s, standards.md 3);
* saving = (E_CTA - E_EETA) / E_CTA * 100 on the net energy, overall and per phase.

The quick form runs a cut segment of each cycle (`--duration`); the full form the whole
cycles. Verdict (issue 10 acceptance): EETA's net energy on NEDC below CTA's; the number is
reported whatever it is.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from dbc.errors import HilError
from tools.campaign.base import (
    CampaignContext,
    CampaignItem,
    ItemResult,
    Metric,
    SessionOutcome,
    Verdict,
)
from tools.rundir import read_columns

FloatArray = npt.NDArray[np.float64]

KEY = "energy"
TITLE = "Energy: EETA vs CTA on NEDC and WLTC class 3b"

WHEELS = ("fl", "fr", "rl", "rr")
J_PER_WH = 3600.0

#: Cycle phases (name, start s, end s): standards.md 3.2-3.4 (S3a part boundaries).
PHASES: dict[str, tuple[tuple[str, float, float], ...]] = {
    "nedc": (("urban", 0.0, 780.0), ("extra_urban", 780.0, 1180.0)),
    "wltc": (("low", 0.0, 589.0), ("medium", 589.0, 1022.0), ("high", 1022.0, 1477.0),
             ("extra_high", 1477.0, 1800.0)),
}
#: Quick form: 120 s covers two of the three speed hills of the NEDC's first elementary
#: urban cycle (15 and 32 km/h, with their braking) and the WLTC's first 120 s; one such
#: NEDC run took ~40 min of wall time on the shared 2-core box (docs/energy.md).
QUICK_DURATION_S = 120.0
ALLOCATIONS = ("eeta", "cta")


class EnergyError(HilError):
    """A trace the energy bookkeeping cannot use."""


def signed_parts(t: FloatArray, p: FloatArray) -> tuple[float, float]:
    """(integral of max(p, 0), integral of max(-p, 0)) for a piecewise-linear p(t).

    Exact for the linear interpolant: an interval whose ends differ in sign is split at the
    interpolated zero, so neither part leaks into the other."""
    t = np.asarray(t, dtype=float)
    p = np.asarray(p, dtype=float)
    if t.shape != p.shape or t.ndim != 1 or len(t) < 2:
        raise EnergyError("signed_parts: t and p must be 1-D of the same length >= 2")
    if not np.all(np.isfinite(p)) or not np.all(np.diff(t) > 0):
        raise EnergyError("signed_parts: non-finite power or non-increasing time")
    dt = np.diff(t)
    a, b = p[:-1], p[1:]
    same = a * b >= 0.0
    # Same sign: trapezoid goes wholly to one side.
    trap = 0.5 * (a + b) * dt
    pos = np.where(same & (a + b > 0), trap, 0.0)
    neg = np.where(same & (a + b < 0), -trap, 0.0)
    # Sign change: triangles on either side of the zero at fraction f = a / (a - b).
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(same, 0.0, a / (a - b))
    tri_a = 0.5 * a * f * dt
    tri_b = 0.5 * b * (1.0 - f) * dt
    pos = pos + np.where(~same, np.maximum(tri_a, 0) + np.maximum(tri_b, 0), 0.0)
    neg = neg + np.where(~same, -np.minimum(tri_a, 0) - np.minimum(tri_b, 0), 0.0)
    return float(pos.sum()), float(neg.sum())


@dataclass(frozen=True)
class EnergyBalance:
    """Energies [J] and distance [m] over one time window."""

    traction_j: float  # battery energy drawn
    regen_j: float  # battery energy returned (>= 0)
    shaft_drive_j: float  # sum over wheels of positive motor-shaft work
    shaft_brake_j: float  # sum over wheels of negative motor-shaft work (>= 0)
    distance_m: float
    duration_s: float

    @property
    def net_j(self) -> float:
        return self.traction_j - self.regen_j

    @property
    def net_wh_per_km(self) -> float:
        if self.distance_m <= 0.0:
            return math.nan
        return self.net_j / J_PER_WH / (self.distance_m / 1000.0)

    @property
    def recovery_ratio(self) -> float:
        """Battery energy returned per unit of regenerative shaft work."""
        return self.regen_j / self.shaft_brake_j if self.shaft_brake_j > 0 else math.nan


def balance(t: FloatArray, battery_w: FloatArray, shaft_w: FloatArray, vx: FloatArray,
            t0: float = -math.inf, t1: float = math.inf) -> EnergyBalance:
    """Energy balance of the samples with t0 <= t <= t1; shaft_w is (n, 4) [W]."""
    t = np.asarray(t, dtype=float)
    m = (t >= t0) & (t <= t1)
    if int(m.sum()) < 2:
        raise EnergyError(f"window [{t0:g}, {t1:g}] s holds fewer than 2 samples")
    tt = t[m]
    trac, regen = signed_parts(tt, np.asarray(battery_w, float)[m])
    sh = np.asarray(shaft_w, dtype=float)[m]
    drive = brake = 0.0
    for i in range(sh.shape[1]):
        d, b = signed_parts(tt, sh[:, i])
        drive, brake = drive + d, brake + b
    dist = float(np.trapezoid(np.asarray(vx, float)[m], tt))
    return EnergyBalance(trac, regen, drive, brake, dist, float(tt[-1] - tt[0]))


def saving_percent(cta_j: float, eeta_j: float) -> float:
    return (cta_j - eeta_j) / cta_j * 100.0 if cta_j != 0 else math.nan


def table_saving_wh(t: FloatArray, wheel_torque_nm: FloatArray, vx: FloatArray,
                    table: object) -> tuple[float, float]:
    """What the EETA table predicts along a trace: (loss at the even split, loss saved by
    the table's split) in Wh, integrated over the driving samples (total wheel torque > 0).

    `wheel_torque_nm` is the total drive torque at the wheels; the table's cells are read
    nearest-neighbour, as the ECU reads them (ecu.allocation.eeta.TractionTable.lookup)."""
    tq = np.asarray(table.torque_grid)  # type: ignore[attr-defined]
    sp = np.asarray(table.speed_grid)  # type: ignore[attr-defined]
    i = np.abs(tq[None, :] - np.clip(wheel_torque_nm, 0, None)[:, None]).argmin(axis=1)
    j = np.abs(sp[None, :] - np.abs(vx)[:, None]).argmin(axis=1)
    even = np.asarray(table.loss_even)[i, j]  # type: ignore[attr-defined]
    opt = np.asarray(table.loss_opt)[i, j]  # type: ignore[attr-defined]
    drive = (wheel_torque_nm > 0) & np.isfinite(even) & np.isfinite(opt)
    e = np.where(drive, even, 0.0)
    d = np.where(drive, even - opt, 0.0)
    return (float(np.trapezoid(e, t)) / J_PER_WH, float(np.trapezoid(d, t)) / J_PER_WH)


def split_shares(torques_nm: FloatArray, idle_nm: float = 0.01) -> tuple[float, float]:
    """Over the driving samples (summed torque > 1 N·m): the share with all four motor
    torques within 2 % of their mean (CTA's even split in charge) and the share with both
    front motors idle (EETA's rear-axle drive in charge). torques_nm is (n, 4) [N·m]."""
    tq = np.asarray(torques_nm, dtype=float)
    total = tq.sum(axis=1)
    drive = total > 1.0
    if not drive.any():
        return math.nan, math.nan
    mean = total[drive, None] / 4.0
    even = np.all(np.abs(tq[drive] - mean) <= 0.02 * np.abs(mean), axis=1)
    rear = np.all(np.abs(tq[drive, :2]) <= idle_nm, axis=1)
    return float(even.mean()), float(rear.mean())


#: The truth.csv columns the item uses (of ~50): reading only these is what keeps a full
#: WLTC run's analysis at ~0.2 GB instead of ~3 GB of Python floats (tools.rundir.read_columns).
TRUTH_COLUMNS = ("t_s", "battery_power_w", "vx_mps",
                 *(f"motor_torque_{w}_nm" for w in WHEELS), *(f"omega_{w}_radps" for w in WHEELS))


def _truth_arrays(outcome: SessionOutcome, ratio: float
                  ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """t, battery power, shaft power (n, 4), v_x and the motor torques (n, 4) [N·m]."""
    tb = read_columns(outcome.out / "truth.csv", TRUTH_COLUMNS)
    torques = np.stack([tb[f"motor_torque_{w}_nm"] for w in WHEELS], axis=1)
    omega = np.stack([tb[f"omega_{w}_radps"] for w in WHEELS], axis=1)
    return tb["t_s"], tb["battery_power_w"], torques * ratio * omega, tb["vx_mps"], torques


def _phase_windows(cycle: str, t_end: float) -> list[tuple[str, float, float]]:
    out = []
    for name, a, b in PHASES[cycle]:
        if a < t_end - 1.0:  # a phase the run reached (at least a second of it)
            out.append((name, a, min(b, t_end)))
    return out


def cumulative_wh(t: FloatArray, p: FloatArray) -> FloatArray:
    """Running trapezoid integral of p [W] in Wh (for the plots)."""
    steps = 0.5 * (p[1:] + p[:-1]) * np.diff(t)
    return np.concatenate(([0.0], np.cumsum(steps))) / J_PER_WH


def _plots(ctx: CampaignContext, result: ItemResult, traces: Traces, balances: Balances
           ) -> None:
    import matplotlib

    matplotlib.use("Agg")  # no display: render to files only
    import matplotlib.pyplot as plt

    for cycle in PHASES:
        fig, (ax1, ax2, ax3) = plt.subplots(3, 1, figsize=(9, 8))
        for alloc in ALLOCATIONS:
            if (cycle, alloc) not in traces:
                continue
            t, pb, vx = traces[(cycle, alloc)]
            ax1.plot(t, vx * 3.6, lw=0.8, label=alloc)
            ax2.plot(t, cumulative_wh(t, pb), lw=0.9, label=alloc)
        phases = [p[0] for p in PHASES[cycle] if (cycle, "cta", p[0]) in balances]
        x = np.arange(len(phases))
        for i, alloc in enumerate(ALLOCATIONS):
            vals = [balances[(cycle, alloc, ph)].net_wh_per_km for ph in phases]
            ax3.bar(x + (i - 0.5) * 0.35, vals, 0.35, label=alloc)
        ax3.set_xticks(x, phases)
        ax1.set_ylabel("speed [km/h]")
        ax2.set_ylabel("net battery energy [Wh]")
        ax2.set_xlabel("t [s]")
        ax3.set_ylabel("net [Wh/km]")
        ax1.set_title(f"{cycle.upper()}: EETA vs CTA")
        for ax in (ax1, ax2, ax3):
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
        fig.tight_layout()
        path = ctx.plot_path(f"energy_{cycle}")
        fig.savefig(path, dpi=90)
        plt.close(fig)
        result.plots.append(path.relative_to(ctx.out_dir))


def _session(ctx: CampaignContext, cycle: str, alloc: str) -> SessionOutcome:
    """The item's one session for (cycle, allocation): the same name and options whether
    `run` or `run_part` asks, so `--reuse` recognises a part's run."""
    name = f"{cycle}_{alloc}"
    ctx.say(f"energy: {name}")
    opts = {"duration_s": QUICK_DURATION_S} if ctx.quick else {}
    return ctx.session(name, cycle, allocation=alloc, **opts)


Traces = dict[tuple[str, str], tuple[FloatArray, FloatArray, FloatArray]]
Balances = dict[tuple[str, str, str], EnergyBalance]


def analyse(outcomes: dict[tuple[str, str], SessionOutcome], base: Path, quick: bool,
            until_s: dict[str, float] | None = None) -> tuple[ItemResult, Traces, Balances]:
    """The item's metrics and verdict from its (cycle, allocation) runs (run paths stored
    relative to `base`); the verdict needs both NEDC runs, a cycle's savings both of its.
    `until_s` cuts a cycle's runs at that time (runs stopped before their end)."""
    from ecu.allocation.eeta import load_traction_table
    from plant.vehicle_params import load_vehicle_params

    result = ItemResult(KEY, TITLE)
    ratio = load_vehicle_params().motor.reduction_ratio
    balances: Balances = {}
    traces: Traces = {}
    for cycle in PHASES:
        for alloc in ALLOCATIONS:
            name = f"{cycle}_{alloc}"
            out = outcomes.get((cycle, alloc))
            if out is None:
                continue
            result.runs.append(out.out.relative_to(base))
            t, pb, shaft, vx, torques = _truth_arrays(out, ratio)
            if until_s is not None and cycle in until_s:
                keep = t <= until_s[cycle]
                t, pb, shaft, vx, torques = t[keep], pb[keep], shaft[keep], vx[keep], torques[keep]
            motor_sum = torques.sum(axis=1)
            traces[(cycle, alloc)] = (t, pb, vx)
            # Who was in charge: the energy allocator's signature split, or something
            # else (the arbiter's stability allocation, the fast path's limits).
            even_share, rear_share = split_shares(torques)
            result.metrics[f"{name}_even_split_share"] = Metric(round(even_share, 4), "1")
            result.metrics[f"{name}_rear_only_share"] = Metric(round(rear_share, 4), "1")
            if alloc == "cta":
                # The table's own prediction along the CTA trace: what the EETA traction
                # split should save on these operating points (the explanation of the
                # measured difference, docs/energy.md).
                table = load_traction_table()
                even, saved = table_saving_wh(
                    t, motor_sum * ratio * float(table.meta["gear_efficiency"]), vx, table)
                result.metrics[f"{cycle}_table_even_split_loss"] = Metric(round(even, 3),
                                                                          "Wh")
                result.metrics[f"{cycle}_table_predicted_traction_saving"] = Metric(
                    round(saved, 3), "Wh")
            balances[(cycle, alloc, "total")] = balance(t, pb, shaft, vx)
            for ph, a, b in _phase_windows(cycle, float(t[-1])):
                balances[(cycle, alloc, ph)] = balance(t, pb, shaft, vx, a, b)
    for (cycle, alloc, ph), bal in balances.items():
        k = f"{cycle}_{ph}_{alloc}"
        result.metrics[f"{k}_traction"] = Metric(round(bal.traction_j / J_PER_WH, 3), "Wh")
        result.metrics[f"{k}_regen"] = Metric(round(bal.regen_j / J_PER_WH, 3), "Wh")
        result.metrics[f"{k}_net"] = Metric(round(bal.net_j / J_PER_WH, 3), "Wh")
        result.metrics[f"{k}_distance"] = Metric(round(bal.distance_m / 1000.0, 4), "km")
        result.metrics[f"{k}_net_per_km"] = Metric(round(bal.net_wh_per_km, 3), "Wh/km")
        result.metrics[f"{k}_drive_loss"] = Metric(
            round((bal.traction_j - bal.shaft_drive_j) / J_PER_WH, 3), "Wh")
        result.metrics[f"{k}_recovery_ratio"] = Metric(round(bal.recovery_ratio, 4), "1")
    for cycle in PHASES:
        for ph in ["total"] + [p[0] for p in PHASES[cycle]]:
            e, c = balances.get((cycle, "eeta", ph)), balances.get((cycle, "cta", ph))
            if e is None or c is None:
                continue
            result.metrics[f"{cycle}_{ph}_saving"] = Metric(
                round(saving_percent(c.net_j, e.net_j), 3), "%")
            result.metrics[f"{cycle}_{ph}_distance_mismatch"] = Metric(
                round(abs(e.distance_m - c.distance_m), 2), "m")
    e, c = balances.get(("nedc", "eeta", "total")), balances.get(("nedc", "cta", "total"))
    if e is not None and c is not None:
        s = saving_percent(c.net_j, e.net_j)
        result.verdicts.append(Verdict(
            "EETA saves energy against CTA on NEDC", e.net_j < c.net_j,
            f"net {e.net_j / J_PER_WH:.2f} Wh (EETA) vs {c.net_j / J_PER_WH:.2f} Wh (CTA): "
            f"{s:.2f} % saved over {e.distance_m / 1000:.3f} km"
            + (f" (quick: first {QUICK_DURATION_S:.0f} s)" if quick else "")))
    result.notes.append("Battery energy is the DC-link power of the four inverters "
                        "(truth battery_power_w); see docs/energy.md for the loss model.")
    return result, traces, balances


def run(ctx: CampaignContext) -> ItemResult:
    outcomes = {(c, a): _session(ctx, c, a) for c in PHASES for a in ALLOCATIONS}
    result, traces, balances = analyse(outcomes, ctx.out_dir, ctx.quick)
    _plots(ctx, result, traces, balances)
    return result


ITEM = CampaignItem(KEY, TITLE, run)


def run_part(ctx: CampaignContext, cycles: Sequence[str], allocations: Sequence[str]
             ) -> list[Path]:
    """Some of the item's sessions (same names and options as `run`), for running the four
    full-form sessions (2 x 2980 s simulated) in parallel processes; `ddev-hil campaign
    --only energy --reuse DIR...` then assembles the item from them without running them
    again."""
    return [_session(ctx, c, a).out for c in cycles for a in allocations]


def completed_runs(dirs: Sequence[Path], partial: bool = False
                   ) -> dict[tuple[str, str], SessionOutcome]:
    """The item's completed runs found in campaign or part directories (DIR/runs/NAME, the
    first directory holding a completed NAME wins); `partial`: runs stopped before their
    end too."""
    from tools.rundir import read_summary

    found: dict[tuple[str, str], SessionOutcome] = {}
    for d in dirs:
        for cycle in PHASES:
            for alloc in ALLOCATIONS:
                run_dir = d.resolve() / "runs" / f"{cycle}_{alloc}"
                if (cycle, alloc) in found or not (run_dir / "summary.json").is_file():
                    continue
                summary = read_summary(run_dir / "summary.json")
                if partial or summary.get("status") == "completed":
                    found[(cycle, alloc)] = SessionOutcome(run_dir, summary)
    return found


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    from tools.rundir import check_out_dir
    p = argparse.ArgumentParser(prog="python -m tools.campaign.energy",
                                description=run_part.__doc__)
    p.add_argument("--out", type=Path, help="new or empty directory for the runs")
    p.add_argument("--cycle", nargs="+", default=list(PHASES), choices=list(PHASES))
    p.add_argument("--allocation", nargs="+", default=list(ALLOCATIONS),
                   choices=list(ALLOCATIONS))
    p.add_argument("--quick", action="store_true", help="the quick form's segment")
    p.add_argument("--analyse", type=Path, nargs="+", metavar="DIR",
                   help="instead of running: print the item's metrics and verdict from the "
                        "completed runs in these directories (e.g. a part whose other "
                        "cycle did not finish)")
    p.add_argument("--partial", action="store_true",
                   help="with --analyse: also runs stopped before their end, each cycle's "
                        "pair cut at the earlier one's last truth row")
    args = p.parse_args(argv)
    if args.analyse:
        found = completed_runs(args.analyse, args.partial)
        if not found:
            raise EnergyError(f"{' '.join(map(str, args.analyse))}: no completed energy run")
        quick = any(o.summary.get("duration_s") == QUICK_DURATION_S for o in found.values())
        until = None
        if args.partial:
            ends: dict[str, float] = {}
            for (cycle, _), o in found.items():
                t_last = float(read_columns(o.out / "truth.csv", ("t_s",))["t_s"][-1])
                ends[cycle] = min(ends.get(cycle, math.inf), t_last)
            until = ends
            for cycle, t_end in ends.items():
                print(f"{cycle}: cut at t = {t_end:.3f} s")
        result, _, _ = analyse(found, Path("/"), quick, until)
        for (cycle, alloc), o in found.items():
            print(f"run {cycle}_{alloc}: {o.out} ({o.summary.get('duration_s')} s)")
        for k, m in result.metrics.items():
            print(f"{k} = {m.value} {m.unit}")
        for v in result.verdicts:
            cut = " [partial window: not the item's verdict]" if until else ""
            print(f"verdict {v.name}: {'PASS' if v.passed else 'FAIL'} ({v.detail}){cut}")
        return 0
    if args.out is None:
        p.error("--out is required (or --analyse DIR...)")
    check_out_dir(args.out)
    args.out.mkdir(parents=True, exist_ok=True)
    for out in run_part(CampaignContext(args.out, args.quick), args.cycle, args.allocation):
        print(out)
    return 0


def _cli(argv: Sequence[str] | None = None) -> int:
    """main with the one-line error of tools.cli (exit 2) for bad input."""
    import sys
    try:
        return main(argv)
    except HilError as exc:
        print(f"python -m tools.campaign.energy: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(_cli())
