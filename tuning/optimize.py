"""The optimisation loop: optax L-BFGS (zoom line search) or Adam, one jit-compiled step.

The step is a pure function ``LoopState -> LoopState`` of the tuning problem's traced
data, compiled once per problem *structure* (``jax.jit`` with the structure and the
method static) and driven by a host loop that logs, reports progress and stops:

* ``lbfgs``: ``scale_by_lbfgs → −1 → clip_by_global_norm → scale_by_zoom_linesearch``;
  the line search evaluates the cost and its gradient (each evaluation is one rollout
  per entry, carrying one tangent per coordinate in forward mode: ``Method.gradient``)
  until the strong Wolfe conditions hold, treating a non-finite value as outside the
  domain and shrinking the step.  For the few-parameter deterministic problems here it
  converges in a few tens of evaluations.
* ``adam``: ``clip_by_global_norm → scale_by_adam → cosine-decayed learning rate``, one
  evaluation per step; for noisy or many-entry problems.

Safeguards, in the step itself: a step whose cost or gradient is not finite (or, for
L-BFGS, that increases the cost) is rejected — the iterate is kept, the L-BFGS memory is
reset, Adam's step multiplier halved — so no NaN ever reaches the result.  The first
call of the step evaluates the start point (a zero gradient gives a zero step);
:func:`run` backs the gains off by factors of 2 (towards the passive system, which is
stable) while the start's cost is not finite.
"""

from __future__ import annotations

import math
import os
import sys
import time
from functools import partial
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from vbi_jax.derivatives import forward_mode

from . import problem

METHODS = ("lbfgs", "adam")
GRADIENTS = ("forward", "reverse")


class Method(NamedTuple):
    """Static optimiser settings.  ``learning_rate``: Adam's initial step in log-gain units (0.1 ≈ 10 %
    per step), cosine-decayed to ``final_fraction`` of it over ``decay_steps``; ``max_norm``: the
    global-norm clip (of the gradient for Adam, of the search direction for L-BFGS, in log units);
    ``memory``: L-BFGS memory; ``max_linesearch``: evaluations per L-BFGS line search; ``gradient``:
    ``"forward"`` (the cost's gradient by forward mode, :func:`vbi_jax.derivatives.forward_mode`:
    one rollout carrying a tangent per coordinate, memory independent of its length) or
    ``"reverse"`` (reverse mode through the rollout; for many coordinates)."""

    name: str = "lbfgs"
    gradient: str = "forward"
    learning_rate: float = 0.1
    decay_steps: int = 200
    final_fraction: float = 0.1
    max_norm: float = 2.0
    memory: int = 10
    max_linesearch: int = 16


def transformation(method: Method) -> optax.GradientTransformationExtraArgs:
    if method.name == "lbfgs":
        return optax.chain(
            optax.scale_by_lbfgs(memory_size=method.memory),
            optax.scale(-1.0),
            optax.clip_by_global_norm(method.max_norm),
            optax.scale_by_zoom_linesearch(max_linesearch_steps=method.max_linesearch,
                                           initial_guess_strategy="one"),
        )
    schedule = optax.cosine_decay_schedule(method.learning_rate, max(1, method.decay_steps),
                                           alpha=method.final_fraction)
    return optax.chain(optax.clip_by_global_norm(method.max_norm), optax.adam(schedule))


class LoopState(NamedTuple):
    """``theta`` coordinates, ``value``/``grad`` of the log-cost there, the optax state, Adam's step
    multiplier ``step_scale``, ``evaluations`` so far and whether the last step was ``accepted``."""

    theta: Any
    value: Any
    grad: Any
    opt_state: Any
    step_scale: Any
    evaluations: Any
    accepted: Any


def init_state(method: Method, theta) -> LoopState:
    theta = jnp.asarray(theta, dtype=float)
    return LoopState(theta=theta, value=jnp.asarray(jnp.inf), grad=jnp.zeros_like(theta),
                     opt_state=transformation(method).init(theta), step_scale=jnp.asarray(1.0),
                     evaluations=jnp.asarray(0, jnp.int32), accepted=jnp.asarray(False))


def reset(method: Method, state: LoopState) -> LoopState:
    """A fresh optimiser state at the current iterate (the evaluation count kept)."""
    return state._replace(opt_state=transformation(method).init(state.theta))


def _finite(value, grad):
    return jnp.isfinite(value) & jnp.all(jnp.isfinite(grad))


