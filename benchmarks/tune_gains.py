"""Tuning benchmarks: cold-start PID tuning, L-BFGS vs Nelder–Mead rollouts, robust tuning, Pareto batch.

Run: ``python benchmarks/tune_gains.py [--robust] [--pareto]`` (scipy needed for Nelder–Mead).
Numbers are wall-clock on this machine; ratios are within one run.  Nothing here is asserted.

1. Cold start: ``vbi-jax``-equivalent PID tuning at 300 km/h under a 306 N limit in a fresh
   process (imports, compilation and the before/after evaluation included).
2. Rollouts to a given cost: the same problem (log-gain coordinates, same start) solved by
   scipy's Nelder–Mead on the jit-compiled forward cost; counts the forward rollouts it needs
   to come within 0.1 % of the L-BFGS final cost, beside L-BFGS's cost-and-gradient evaluations
   (each one forward-mode rollout carrying a tangent per gain, ~2× a forward rollout here for 3
   gains; reverse mode, ~6×, above 16 gains), for 3 shared gains and for 6 per-actuator gains.
3. ``--robust``: PID over the paper's 143 speeds (28.8–540 km/h), L-BFGS.
4. ``--pareto``: the front over six force limits, one after another vs one vmapped batch.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import numpy as np

COLD = """
import time; t0 = time.perf_counter()
import jax; jax.config.update("jax_enable_x64", True)
import vbi_jax as vj, tuning
r = tuning.tune(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(vj.Actuator(force_limit=306.0)), speeds=300 / 3.6)
total = time.perf_counter() - t0
print(f"{total:.2f} {r.wall_time:.2f} {r.compile_time:.2f} {r.evaluations} {r.metrics['after']['cost']:.8g} "
      f"{r.metrics['before']['cost']:.8g}")
"""


def cold_start() -> dict:
    out = subprocess.run([sys.executable, "-c", COLD], capture_output=True, text=True, check=True).stdout.split()
    total, tune_s, first_step, evals, after, before = map(float, out)
    print(f"cold start (fresh process): total {total:.1f} s = imports + tune() {tune_s:.1f} s "
          f"(first step, i.e. compile + evaluation of the start: {first_step:.1f} s); {int(evals)} evaluations; "
          f"RMS acc {before:.5f} -> {after:.5f} m/s²")
    return dict(total=total, tune=tune_s, first_step=first_step, evaluations=int(evals), cost=after)


def nelder_mead(per_actuator: bool) -> None:
    """L-BFGS (warm: compiled already) and Nelder–Mead on the same problem and start."""
    import jax
    import jax.numpy as jnp
    from scipy.optimize import minimize

    import tuning
    import vbi_jax as vj
    from tuning import problem
    from tuning.tuner import prepare

    kw = dict(speeds=300 / 3.6, gains=tuning.Gains(per_actuator=per_actuator))
    veh, br, pid = vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(vj.Actuator(force_limit=306.0))
    tuning.tune(veh, br, pid, optimizer=tuning.Optimizer(max_steps=1), **kw)  # compile
    t = time.perf_counter()
    lb = tuning.tune(veh, br, pid, **kw)
    t_lb = time.perf_counter() - t
    target = lb.metrics["after"]["cost"]
    prep = prepare(veh, br, pid, **kw)
    from vbi_jax.derivatives import value_and_grad_forward

    def cost(th):
        return problem.cost(th, prep.data, prep.structure)

    fwd = jax.jit(cost)
    # the gradient the tuner computes: forward mode up to 16 gains, reverse mode above
    vg = jax.jit(value_and_grad_forward(cost) if prep.method.gradient == "forward" else jax.value_and_grad(cost))
    theta0 = prep.space.coordinates(prep.template)
    fwd(theta0).block_until_ready()
    vg(theta0)[0].block_until_ready()
    t = time.perf_counter()
    for _ in range(5):
        fwd(theta0).block_until_ready()
    t_fwd = (time.perf_counter() - t) / 5
    t = time.perf_counter()
    for _ in range(5):
        vg(theta0)[0].block_until_ready()
    t_vg = (time.perf_counter() - t) / 5
    n = theta0.size
    print(f"{n} gains: one forward rollout {t_fwd * 1e3:.0f} ms, one cost-and-gradient ({prep.method.gradient} mode) "
          f"{t_vg * 1e3:.0f} ms ({t_vg / t_fwd:.1f}x)")
    print(f"  L-BFGS: {lb.evaluations} cost-and-gradient evaluations in {t_lb:.1f} s (warm), final cost "
          f"{target:.6g} m/s², {lb.status}")
    log_target = float(np.log(target * 1.001))
    calls = {"n": 0, "hit": None}

    def f(th):
        calls["n"] += 1
        v = float(fwd(jnp.asarray(th)))
        if calls["hit"] is None and v <= log_target:
            calls["hit"] = calls["n"]
        return v

    t = time.perf_counter()
    res = minimize(f, theta0, method="Nelder-Mead", options=dict(maxfev=200 * n, xatol=1e-6, fatol=1e-9))
    wall = time.perf_counter() - t
    hit = calls["hit"]
    print(f"  Nelder–Mead: {res.nfev} forward rollouts in {wall:.1f} s, final cost {np.exp(res.fun):.6g} m/s²; "
          + (f"within 0.1 % of the L-BFGS cost after {hit} rollouts (~{hit * t_fwd:.1f} s, i.e. "
             f"{hit * t_fwd / t_vg:.0f} cost-and-gradient equivalents)" if hit
             else "never within 0.1 % of the L-BFGS cost"))


def robust() -> None:
    import tuning
    import vbi_jax as vj

    kmh = np.arange(28.8, 540.0 + 1e-9, 3.6)  # the paper's sweep
    t = time.perf_counter()
    r = tuning.tune(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(vj.Actuator(force_limit=306.0)), speeds=kmh / 3.6,
                    run=vj.Run(window="crossing"), optimizer=tuning.Optimizer(max_steps=30), progress=True)
    print(f"robust over {len(kmh)} speeds (crossing window), {r.settings.groups} groups: {time.perf_counter() - t:.1f} s "
          f"(first step {r.compile_time:.1f} s), {r.evaluations} evaluations = {r.rollouts} rollouts, "
          f"{r.status}; mean RMS acc {r.metrics['before']['cost']:.5f} -> {r.metrics['after']['cost']:.5f} m/s²; "
          f"{r.gains()}")


def pareto() -> None:
    import tuning
    import vbi_jax as vj

    limits = [50.0, 100.0, 200.0, 400.0, 800.0, 1600.0]
    for vectorize in (False, True):
        t = time.perf_counter()
        p = tuning.pareto(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(vj.Actuator(force_limit=limits[0])),
                          speeds=300 / 3.6,
                          force_limits=limits, vectorize=vectorize)
        print(f"pareto, {len(limits)} limits, vectorize={vectorize}: {time.perf_counter() - t:.1f} s, "
              f"evaluations {p.evaluations.tolist()}, RMS acc {np.round(p.rms_body_acc, 5).tolist()}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robust", action="store_true")
    ap.add_argument("--pareto", action="store_true")
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}")
    cold_start()
    nelder_mead(per_actuator=False)
    nelder_mead(per_actuator=True)
    if args.robust:
        robust()
    if args.pareto:
        pareto()


if __name__ == "__main__":
    main()
