"""Gradients of few-parameter objectives by forward mode, with the reverse-mode interface.

Tuning differentiates a scalar cost (RMS acceleration over a rollout of 10⁴–10⁶ RK4 steps)
with respect to a handful of gains.  Reverse mode through ``lax.scan`` stores (or recomputes)
every step and runs a second, backward scan; forward mode carries ``n`` tangents through the
same forward scan, so its cost is the forward pass plus ``n`` tangent columns, and its memory does
not grow with the number of steps.  For the few gains a controller has it costs a fraction of reverse
mode (``results/bench.md`` has the latest measurement, ``docs/performance.md`` how it grows with
``n``).  Like any ``jax.custom_jvp``, ``f`` must not close over
values being differentiated by an outer transformation (pass them as arguments).

* :func:`value_and_grad_forward` — ``(value, gradient)`` of ``f(x, *args)`` w.r.t. ``x`` (any
  pytree of floating leaves), one forward pass with ``n = size(x)`` tangents.
* :func:`forward_mode` — ``f`` itself, whose derivative with respect to its first argument is
  computed that way whatever asks for it: ``jax.grad``/``jax.value_and_grad`` (so code that
  only takes a value function, as optax's line search does, gets forward-mode gradients),
  ``jax.jvp``, ``vmap`` and ``jit`` of them.  Derivatives w.r.t. the other arguments, when
  asked for, are ordinary forward-mode products.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.flatten_util import ravel_pytree

FORWARD_MAX_PARAMETERS = 16
"""Above this many parameters the tuner's ``gradient="auto"`` uses reverse mode (the measurements
behind the choice: ``docs/performance.md``, "Forward or reverse mode")."""


def _scalar(y, name: str):
    if jnp.shape(y) != () or not jnp.issubdtype(jnp.result_type(y), jnp.floating):
        raise ValueError(f"{name} must return a real scalar to be differentiated, got shape {jnp.shape(y)} "
                         f"and dtype {jnp.result_type(y)}")
    return y


def value_and_grad_forward(f: Callable) -> Callable:
    """``g(x, *args) -> (f(x, *args), ∇ₓf)`` by forward mode: one evaluation of ``f`` carrying one
    tangent per element of ``x`` (a pytree of floating arrays; the gradient has its structure).

    The primal is computed once (the tangents are a vmapped batch beside it); cost grows with the
    number of parameters, memory does not grow with the length of a scan inside ``f``."""

    @functools.wraps(f)
    def g(x, *args):
        bad = [jnp.result_type(leaf) for leaf in jax.tree_util.tree_leaves(x)
               if not jnp.issubdtype(jnp.result_type(leaf), jnp.floating)]
        if bad:
            raise ValueError(f"the differentiated argument must have floating leaves only, got dtype {bad[0]}")
        flat, unravel = ravel_pytree(x)

        def both(v):
            y = _scalar(f(unravel(v), *args), getattr(f, "__name__", "f"))
            return y, y

        grad, value = jax.jacfwd(both, has_aux=True)(flat)
        return value, unravel(grad)

    return g


def _instantiate(tangent, primal):
    """A dense tangent for ``primal`` where ``tangent`` is a symbolic zero (float0 for integer leaves)."""
    if not isinstance(tangent, SymbolicZero):
        return tangent
    if jnp.issubdtype(jnp.result_type(primal), jnp.inexact):
        return jnp.zeros(jnp.shape(primal), jnp.result_type(primal))
    return np.zeros(jnp.shape(primal), dtype=jax.dtypes.float0)


def forward_mode(f: Callable) -> Callable:
    """``f(x, *args)`` (a real scalar) with every derivative w.r.t. ``x`` computed by forward mode.

    The returned function has ``f``'s values and signature (positional or keyword arguments).  Its
    JVP rule evaluates ``f`` once with ``size(x)`` tangents and returns ``∇ₓf · ẋ``; reverse mode
    transposes that product, so ``jax.value_and_grad`` of it costs one forward pass with tangents
    and stores nothing per step.  Tangents of the other arguments (when they are differentiated
    too) add the ordinary JVP of ``f`` in them."""
    fwd = value_and_grad_forward(f)
    wrapped = jax.custom_jvp(f)

    def rule(primals, tangents):
        x, *args = primals
        tx, *targs = tangents
        value, grad = fwd(x, *args)
        out = jnp.zeros_like(value)
        leaves_x = jax.tree_util.tree_leaves(tx, is_leaf=lambda t: isinstance(t, SymbolicZero))
        if not all(isinstance(t, SymbolicZero) for t in leaves_x):
            dense = jax.tree_util.tree_map(_instantiate, tx, x, is_leaf=lambda t: isinstance(t, SymbolicZero))
            out = out + jnp.vdot(ravel_pytree(grad)[0], ravel_pytree(dense)[0]).astype(value.dtype)
        leaves_a = jax.tree_util.tree_leaves(targs, is_leaf=lambda t: isinstance(t, SymbolicZero))
        if not all(isinstance(t, SymbolicZero) for t in leaves_a):
            dense = jax.tree_util.tree_map(_instantiate, list(targs), list(args),
                                           is_leaf=lambda t: isinstance(t, SymbolicZero))
            _, t_args = jax.jvp(lambda *a: f(x, *a), tuple(args), tuple(dense))
            out = out + t_args
        return value, out

    wrapped.defjvp(rule, symbolic_zeros=True)
    return wrapped
