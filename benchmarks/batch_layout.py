"""Which layout a vectorised sweep wants: the batch as the minor or the major axis, geometry in the loop or
tabulated, on a minimal loop of the paper case (issue 20, item 2), all ratios within this run.

    python benchmarks/batch_layout.py [--steps 5000] [--batch 143] [--repeats 3]

The minimal loop is the paper bogie on the paper bridge (MODEL.md, 4 modes), PID with a zero-order hold
per step, RK4 at dt = 1e-4 s: the equations of ``vbi_app.bench.baselines.numpy_rhs``, with the beam's mass
matrix inverted by the Woodbury identity.  It leaves out what the real rollout also does (the actuator
model, the records and the metrics, the general geometry packing), so it bounds what a layout alone can
give.  Four variants, all jitted, each over ``--batch`` speeds (60–100 m/s):

* ``minor``: the state (12, B), the batch last (contiguous), the mode shapes computed in the loop;
* ``major``: the same code per entry under ``jax.vmap`` (the batch first, as ``vbi_jax.sweep`` runs);
* ``minor, tabulated`` and ``major, tabulated``: the mode shapes at the three RK4 stage instants tabulated
  for every step before the loop (vectorised over steps, as the real rollout does per chunk).

Prints each variant's time per speed-step against numba's scalar RK4 of the same equations (the floor
``vbi-jax bench`` uses), its compile time, and how far the variants' final states are apart.
"""

from __future__ import annotations

import argparse

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from vbi_app.bench.baselines import model, numba_kernel  # noqa: E402
from vbi_app.bench.timing import stats  # noqa: E402
from vbi_jax.controllers import PAPER_PID_GAINS as GAINS  # noqa: E402

DT = 1e-4
N_MODES = 4


def constants():
    """The paper case's numbers (SI), as ``numpy_rhs`` reads them."""
    veh, br, a, L = model()
    kap = np.arange(1, N_MODES + 1) * np.pi / L
    return dict(a=a[:, None], lead=(a - a[0])[:, None], L=L, Mc=float(veh.body_mass), Ic=float(veh.body_inertia),
                k=np.asarray(veh.k)[:, None], c=np.asarray(veh.c)[:, None], Mw=np.asarray(veh.wheel_mass)[:, None],
                P=np.asarray(veh.static_axle_loads())[:, None], kap=kap, N=float(br.mu) * L / 2,
                S=(float(br.E * br.I) * kap**4 * L / 2)[:, None], C=float(br.c) * L / 2)


K = constants()


def geometry(t, v):
    """Mode shapes ``ph`` and slopes ``dph`` (2, n, B) at both axles and their on-span flags (2, B), at t [s]."""
    xi = v[None] * t + K["lead"]
    on = ((xi >= 0) & (xi <= K["L"])).astype(v.dtype)
    arg = xi[:, None, :] * K["kap"][None, :, None]
    return on[:, None] * jnp.sin(arg), on[:, None] * K["kap"][None, :, None] * jnp.cos(arg), on


def rhs(x, u, v, g):
    """ẋ (12, B) of the state x (12, B) under the actuator forces u (2, B), speeds v (B,), geometry g."""
    ph, dph, on = g
    n = N_MODES
    q, qd = x[4:4 + n], x[4 + n:]
    z = jnp.sum(ph * q[None], axis=1)
    zd = jnp.sum(ph * qd[None], axis=1) + v[None] * jnp.sum(dph * q[None], axis=1)
    conv = v[None] * (2 * jnp.sum(dph * qd[None], axis=1)
                      - v[None] * jnp.sum(ph * (K["kap"][:, None] ** 2 * q)[None], axis=1))
    F = K["k"] * (x[0][None] + K["a"] * x[1][None] - z) + K["c"] * (x[2][None] + K["a"] * x[3][None] - zd)
    r1dd, r2dd = jnp.sum(u - F, axis=0) / K["Mc"], jnp.sum(K["a"] * (u - F), axis=0) / K["Ic"]
    load = on * (K["P"] - F + u + K["Mw"] * conv)
    y = -K["C"] * qd - K["S"] * q - jnp.sum(ph * load[:, None], axis=0)
    # M = N·I + Φᵀ W Φ with W = diag(Mw·on): M⁻¹y = (y − Φᵀ (N·I + W Φ Φᵀ)⁻¹ W Φ y) / N, a 2 × 2 solve
    W = K["Mw"] * on
    G = jnp.sum(ph[:, None] * ph[None], axis=2)
    A = K["N"] * jnp.eye(2)[:, :, None] + W[:, None] * G
    p = W * jnp.sum(ph * y[None], axis=1)
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    s0, s1 = (A[1, 1] * p[0] - A[0, 1] * p[1]) / det, (A[0, 0] * p[1] - A[1, 0] * p[0]) / det
    qdd = (y - ph[0] * s0[None] - ph[1] * s1[None]) / K["N"]
    return jnp.concatenate([jnp.stack([x[2], x[3], r1dd, r2dd]), qd, qdd], axis=0)