def step(state: LoopState, data: problem.Data, active, *, structure: problem.Structure, method: Method) -> LoopState:
    """One optimiser iteration (no-op where ``active`` is false).  Pure; see the module docstring."""
    if method.gradient not in GRADIENTS:
        raise ValueError(f"Method.gradient must be one of {', '.join(GRADIENTS)}, got {method.gradient!r}")
    opt = transformation(method)
    # The zoom line search calls the cost in two branches of a cond; a jitted cost is lowered once
    # and called from both (the rollout would otherwise be traced, lowered and compiled twice).
    def cost(theta, data):
        return problem.cost(theta, data, structure)

    fn = jax.jit(forward_mode(cost) if method.gradient == "forward" else cost)

    if method.name == "lbfgs":
        updates, opt_state = opt.update(state.grad, state.opt_state, state.theta, value=state.value,
                                        grad=state.grad, value_fn=fn, data=data)
        theta = state.theta + updates
        value = optax.tree.get(opt_state, "value")
        grad = optax.tree.get(opt_state, "grad")
        n_evals = optax.tree.get(opt_state, "info").num_linesearch_steps
        ok = _finite(value, grad) & ((value <= state.value) | ~jnp.isfinite(state.value))
        fresh = opt.init(state.theta)
        opt_state = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), opt_state, fresh)
        step_scale = state.step_scale
    else:
        updates, opt_state = opt.update(state.grad, state.opt_state, state.theta)
        theta = state.theta + state.step_scale * updates
        value, grad = jax.value_and_grad(fn)(theta, data)
        n_evals = 1
        ok = _finite(value, grad)
        opt_state = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), opt_state, state.opt_state)
        step_scale = jnp.where(ok, jnp.minimum(1.0, state.step_scale * 1.25), state.step_scale * 0.5)
    new = LoopState(theta=jnp.where(ok, theta, state.theta), value=jnp.where(ok, value, state.value),
                    grad=jnp.where(ok, grad, state.grad), opt_state=opt_state, step_scale=step_scale,
                    evaluations=state.evaluations + jnp.asarray(n_evals, jnp.int32), accepted=ok)
    return strong(jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), new, state))


_step = jax.jit(step, static_argnames=("structure", "method"))
def batched_step(state: LoopState, data: problem.Data, active, *, structure: problem.Structure,
                 method: Method) -> LoopState:
    """:func:`step` vmapped over a leading batch axis of ``state``, ``data`` and ``active``."""
    return jax.vmap(partial(step, structure=structure, method=method))(state, data, active)


_batched_step = jax.jit(batched_step, static_argnames=("structure", "method"))


class Outcome(NamedTuple):
    """What :func:`run` returns (leading axis B for a batch of problems).

    ``theta``: the best accepted coordinates; ``value``: their cost in the problem's units;
    ``history``: per iteration ``cost`` (B,), ``grad_norm`` (of the log-cost),
    ``theta`` (B, n), ``evaluations`` (cumulative), ``accepted``; ``status`` per member:
    ``"converged"``, ``"max_steps"`` or ``"stalled"``; ``backoffs``: gain halvings needed
    to make the start finite; ``wall_time`` [s]; ``compile_time`` [s] of the first step call.
    """

    theta: np.ndarray
    value: np.ndarray
    history: dict
    status: list
    backoffs: np.ndarray
    wall_time: float
    compile_time: float


def strong(tree):
    """``tree`` with every array leaf strongly typed (same dtype, weak type dropped)."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)), tree)


def _tree_where(mask, a, b):
    def pick(x, y):
        m = jnp.reshape(mask, mask.shape + (1,) * (jnp.ndim(x) - mask.ndim))
        return jnp.where(m, x, y)
    return jax.tree_util.tree_map(pick, a, b)


CHECKPOINT_VERSION = 1


def save_checkpoint(path, signature: str, iteration: int, state: LoopState, hist: dict, loop: dict) -> None:
    """The host loop's complete state after ``iteration``, atomically, as one ``.npz`` (no pickles):
    the jitted step's state leaves, the history so far and the stopping bookkeeping."""
    from vbi_jax import io

    arrays = {f"state_{i}": np.asarray(leaf) for i, leaf in enumerate(jax.tree_util.tree_leaves(state))}
    arrays.update({f"hist_{k}": np.stack(v) for k, v in hist.items()})
    arrays.update({f"loop_{k}": np.asarray(v) for k, v in loop.items()})
    io.write_npz(path, version=CHECKPOINT_VERSION, signature=np.asarray(signature), iteration=iteration, **arrays)


