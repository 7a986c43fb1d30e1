"""The benchmark's measurements, one function per section of ``bench.md`` (what bounds them:
:mod:`vbi_app.bench.profile`)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import vbi_jax as vj
from tuning import problem
from tuning.tuner import prepare
from vbi_jax import controllers as ctl
from vbi_jax.derivatives import value_and_grad_forward
from vbi_jax.params import moving_force, paper_bogie, paper_bridge
from vbi_jax.sweep import equal_groups

from .baselines import numba_kernel, numpy_rk4, scipy_matched
from .case import DT, N_MODES, SPEED, STEPS
from .compile import uncached_env
from .hlo import kernels_per_step, loop_kernels
from .timing import interleaved, per_step, stats

TUNING_ACTUATOR = vj.Actuator(force_limit=1000.0, tau=5e-3)
"""The tuning case's actuator (1 kN, 5 ms lag: ``results/tuning/pid_1kN_lag``)."""


def forward(steps: int, n_modes: int = N_MODES, dt: float = DT, vehicle=None, controller=None, dtype=None):
    """``() -> r̈₁`` of one ``simulate`` of ``steps`` steps (the paper case by default)."""
    veh, br = vehicle or paper_bogie(), paper_bridge()
    c = ctl.paper_pid() if controller is None else controller
    run = vj.Run(dt=dt, duration=steps * dt, n_modes=n_modes)
    return lambda: vj.simulate(veh, br, c, speed=SPEED, run=run, dtype=dtype).body_acc


def gain_loss(steps: int = STEPS, executor: vj.Executor | None = None, actuator: vj.Actuator = vj.Actuator(),
              sensors: vj.Sensors | None = None):
    """RMS body acceleration [m/s²] of the paper case as a function of the PID gains (kp, ki, kd) (3,),
    behind ``actuator`` and reading ``sensors``, through ``simulate`` or, with an ``executor``, the
    rollout laid out that way (the history kept)."""
    veh, br = paper_bogie(), paper_bridge()
    run = vj.Run(dt=DT, duration=steps * DT, n_modes=N_MODES)

    def loss(gains):
        controller = ctl.PID(gains[0], gains[1], gains[2], actuator=actuator, sensors=sensors)
        if executor is None:
            tr = vj.simulate(veh, br, controller, speed=SPEED, run=run)
        else:
            tr = vj.rollout(vj.plan(veh, br, controller, speed=SPEED, run=run), vj.History(), executor)
        return jnp.sqrt(jnp.mean(tr.body_acc ** 2))

    return loss, jnp.asarray(ctl.PAPER_PID_GAINS, float)


def tuner_cost(steps: int | None = None):
    """The tuner's own log-cost of the 1 kN, 5 ms-lag PID case over ``steps`` steps (``None``: the
    default record), as a function of its coordinates (the metrics reduced inside the loop), and the
    start's coordinates."""
    prep = prepare(paper_bogie(), paper_bridge(), ctl.paper_pid(TUNING_ACTUATOR), speeds=SPEED,
                   run=vj.Run(dt=DT, duration=None if steps is None else steps * DT, n_modes=N_MODES))
    return (lambda th: problem.cost(th, prep.data, prep.structure)), jnp.asarray(prep.space.coordinates(prep.template))


HARDWARE_ACTUATOR = vj.Actuator(force_limit=5000.0, tau=5e-3, rate_limit=2e5, order=2,
                                bump_stop=vj.BumpStop(clearance=0.03))
"""The realistic case's actuator in the benchmark: every limit on (force, rate, second-order lag, bump stop)."""


def hardware_section(repeats: int) -> dict:
    """The sensor and actuator layer's cost: the paper case's PID with the default :class:`~vbi_jax.Sensors`
    and :data:`HARDWARE_ACTUATOR` against the same PID on exact kinematics and the ideal actuator (the
    paper's rollout), per step in alternation, each as ``simulate`` runs it; and forward-mode
    value_and_grad through the layer (the tuner's) against the loss alone, on one flat loop."""
    gains = ctl.PAPER_PID_GAINS
    fns = {"ideal": forward(STEPS, controller=ctl.PID(*gains)),
           "hardware": forward(STEPS, controller=ctl.PID(*gains, actuator=HARDWARE_ACTUATOR, sensors=vj.Sensors()))}
    out: dict[str, Any] = {}
    for name, fn in fns.items():
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        out[name] = {"compile_s": time.perf_counter() - t0}
    times = interleaved(fns, 2 * repeats)
    for name in fns:
        out[name]["us_per_step"] = per_step(times[name], STEPS)
    loss, x = gain_loss(executor=vj.Executor(block=1), actuator=HARDWARE_ACTUATOR, sensors=vj.Sensors())
    compiled = {"value": jax.jit(loss).lower(x).compile(),
                "forward": jax.jit(value_and_grad_forward(loss)).lower(x).compile()}
    times = interleaved({k: (lambda fn=fn: fn(x)) for k, fn in compiled.items()}, repeats)
    out["grad"] = {k: per_step(times[k], STEPS) for k in compiled}
    return out