def step(carry, i, v, tables):
    """One PID + RK4 step; ``tables``: the three stages' geometry, or None to compute it here."""
    x, integral = carry
    t = i * DT
    e, ed = -(x[0][None] + K["a"] * x[1][None]), -(x[2][None] + K["a"] * x[3][None])
    u = GAINS[0] * e + GAINS[1] * integral + GAINS[2] * ed
    g0, g1, g2 = tables if tables is not None else (geometry(t + s, v) for s in (0.0, DT / 2, DT))
    k1 = rhs(x, u, v, g0)
    k2 = rhs(x + DT / 2 * k1, u, v, g1)
    k3 = rhs(x + DT / 2 * k2, u, v, g1)
    k4 = rhs(x + DT * k3, u, v, g2)
    return (x + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4), integral + e * DT), x[0]


def minor(v, steps: int, tabulated: bool):
    """The batch last: final states (12, B) and the peak |r1| (B,)."""
    carry = (jnp.zeros((12, v.shape[0])), jnp.zeros((2, v.shape[0])))
    index = jnp.arange(steps)
    if tabulated:
        tables = jax.lax.optimization_barrier(
            tuple(jax.vmap(lambda t: geometry(t, v))(index * DT + s) for s in (0.0, DT / 2, DT)))
        body = lambda c, xs: step(c, xs[0], v, xs[1:])  # noqa: E731
        xs = (index,) + tables
    else:
        body, xs = (lambda c, i: step(c, i, v, None)), index
    (x, _), r1 = jax.lax.scan(body, carry, xs, unroll=2)
    return x, jnp.max(jnp.abs(r1), axis=0)


def major(v, steps: int, tabulated: bool):
    """The same loop per entry under vmap (the batch first): final states (B, 12), peak |r1| (B,)."""
    def one(speed):
        x, peak = minor(speed[None], steps, tabulated)
        return x[:, 0], peak[0]

    return jax.vmap(one)(v)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--batch", type=int, default=143)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    floor_run = numba_kernel()
    if floor_run is None:
        raise SystemExit("numba is not installed (pip install -e '.[bench]')")
    floor_run(100)
    floor = stats(lambda: floor_run(args.steps), args.repeats)["min"] / args.steps
    print(f"numba scalar floor: {floor * 1e6:.2f} µs/step")
    v = jnp.linspace(60.0, 100.0, args.batch)
    finals = {}
    for name, layout in (("minor", minor), ("major", major)):
        for tabulated in (False, True):
            f = jax.jit(lambda v, layout=layout, tabulated=tabulated: layout(v, args.steps, tabulated))
            compile_s = stats(lambda: f(v), 1)["min"]
            best = stats(lambda: f(v), args.repeats)["min"]
            per = best / (args.steps * args.batch)
            x = f(v)[0]
            finals[(name, tabulated)] = np.asarray(x.T if name == "minor" else x)
            label = f"{name}{', tabulated' if tabulated else ''}"
            print(f"{label:18s} {per * 1e6:.3f} µs per speed-step = {per / floor:.2f}× the floor "
                  f"(first call {compile_s:.1f} s)", flush=True)
    ref = finals[("major", False)]
    apart = max(float(np.max(np.abs(x - ref)) / np.max(np.abs(ref))) for x in finals.values())
    print(f"final states of the four variants apart by at most {apart:.1e} (relative to the largest)")


if __name__ == "__main__":
    main()