def load_checkpoint(path, signature: str, template: LoopState):
    """``(iteration, state, hist, loop)`` from :func:`save_checkpoint`'s file; ``ValueError`` if it was
    written for another problem or is not a checkpoint."""
    from vbi_jax import io

    try:
        data = io.read_npz(path)
    except (OSError, ValueError, EOFError) as exc:
        raise ValueError(f"checkpoint {str(path)!r} cannot be read: {exc}") from None
    if int(data.get("version", -1)) != CHECKPOINT_VERSION or "signature" not in data:
        raise ValueError(f"checkpoint {str(path)!r} is not a vbi-jax tuning checkpoint (version {CHECKPOINT_VERSION})")
    if str(data["signature"]) != signature:
        raise ValueError(f"checkpoint {str(path)!r} was written for a different tuning problem (settings or start "
                         "gains differ); remove it or run without resume")
    leaves, treedef = jax.tree_util.tree_flatten(template)
    restored = []
    for i, leaf in enumerate(leaves):
        saved = data[f"state_{i}"]
        if saved.shape != np.shape(leaf):
            raise ValueError(f"checkpoint {str(path)!r}: optimiser state leaf {i} has shape {saved.shape}, "
                             f"expected {np.shape(leaf)}")
        restored.append(jnp.asarray(saved, dtype=jnp.result_type(leaf)))
    hist = {k[5:]: list(v) for k, v in data.items() if k.startswith("hist_")}
    loop = {k[5:]: v for k, v in data.items() if k.startswith("loop_")}
    return int(data["iteration"]), jax.tree_util.tree_unflatten(treedef, restored), hist, loop


def run(theta0, data: problem.Data, structure: problem.Structure, method: Method, *, max_steps: int,
        rtol: float, gtol: float = 1e-9, patience: int = 1, max_backoff: int = 40, max_rejections: int = 8,
        batched: bool = False, callback: Callable | None = None, checkpoint=None, checkpoint_every: int = 1,
        resume: bool = False, signature: str = "") -> Outcome:
    """Minimise the problem's cost from ``theta0`` ((n,), or (B, n) with ``batched`` and ``data``'s
    leaves stacked along a leading B axis).  Stops a member when the relative improvement of an
    accepted step stays below ``rtol`` for ``patience`` steps, its gradient norm falls below ``gtol``
    (of the log-cost), ``max_rejections`` steps in a row are rejected, or after ``max_steps``.
    ``callback(iteration, cost (B,), theta (B, n), evaluations (B,))`` is called after every step.

    ``checkpoint``: a path; the loop's whole state is written there (atomically) after the start and
    every ``checkpoint_every`` iterations and at the end.  ``resume``: continue from that file if it
    exists (it must carry the same ``signature``, a description of the problem): the step is a pure
    function of the saved state, so the resumed run takes exactly the iterations the uninterrupted
    one would have."""
    start = time.perf_counter()
    theta0 = jnp.asarray(theta0, dtype=float)
    fn = _batched_step if batched else _step
    make = jax.vmap(lambda th: init_state(method, th)) if batched else (lambda th: init_state(method, th))
    size = theta0.shape[0] if batched else 1

    def call(state, data, active):
        # Strongly typed inputs every time: a weakly typed leaf (a Python scalar turned array) in one
        # call and a strong one in the next would compile the step twice.
        return fn(strong(state), strong(data), jnp.asarray(active if batched else active[0], bool),
                  structure=structure, method=method)

    def col(x):
        return np.asarray(x).reshape(size, *np.shape(x)[1 if batched else 0:])

    if resume and checkpoint is not None and os.path.exists(checkpoint):
        done, state, hist, loop = load_checkpoint(checkpoint, signature, strong(make(theta0)))
        return _loop(state, data, call, col, method, size, max_steps, rtol, gtol, patience, max_rejections, callback,
                     start, 0.0, hist, loop, done, checkpoint, checkpoint_every, signature)

    # The start: evaluate (a zero gradient makes the first step a pure evaluation), backing off
    # non-finite members towards smaller gains.
    theta = theta0
    backoffs = np.zeros(size, int)
    all_active = np.ones(size, bool)
    state = call(make(theta), data, all_active)
    jax.block_until_ready(state.value)
    compile_time = time.perf_counter() - start
    evaluations = col(state.evaluations).copy()
    while True:
        bad = ~np.isfinite(col(state.value))
        if not bad.any() or backoffs.max() >= max_backoff:
            break
        shift = jnp.asarray(np.where(bad, math.log(2.0), 0.0))
        theta = state.theta - (shift[:, None] if batched else shift[0])
        backoffs += bad
        fresh = call(make(theta), data, bad)
        evaluations += col(fresh.evaluations)
        state = _tree_where(jnp.asarray(bad if batched else bad[0]), fresh, state)
    if not np.all(np.isfinite(col(state.value))):
        raise FloatingPointError(f"the cost is not finite at the start even after {max_backoff} halvings of "
                                 f"the gains; check the model and the controller")
    state = state._replace(opt_state=(jax.vmap(lambda th: init_state(method, th).opt_state)(state.theta)
                                      if batched else init_state(method, state.theta).opt_state),
                           evaluations=jnp.asarray(evaluations if batched else evaluations[0], jnp.int32))

    hist = {"cost": [np.exp(col(state.value))], "grad_norm": [np.linalg.norm(col(state.grad), axis=-1)],
            "theta": [col(state.theta)], "evaluations": [evaluations.copy()], "accepted": [np.ones(size, bool)]}
    best_theta, best_value = col(state.theta).copy(), col(state.value).copy()
    loop = {"best_theta": best_theta, "best_value": best_value, "status": np.asarray(["max_steps"] * size),
            "active": np.ones(size, bool), "calm": np.zeros(size, int), "rejected": np.zeros(size, int),
            "prev": best_value.copy(), "backoffs": backoffs, "compile_time": np.asarray(compile_time)}
    if callback:
        callback(0, np.exp(best_value), best_theta, evaluations)
    if checkpoint is not None:
        save_checkpoint(checkpoint, signature, 0, state, hist, loop)
    return _loop(state, data, call, col, method, size, max_steps, rtol, gtol, patience, max_rejections, callback,
                 start, compile_time, hist, loop, 0, checkpoint, checkpoint_every, signature)


