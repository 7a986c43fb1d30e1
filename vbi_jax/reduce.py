"""What a rollout keeps: reducers, small ``(init, update, finalize)`` triples over blocks of samples.

The time loop (:func:`vbi_jax.rollout`) runs in chunks of steps.  After each chunk it hands the
chunk's samples, as a :class:`~vbi_jax.Trajectory`, to a *reducer*, which keeps what it needs and
drops the rest — so what a rollout costs in memory is what its reducer keeps:

* :class:`History`: every sample (the trajectory ``simulate`` returns; memory ∝ steps);
* :class:`vbi_jax.metrics.Metrics`: windowed peaks with their times, RMS and comfort-weighted RMS
  values (what ``sweep`` returns and what the tuner's objectives are; memory independent of steps);
* :class:`Both`: two reducers fed the same samples.

A reducer is a pytree dataclass, like the controllers: numeric settings (a window) are leaves, so a
batch of reducers vmaps with the batch of crossings; choices (which metrics) are static.  Its methods
are pure:

* ``init(ctx) -> state``;
* ``update(state, samples, valid, ctx) -> (state, out)``: ``samples`` a Trajectory of one chunk of
  samples, ``valid`` (chunk,) those that belong to the crossing (the rest pad a batch or the last
  chunk); ``out`` is stacked over the chunks (``lax.scan``'s ys);
* ``finalize(state, outs, status, ctx) -> result``: ``status`` the run's :class:`Status`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .actuator import NO_ACTUATOR, Actuator
from .pytree import pytree_dataclass
from .trajectory import NO_FAILURE, SERIES, Status, Trajectory


class Context(NamedTuple):
    """What a reducer knows of the run besides its samples: ``dt`` [s]; ``n_steps`` (static) the
    samples the loop produces; ``n_valid`` (int) those that belong to the crossing; ``actuator`` the
    controller's :class:`~vbi_jax.Actuator`; ``dtype`` of the floats; ``sample`` a Trajectory of one
    sample (its leaves arrays or ``jax.ShapeDtypeStruct``), whose shapes tell ``init`` how large each
    per-sample quantity is (:func:`jax.eval_shape` of a signal on it)."""

    dt: Any
    n_steps: int
    n_valid: Any
    actuator: Actuator
    dtype: Any
    sample: Trajectory


@pytree_dataclass
class History:
    """Keep every sample: the result is the crossing's :class:`~vbi_jax.Trajectory` (``n_steps``
    samples, its ``status`` and ``failed_step`` set)."""

    def init(self, ctx: Context):
        return ()

    def update(self, state, samples: Trajectory, valid, ctx: Context):
        return state, samples

    def finalize(self, state, chunks: Trajectory, status: Status, ctx: Context) -> Trajectory:
        bridge = jax.tree_util.tree_map(lambda a: a[0], chunks.bridge)

        def flat(a):
            return jnp.reshape(a, (a.shape[0] * a.shape[1],) + a.shape[2:])[:ctx.n_steps]

        series = {name: flat(getattr(chunks, name)) for name in SERIES}
        return Trajectory(**series, bridge=bridge, status=status.code, failed_step=status.failed_step())


@pytree_dataclass
class Both:
    """Two reducers fed the same samples; the result is the pair of their results."""

    first: Any
    second: Any

    def init(self, ctx: Context):
        return self.first.init(ctx), self.second.init(ctx)

    def update(self, state, samples: Trajectory, valid, ctx: Context):
        a, out_a = self.first.update(state[0], samples, valid, ctx)
        b, out_b = self.second.update(state[1], samples, valid, ctx)
        return (a, b), (out_a, out_b)

    def finalize(self, state, outs, status: Status, ctx: Context):
        return (self.first.finalize(state[0], outs[0], status, ctx),
                self.second.finalize(state[1], outs[1], status, ctx))


def reduce_trajectory(reducer, traj: Trajectory, actuator=None):
    """``reducer``'s result over a recorded trajectory, as if the rollout had handed it over as one
    chunk (every sample valid, the trajectory's own status); ``actuator`` the one it ran with (needed
    only by metrics of the force limit)."""
    n = traj.t.shape[0]
    sample = traj._replace(**{f: getattr(traj, f)[:1] for f in SERIES})
    ctx = Context(dt=traj.dt, n_steps=n, n_valid=n, actuator=NO_ACTUATOR if actuator is None else actuator,
                  dtype=traj.t.dtype, sample=sample)
    state, out = reducer.update(reducer.init(ctx), traj, jnp.ones((n,), bool), ctx)
    status = Status(jnp.asarray(traj.status, jnp.int32),
                    jnp.where(jnp.asarray(traj.failed_step) >= 0, traj.failed_step, NO_FAILURE).astype(jnp.int32))
    return reducer.finalize(state, jax.tree_util.tree_map(lambda a: a[None], out), status, ctx)
