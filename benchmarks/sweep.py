"""Benchmark of vmapped speed sweeps (the paper's Figs. 10–11 grid), all ratios within this run.

    python benchmarks/sweep.py [--repeats 3] [--devices-check]

Prints: the single-rollout cost per step; the paper sweep (143 speeds × passive/PID/SMC) wall time
after compilation with one and four step-count groups, and the cost per speed-step against the single
rollout's per step; the alternative time grid (a fixed number of steps per speed, per-speed dt) at the
same cost model; and, with --devices-check, the speed-up of a large forward sweep on two forced CPU
devices (a subprocess with XLA_FLAGS=--xla_force_host_platform_device_count=2).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import vbi_jax as vj  # noqa: E402

KMH = 1 / 3.6
DT = 1e-4


def best_of(fn, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return min(ts)


def speed_steps(res, groups):
    """Speed-steps actually run: each group runs its longest entry's step count for every entry."""
    order = np.argsort(res.n_steps, kind="stable")
    return sum(len(g) * int(res.n_steps[g].max()) for g in np.array_split(order, groups))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--devices-check", action="store_true")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    veh, br = vj.paper_bogie(), vj.paper_bridge()
    speeds = np.arange(28.8, 540.0 + 1e-9, 3.6) * KMH

    if args.child:  # the two-device measurement, run in a subprocess
        big = np.linspace(100, 500, 256) * KMH
        run = lambda d: vj.sweep(veh, br, vj.paper_pid(), big, run=vj.Run(duration=1.0), progress=False, devices=d)  # noqa
        run(jax.devices()[:1]), run(jax.devices())
        t1 = best_of(lambda: run(jax.devices()[:1]).max_body_acc, args.repeats)
        t2 = best_of(lambda: run(jax.devices()).max_body_acc, args.repeats)
        print(f"two forced CPU devices, 256 speeds × 10 000 steps (PID): 1 device {t1:.2f} s, 2 devices "
              f"{t2:.2f} s → {t1 / t2:.2f}× speed-up")
        return

    print(f"jax {jax.__version__}, {jax.device_count()} × {jax.devices()[0].platform}, float64, dt = {DT}")
    single = lambda: vj.simulate(veh, br, vj.paper_pid(), speed=300 * KMH, run=vj.Run(dt=DT, duration=1.5)).body_acc  # noqa
    jax.block_until_ready(single())
    t_single = best_of(single, args.repeats * 2) / 15000
    print(f"single rollout (PID, 15 000 steps): {t_single * 1e6:.3f} µs/step")

    for groups in (1, 4):
        total, steps = 0.0, 0
        for name, c in (("passive", vj.Passive()), ("pid", vj.paper_pid()), ("smc", vj.paper_smc())):
            run = lambda: vj.sweep(veh, br, c, speeds, run=vj.Run(dt=DT), groups=groups, progress=False)  # noqa: E731
            t0 = time.perf_counter()
            res = run()
            compile_and_run = time.perf_counter() - t0
            t = best_of(lambda: run().max_body_disp, max(1, args.repeats - 1))
            n = speed_steps(res, groups)
            total += t
            steps += n
            print(f"  groups {groups}, {name}: first call {compile_and_run:.1f} s, after compilation {t:.2f} s, "
                  f"{n / 1e6:.2f} M speed-steps → {t / n * 1e6:.3f} µs per speed-step")
        print(f"paper sweep, 143 speeds × 3 controllers, groups {groups}: {total:.1f} s after compilation; "
              f"{total / steps * 1e6:.3f} µs per speed-step = {total / steps / t_single:.2f}× the single rollout's "
              f"step; useful steps only: {total / (3 * int(res.n_steps.sum())) * 1e6:.3f} µs")

    # The alternative time grid: every speed runs the same N steps with dt_j = duration_j / N.
    durations = np.array([vj.default_duration(veh, br, v) for v in speeds])
    N = int(np.ceil(durations.max() / DT))
    dts = durations / N

    @jax.jit
    def fixed_steps(speeds, dts):
        def one(v, dt):
            crossing = vj.Crossing(veh, br, vj.Passive(), v, dt, (jnp.zeros(2), jnp.zeros(2)), n_steps=N, n_modes=4)
            return vj.rollout(crossing, vj.Metrics(names=("max_body_disp",)), vj.Executor(block=1, chunk=1024))[
                "max_body_disp"]
        return jax.vmap(one)(speeds, dts)

    jax.block_until_ready(fixed_steps(speeds, dts))
    t_fixed = best_of(lambda: fixed_steps(speeds, dts), max(1, args.repeats - 1))
    masked = lambda: vj.sweep(veh, br, vj.Passive(), speeds, run=vj.Run(dt=DT), progress=False).max_body_disp  # noqa: E731
    jax.block_until_ready(masked())
    t_mask = best_of(masked, max(1, args.repeats - 1))
    fx = np.asarray(fixed_steps(speeds, dts))
    ref = np.asarray(masked())
    print(f"time grids (passive, 143 speeds, one group): one dt + masking {t_mask:.2f} s; fixed {N} steps with "
          f"per-speed dt ({dts.min():.2e}–{dts.max():.2e} s) {t_fixed:.2f} s; max relative difference of the "
          f"peak body displacement {np.max(np.abs(fx / ref - 1)):.1e}")

    if args.devices_check:
        env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
        r = subprocess.run([sys.executable, __file__, "--child", "--repeats", str(args.repeats)], env=env,
                           capture_output=True, text=True)
        print(r.stdout.strip() or r.stderr[-2000:])


if __name__ == "__main__":
    main()
