"""What users would write instead, and the compiled floor: the paper case's equations (MODEL.md) as a
numpy RK4 loop, scipy's ``solve_ivp`` at matched accuracy, and a scalar RK4 compiled by numba."""

from __future__ import annotations

import functools
import math

import numpy as np

import vbi_jax as vj
from vbi_jax import controllers as ctl
from vbi_jax.params import paper_bogie, paper_bridge

from .case import DT, N_MODES, SPEED, STEPS
from .timing import stats


def model():
    veh, br = paper_bogie(), paper_bridge()
    return veh, br, np.asarray(veh.axle_offsets), float(br.L)


def numpy_rhs():
    """The paper case's right-hand side ``f(t, x, u)`` (MODEL.md, actuator forces ``u`` (2,) held) in numpy."""
    veh, br, a, L = model()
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
    a = model()[2]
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
    # long on purpose: the floor is the whole RK4 step as one compiled scalar function (below)
    try:
        import numba
    except ImportError:
        return None

    # long on purpose: one scalar function, so that numba compiles the whole RK4 step as one unit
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

    veh, br, a, L = model()
    kap = np.arange(1, N_MODES + 1) * np.pi / L

    def run(steps, dt=DT, gains=ctl.PAPER_PID_GAINS):
        out = np.empty(steps)
        return rollout(steps, dt, SPEED, L, float(veh.body_mass), float(veh.body_inertia), a, np.asarray(veh.k),
                       np.asarray(veh.c), np.asarray(veh.wheel_mass), np.asarray(veh.static_axle_loads()),
                       float(br.mu) * L / 2, float(br.E * br.I) * kap**4 * L / 2, float(br.c) * L / 2, kap,
                       *gains, out)

    return run


def scipy_matched(rtols, repeats: int) -> dict:
    """solve_ivp RK45 (passive, the record of 15 000 steps) at the loosest ``rtol`` whose error in the body
    displacement against a fine reference (our RK4 at dt/8) is no larger than our RK4's at dt."""
    try:
        from scipy.integrate import solve_ivp
    except ImportError:
        return {"skipped": "scipy is not installed (pip install -e '.[bench]')"}
    veh, br = paper_bogie(), paper_bridge()
    duration = STEPS * DT
    ours = vj.simulate(veh, br, speed=SPEED, run=vj.Run(dt=DT, duration=duration))
    fine = vj.simulate(veh, br, speed=SPEED, run=vj.Run(dt=DT / 8, duration=duration))
    t = np.asarray(ours.t)
    ref = np.asarray(fine.body_disp)[::8][:t.size]
    scale = float(np.max(np.abs(ref)))
    rk4_err = float(np.max(np.abs(np.asarray(ours.body_disp) - ref)) / scale)
    rhs = scipy_rhs()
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


def scipy_rhs():
    """Passive right-hand side ``f(t, x)`` for scipy (the numpy loop's with no actuator force)."""
    rhs, u = numpy_rhs(), np.zeros(2)
    return lambda t, x: rhs(t, x, u)
