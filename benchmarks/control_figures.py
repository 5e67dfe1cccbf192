"""Figures quoted in docs/control.md, recomputed from the test models.

Run:  python benchmarks/control_figures.py
Uses the simulation models written in the tests (linear 2-DOF plant, quarter car with a
Burckhardt tyre, analytic motor loss model), so that the numbers and the assertions come
from the same code. Deterministic (no timing).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import test_alloc_eeta as te
import test_alloc_kkt as tk
import test_ctl_dyc as td
import test_ctl_fastpath as tf

from ecu.allocation.active_set import ActiveSetAllocator
from ecu.allocation.kkt import kkt_allocate
from ecu.control.dyc import DycMode, feedforward_yaw_moment
from ecu.control.reference import steady_state_gains


def allocation() -> None:
    worst, phase1 = 0.0, 0
    for p in tk.PROBLEMS:
        r = kkt_allocate(p)
        phase1 += r.candidates == 1
        ref = tk.slsqp_reference(p)
        worst = max(worst, abs(r.cost - ref) / ref)
    print(f"KKT vs SLSQP (2 starts), {len(tk.PROBLEMS)} problems: max relative cost "
          f"difference {worst:.2e}; optimum inside the box (phase 1) in {phase1}")
    for gamma in (1e6, 1e10):
        aset = ActiveSetAllocator(gamma=gamma)
        du = max(float(np.linalg.norm(np.subtract(kkt_allocate(p).forces, aset.allocate(p).forces))
                       / max(np.linalg.norm(kkt_allocate(p).forces), 1.0)) for p in tk.PROBLEMS)
        print(f"active set gamma={gamma:.0e}: max ||u_AS - u_KKT||/||u_KKT|| = {du:.2e}")


def dyc() -> None:
    v, delta = 30.0, 0.01
    g_ref, _ = steady_state_gains(td.VEH, td.VEH.cf_ref, td.VEH.cr_ref, v)
    for scale in (0.8, 1.2):
        with_ff = td.TwoDofPlant(scale * td.VEH.cf_ref, scale * td.VEH.cr_ref, v, td.DT)
        bare = td.TwoDofPlant(with_ff.cf, with_ff.cr, v, td.DT)
        mz = feedforward_yaw_moment(td.VEH, with_ff.cf, with_ff.cr, v, delta)
        for _ in range(1000):
            with_ff.step(delta, mz)
            bare.step(delta, 0.0)
        print(f"steady yaw gain at 30 m/s, tyres x{scale}: without FF "
              f"{(bare.x[1] / delta - g_ref) / g_ref:+.2%}, with FF "
              f"{(with_ff.x[1] / delta - g_ref) / g_ref:+.1e} (M_ff {mz:.0f} N*m)")
    res = td.run_weave(DycMode.ASMC, minutes=10.0, freq=0.2, gust=1500.0)
    off = td.run_weave(DycMode.OFF, minutes=10.0, freq=0.2, gust=1500.0)
    t = res["t"]
    rms = math.sqrt(np.mean(res["err"][t > 60] ** 2))
    rms_off = math.sqrt(np.mean(off["err"][t > 60] ** 2))
    print(f"ASMC 10-min weave (0.2 Hz, tyres x0.8, +-1500 N*m gusts): gain max "
          f"{res['gain'].max():.2f} rad/s^2 (clip {td.PAR.dyc.asmc_gain_max}), last minute max "
          f"{res['gain'][t > 540].max():.2f}; RMS e_gamma {rms:.4f} rad/s (off: {rms_off:.4f}); "
          f"M_z power above 2/5/10 Hz: {td.high_frequency_fraction(res['mz'], 2.0):.1e} / "
          f"{td.high_frequency_fraction(res['mz'], 5.0):.1e} / "
          f"{td.high_frequency_fraction(res['mz'], 10.0):.1e}")
    for freq, scale in ((0.05, 0.8), (0.5, 0.8), (0.5, 1.2)):
        for mode in (DycMode.OFF, DycMode.CSMC, DycMode.ASMC, DycMode.IMMC):
            r = td.run_weave(mode, minutes=1.0, freq=freq, scale=scale)
            print(f"weave {freq} Hz, tyres x{scale}, {mode.value:5s}: RMS e_gamma "
                  f"{math.sqrt(np.mean(r['err'] ** 2)):.4f} rad/s, max |M_z| "
                  f"{np.abs(r['mz']).max():.0f} N*m")


def fastpath() -> None:
    (fp, t0), car = tf.running(), tf.QuarterCar()
    slips, _ = tf.drive(fp, t0, car, tf.VEH.motor_peak_torque, 5.0)
    print(f"full-throttle start, mu 0.2 (Burckhardt snow, peak 0.19 at slip 0.06): max slip "
          f"{slips.max():.3f} (bound {tf.PAR.slip_max_traction}); mean acceleration "
          f"{car.v / 5:.2f} m/s^2 = {car.v / 5 / (0.19 * 9.80665):.0%} of the friction limit")
    for bias in (0.03, 0.05, 0.10):
        (fp, t0), car = tf.running(), tf.QuarterCar()
        worst = 0.0
        for k in range(5000):
            now = t0 + k * tf.MS
            out = fp.step(tf.request(now, tf.VEH.motor_peak_torque), tf.NORMAL, tf.RUN, now,
                          tf.SlipInputs((car.w,) * 4, car.v * (1 + bias), 0.0))
            car.advance(out.torque_nm[0], 1e-3)
            worst = max(worst, car.slip())
        print(f"same start with vx overestimated by {bias:.0%}: true max slip {worst:.3f}")
    (fp, t0), car = tf.running(), tf.QuarterCar(v0=20.0)
    slips, _ = tf.drive(fp, t0, car, -tf.VEH.motor_peak_torque, 3.0)
    print(f"full regeneration from 20 m/s, mu 0.2: min slip {slips.min():.3f} (bound "
          f"-{tf.PAR.slip_max_braking}); mean deceleration {(20 - car.v) / 3:.2f} m/s^2 = "
          f"{(20 - car.v) / 3 / (0.19 * 9.80665):.0%} of the friction limit")


def eeta() -> None:
    ok = np.isfinite(te.TABLE.loss_even)
    saving = te.TABLE.loss_even[ok] - te.TABLE.loss_opt[ok]
    t_sw = math.sqrt(8 * te.C_ON / te.K_C) * te.VEH.reduction_ratio * te.PAR.gear_efficiency
    print(f"EETA table (analytic loss model): {ok.sum()} feasible cells, single-axle in "
          f"{np.mean(te.TABLE.front_share[ok] == 0.0):.0%}; analytic switching torque "
          f"{t_sw:.0f} N*m at the wheels; saving vs even mean {saving.mean():.0f} W, max "
          f"{saving.max():.0f} W")


if __name__ == "__main__":
    allocation()
    dyc()
    fastpath()
    eeta()
