"""``vbi-jax bench``: performance against a compiled scalar floor and what users would write instead.

Every figure is the median (min–max) of several runs after compilation, and every ratio is formed
within the same run from the minima (the least disturbed run on a shared machine).  ``run()``
returns a dict; :func:`write` puts it in ``bench.json`` and ``bench.md``.  Quick by default (a few
minutes on 2 CPU cores); ``full=True`` adds the larger sizes, the two-device sweep and Nelder–Mead.

The baselines are the same equations (MODEL.md, the paper case: 4 modes, PID, 300 km/h):
a plain numpy RK4 loop; ``scipy.integrate.solve_ivp`` (RK45) at the loosest tolerance whose error
against a fine reference is no larger than our RK4's at dt = 1e-4 s ("matched accuracy"); and, with
the optional ``bench`` extra, a scalar RK4 compiled by numba — the practical floor a CPU reaches for
this model (checked to reproduce our trajectory to rounding).
"""

from __future__ import annotations

import functools
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from . import controllers as ctl
from . import io
from .params import moving_force, paper_bogie, paper_bridge
from .simulate import _rollout_core, simulate
from .sweep import sweep

SPEED = 300 / 3.6
DT = 1e-4
STEPS = 15_000
N_MODES = 4
GOALS = {
    "rollout_over_floor": ("single rollout / compiled scalar floor", "<=", 1.5),
    "grad_over_forward": ("value_and_grad (forward mode, 3 gains: the tuner's) / forward", "<=", 2.5),
    "sweep_over_floor": ("sweep per speed-step / compiled floor per step", "<=", 0.35),
    "scipy_over_rollout": ("scipy RK45 (matched accuracy) / single rollout", ">=", 50.0),
    "modes_exponent": ("cost per step against n_modes (log–log fit over the measured range)", "<=", 1.0),
    "grad_memory_1e6_gb": ("value_and_grad memory at 10⁶ steps, forward mode [GB]", "<=", 2.0),
}


def stats(fn: Callable, repeats: int) -> dict:
    """Run ``fn`` (blocking on its result) ``repeats`` times: median, min, max [s]."""
    return interleaved({"fn": fn}, repeats)["fn"]


def interleaved(fns: dict, repeats: int) -> dict:
    """:func:`stats` of several functions measured in alternation (one run of each per round), so that a
    shared machine's drift reaches all of them alike: their ratios are then formed from one window."""
    ts: dict = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn())
            ts[k].append(time.perf_counter() - t0)
    return {k: {"median": float(np.median(v)), "min": float(min(v)), "max": float(max(v)), "repeats": repeats}
            for k, v in ts.items()}


def per_step(s: dict, steps: int) -> dict:
    """``stats`` converted to µs per step."""
    return {k: (v * 1e6 / steps if k != "repeats" else v) for k, v in s.items()}


def _model():
    veh, br = paper_bogie(), paper_bridge()
    return veh, br, np.asarray(veh.axle_offsets), float(br.L)


def numpy_rhs():
    """The paper case's right-hand side ``f(t, x, u)`` (MODEL.md, actuator forces ``u`` (2,) held) in numpy."""
    veh, br, a, L = _model()
    Mc, Ic = float(veh.body_mass), float(veh.body_inertia)
    k, c, Mw = np.asarray(veh.k), np.asarray(veh.c), np.asarray(veh.wheel_mass)
    P = np.asarray(veh.static_axle_loads())
    n = N_MODES
    kap = np.arange(1, n + 1) * np.pi / L
    N, S, C = float(br.mu) * L / 2, float(br.E * br.I) * kap**4 * L / 2, float(br.c) * L / 2
    lead = a - a[0]

    def rhs(t, x, u):
        r1, r2, r1d, r2d = x[:4]
        q, qd = x[4:4 + n], x[4 + n:]
        xi = SPEED * t + lead
        on = ((xi >= 0) & (xi <= L)).astype(float)
        ph = on[:, None] * np.sin(np.outer(xi, kap))
        dph = on[:, None] * kap * np.cos(np.outer(xi, kap))
        z, zd = ph @ q, ph @ qd + SPEED * (dph @ q)
        conv = SPEED * (2 * (dph @ qd) - SPEED * (ph @ (kap**2 * q)))
        b, bd = r1 + a * r2, r1d + a * r2d
        F = k * (b - z) + c * (bd - zd)
        r1dd, r2dd = (u - F).sum() / Mc, (a * (u - F)).sum() / Ic
        load = on * (P - F + u + Mw * conv)
        M = N * np.eye(n) + (ph.T * (on * Mw)) @ ph
        qdd = np.linalg.solve(M, -C * qd - S * q - ph.T @ load)
        return np.concatenate([[r1d, r2d, r1dd, r2dd], qd, qdd])

    return rhs


def numpy_rk4(steps: int, dt: float = DT, gains=ctl.PAPER_PID_GAINS):
    """The paper case (PID, zero-order hold per step) as a plain numpy RK4 loop; returns r1 (steps,)."""
    a = _model()[2]
    rhs = numpy_rhs()
    kp, ki, kd = gains
    x = np.zeros(4 + 2 * N_MODES)
    integral = np.zeros(2)
    out = np.empty(steps)
    for i in range(steps):
        t = i * dt
        e, ed = -(x[0] + a * x[1]), -(x[2] + a * x[3])
        u = kp * e + ki * integral + kd * ed
        integral = integral + e * dt
        k1 = rhs(t, x, u)
        k2 = rhs(t + dt / 2, x + dt / 2 * k1, u)
        k3 = rhs(t + dt / 2, x + dt / 2 * k2, u)
        k4 = rhs(t + dt, x + dt * k3, u)
        out[i] = x[0]
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return out