def _loop(state, data, call, col, method, size, max_steps, rtol, gtol, patience, max_rejections, callback, start,
          compile_time, hist, loop, done, checkpoint, checkpoint_every, signature) -> Outcome:
    """The iterations after ``done`` (0: after the start), with the bookkeeping ``loop`` (see :func:`run`)."""
    best_theta, best_value = np.array(loop["best_theta"]), np.array(loop["best_value"])
    status = [str(x) for x in loop["status"]]
    active, calm, rejected = np.array(loop["active"]), np.array(loop["calm"]), np.array(loop["rejected"])
    prev, backoffs = np.array(loop["prev"]), np.array(loop["backoffs"])
    compile_time = compile_time or float(loop["compile_time"])
    hist = {k: list(v) for k, v in hist.items()}

    def snapshot():
        return {"best_theta": best_theta, "best_value": best_value, "status": np.asarray(status), "active": active,
                "calm": calm, "rejected": rejected, "prev": prev, "backoffs": backoffs,
                "compile_time": np.asarray(compile_time)}

    for it in range(done + 1, max_steps + 1):
        if not active.any():
            break
        state = call(state, data, active)
        value, ok = col(state.value), col(state.accepted)
        gnorm = np.linalg.norm(col(state.grad), axis=-1)
        theta_now = col(state.theta)
        evaluations = col(state.evaluations)
        for i in np.flatnonzero(active):
            if ok[i]:
                rejected[i] = 0
                rel = -np.expm1(value[i] - prev[i])  # relative improvement of the cost (values are logs)
                calm[i] = calm[i] + 1 if rel < rtol else 0
                prev[i] = value[i]
                if value[i] < best_value[i]:
                    best_value[i], best_theta[i] = value[i], theta_now[i]
                if calm[i] >= patience or gnorm[i] < gtol:
                    status[i], active[i] = "converged", False
            else:
                rejected[i] += 1
                if rejected[i] >= max_rejections:
                    status[i], active[i] = "stalled", False
                elif method.name == "lbfgs" and rejected[i] >= 3:
                    status[i], active[i] = "converged", False  # no decrease along any direction tried
        hist["cost"].append(np.exp(value))
        hist["grad_norm"].append(gnorm)
        hist["theta"].append(theta_now)
        hist["evaluations"].append(evaluations.copy())
        hist["accepted"].append(ok.copy())
        if callback:
            callback(it, np.exp(value), theta_now, evaluations)
        if checkpoint is not None and (it % checkpoint_every == 0 or not active.any() or it == max_steps):
            save_checkpoint(checkpoint, signature, it, state, hist, snapshot())
    history = {k: np.stack(v) for k, v in hist.items()}
    return Outcome(theta=best_theta, value=np.exp(best_value), history=history, status=status,
                   backoffs=backoffs, wall_time=time.perf_counter() - start, compile_time=compile_time)


class Progress:
    """A one-line progress report on stderr: iteration, cost and gains (``\\r``-updated on a terminal)."""

    def __init__(self, names, units: str, values_of: Callable, enabled: bool = True, stream=None):
        self.names, self.units, self.values_of, self.enabled = names, units, values_of, enabled
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.tty = getattr(self.stream, "isatty", lambda: False)()

    def __call__(self, it, cost, theta, evaluations):
        if not self.enabled:
            return
        gains = self.values_of(theta[0])
        text = "  ".join(f"{n}={np.asarray(gains[n]).ravel()[0]:.4g}" for n in self.names)
        line = (f"tune it {it:3d}  cost {cost[0]:.6g} {self.units}  {text}  evals {int(evaluations[0])}  "
                f"{time.perf_counter() - self.start:.1f}s")
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def close(self):
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()