def rollout_section(repeats: int) -> dict:
    fn = forward(STEPS)
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    compile_s = time.perf_counter() - t0
    return {"compile_s": compile_s, "us_per_step": per_step(stats(fn, repeats), STEPS), "steps": STEPS}


def baselines_section(repeats: int, numpy_steps: int, scipy_rtols) -> dict:
    out: dict[str, Any] = {}
    t = stats(lambda: numpy_rk4(numpy_steps), max(1, repeats // 2))
    out["numpy_rk4"] = {"us_per_step": per_step(t, numpy_steps), "steps": numpy_steps}
    # Equality of the numpy loop with the rollout (the same equations): the body displacement.
    ours = np.asarray(vj.simulate(paper_bogie(), paper_bridge(), ctl.paper_pid(), speed=SPEED,
                                  run=vj.Run(dt=DT, duration=numpy_steps * DT)).body_disp)
    out["numpy_rk4"]["max_rel_diff_vs_rollout"] = float(np.max(np.abs(numpy_rk4(numpy_steps) - ours))
                                                        / np.max(np.abs(ours)))
    kernel = numba_kernel()
    if kernel is None:
        out["numba_rk4"] = {"skipped": "numba is not installed (pip install -e '.[bench]')"}
    else:
        t0 = time.perf_counter()
        kernel(100)
        compile_s = time.perf_counter() - t0
        rollout = forward(STEPS)
        jax.block_until_ready(rollout())
        both = interleaved({"numba": lambda: kernel(STEPS), "rollout": rollout}, 2 * repeats)
        out["rollout_interleaved"] = {"us_per_step": per_step(both["rollout"], STEPS)}
        full = np.asarray(vj.simulate(paper_bogie(), paper_bridge(), ctl.paper_pid(), speed=SPEED,
                                      run=vj.Run(dt=DT, duration=STEPS * DT)).body_disp)
        d = np.abs(kernel(STEPS) - full) / np.max(np.abs(full))
        # Until the front axle leaves the span the two agree to rounding; at the exit an RK4 stage lies
        # exactly at ξ = L and the on-span test may round the other way (a one-stage event shift).
        exit_step = int(float(paper_bridge().L) / SPEED / DT)
        out["numba_rk4"] = {"us_per_step": per_step(both["numba"], STEPS), "compile_s": compile_s,
                            "max_rel_diff_vs_rollout": float(d[:exit_step].max()),
                            "max_rel_diff_after_exit": float(d.max()), "numba": sys.modules["numba"].__version__}
    out["scipy_rk45"] = scipy_matched(scipy_rtols, repeats)
    return out


def gradient_section(repeats: int) -> dict:
    """value_and_grad of the RMS body acceleration w.r.t. the three PID gains, by forward mode (what the
    tuner uses for up to 16 coordinates: one rollout carrying three tangents) and by reverse mode."""
    # one flat time loop, as the tuner runs it (simulate's blocked loop pays only unbatched; carrying
    # tangents it is the slower, see the profile)
    loss, gains = gain_loss(executor=vj.Executor(block=1))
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


DEVICES_CHECK = ("import jax; jax.config.update('jax_enable_x64', True); import numpy as np, time, vbi_jax as vj\n"
                 "v = np.linspace(100, 500, 256) / 3.6\n"
                 "f = lambda d: vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), v, "
                 "run=vj.Run(duration=1.0), progress=False, devices=d).max_body_acc\n"
                 "f(jax.devices()[:1]); f(jax.devices())\n"
                 "def best(d):\n  ts = []\n  for _ in range(3):\n    t = time.perf_counter(); f(d); "
                 "ts.append(time.perf_counter() - t)\n  return min(ts)\n"
                 "print(best(jax.devices()[:1]), best(jax.devices()))\n")
"""The two-device sweep, run in a subprocess with two forced CPU devices."""


def sweep_section(repeats: int, devices_check: bool) -> dict:
    veh, br = paper_bogie(), paper_bridge()
    speeds = np.arange(28.8, 540.0 + 1e-9, 3.6) / 3.6
    run = lambda: vj.sweep(veh, br, ctl.paper_pid(), speeds, groups=4, progress=False).max_body_acc  # noqa
    t0 = time.perf_counter()
    res = vj.sweep(veh, br, ctl.paper_pid(), speeds, groups=4, progress=False)
    first = time.perf_counter() - t0
    speed_steps = sum(len(g) * int(res.n_steps[g].max()) for g in equal_groups(res.n_steps, 4))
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
        env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
        done = subprocess.run([sys.executable, "-c", DEVICES_CHECK], capture_output=True, text=True, env=env,
                              timeout=900)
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
    cases = ([("n_modes", str(n), forward(steps, n_modes=n, dt=4e-5)) for n in modes]
             + [("axles", str(m), forward(steps, vehicle=moving_force(np.full(m, 1e5), -2.0 * np.arange(m)),
                                          controller=ctl.Passive(), dt=4e-5)) for m in axles]
             + [("train_axles", str(4 * n), forward(steps, vehicle=vj.zeng2014_train("TM" * (n // 2) + "T" * (n % 2)),
                                                    dt=4e-5)) for n in cars])
    for key, size, fn in cases:
        jax.block_until_ready(fn())
        out[key][size] = per_step(stats(fn, repeats), steps)["min"]
    for key in ("n_modes", "axles", "train_axles"):
        xs = np.array([float(k) for k in out[key]])
        ys = np.array(list(out[key].values()))
        out[f"{key}_exponent"] = float(np.polyfit(np.log(xs), np.log(ys), 1)[0]) if xs.size > 1 else None
        # the high end's exponent: how the cost grows once the fixed per-step overhead is amortised
        out[f"{key}_exponent_high"] = (float(np.log(ys[-1] / ys[-2]) / np.log(xs[-1] / xs[-2]))
                                       if xs.size > 1 else None)
    return out


def precision_section(repeats: int) -> dict:
    f64 = forward(STEPS)
    f32 = forward(STEPS, dtype=jnp.float32)
    jax.block_until_ready(f64())
    jax.block_until_ready(f32())
    a64, a32 = np.asarray(f64()), np.asarray(f32(), dtype=float)
    return {"float64_us_per_step": per_step(stats(f64, repeats), STEPS)["min"],
            "float32_us_per_step": per_step(stats(f32, repeats), STEPS)["min"],
            "peak_body_acc_rel_diff": float(abs(np.max(np.abs(a32)) / np.max(np.abs(a64)) - 1))}


TUNING_CHECK = ("import time; t = time.perf_counter()\nimport jax; jax.config.update('jax_enable_x64', True)\n"
                "import vbi_jax as vj, tuning\n"
                "pid = vj.paper_pid(vj.Actuator(force_limit=1000.0, tau=5e-3))\n"
                "r = tuning.tune(vj.paper_bogie(), vj.paper_bridge(), pid, speeds=300/3.6)\n"
                "cold = time.perf_counter() - t; t = time.perf_counter()\n"
                "r2 = tuning.tune(vj.paper_bogie(), vj.paper_bridge(), pid, speeds=300/3.6)\n"
                "print(cold, time.perf_counter() - t, r.evaluations, r.metrics['before']['cost'], "
                "r.metrics['after']['cost'])\n")
"""A cold and a warm tuning, run in a fresh process."""


def tuning_section(full: bool) -> dict:
    done = subprocess.run([sys.executable, "-c", TUNING_CHECK], capture_output=True, text=True, timeout=1200,
                          env=uncached_env())
    if done.returncode != 0:
        return {"error": done.stderr.strip().splitlines()[-1:]}
    cold, warm, evals, before, after = (float(x) for x in done.stdout.split()[-5:])
    out = {"case": "PID at 300 km/h, 1 kN, 5 ms lag, L-BFGS", "cold_process_s": cold, "warm_s": warm,
           "evaluations": int(evals), "cost_start": before, "cost_tuned": after}
    if full:
        out["nelder_mead"] = nelder_mead(after)
    return out


def nelder_mead(target: float) -> dict:
    """Rollouts scipy's Nelder–Mead needs to come within 0.1 % of the L-BFGS cost on the same problem."""
    try:
        from scipy.optimize import minimize  # an optional dependency (the bench extra)
    except ImportError:
        return {"skipped": "scipy is not installed"}
    cost, theta0 = tuner_cost()
    f = jax.jit(cost)
    calls = []

    def fun(th):
        v = float(np.exp(f(jnp.asarray(th))))
        calls.append(v)
        return v

    minimize(fun, np.asarray(theta0), method="Nelder-Mead", options={"maxfev": 1500, "xatol": 1e-6, "fatol": 1e-12})
    within = next((i + 1 for i, v in enumerate(np.minimum.accumulate(calls)) if v <= target * 1.001), None)
    return {"rollouts_to_within_0.1pct": within, "rollouts_to_stop": len(calls), "best": float(min(calls))}
