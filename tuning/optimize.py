"""The optimisation loop: optax L-BFGS (zoom line search) or Adam, one jit-compiled step.

The step is a pure function ``LoopState -> LoopState`` of the tuning problem's traced
data, compiled once per problem *structure* (``jax.jit`` with the structure and the
method static) and driven by a host loop (:mod:`tuning.loop`) that logs, reports progress
and stops:

* ``lbfgs``: ``scale_by_lbfgs → −1 → clip_by_global_norm → scale_by_zoom_linesearch``;
  the line search evaluates the cost and its gradient (each evaluation is one rollout
  per entry, carrying one tangent per coordinate in forward mode: ``Method.gradient``)
  until the strong Wolfe conditions hold, treating a non-finite value as outside the
  domain and shrinking the step.  For the few-parameter deterministic problems here it
  converges in a few tens of evaluations.  The step calls each evaluation back
  (:func:`evaluated_cost`), so the rollout is compiled once, apart from the step.
* ``adam``: ``clip_by_global_norm → scale_by_adam → cosine-decayed learning rate``, one
  evaluation per step; for noisy or many-entry problems.

Safeguards, in the step itself: a step whose cost or gradient is not finite (or, for
L-BFGS, that increases the cost) is rejected — the iterate is kept, the L-BFGS memory is
reset, Adam's step multiplier halved — so no NaN ever reaches the result.  The first
call of the step evaluates the start point (a zero gradient gives a zero step);
:func:`tuning.loop.run` backs the gains off by factors of 2 (towards the passive system, which is
stable) while the start's cost is not finite.
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from vbi_jax.derivatives import value_and_grad_forward
from vbi_jax.validate import check_int, check_nonnegative, check_positive

from . import problem

METHODS = ("lbfgs", "adam")
GRADIENTS = ("forward", "reverse")


class Optimizer(NamedTuple):
    """The optimiser :func:`tuning.tune` runs.

    ``method``: ``"lbfgs"`` (zoom line search; deterministic few-parameter problems) or ``"adam"``
    (cosine-decayed ``learning_rate`` in log-gain units); ``max_steps``: iterations (1 … 100 000);
    ``rtol``: stop when an accepted step improves the cost by less than this fraction (≥ 0);
    ``gradient``: ``"forward"`` (forward mode: one rollout carrying a tangent per tuned coordinate,
    memory independent of the rollout's length), ``"reverse"`` (its cost does not grow with the number
    of coordinates) or ``"auto"``: forward up to :data:`vbi_jax.derivatives.FORWARD_MAX_PARAMETERS`
    coordinates.  Both give the same gradient to rounding.  ``memory``: the correction pairs L-BFGS keeps
    (1 … 1000); ``max_norm``: the global-norm clip of L-BFGS's search direction (its line search's first
    trial step, which it may lengthen) or of Adam's gradient (> 0), in the coordinates (log units for
    gains, where 2 is a factor e²; for a matrix's entries, fractions of their start: :mod:`tuning.gains`)."""

    method: str = "lbfgs"
    max_steps: int = 50
    rtol: float = 1e-4
    learning_rate: float = 0.1
    gradient: str = "auto"
    memory: int = 10
    max_norm: float = 2.0

    def resolved(self, n_coordinates: int, forward_max: int) -> "Optimizer":
        """``self`` validated (``ValueError`` by name), ``gradient="auto"`` resolved for ``n_coordinates``."""
        if self.method not in METHODS:
            raise ValueError(f"Optimizer.method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.gradient not in ("auto",) + GRADIENTS:
            raise ValueError(f"Optimizer.gradient must be one of auto, {', '.join(GRADIENTS)}, got {self.gradient!r}")
        max_steps = check_int("Optimizer.max_steps", self.max_steps, lower=1, upper=100_000)
        check_nonnegative("Optimizer.rtol", self.rtol)
        check_positive("Optimizer.learning_rate", self.learning_rate)
        memory = check_int("Optimizer.memory", self.memory, lower=1, upper=1000)
        check_positive("Optimizer.max_norm", self.max_norm)
        gradient = self.gradient
        if gradient == "auto":
            gradient = "forward" if n_coordinates <= forward_max else "reverse"
        return self._replace(max_steps=max_steps, rtol=float(self.rtol), learning_rate=float(self.learning_rate),
                             gradient=gradient, memory=memory, max_norm=float(self.max_norm))

    def method_settings(self) -> "Method":
        """The compiled step's static :class:`Method`.  Settings the chosen method does not use stay at
        their defaults, so that they do not force a recompilation (L-BFGS runs of any length share one
        compiled step)."""
        if self.method == "adam":
            return Method(name="adam", gradient=self.gradient, learning_rate=self.learning_rate,
                          decay_steps=self.max_steps, max_norm=self.max_norm)
        return Method(name=self.method, gradient=self.gradient, max_norm=self.max_norm, memory=self.memory)


class Method(NamedTuple):
    """The compiled step's static settings (from :meth:`Optimizer.method_settings`).  ``learning_rate``: Adam's initial step in log-gain units (0.1 ≈ 10 %
    per step), cosine-decayed to ``final_fraction`` of it over ``decay_steps``; ``max_norm``: the
    global-norm clip (of the gradient for Adam, of the search direction for L-BFGS, in log units);
    ``memory``: L-BFGS memory; ``max_linesearch``: evaluations per L-BFGS line search; ``gradient``:
    ``"forward"`` (the cost's gradient by forward mode, :func:`vbi_jax.derivatives.value_and_grad_forward`:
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


def value_and_grad(theta, data: problem.Data, *, structure: problem.Structure, gradient: str):
    """The log-cost :func:`tuning.problem.cost` at ``theta`` (n,) and its gradient (n,), by forward
    (``gradient="forward"``) or reverse mode.  Forward mode takes both from one forward pass with a
    tangent per coordinate (:func:`vbi_jax.derivatives.value_and_grad_forward`) rather than reverse
    mode over :func:`~vbi_jax.derivatives.forward_mode`'s rule, the same arithmetic (equal to rounding),
    whose linearisation partially evaluates the whole forward-mode rollout while tracing it."""
    def cost(th, d):
        return problem.cost(th, d, structure)

    return (value_and_grad_forward if gradient == "forward" else jax.value_and_grad)(cost)(theta, data)


compiled_value_and_grad = jax.jit(value_and_grad, static_argnames=("structure", "gradient"))


def batched_value_and_grad(theta, data: problem.Data, *, structure: problem.Structure, gradient: str):
    """:func:`value_and_grad` vmapped over a leading batch axis of ``theta`` and ``data``."""
    return jax.vmap(partial(value_and_grad, structure=structure, gradient=gradient))(theta, data)


compiled_batched_value_and_grad = jax.jit(batched_value_and_grad, static_argnames=("structure", "gradient"))


def evaluated_cost(structure: problem.Structure, gradient: str):
    """The log-cost as a differentiable function ``f(theta, data)`` whose value and gradient come from
    :data:`compiled_value_and_grad`, called back from the compiled step (``jax.pure_callback``).

    The zoom line search evaluates its value function in both branches of a ``cond``, and XLA inlines
    both: with the cost traced into the step, the step's program held two copies of the rollout
    (``docs/performance.md`` has what that cost).  Called back, the rollout is compiled once, by itself
    (and stored in the persistent cache, which a program with a callback is not: the step, now only the
    line search's arithmetic on the gains, is compiled again in each process).  Under ``vmap`` (a batch
    of problems: ``theta`` (B, n)) the callback receives the batch and evaluates it as one vmapped
    rollout.  Only the derivative w.r.t. ``theta`` is defined (the step differentiates nothing else)."""
    def host(theta, data):
        fn = compiled_batched_value_and_grad if np.ndim(theta) == 2 else compiled_value_and_grad
        value, grad = fn(theta, data, structure=structure, gradient=gradient)
        return np.asarray(value), np.asarray(grad)

    def both(theta, data):
        shapes = (jax.ShapeDtypeStruct(theta.shape[:-1], theta.dtype), jax.ShapeDtypeStruct(theta.shape, theta.dtype))
        return jax.pure_callback(host, shapes, theta, data, vmap_method="broadcast_all")

    @jax.custom_jvp
    def f(theta, data):
        return both(theta, data)[0]

    @f.defjvp
    def f_jvp(primals, tangents):
        value, grad = both(*primals)
        return value, jnp.sum(grad * tangents[0], axis=-1)

    return f


def _finite(value, grad):
    return jnp.isfinite(value) & jnp.all(jnp.isfinite(grad))


def step(state: LoopState, data: problem.Data, active, *, structure: problem.Structure, method: Method) -> LoopState:
    """One optimiser iteration (no-op where ``active`` is false).  Pure; see the module docstring."""
    if method.gradient not in GRADIENTS:
        raise ValueError(f"Method.gradient must be one of {', '.join(GRADIENTS)}, got {method.gradient!r}")
    opt = transformation(method)

    if method.name == "lbfgs":
        updates, opt_state = opt.update(state.grad, state.opt_state, state.theta, value=state.value,
                                        grad=state.grad, value_fn=evaluated_cost(structure, method.gradient),
                                        data=data)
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
        value, grad = value_and_grad(theta, data, structure=structure, gradient=method.gradient)
        n_evals = 1
        ok = _finite(value, grad)
        opt_state = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), opt_state, state.opt_state)
        step_scale = jnp.where(ok, jnp.minimum(1.0, state.step_scale * 1.25), state.step_scale * 0.5)
    new = LoopState(theta=jnp.where(ok, theta, state.theta), value=jnp.where(ok, value, state.value),
                    grad=jnp.where(ok, grad, state.grad), opt_state=opt_state, step_scale=step_scale,
                    evaluations=state.evaluations + jnp.asarray(n_evals, jnp.int32), accepted=ok)
    return strong(jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), new, state))


compiled_step = jax.jit(step, static_argnames=("structure", "method"))


def batched_step(state: LoopState, data: problem.Data, active, *, structure: problem.Structure,
                 method: Method) -> LoopState:
    """:func:`step` vmapped over a leading batch axis of ``state``, ``data`` and ``active``."""
    return jax.vmap(partial(step, structure=structure, method=method))(state, data, active)


compiled_batched_step = jax.jit(batched_step, static_argnames=("structure", "method"))


def strong(tree):
    """``tree`` with every array leaf strongly typed (same dtype, weak type dropped)."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)), tree)


def tree_where(mask, a, b):
    """``a`` where ``mask`` (B,) else ``b``, leaf by leaf (the mask broadcast over trailing axes)."""
    def pick(x, y):
        m = jnp.reshape(mask, mask.shape + (1,) * (jnp.ndim(x) - mask.ndim))
        return jnp.where(m, x, y)
    return jax.tree_util.tree_map(pick, a, b)
