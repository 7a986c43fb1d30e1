"""What bounds the figures on this backend, and what the gradients cost in memory.

* kernels per RK4 step in the compiled time loop (from its optimised HLO, :mod:`vbi_app.bench.hlo`)
  times the measured cost of one kernel launch: the part of a step spent dispatching kernels, however
  little arithmetic they do (the numba floor runs a whole step as one compiled function);
* the vmapped rollout's cost per speed-step against the batch size;
* compiled memory (XLA's memory analysis, nothing run) of value_and_grad, and of the tuner's own cost.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

import vbi_jax as vj
from vbi_jax import controllers as ctl
from vbi_jax.derivatives import value_and_grad_forward
from vbi_jax.params import paper_bogie, paper_bridge
from vbi_jax.pytree import replace

from .case import DT, N_MODES, SPEED, STEPS
from .hlo import kernels_per_step, loop_kernels
from .sections import gain_loss, tuner_cost
from .timing import interleaved, per_step, stats


def dispatch_calibration(repeats: int, steps: int = 20_000) -> dict:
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
    """Kernels per step of the blocked and the flat time loop, the runtime's cost per kernel, and the
    vmapped rollout's cost per speed-step at several batch sizes (same steps, no length groups)."""
    veh, br, c = paper_bogie(), paper_bridge(), ctl.paper_pid()
    crossing = vj.plan(veh, br, c, speed=SPEED, run=vj.Run(dt=DT, duration=STEPS * DT, n_modes=N_MODES))
    layouts = {"blocked": vj.Executor(), "flat": vj.Executor(block=1)}  # simulate's, and the sweeps' and tuner's
    compiled = {k: jax.jit(lambda e=e: vj.rollout(crossing, vj.History(), e).body_acc).lower().compile()
                for k, e in layouts.items()}
    loops = {k: loop_kernels(f.as_text()) for k, f in compiled.items()}
    calib = dispatch_calibration(repeats)
    times = interleaved({k: (lambda f=f: f()) for k, f in compiled.items()}, repeats)
    out: dict[str, Any] = {"unroll": vj.Executor().unroll, "loop": loops["blocked"], "flat_loop": loops["flat"],
                           "kernels_per_step": kernels_per_step(loops["blocked"], STEPS),
                           "flat_kernels_per_step": kernels_per_step(loops["flat"], STEPS),
                           "us_per_step": {k: per_step(v, STEPS) for k, v in times.items()},
                           "calibration": calib}
    # the runtime's cost of the flat loop's kernels at the calibrated concurrent rate, per step
    out["dispatch_us_per_step"] = out["flat_kernels_per_step"] * calib["ns_per_kernel"] * 1e-3
    out["sequential_ns_per_kernel"] = calib["3"]["ns_per_iteration"] / max(1, calib["3"]["kernels"])
    steps = 10_000
    short = vj.plan(veh, br, c, speed=SPEED, run=vj.Run(dt=DT, duration=steps * DT, n_modes=N_MODES))

    def one(v):
        return vj.rollout(replace(short, speed=v), vj.History(), vj.Executor(block=1)).body_acc

    batched = jax.jit(jax.vmap(one))
    out["batch_us_per_speed_step"] = {}
    for b in batches:
        speeds = jnp.linspace(50.0, 150.0, b)
        jax.block_until_ready(batched(speeds))
        out["batch_us_per_speed_step"][str(b)] = stats(lambda: batched(speeds), max(1, repeats - 2))["min"] * 1e6 / (
            steps * b)
    return out


def _compiled_gb(fn, args) -> dict:
    try:
        m = jax.jit(fn).lower(*args).compile().memory_analysis()
        total = m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes
        return {"temp_bytes": int(m.temp_size_in_bytes), "total_gb": total / 1e9}
    except Exception as exc:  # noqa: BLE001  (an allocation the backend refuses is a result too)
        return {"error": f"{type(exc).__name__}: {str(exc)[:200]}"}


def memory_section(sizes) -> dict:
    """Compiled memory from XLA's memory analysis (nothing is run): value_and_grad of the RMS body
    acceleration w.r.t. the PID gains through the whole trajectory (the history kept, as ``simulate``
    returns it) by reverse mode with the scan body rematerialised (the default) and without, and by
    forward mode; and the tuner's own cost (its metrics reduced inside the loop) by forward mode."""
    out = {}
    for key, remat, fwd in (("rematerialised", True, False), ("stored", False, False), ("forward", True, True)):
        rows = {}
        for steps in sizes:
            loss, gains = gain_loss(steps, vj.Executor(block=1, remat=remat))
            rows[str(steps)] = _compiled_gb(value_and_grad_forward(loss) if fwd else jax.value_and_grad(loss), (gains,))
        out[key] = rows
    out["tuner"] = {}
    for steps in sizes:
        cost, theta = tuner_cost(steps)
        out["tuner"][str(steps)] = _compiled_gb(value_and_grad_forward(cost), (theta,))
    return out