@functools.lru_cache(maxsize=1)
def numba_kernel():
    """The same loop as :func:`numpy_rk4`, scalar and compiled by numba (None if numba is missing)."""
    try:
        import numba
    except ImportError:
        return None

    @numba.njit(cache=False, fastmath=False)
    def rollout(steps, dt, v, L, Mc, Ic, a, k, c, Mw, P, N, S, C, kap, kp, ki, kd, out):
        n = kap.shape[0]
        m = a.shape[0]
        ns = 4 + 2 * n
        x = np.zeros(ns)
        ks = np.zeros((4, ns))
        xs = np.zeros(ns)
        ph = np.zeros((m, n))
        dph = np.zeros((m, n))
        on = np.zeros(m)
        integral = np.zeros(m)
        u = np.zeros(m)
        F = np.zeros(m)
        load = np.zeros(m)
        rhsq = np.zeros(n)
        W = np.zeros((m, m))
        for step in range(steps):
            t0 = step * dt
            for j in range(m):
                e = -(x[0] + a[j] * x[1])
                ed = -(x[2] + a[j] * x[3])
                u[j] = kp * e + ki * integral[j] + kd * ed
                integral[j] += e * dt
            out[step] = x[0]
            for s in range(4):
                h = 0.0 if s == 0 else (0.5 * dt if s < 3 else dt)
                t = t0 + h
                for i in range(ns):
                    xs[i] = x[i] + (h * ks[s - 1, i] if s > 0 else 0.0)
                for j in range(m):
                    xi = v * t + a[j] - a[0]
                    on[j] = 1.0 if (xi >= 0.0 and xi <= L) else 0.0
                    for i in range(n):
                        ph[j, i] = on[j] * math.sin(kap[i] * xi)
                        dph[j, i] = on[j] * kap[i] * math.cos(kap[i] * xi)
                for j in range(m):
                    z = 0.0
                    zd = 0.0
                    conv = 0.0
                    for i in range(n):
                        q = xs[4 + i]
                        qd = xs[4 + n + i]
                        z += ph[j, i] * q
                        zd += ph[j, i] * qd + v * dph[j, i] * q
                        conv += v * (2.0 * dph[j, i] * qd - v * kap[i] * kap[i] * ph[j, i] * q)
                    b = xs[0] + a[j] * xs[1]
                    bd = xs[2] + a[j] * xs[3]
                    F[j] = k[j] * (b - z) + c[j] * (bd - zd)
                    load[j] = on[j] * (P[j] - F[j] + u[j] + Mw[j] * conv)
                f1 = 0.0
                f2 = 0.0
                for j in range(m):
                    f1 += u[j] - F[j]
                    f2 += a[j] * (u[j] - F[j])
                ks[s, 0] = xs[2]
                ks[s, 1] = xs[3]
                ks[s, 2] = f1 / Mc
                ks[s, 3] = f2 / Ic
                for i in range(n):
                    acc = -C * xs[4 + n + i] - S[i] * xs[4 + i]
                    for j in range(m):
                        acc -= ph[j, i] * load[j]
                    rhsq[i] = acc
                # Woodbury: (N I + Φᵀ D Φ)⁻¹ y = (y − Φᵀ (N I + D Φ Φᵀ)⁻¹ D Φ y) / N, with an m × m solve
                for j in range(m):
                    for l in range(m):
                        g = 0.0
                        for i in range(n):
                            g += ph[j, i] * ph[l, i]
                        W[j, l] = on[j] * Mw[j] * g + (N if j == l else 0.0)
                py = np.zeros(m)
                for j in range(m):
                    acc = 0.0
                    for i in range(n):
                        acc += ph[j, i] * rhsq[i]
                    py[j] = on[j] * Mw[j] * acc
                sol = np.linalg.solve(W, py) if m > 2 else _solve2(W, py)
                for i in range(n):
                    corr = 0.0
                    for j in range(m):
                        corr += ph[j, i] * sol[j]
                    ks[s, 4 + i] = xs[4 + n + i]
                    ks[s, 4 + n + i] = (rhsq[i] - corr) / N
            for i in range(ns):
                x[i] += dt / 6.0 * (ks[0, i] + 2.0 * ks[1, i] + 2.0 * ks[2, i] + ks[3, i])
        return out

    @numba.njit(cache=False)
    def _solve2(W, y):
        det = W[0, 0] * W[1, 1] - W[0, 1] * W[1, 0]
        return np.array([(W[1, 1] * y[0] - W[0, 1] * y[1]) / det, (W[0, 0] * y[1] - W[1, 0] * y[0]) / det])

    veh, br, a, L = _model()
    kap = np.arange(1, N_MODES + 1) * np.pi / L

    def run(steps, dt=DT, gains=ctl.PAPER_PID_GAINS):
        out = np.empty(steps)
        return rollout(steps, dt, SPEED, L, float(veh.body_mass), float(veh.body_inertia), a, np.asarray(veh.k),
                       np.asarray(veh.c), np.asarray(veh.wheel_mass), np.asarray(veh.static_axle_loads()),
                       float(br.mu) * L / 2, float(br.E * br.I) * kap**4 * L / 2, float(br.c) * L / 2, kap,
                       *gains, out)

    return run


def _forward(steps: int, n_modes: int = N_MODES, dt: float = DT, vehicle=None, controller=None, dtype=None):
    veh, br = vehicle or paper_bogie(), paper_bridge()
    c = ctl.paper_pid() if controller is None else controller
    return lambda: simulate(veh, br, c, speed=SPEED, dt=dt, duration=steps * dt, n_modes=n_modes, dtype=dtype).body_acc


def rollout_section(repeats: int) -> dict:
    fn = _forward(STEPS)
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    compile_s = time.perf_counter() - t0
    return {"compile_s": compile_s, "us_per_step": per_step(stats(fn, repeats), STEPS), "steps": STEPS}


