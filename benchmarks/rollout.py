"""Benchmark of one rollout of the paper case (4 modes, 15 000 RK4 steps, passive).

Prints compile time, µs per RK4 step, the same equations as a plain numpy RK4
loop and as ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-8), their ratios, and
value_and_grad / forward for several ``lax.scan`` unroll factors.  Every ratio
is measured within this run; figures are the median (min–max) of repeats, and
ratios use the minima (the least disturbed run on a shared machine).

    python benchmarks/rollout.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import vbi_jax as vj  # noqa: E402

SPEED = 300 / 3.6
DT = 1e-4
STEPS = 15_000
N_MODES = 4


def numpy_rhs_factory():
    """The MODEL.md equations, passive, written with numpy for the baselines."""
    veh, br = vj.paper_bogie(), vj.paper_bridge()
    Mc, Ic = veh.body_mass, veh.body_inertia
    a = np.asarray(veh.axle_offsets)
    k, c, Mw = np.asarray(veh.k), np.asarray(veh.c), np.asarray(veh.wheel_mass)
    P = np.asarray(veh.static_axle_loads())
    L, n = br.L, N_MODES
    kap = np.arange(1, n + 1) * np.pi / L
    N = br.mu * L / 2
    S = br.E * br.I * kap**4 * L / 2
    C = br.c * L / 2
    lead = a - a[0]

    def rhs(t, x):
        r1, r2, r1d, r2d = x[0], x[1], x[2], x[3]
        q, qd = x[4:4 + n], x[4 + n:]
        xi = SPEED * t + lead
        on = ((xi >= 0) & (xi <= L)).astype(float)
        ph = np.sin(np.outer(xi, kap))
        dph = kap * np.cos(np.outer(xi, kap))
        ddph = -kap**2 * ph
        z = on * (ph @ q)
        zd = on * (ph @ qd + SPEED * (dph @ q))
        conv = SPEED * (2 * (dph @ qd) + SPEED * (ddph @ q))
        b = r1 + a * r2
        bd = r1d + a * r2d
        F = k * (b - z) + c * (bd - zd)
        r1dd = -F.sum() / Mc
        r2dd = -(a * F).sum() / Ic
        load = on * (P - F + Mw * conv)
        rhs_q = -C * qd - S * q - ph.T @ load
        M = N * np.eye(n) + (ph.T * (on * Mw)) @ ph
        qdd = np.linalg.solve(M, rhs_q)
        return np.concatenate([[r1d, r2d, r1dd, r2dd], qd, qdd])

    return rhs


def numpy_rk4(rhs, steps):
    x = np.zeros(4 + 2 * N_MODES)
    out = np.empty(steps)
    for i in range(steps):
        t = i * DT
        k1 = rhs(t, x)
        k2 = rhs(t + DT / 2, x + DT / 2 * k1)
        k3 = rhs(t + DT / 2, x + DT / 2 * k2)
        k4 = rhs(t + DT, x + DT * k3)
        out[i] = x[0]
        x = x + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return out


def timed(fn, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), min(ts), max(ts)


def fmt(stat, scale=1.0, unit="s"):
    m, lo, hi = (s * scale for s in stat)
    return f"{m:.4g} ({lo:.4g}–{hi:.4g}) {unit}"


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--numpy-steps", type=int, default=3000, help="steps of the numpy loop (scaled to 15 000)")
    args = p.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {jax.device_count()} × {jax.devices()[0].platform}, "
          f"jax {jax.__version__}, float64; paper case, {N_MODES} modes, {STEPS} steps, dt = {DT}")
    veh, br = vj.paper_bogie(), vj.paper_bridge()
    duration = STEPS * DT

    run = vj.Run(dt=DT, duration=duration, n_modes=N_MODES)

    def rollout(vehicle, bridge, controller, unroll):
        """The flat time loop with that unroll (what the sweeps and the tuner run)."""
        crossing = vj.plan(vehicle, bridge, controller, speed=SPEED, run=run)
        return vj.rollout(crossing, vj.History(), vj.Executor(block=1, unroll=unroll))

    def forward(unroll):
        return rollout(veh, br, vj.paper_pid(), unroll)

    results = {}
    for unroll in (1, 2, 4):
        t0 = time.perf_counter()
        jax.block_until_ready(forward(unroll))
        compile_s = time.perf_counter() - t0
        fw = timed(lambda: jax.block_until_ready(forward(unroll)), args.repeats)

        def loss_all(vehicle, bridge, controller):
            tr = rollout(vehicle, bridge, controller, unroll)
            return vj.rms(tr.body_acc, tr.t)

        grads = {}
        for label, fn, argnums in (("gains", loss_all, (2,)), ("all parameters", loss_all, (0, 1, 2))):
            vg = jax.jit(jax.value_and_grad(fn, argnums=argnums))
            t0 = time.perf_counter()
            jax.block_until_ready(vg(veh, br, vj.paper_pid()))
            gc = time.perf_counter() - t0
            grads[label] = (gc, timed(lambda: jax.block_until_ready(vg(veh, br, vj.paper_pid())), args.repeats))
        results[unroll] = (compile_s, fw, grads)
        line = f"unroll {unroll}: compile {compile_s:.2f} s; forward {fmt(fw, 1e6 / STEPS, 'µs/step')}"
        for label, (gc, g) in grads.items():
            line += (f"; value_and_grad w.r.t. {label}: compile {gc:.1f} s, {fmt(g, 1e6 / STEPS, 'µs/step')}, "
                     f"{g[1] / fw[1]:.2f}× forward")
        print(line)

    best = min(results, key=lambda u: results[u][1][1])
    fw_best = results[best][1][1]
    rhs = numpy_rhs_factory()
    np_stat = timed(lambda: numpy_rk4(rhs, args.numpy_steps), max(1, args.repeats // 2))
    np_per_step = np_stat[1] / args.numpy_steps
    print(f"numpy RK4 loop: {np_per_step * 1e6:.1f} µs/step → {np_per_step / (fw_best / STEPS):.0f}× slower "
          f"than the JAX rollout (unroll {best})")

    from scipy.integrate import solve_ivp

    def scipy_run():
        return solve_ivp(rhs, (0.0, duration), np.zeros(4 + 2 * N_MODES), method="RK45", rtol=1e-8, atol=1e-12)

    sp_stat = timed(scipy_run, max(1, args.repeats // 2))
    sol = scipy_run()
    print(f"scipy solve_ivp RK45 rtol 1e-8: {fmt(sp_stat)} ({sol.nfev} RHS evaluations, passive) → "
          f"{sp_stat[1] / fw_best:.0f}× slower than the JAX rollout")
    for label in ("gains", "all parameters"):
        g_best = min(results, key=lambda u: results[u][2][label][1][1])
        print(f"best value_and_grad w.r.t. {label}: {results[g_best][2][label][1][1] * 1e6 / STEPS:.2f} µs/step "
              f"(unroll {g_best}), {results[g_best][2][label][1][1] / fw_best:.2f}× the best forward")


if __name__ == "__main__":
    main()