def baselines_section(repeats: int, numpy_steps: int, scipy_rtols) -> dict:
    out: dict[str, Any] = {}
    t = stats(lambda: numpy_rk4(numpy_steps), max(1, repeats // 2))
    out["numpy_rk4"] = {"us_per_step": per_step(t, numpy_steps), "steps": numpy_steps}
    # Equality of the numpy loop with the rollout (the same equations): the body displacement.
    ours = np.asarray(simulate(paper_bogie(), paper_bridge(), ctl.paper_pid(), speed=SPEED, dt=DT,
                               duration=numpy_steps * DT).body_disp)
    out["numpy_rk4"]["max_rel_diff_vs_rollout"] = float(np.max(np.abs(numpy_rk4(numpy_steps) - ours))
                                                        / np.max(np.abs(ours)))
    kernel = numba_kernel()
    if kernel is None:
        out["numba_rk4"] = {"skipped": "numba is not installed (pip install -e '.[bench]')"}
    else:
        t0 = time.perf_counter()
        kernel(100)
        compile_s = time.perf_counter() - t0
        rollout = _forward(STEPS)
        jax.block_until_ready(rollout())
        both = interleaved({"numba": lambda: kernel(STEPS), "rollout": rollout}, 2 * repeats)
        t = both["numba"]
        out["rollout_interleaved"] = {"us_per_step": per_step(both["rollout"], STEPS)}
        full = np.asarray(simulate(paper_bogie(), paper_bridge(), ctl.paper_pid(), speed=SPEED, dt=DT,
                                   duration=STEPS * DT).body_disp)
        d = np.abs(kernel(STEPS) - full) / np.max(np.abs(full))
        # Until the front axle leaves the span the two agree to rounding; at the exit an RK4 stage lies
        # exactly at ξ = L and the on-span test may round the other way (a one-stage event shift).
        exit_step = int(float(paper_bridge().L) / SPEED / DT)
        out["numba_rk4"] = {"us_per_step": per_step(t, STEPS), "compile_s": compile_s,
                            "max_rel_diff_vs_rollout": float(d[:exit_step].max()),
                            "max_rel_diff_after_exit": float(d.max()), "numba": __import__("numba").__version__}
    out["scipy_rk45"] = scipy_matched(scipy_rtols, repeats)
    return out


def scipy_matched(rtols, repeats: int) -> dict:
    """solve_ivp RK45 (passive, the record of 15 000 steps) at the loosest ``rtol`` whose error in the body
    displacement against a fine reference (our RK4 at dt/8) is no larger than our RK4's at dt."""
    try:
        from scipy.integrate import solve_ivp
    except ImportError:
        return {"skipped": "scipy is not installed (pip install -e '.[bench]')"}
    veh, br = paper_bogie(), paper_bridge()
    duration = STEPS * DT
    ours = simulate(veh, br, speed=SPEED, dt=DT, duration=duration)
    fine = simulate(veh, br, speed=SPEED, dt=DT / 8, duration=duration)
    t = np.asarray(ours.t)
    ref = np.asarray(fine.body_disp)[::8][:t.size]
    scale = float(np.max(np.abs(ref)))
    rk4_err = float(np.max(np.abs(np.asarray(ours.body_disp) - ref)) / scale)
    rhs = _scipy_rhs()
    tried = []
    chosen = None
    for rtol in sorted(rtols, reverse=True):
        sol = solve_ivp(rhs, (0.0, t[-1]), np.zeros(4 + 2 * N_MODES), method="RK45", rtol=rtol, atol=rtol * 1e-4,
                        t_eval=t)
        err = float(np.max(np.abs(sol.y[0] - ref)) / scale)
        tried.append({"rtol": rtol, "rel_error": err, "nfev": int(sol.nfev)})
        if err <= rk4_err:
            chosen = rtol
            break
    if chosen is None:
        chosen = min(rtols)
    s = stats(lambda: solve_ivp(rhs, (0.0, t[-1]), np.zeros(4 + 2 * N_MODES), method="RK45", rtol=chosen,
                                atol=chosen * 1e-4), max(1, repeats // 2))
    return {"rtol": chosen, "rk4_rel_error": rk4_err, "tried": tried, "seconds": s,
            "matched": "loosest rtol (atol = 1e-4 rtol) whose max error in r1 against RK4 at dt/8 is <= our RK4's at dt"}


def _scipy_rhs():
    """Passive right-hand side ``f(t, x)`` for scipy (the numpy loop's with no actuator force)."""
    rhs, u = numpy_rhs(), np.zeros(2)
    return lambda t, x: rhs(t, x, u)


def _gain_loss(steps: int = STEPS, **rollout):
    """RMS body acceleration [m/s²] of the paper case as a function of the PID gains (kp, ki, kd) (3,):
    the tuner's objective and its coordinates.  ``rollout``: ``_rollout_core`` options (``remat``,
    ``inner``); without them, through ``simulate``."""
    veh, br = paper_bogie(), paper_bridge()

    def loss(gains):
        controller = ctl.PID(gains[0], gains[1], gains[2])
        if not rollout:
            tr = simulate(veh, br, controller, speed=SPEED, dt=DT, duration=steps * DT)
        else:
            from .simulate import plan_run
            plan = plan_run(veh, br, controller, speed=SPEED, dt=DT, duration=steps * DT, n_modes=N_MODES)
            tr = _rollout_core(veh, br, controller, SPEED, DT, plan.m_period, plan.initial_body,
                               n_steps=plan.n_steps, n_modes=N_MODES, unroll=2, **rollout)
        return jnp.sqrt(jnp.mean(tr.body_acc ** 2))

    return loss, jnp.asarray(ctl.PAPER_PID_GAINS, float)


def gradient_section(repeats: int) -> dict:
    """value_and_grad of the RMS body acceleration w.r.t. the three PID gains, by forward mode (what the
    tuner uses for up to 16 coordinates: one rollout carrying three tangents) and by reverse mode."""
    from .derivatives import value_and_grad_forward

    # one flat time loop, as the tuner runs it (simulate's blocked loop pays only unbatched; carrying
    # tangents it is the slower, see profile_section)
    loss, gains = _gain_loss(inner=1)
    out: dict[str, Any] = {"parameters": int(gains.size)}
    fns = {}
    for mode, f in (("value", loss), ("forward", value_and_grad_forward(loss)), ("reverse", jax.value_and_grad(loss))):
        t0 = time.perf_counter()
        compiled = jax.jit(f).lower(gains).compile()  # compiled once: timed here, profiled, then run
        out[mode] = {"compile_s": time.perf_counter() - t0,
                     "kernels_per_step": kernels_per_step(loop_kernels(compiled.as_text()), STEPS)}
        fns[mode] = compiled
    # the loss alone, forward and reverse mode in alternation: their ratios come from one window
    times = interleaved({k: (lambda fn=fn: fn(gains)) for k, fn in fns.items()}, repeats)
    for mode in fns:
        out[mode]["us_per_step"] = per_step(times[mode], STEPS)
    (_, g_f), (_, g_r) = fns["forward"](gains), fns["reverse"](gains)
    out["max_rel_diff"] = float(jnp.max(jnp.abs(g_f - g_r)) / jnp.max(jnp.abs(g_r)))
    return out


def sweep_section(repeats: int, devices_check: bool) -> dict:
    veh, br = paper_bogie(), paper_bridge()
    speeds = np.arange(28.8, 540.0 + 1e-9, 3.6) / 3.6
    run = lambda: sweep(veh, br, ctl.paper_pid(), speeds, dt=DT, groups=4, progress=False).max_body_acc  # noqa
    t0 = time.perf_counter()
    res = sweep(veh, br, ctl.paper_pid(), speeds, dt=DT, groups=4, progress=False)
    first = time.perf_counter() - t0
    from .sweep import group_by_length
    speed_steps = sum(len(g) * int(res.n_steps[g].max()) for g in group_by_length(res.n_steps, 4))
    kernel = numba_kernel()
    if kernel is None:
        s = stats(run, max(1, repeats - 1))
        floor = None
    else:  # the floor measured between the sweep's repeats, so that their ratio comes from one window
        both = interleaved({"sweep": run, "floor": lambda: kernel(STEPS)}, max(1, repeats - 1))
        s, floor = both["sweep"], per_step(both["floor"], STEPS)
    out = {"speeds": int(speeds.size), "speed_steps": int(speed_steps), "first_call_s": first, "seconds": s,
           "us_per_speed_step": s["min"] * 1e6 / speed_steps, "floor_us_per_step": floor}
    if devices_check:
        code = ("import jax; jax.config.update('jax_enable_x64', True); import numpy as np, time, vbi_jax as vj\n"
                "v = np.linspace(100, 500, 256) / 3.6\n"
                "f = lambda d: vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), v, duration=1.0, "
                "progress=False, devices=d).max_body_acc\n"
                "f(jax.devices()[:1]); f(jax.devices())\n"
                "def best(d):\n  ts = []\n  for _ in range(3):\n    t = time.perf_counter(); f(d); "
                "ts.append(time.perf_counter() - t)\n  return min(ts)\n"
                "print(best(jax.devices()[:1]), best(jax.devices()))\n")
        env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=900)
        if done.returncode == 0:
            t1, t2 = (float(x) for x in done.stdout.split()[-2:])
            out["two_devices"] = {"one_device_s": t1, "two_devices_s": t2, "speed_up": t1 / t2,
                                  "case": "256 speeds × 10 000 steps, PID"}
        else:
            out["two_devices"] = {"error": done.stderr.strip().splitlines()[-1:]}
    return out


def scaling_section(modes, axles, repeats: int, steps: int = 2000, cars=()) -> dict:
    """Cost per step against n_modes (paper bogie, dt 4e-5 s: below the 128th mode's RK4 limit),
    against the number of axles (moving forces 2 m apart, 4 modes) and against the number of full cars
    in a train (:func:`vbi_jax.zeng2014_train`, 4 axles and 6 body DOFs each, PID on the primaries),
    with log–log fitted exponents (the cars' against their axle count)."""
    out: dict[str, Any] = {"steps": steps, "n_modes": {}, "axles": {}, "train_axles": {}}
    for n in modes:
        fn = _forward(steps, n_modes=n, dt=4e-5)
        jax.block_until_ready(fn())
        out["n_modes"][str(n)] = per_step(stats(fn, repeats), steps)["min"]
    for m in axles:
        veh = moving_force(np.full(m, 1e5), -2.0 * np.arange(m))
        fn = _forward(steps, vehicle=veh, controller=ctl.Passive(), dt=4e-5)
        jax.block_until_ready(fn())
        out["axles"][str(m)] = per_step(stats(fn, repeats), steps)["min"]
    from .train import zeng2014_train

    for n in cars:
        fn = _forward(steps, vehicle=zeng2014_train("TM" * (n // 2) + "T" * (n % 2)), dt=4e-5)
        jax.block_until_ready(fn())
        out["train_axles"][str(4 * n)] = per_step(stats(fn, repeats), steps)["min"]
    for key in ("n_modes", "axles", "train_axles"):
        xs = np.array([float(k) for k in out[key]])
        ys = np.array(list(out[key].values()))
        out[f"{key}_exponent"] = float(np.polyfit(np.log(xs), np.log(ys), 1)[0]) if xs.size > 1 else None
        # the high end's exponent: how the cost grows once the fixed per-step overhead is amortised
        out[f"{key}_exponent_high"] = (float(np.log(ys[-1] / ys[-2]) / np.log(xs[-1] / xs[-2]))
                                       if xs.size > 1 else None)
    return out


def memory_section(sizes) -> dict:
    """Compiled memory of value_and_grad (RMS body acceleration w.r.t. the PID gains) from XLA's memory
    analysis (nothing is run): reverse mode with the scan body rematerialised (the default) and without,
    and forward mode (the tuner's default).  The loss keeps the whole trajectory (as ``simulate``
    returns it), so every column includes the O(steps) records of the forward pass."""
    from .derivatives import value_and_grad_forward

    out = {}
    for key, remat, forward in (("rematerialised", True, False), ("stored", False, False),
                                ("forward", True, True)):
        rows = {}
        for steps in sizes:
            loss, gains = _gain_loss(steps, remat=remat)
            vg = value_and_grad_forward(loss) if forward else jax.value_and_grad(loss)
            try:
                compiled = jax.jit(vg).lower(gains).compile()
                m = compiled.memory_analysis()
                total = (m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes)
                rows[str(steps)] = {"temp_bytes": int(m.temp_size_in_bytes), "total_gb": total / 1e9}
            except Exception as exc:  # noqa: BLE001  (an allocation the backend refuses is a result too)
                rows[str(steps)] = {"error": f"{type(exc).__name__}: {str(exc)[:200]}"}
        out[key] = rows
    return out


_FREE_OPS = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast"}


def _body_ops(lines: list[str], body: str) -> tuple[dict, list]:
    """The kernel opcodes of computation ``body`` and the ``(body, trip count)`` of the loops in it."""
    import re

    start = next((i for i, line in enumerate(lines) if line.startswith(f"%{body} ")), None)
    opcodes: dict[str, int] = {}
    nested = []
    if start is None:
        return opcodes, nested
    for line in lines[start + 1:]:
        if line.startswith("}"):
            break
        m = re.match(r"\s*(?:ROOT )?%\S+ = .*? ([a-z][a-z0-9\-]*)\(", line)
        callee = re.search(r"to_apply=%([\w.\-]+)", line) if m and m.group(1) == "call" else None
        if callee:  # an outlined computation runs its own kernels (and loops) in place
            ops, loops = _body_ops(lines, callee.group(1))
            for k, n in ops.items():
                opcodes[k] = opcodes.get(k, 0) + n
            nested += loops
            continue
        if m and m.group(1) not in _FREE_OPS:
            opcodes[m.group(1)] = opcodes.get(m.group(1), 0) + 1
        loop = re.search(r'body=%([\w.\-]+).*?"known_trip_count":\{"n":"(\d+)"\}', line)
        if loop:
            nested.append((loop.group(1), int(loop.group(2))))
    return opcodes, nested


def loop_kernels(hlo_text: str) -> dict:
    """The ``while`` loop of an optimised HLO module with the largest known trip count (the time loop of
    a rollout): its trip count and the instructions of its body that run as kernels (thunks) — every
    instruction but parameters, tuple plumbing, constants and bitcasts, an outlined call counted as its
    callee's kernels, a nested loop or conditional as one.  ``inner``: the same for the one loop nested in that body (a blocked
    time loop), else None; ``kernels_per_iteration``: what one iteration runs, the nested loop's
    kernels included.  The kernels per step are ``kernels_per_iteration · trip_count / steps``.  Zero
    kernels when no such loop is found."""
    import re

    loops = re.findall(r'body=%([\w.\-]+).*?"known_trip_count":\{"n":"(\d+)"\}', hlo_text)
    if not loops:
        return {"trip_count": 0, "kernels": 0, "opcodes": {}}
    body, trips = max(loops, key=lambda b: int(b[1]))
    lines = hlo_text.split("\n")
    opcodes, nested = _body_ops(lines, body)
    out = {"trip_count": int(trips), "kernels": sum(opcodes.values()), "opcodes": opcodes}
    if any(line.startswith(f"%{body} ") for line in lines):
        inner = None
        if len(nested) == 1:
            ops, _ = _body_ops(lines, nested[0][0])
            inner = {"trip_count": nested[0][1], "kernels": sum(ops.values()), "opcodes": ops}
        out["inner"] = inner
        out["kernels_per_iteration"] = out["kernels"] + (inner["kernels"] * inner["trip_count"] - 1 if inner else 0)
    return out


def kernels_per_step(loop: dict, steps: int) -> float:
    """Kernels per RK4 step of a time loop read by :func:`loop_kernels` over ``steps`` steps."""
    return loop.get("kernels_per_iteration", loop["kernels"]) * loop["trip_count"] / steps


def _dispatch_calibration(repeats: int, steps: int = 20_000) -> dict:
    """What one loop iteration of K tiny kernels costs on this runtime: a scan whose body chains K
    dependent kernels (a 12-vector scaled and shifted by its own sum, a reduction XLA does not fuse into
    the next link) and writes one output per step, as the rollout's loop does (so its buffers are as
    large).  K = 3 stays within the executor's sequential limit (8 kernels per body); K = 5 and 33 run
    through its concurrent executor, as the rollout's body does: the slope between them is the cost of
    one kernel there."""
    def make(k):
        def body(x, _):
            for _ in range(k):
                x = x * 0.999999 + 1e-9 * jnp.sum(x)
            return x, x[0]
        return jax.jit(lambda x: jax.lax.scan(body, x, None, length=steps))

    x = jnp.ones(12)
    out: dict[str, Any] = {}
    for k in (3, 5, 33):
        f = make(k)
        kernels = loop_kernels(f.lower(x).compile().as_text())["kernels"]
        jax.block_until_ready(f(x))
        out[str(k)] = {"kernels": kernels, "ns_per_iteration": stats(lambda: f(x), repeats)["min"] * 1e9 / steps}
    lo, hi = out["5"], out["33"]
    out["ns_per_kernel"] = (hi["ns_per_iteration"] - lo["ns_per_iteration"]) / max(1, hi["kernels"] - lo["kernels"])
    return out


def profile_section(repeats: int, batches=(1, 16, 143)) -> dict:
    """What bounds the rollout and the sweep on this backend.

    * kernels per RK4 step in the compiled time loop of the paper rollout (from its optimised HLO) times
      the measured cost of one kernel launch: the part of a step spent dispatching kernels, however
      little arithmetic they do (the numba floor runs a whole step as one compiled function);
    * the vmapped rollout's cost per speed-step against the batch size (same steps, no length
      groups): once the launches are shared by the batch, what is left is the arithmetic as XLA's CPU
      emitter generates it for arrays whose minor dimension is 2–12."""
    from .simulate import _rollout, plan_run

    veh, br, c = paper_bogie(), paper_bridge(), ctl.paper_pid()
    unroll = 2  # simulate's default
    fn = jax.jit(lambda: simulate(veh, br, c, speed=SPEED, dt=DT, duration=STEPS * DT, unroll=unroll).body_acc)
    full = plan_run(veh, br, c, speed=SPEED, dt=DT, duration=STEPS * DT, n_modes=N_MODES)
    # the same rollout as one flat loop (what the sweeps and the tuner run), for the comparison
    flat = jax.jit(lambda: _rollout(veh, br, c, SPEED, DT, full.m_period, tuple(full.initial_body),
                                    n_steps=full.n_steps, n_modes=N_MODES, unroll=unroll, inner=1).body_acc)
    compiled = {"blocked": fn.lower().compile(), "flat": flat.lower().compile()}
    loops = {k: loop_kernels(f.as_text()) for k, f in compiled.items()}
    calib = _dispatch_calibration(repeats)
    times = interleaved({k: (lambda f=f: f()) for k, f in compiled.items()}, repeats)
    out: dict[str, Any] = {"unroll": unroll, "loop": loops["blocked"], "flat_loop": loops["flat"],
                           "kernels_per_step": kernels_per_step(loops["blocked"], STEPS),
                           "flat_kernels_per_step": kernels_per_step(loops["flat"], STEPS),
                           "us_per_step": {k: per_step(v, STEPS) for k, v in times.items()},
                           "calibration": calib}
    # the runtime's cost of the flat loop's kernels at the calibrated concurrent rate, per step
    out["dispatch_us_per_step"] = out["flat_kernels_per_step"] * calib["ns_per_kernel"] * 1e-3
    out["sequential_ns_per_kernel"] = calib["3"]["ns_per_iteration"] / max(1, calib["3"]["kernels"])
    steps = 10_000
    plan = plan_run(veh, br, c, speed=SPEED, dt=DT, duration=steps * DT, n_modes=N_MODES)

    def one(v):
        return _rollout_core(veh, br, c, v, DT, plan.m_period, plan.initial_body, n_steps=steps, n_modes=N_MODES,
                             unroll=unroll).body_acc

    batched = jax.jit(jax.vmap(one))
    out["batch_us_per_speed_step"] = {}
    for b in batches:
        speeds = jnp.linspace(50.0, 150.0, b)
        jax.block_until_ready(batched(speeds))
        out["batch_us_per_speed_step"][str(b)] = stats(lambda: batched(speeds), max(1, repeats - 2))["min"] * 1e6 / (
            steps * b)
    return out


def precision_section(repeats: int) -> dict:
    f64 = _forward(STEPS)
    f32 = _forward(STEPS, dtype=jnp.float32)
    jax.block_until_ready(f64())
    jax.block_until_ready(f32())
    a64, a32 = np.asarray(f64()), np.asarray(f32(), dtype=float)
    return {"float64_us_per_step": per_step(stats(f64, repeats), STEPS)["min"],
            "float32_us_per_step": per_step(stats(f32, repeats), STEPS)["min"],
            "peak_body_acc_rel_diff": float(abs(np.max(np.abs(a32)) / np.max(np.abs(a64)) - 1))}


def tuning_section(full: bool) -> dict:
    code = ("import time; t = time.perf_counter()\nimport jax; jax.config.update('jax_enable_x64', True)\n"
            "import vbi_jax as vj, tuning\n"
            "r = tuning.tune(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), speeds=300/3.6, force_limit=1000.0,"
            " tau=5e-3)\n"
            "cold = time.perf_counter() - t; t = time.perf_counter()\n"
            "r2 = tuning.tune(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), speeds=300/3.6, force_limit=1000.0,"
            " tau=5e-3)\n"
            "print(cold, time.perf_counter() - t, r.evaluations, r.metrics['before']['cost'], r.metrics['after']['cost'])\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=1200)
    if done.returncode != 0:
        return {"error": done.stderr.strip().splitlines()[-1:]}
    cold, warm, evals, before, after = (float(x) for x in done.stdout.split()[-5:])
    out = {"case": "PID at 300 km/h, 1 kN, 5 ms lag, L-BFGS", "cold_process_s": cold, "warm_s": warm,
           "evaluations": int(evals), "cost_start": before, "cost_tuned": after}
    if full:
        out["nelder_mead"] = _nelder_mead(after)
    return out


def _nelder_mead(target: float) -> dict:
    """Rollouts scipy's Nelder–Mead needs to come within 0.1 % of the L-BFGS cost on the same problem."""
    try:
        from scipy.optimize import minimize
    except ImportError:
        return {"skipped": "scipy is not installed"}
    from tuning import problem
    from tuning.tuner import prepare
    prep = prepare(paper_bogie(), paper_bridge(), ctl.paper_pid(), speeds=SPEED, force_limit=1000.0, tau=5e-3)
    f = jax.jit(lambda th: problem.cost(th, prep.data, prep.structure))
    theta0 = np.asarray(prep.space.coordinates(prep.template))
    calls = []

    def fun(th):
        v = float(np.exp(f(jnp.asarray(th))))
        calls.append(v)
        return v

    minimize(fun, theta0, method="Nelder-Mead", options={"maxfev": 1500, "xatol": 1e-6, "fatol": 1e-12})
    within = next((i + 1 for i, v in enumerate(np.minimum.accumulate(calls)) if v <= target * 1.001), None)
    return {"rollouts_to_within_0.1pct": within, "rollouts_to_stop": len(calls), "best": float(min(calls))}


def run(full: bool = False, repeats: int | None = None, log: Callable[[str], None] = print) -> dict:
    """Every measurement; ``full`` adds the large sizes, two devices and Nelder–Mead."""
    repeats = repeats or (5 if full else 3)
    started = time.perf_counter()
    res: dict[str, Any] = {"machine": {"platform": platform.platform(), "processor": platform.processor()
                                       or platform.machine(), "cpus": os.cpu_count(), "jax": jax.__version__,
                                       "backend": jax.devices()[0].platform, "devices": jax.device_count(),
                                       "dtype": "float64" if jax.config.jax_enable_x64 else "float32"},
                           "full": full, "case": f"paper bogie and bridge, PID, 300 km/h, {N_MODES} modes, "
                                                 f"dt = {DT} s, {STEPS} steps"}
    steps = [("rollout", lambda: rollout_section(repeats)),
             ("baselines", lambda: baselines_section(repeats, 3000 if full else 1000,
                                                     (1e-5, 1e-6, 1e-7, 1e-8, 1e-9) if full else (1e-6, 1e-8))),
             ("gradient", lambda: gradient_section(repeats)),
             ("profile", lambda: profile_section(repeats)),
             ("sweep", lambda: sweep_section(repeats, devices_check=full)),
             ("scaling", lambda: scaling_section((4, 8, 16, 32, 64, 128) if full else (4, 16, 64),
                                                 (2, 8, 32) if full else (2, 8), repeats,
                                                 cars=(1, 2, 4, 8, 16) if full else (1, 4))),
             ("memory", lambda: memory_section((10_000, 100_000, 1_000_000) if full else (10_000, 100_000))),
             ("precision", lambda: precision_section(repeats)),
             ("tuning", lambda: tuning_section(full))]
    for name, fn in steps:
        t0 = time.perf_counter()
        res[name] = fn()
        log(f"bench: {name} done in {time.perf_counter() - t0:.1f} s")
    res["ratios"] = ratios(res)
    res["wall_time_s"] = time.perf_counter() - started
    return res


def ratios(res: dict) -> dict:
    """The goal ratios (same run, minima), each with its goal and whether it is met (None: not measured)."""
    fw = res["rollout"]["us_per_step"]["min"]
    floor = res["baselines"].get("numba_rk4", {}).get("us_per_step", {}).get("min")
    scipy_s = res["baselines"].get("scipy_rk45", {}).get("seconds", {}).get("min")
    mem = res["memory"].get("forward", {}).get("1000000", {}).get("total_gb")
    # Ratios use the measurements taken in alternation with their reference (the rollout beside the
    # floor, the gradients beside the loss); the floor is the fastest of all its runs in this run (the
    # baselines' and those between the sweep's repeats): the least disturbed, a conservative denominator.
    fw_paired = res["baselines"].get("rollout_interleaved", {}).get("us_per_step", {}).get("min")
    sweep_floor = (res["sweep"].get("floor_us_per_step") or {}).get("min")
    if floor and sweep_floor:
        floor = min(floor, sweep_floor)
    fw_ref = fw_paired or fw  # the rollout beside the floor where measured
    g = res["gradient"]
    values = {
        "rollout_over_floor": fw_paired / floor if floor and fw_paired else None,
        "grad_over_forward": g["forward"]["us_per_step"]["min"] / g["value"]["us_per_step"]["min"],
        "sweep_over_floor": res["sweep"]["us_per_speed_step"] / floor if floor else None,
        "scipy_over_rollout": scipy_s / (fw_ref * STEPS * 1e-6) if scipy_s else None,
        "modes_exponent": res["scaling"]["n_modes_exponent"],
        "grad_memory_1e6_gb": mem,
    }
    out = {"floor_us_per_step": {"label": "compiled scalar floor used for the ratios [µs/step]", "value": floor}}
    for key, value in values.items():
        label, op, goal = GOALS[key]
        met = None if value is None else (value <= goal if op == "<=" else value >= goal)
        out[key] = {"label": label, "value": value, "goal": f"{op} {goal:g}", "met": met}
    out["numpy_over_rollout"] = {"label": "numpy RK4 loop / single rollout",
                                 "value": res["baselines"]["numpy_rk4"]["us_per_step"]["min"] / fw_ref}
    out["scipy_over_floor"] = {"label": "scipy RK45 (matched accuracy) / compiled scalar floor",
                               "value": scipy_s / (floor * STEPS * 1e-6) if scipy_s and floor else None}
    out["reverse_grad_over_forward"] = {"label": "value_and_grad by reverse mode / forward",
                                        "value": g["reverse"]["us_per_step"]["min"] / g["value"]["us_per_step"]["min"]}
    out["sweep_over_rollout"] = {"label": "sweep per speed-step / single rollout per step",
                                 "value": res["sweep"]["us_per_speed_step"] / fw_ref}
    return out


def markdown(res: dict) -> str:
    m = res["machine"]
    r = res["ratios"]

    def num(x, fmt="{:.3g}"):
        return "–" if x is None else fmt.format(x)

    def row_table(label, values):
        """A one-row markdown table: ``label`` over the keys of ``values`` (µs/step below)."""
        return ["| " + label + " | " + " | ".join(values) + " |", "|---|" + "---|" * len(values),
                "| µs/step | " + " | ".join(f"{v:.3g}" for v in values.values()) + " |", ""]

    def gb(cell):
        return num(cell["total_gb"]) if "total_gb" in cell else cell["error"]

    lines = ["# vbi-jax benchmark", "",
             f"Written by `vbi-jax bench{' --full' if res['full'] else ''}` ({res['wall_time_s']:.0f} s). Machine: "
             f"{m['processor']}, {m['cpus']} CPUs, {m['devices']} × {m['backend']}, jax {m['jax']}, {m['dtype']}. "
             f"Case: {res['case']}. Figures: median (min–max) of repeats after compilation; ratios from the minima, "
             "all measured in this run: the rollout in alternation with the numba floor, the gradients with the "
             "loss alone, and the floor taken as the fastest of all its runs here "
             f"({num(r['floor_us_per_step']['value'])} µs/step: a conservative denominator on a shared machine).", "",
             "## Goals", "", "| figure | measured | goal | met |", "|---|---|---|---|"]
    for key in GOALS:
        row = r[key]
        lines.append(f"| {row['label']} | {num(row['value'])} | {row['goal']} | "
                     f"{'–' if row['met'] is None else ('yes' if row['met'] else 'no')} |")
    ro = res["rollout"]["us_per_step"]
    b = res["baselines"]
    lines += ["", "## Single rollout and baselines", "",
              f"- vbi-jax rollout: {ro['median']:.3g} ({ro['min']:.3g}–{ro['max']:.3g}) µs/step, compile "
              f"{res['rollout']['compile_s']:.1f} s.",
              f"- numpy RK4 loop: {b['numpy_rk4']['us_per_step']['min']:.3g} µs/step "
              f"({r['numpy_over_rollout']['value']:.0f}× the rollout; same trajectory to "
              f"{b['numpy_rk4']['max_rel_diff_vs_rollout']:.1e})."]
    nb = b.get("numba_rk4", {})
    ri = b.get("rollout_interleaved")
    if ri:
        lines.append(f"- the rollout and the numba floor below, measured in alternation ({nb['us_per_step']['repeats']} "
                     f"rounds; the ratio in the table): {ri['us_per_step']['min']:.3g} against "
                     f"{nb['us_per_step']['min']:.3g} µs/step.")
    lines.append(f"- numba scalar RK4 (the compiled floor): {nb['us_per_step']['min']:.3g} µs/step, same trajectory "
                 f"to {nb['max_rel_diff_vs_rollout']:.1e} until the front axle leaves the span (then "
                 f"{nb['max_rel_diff_after_exit']:.1e}: an RK4 stage at exactly ξ = L rounds to the other side)."
                 if "us_per_step" in nb else f"- numba: {nb.get('skipped')}")
    sp = b.get("scipy_rk45", {})
    if "seconds" in sp:
        tried = ", ".join("{:g} → {:.1e}".format(t["rtol"], t["rel_error"]) for t in sp["tried"])
        lines.append(f"- scipy solve_ivp RK45 at rtol {sp['rtol']:g} ({sp['matched']}; our RK4's error "
                     f"{sp['rk4_rel_error']:.1e}; tried rtol → error: {tried}): "
                     f"{sp['seconds']['min']:.3g} s for the record.")
    gr = res["gradient"]
    gf, grv = gr["forward"], gr["reverse"]
    lines += [f"- value_and_grad of the RMS body acceleration w.r.t. the {gr['parameters']} PID gains by forward "
              f"mode (`vbi_jax.derivatives`, the tuner's default up to 16 coordinates): "
              f"{gf['us_per_step']['min']:.3g} µs/step, {r['grad_over_forward']['value']:.2f}× forward, compile "
              f"{gf['compile_s']:.1f} s; by reverse mode (rematerialised scan): {grv['us_per_step']['min']:.3g} "
              f"µs/step, {r['reverse_grad_over_forward']['value']:.2f}× forward, compile {grv['compile_s']:.1f} s; "
              f"the two gradients agree to {gr['max_rel_diff']:.1e}. The loss alone, forward and reverse mode are "
              f"measured in alternation (the loss: {gr['value']['us_per_step']['min']:.3g} µs/step).",
              "", "## Sweep", ""]
    s = res["sweep"]
    lines.append(f"- {s['speeds']} speeds, PID, 4 length groups: {s['seconds']['min']:.3g} s "
                 f"({s['us_per_speed_step']:.3g} µs per speed-step = {r['sweep_over_rollout']['value']:.2f}× the "
                 f"single rollout's per step; first call with compilation {s['first_call_s']:.1f} s)"
                 + (f"; the numba floor measured between its repeats: {s['floor_us_per_step']['min']:.3g} µs/step."
                    if s.get("floor_us_per_step") else "."))
    if "two_devices" in s:
        d = s["two_devices"]
        lines.append(f"- two forced CPU devices ({d.get('case', '')}): "
                     + (f"{d['one_device_s']:.2f} s → {d['two_devices_s']:.2f} s, {d['speed_up']:.2f}× speed-up"
                        if "speed_up" in d else f"failed: {d.get('error')}"))
    lines += profile_lines(res)
    sc = res["scaling"]

    def scaling_rows(label, key, high=True):
        """A scaling table and its fitted exponent (and the high end's, with ``high``); none if not measured."""
        if not sc.get(key):
            return []
        fit = f"Fitted exponent {num(sc[key + '_exponent'], '{:.2f}')}"
        if high:
            fit += f" over the range, {num(sc[key + '_exponent_high'], '{:.2f}')} between the two largest"
        return [*row_table(label, sc[key]), fit + ".", ""]

    lines += ["", "## Scaling (µs/step, dt 4e-5 s, 2000 steps)", "", *scaling_rows("n_modes", "n_modes"),
              *scaling_rows("axles (moving forces)", "axles", high=False),
              *scaling_rows("axles (trains of full cars, 4 per car)", "train_axles"),
              "## Memory of value_and_grad (XLA memory analysis, GB)", "",
              "| steps | forward mode (the tuner's) | reverse, rematerialised scan body | reverse, stored "
              "intermediates |", "|---|---|---|---|"]
    mem = res["memory"]
    for steps in mem["rematerialised"]:
        lines.append(f"| {int(steps):,} | {gb(mem['forward'][steps])} | {gb(mem['rematerialised'][steps])} | "
                     f"{gb(mem['stored'][steps])} |")
    lines += ["", "The loss keeps the whole trajectory, so each column includes the forward pass's "
              "O(steps) records; the tuner's windowed metrics reduce chunk by chunk instead."]
    p = res["precision"]
    lines += ["", "## float32 against float64", "",
              f"float64 {p['float64_us_per_step']:.3g} µs/step, float32 {p['float32_us_per_step']:.3g} µs/step; "
              f"peak body acceleration differs by {p['peak_body_acc_rel_diff']:.1e} (relative).", "",
              "## Tuning", ""]
    t = res["tuning"]
    if "cold_process_s" in t:
        lines.append(f"{t['case']}: {t['cold_process_s']:.1f} s in a fresh process (imports, compilation, "
                     f"{t['evaluations']} evaluations), {t['warm_s']:.1f} s warm; cost {t['cost_start']:.4g} → "
                     f"{t['cost_tuned']:.4g} m/s².")
        if "nelder_mead" in t:
            nm = t["nelder_mead"]
            lines.append(f"Nelder–Mead on the same cost: {nm.get('rollouts_to_within_0.1pct')} rollouts to come "
                         f"within 0.1 % of it, {nm.get('rollouts_to_stop')} to stop.")
    else:
        lines.append(f"failed: {t.get('error')}")
    lines.append("")
    return "\n".join(lines)


def profile_lines(res: dict) -> list[str]:
    """The markdown of :func:`profile_section`: what bounds the rollout, the sweep and the scipy ratio."""
    pr = res.get("profile")
    if not pr:
        return []
    r = res["ratios"]
    floor = r["floor_us_per_step"]["value"]
    cal = pr["calibration"]
    ns = cal["ns_per_kernel"]
    flat_loop = pr.get("flat_loop", pr["loop"])
    ops = ", ".join(f"{n} {k}" for k, n in sorted(flat_loop["opcodes"].items()))
    flat_k = pr.get("flat_kernels_per_step", pr["kernels_per_step"])
    times = pr.get("us_per_step", {})
    t_flat, t_blocked = (times.get(k, {}).get("min") for k in ("flat", "blocked"))
    lines = ["", "## What bounds the figures (profile, this run)", "",
             "- **Single rollout: the runtime's cost per kernel, and the loop shaped to avoid it.** XLA's CPU "
             "runtime runs a loop body through its concurrent executor when the body has more than 8 kernels "
             "and one of them touches a buffer over 512 bytes; otherwise through its sequential one. Measured "
             "here with a scan of K chained tiny kernels writing one output per step: "
             f"{cal['3']['kernels']} kernels per iteration {cal['3']['ns_per_iteration']:.0f} ns (sequential), "
             f"{cal['5']['kernels']} kernels {cal['5']['ns_per_iteration']:.0f} ns, {cal['33']['kernels']} kernels "
             f"{cal['33']['ns_per_iteration']:.0f} ns: {ns:.0f} ns per kernel in the concurrent executor against "
             f"{pr.get('sequential_ns_per_kernel', float('nan')):.0f} ns sequentially. As one flat loop (what "
             f"the sweeps and the tuner run) the paper rollout has {flat_k:.1f} kernels per step ({ops} per "
             f"{pr['unroll']}-step iteration, from the optimised HLO) on the concurrent executor: "
             f"{pr['dispatch_us_per_step']:.2f} µs per step at that rate"
             + (f", {t_flat:.2f} µs measured." if t_flat else ".")]
    inner = pr["loop"].get("inner")
    if inner:
        lines[-1] += (f" `simulate` runs it in blocks of {inner['trip_count']} steps: an outer loop of "
                      f"{pr['loop']['kernels']} kernels and an inner one of {inner['kernels']} whose every buffer is "
                      f"at most 512 bytes, so both bodies run sequentially: {pr['kernels_per_step']:.1f} kernels per "
                      "step" + (f", {t_blocked:.2f} µs measured beside the flat loop ({t_flat / t_blocked:.2f}× "
                                "faster)." if t_flat and t_blocked else "."))
    if floor:
        lines[-1] += (f" The numba floor ({floor:.2f} µs) runs the whole step as one function. Under `vmap` or "
                      "carrying tangents the blocks' buffers outgrow 512 bytes and the executor is the concurrent "
                      "one again; the flat loop is then the faster, which is why those paths keep it.")
    fmk = res["gradient"]["forward"].get("kernels_per_step")  # counted where the gradient was compiled
    if fmk:
        lines.append(f"- **Forward-mode gradient: kernels again.** Carrying the three tangents, the time loop runs "
                     f"{fmk:.1f} kernels per step on the concurrent executor, against the flat rollout's "
                     f"{flat_k:.1f} (measured {r['grad_over_forward']['value']:.2f}× the forward time); reverse "
                     f"mode adds a backward scan and the rematerialised forward "
                     f"({r['reverse_grad_over_forward']['value']:.2f}×).")
    b = pr["batch_us_per_speed_step"]
    sizes = list(b)
    lines.append("- **Sweep: arithmetic as emitted.** The vmapped rollout (10 000 steps, no length groups) costs "
                 + ", ".join(f"{b[k]:.2f}" for k in sizes) + " µs per speed-step at "
                 + ", ".join(sizes) + f" speeds. The runtime's cost of the same ~{flat_k:.0f} "
                 f"kernels per step shared by {sizes[-1]} speeds is "
                 f"{pr['dispatch_us_per_step'] / float(sizes[-1]) * 1e3:.0f} ns per speed-step; the rest is the kernels' arithmetic on arrays whose minor dimension is a state of "
                 "2–12 entries (the batch is major), in fused loops over (speed, entry) elements that evaluate "
                 "shared sub-expressions inside them (the modal right-hand side's fusion computes both contact "
                 "loads within its loop over (speed, mode))."
                 + (f" The sweep goal ({0.35 * floor:.2f} µs per speed-step) asks for ~3× the compiled scalar "
                    "floor's throughput: SIMD over speeds, which this layout does not give." if floor else ""))
    sp = res["baselines"].get("scipy_rk45", {})
    if "seconds" in sp and floor:
        nfev = next((t["nfev"] for t in sp["tried"] if t["rtol"] == sp["rtol"]), None)
        need = sp["seconds"]["min"] / 50 / STEPS * 1e6
        lines.append(f"- **scipy at matched accuracy: adaptive steps.** RK45 at rtol {sp['rtol']:g} needs "
                     f"{nfev} right-hand-side evaluations for the record, against RK4's {4 * STEPS:,} at dt = {DT:g} "
                     f"s, and takes {r['scipy_over_floor']['value']:.1f}× the compiled floor. A ratio of 50 would "
                     f"need {need:.3f} µs per step, {floor / need:.1f}× below the compiled floor itself: out of "
                     "reach of any fixed-step RK4 at this dt on this CPU.")
    return lines


def write(res: dict, out: str | os.PathLike = "results") -> list[Path]:
    """``out/bench.json`` (with provenance) and ``out/bench.md``."""
    out = io.ensure_dir(out)
    payload = dict(res, provenance=io.provenance(full=res["full"]))
    return [io.write_json(out / "bench.json", payload), io.write_text_atomic(out / "bench.md", markdown(res))]
