"""``rollout``: one crossing's time loop — fixed-step RK4 in ``lax.scan`` — whose output a reducer chooses.

Per step ``k`` (time ``t_k = k·dt``): the controller reads the measured kinematics at ``t_k`` (every
``control_every``-th step), its demand is saturated at the actuator's force limit, and the force over
the step is held (zero-order hold) or follows the exact first-order-lag response
``U(h) = D + (U_k − D)·exp(−h/τ)`` (:mod:`vbi_jax.actuator`).  Sample ``k`` is the state at ``t_k``
and the accelerations evaluated there with that step's force.

The loop runs in chunks of steps.  Everything that depends on time but not on the state (the mode
shapes at the axles, the beam's inverse mass matrix) is tabulated for a chunk at once, outside the
loop, and the loop records only the state, the force and the demand per step; after each chunk the
records, with the tabulated geometry at each step's start, become a :class:`~vbi_jax.Trajectory` of that
chunk's samples (:func:`vbi_jax.trajectory.from_records`) that the *reducer* (:mod:`vbi_jax.reduce`)
keeps or reduces.  So ``rollout(crossing, History())`` is the
trajectory, ``rollout(crossing, Metrics(window=...))`` its windowed metrics in memory independent of
the number of steps, and the run's status comes with either.

How the loop is laid out is an :class:`Executor` (performance only; ``simulate``, ``sweep`` and the
tuner choose it by measurement).
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import controllers as ctl
from .admissible import first_invalid
from .bridge import ModalBridge
from .actuator import actuator_of
from .coupled import (actuator_extension, build_system, geometry_fast, observe, pack_geometry, point_acceleration,
                      unpack_geometry, vector_field)
from .integrate import rk4
from .pytree import pytree_dataclass, static_field
from .reduce import Context
from .sensors import chain as sensor_chain
from .sensors import sensors_of
from .trajectory import SERIES, Status, first_failure, from_records
from .validate import check_int

CHUNK_ELEMENTS = 1 << 22
"""Bound on one chunk's working set (elements: 32 MiB in float64, about a CPU's last-level cache): the
steps' geometry tabulated at once, and in a sweep (``vbi_jax.sweep``, which counts the whole batch) also
their records and every metric's samples, read again by each of the chunk's fused loops; a chunk that
outgrows the cache streams them from memory (``docs/performance.md``, "Sweeps")."""

SEQUENTIAL_BUFFER_BYTES = 512
"""XLA's CPU runtime runs a loop body on its cheap sequential executor when every buffer its kernels
touch is at most this many bytes (or the body has at most 8 kernels); otherwise on its concurrent
executor, at about 87 ns per kernel on this project's CPU against 5 ns (``vbi-jax bench``'s profile)."""


@dataclasses.dataclass(frozen=True)
class Executor:
    """How the time loop is laid out; results do not depend on it beyond rounding (hashable: a static
    argument, validated on construction).

    ``block``: steps per block of the loop, each block an inner ``scan`` whose buffers fit XLA CPU's
    sequential executor (:func:`block_size`); ``None`` chooses by size (2 for the paper case, 1.25×
    faster than a flat loop), 1 is one flat loop — the faster under ``vmap`` or forward-mode
    tangents, where the buffers outgrow that limit anyway.  ``unroll``: ``scan`` unroll of a flat loop.
    ``chunk``: at most this many steps tabulated at once (``None``: bounded by :data:`CHUNK_ELEMENTS`); the
    steps are spread evenly over the chunks this takes.  ``remat``:
    rematerialise each step in reverse mode (only the carry is stored per step); ``False`` stores every
    step's intermediates (a benchmarking choice)."""

    block: int | None = None
    unroll: int = 2
    chunk: int | None = None
    remat: bool = True

    def __post_init__(self) -> None:
        if self.block is not None:
            object.__setattr__(self, "block", check_int("Executor.block", self.block, lower=1, upper=64))
        object.__setattr__(self, "unroll", check_int("Executor.unroll", self.unroll, lower=1, upper=1024))
        if self.chunk is not None:
            object.__setattr__(self, "chunk", check_int("Executor.chunk", self.chunk, lower=1))
        if not isinstance(self.remat, bool):
            raise ValueError(f"Executor.remat must be True or False, got {self.remat!r}")

    def replace(self, **changes) -> "Executor":
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)


FLAT = Executor(block=1)
"""One flat loop: what vmapped sweeps and the tuner run."""


@pytree_dataclass
class Crossing:
    """One crossing, validated and planned (build it with :func:`vbi_jax.plan`): a pytree, so that a
    batch of crossings vmaps and every numeric leaf can be differentiated.

    ``vehicle`` (a Vehicle, Car or Train), ``bridge``, ``controller``; ``speed`` [m/s]; ``dt`` [s];
    ``initial_body`` ``(r0, ṙ0)`` each (n_b,) [m, rad, m/s, rad/s] from static equilibrium; ``track``
    the rail profile or None; ``approach`` [m] of rigid track before the span; ``control_every`` the
    control period in steps; ``n_valid`` the samples that belong to this crossing (fewer than
    ``n_steps`` in a batch padded to its longest entry; ``None``: all); ``n_run`` the steps the loop
    runs, a traced integer ≤ ``n_steps`` rounded up to whole chunks (``None``: ``n_steps``; the chunks
    after it are skipped, and ``History`` records zeros there), so that crossings of different lengths
    share one compiled loop; ``n_steps`` (static) the most steps the loop runs; ``n_modes`` (static)
    the beam modes."""

    vehicle: Any
    bridge: Any
    controller: Any
    speed: Any
    dt: Any
    initial_body: Any
    track: Any = None
    approach: Any = 0.0
    control_every: Any = 1
    n_valid: Any = None
    n_run: Any = None
    n_steps: int = static_field(default=1)
    n_modes: int = static_field(default=4)


def block_size(record_size: int, stage_size: int, itemsize: int) -> int:
    """Steps per block of the time loop: the largest power of two ≤ 4 for which the block's records
    (``record_size`` values per step) and each stage's table (``stage_size`` values per step: its
    geometry rows, and on the mid stage the sensors' inputs, :func:`step_tables`) fit in
    :data:`SEQUENTIAL_BUFFER_BYTES`; 1 (a flat loop) when even two do not."""
    k = 4
    while k > 1 and k * max(record_size, stage_size) * itemsize > SEQUENTIAL_BUFFER_BYTES:
        k //= 2
    return k


def stage_size(n_axles: int, n_modes: int, rail: bool, curvature: bool = False) -> int:
    """Values tabulated per RK4 stage and step: per axle the mode shapes, their slopes and the on-span flag
    (and the rail's height, slope and curvature on rough track; the shapes' curvatures on a ModalBridge),
    and the Woodbury weights (m × m) or the beam's inverse mass matrix (n × n), whichever
    :func:`vbi_jax.coupled.direct_inverse` chooses."""
    m = n_axles
    per_axle = 2 * n_modes + 1 + (3 if rail else 0) + (n_modes if curvature else 0)
    return m * per_axle + (m * m if m <= n_modes else n_modes**2)


def cast_floats(tree, dtype):
    """Every floating or signed-integer leaf of ``tree`` as ``dtype`` (integer gains such as ``kp=1`` become
    floats; unsigned integers, the sensors' noise seeds, stay)."""
    def cast(leaf):
        arr = jnp.asarray(leaf)
        floating = jnp.issubdtype(arr.dtype, jnp.floating) or jnp.issubdtype(arr.dtype, jnp.signedinteger)
        return arr.astype(dtype) if floating else arr
    return jax.tree_util.tree_map(cast, tree)


def _one_dtype(c: Crossing) -> Crossing:
    """``c`` with one floating dtype for every real leaf (a float32 leaf among float64 ones would break
    the scan carry); the step counts stay integers."""
    parts = (c.vehicle, c.bridge, c.controller, c.speed, c.dt, c.initial_body)
    dtype = jnp.result_type(*[x for x in jax.tree_util.tree_leaves(parts)
                              if jnp.issubdtype(jnp.result_type(x), jnp.floating)])
    vehicle, bridge, controller, speed, dt, initial_body, track, approach = cast_floats(
        parts + (c.track, c.approach), dtype)
    return Crossing(vehicle, bridge, controller, speed, dt, initial_body, track, approach, c.control_every,
                    c.n_steps if c.n_valid is None else c.n_valid, c.n_run, n_steps=c.n_steps, n_modes=c.n_modes)


class Loop(NamedTuple):
    """The time loop of a crossing, ready to run: ``carry0``; ``run_chunk(carry, index) -> (carry,
    (records (chunk, record_size), starts))`` with ``starts`` the packed geometry at each step's start
    (leaves (chunk, ...)); ``chunk`` steps per chunk and ``n_chunks`` of them; ``layout`` what the
    geometry rows carry (``unpack_geometry``'s keywords)."""

    carry0: Any
    run_chunk: Any
    chunk: int
    n_chunks: int
    record_size: int
    layout: dict


def loop_layout(executor: Executor, n_steps: int, per_stage: int, record_size: int, itemsize: int):
    """``(chunk, inner)``: steps per chunk (a whole number of blocks) and per block of the loop.  The
    chunks are as even as blocks allow: with the bound alone, 5000 steps under a 4854-step bound would be
    two chunks of 4854, and 4708 steps computed only to be dropped."""
    bound = executor.chunk if executor.chunk is not None else max(1, CHUNK_ELEMENTS // (2 * per_stage))
    bound = min(bound, n_steps)
    inner = block_size(record_size, per_stage, itemsize) if executor.block is None else executor.block
    chunk = -(-n_steps // -(-n_steps // bound))  # n_steps over the fewest chunks of at most ``bound`` steps
    return -(-chunk // inner) * inner, inner  # whole blocks: the few steps past n_steps are computed and dropped


def step_tables(rows, noise):
    """A chunk's per-step loop inputs as two tables: the mid-stage geometry ``rows`` (a pytree whose
    leaves are (chunk, 2, ...): the mid and end stages) flattened with the sensors' ``noise`` (chunk, E)
    after it, and the end-stage geometry; and ``split(mid_row, end_row) -> ([mid, end], noise_row)``,
    their inverse for one step.  Each loop level then slices one table per input (one kernel per table
    and iteration: the fewer, the more often a body stays within the sequential executor's 8 kernels,
    see :func:`block_size`)."""
    leaves, tree = jax.tree_util.tree_flatten(rows)
    shapes = [a.shape[2:] for a in leaves]
    cuts = np.cumsum([0] + [math.prod(sh) for sh in shapes])
    mid, end = (jnp.concatenate([a[:, i].reshape((a.shape[0], -1)) for a in leaves], axis=-1) for i in range(2))
    if noise is not None:
        mid = jnp.concatenate([mid, noise], axis=-1)

    def unflat(v):
        return jax.tree_util.tree_unflatten(tree, [v[a:b].reshape(sh) for a, b, sh in zip(cuts, cuts[1:], shapes)])

    def split(mid_row, end_row):
        return [unflat(mid_row), unflat(end_row)], None if noise is None else mid_row[cuts[-1]:]

    return mid, end, split


def step_starts(first, rows):
    """The packed geometry at each step's start (leaves (chunk, ...)): each step starts where the
    previous one ended, so it is the carried-in ``first`` row, then the end-stage ``rows`` (leaves
    (chunk, 2, ...): mid and end stage) one step on."""
    return jax.tree_util.tree_map(lambda f, r: jnp.concatenate([f[None], r[:-1, 1]]), first, rows)


def time_loop(c: Crossing, system, executor: Executor) -> Loop:
    """Lay out ``c``'s time loop (see the module docstring and :class:`Executor`)."""
    dt, dtype, n_modes, n_steps, plant = c.dt, jnp.result_type(c.dt), c.n_modes, c.n_steps, system.plant
    actuator, sensors = actuator_of(c.controller), sensors_of(c.controller)
    ctx = ctl.ControlContext(vehicle=c.vehicle, dt=dt * c.control_every, plant=plant)
    chain = None if sensors is None else sensor_chain(sensors, plant.n_actuators, dt)
    step_rk4 = rk4(vector_field(system), with_slope=chain is not None)
    m, nu, rail, curved = plant.n_axles, plant.n_actuators, c.track is not None, isinstance(c.bridge, ModalBridge)
    layout = dict(rail=rail, curvature=curved)  # what the rows carry (a ModalBridge's curvatures are tabulated)
    stage_offsets = jnp.stack([jnp.zeros((), dtype), 0.5 * dt, dt])

    # Time-only data at the stage instants of every step, vectorised over a chunk of steps, one packed
    # array per step (chunks bound its memory).  A step's last stage (t + dt) is the next step's first,
    # so only the mid and end stages are tabulated and the end row is carried into the next step.
    def stage_rows(t):
        rows = pack_geometry(jax.vmap(lambda tt: geometry_fast(system, tt))(t.reshape(-1)))
        return jax.tree_util.tree_map(lambda a: a.reshape(t.shape + a.shape[1:]), rows)

    record_size, n_inputs = system.n_state + 2 * nu, 0 if chain is None else chain.n_inputs  # sensors' inputs: mid rows
    chunk, inner = loop_layout(executor, n_steps, stage_size(m, n_modes, rail, curved) + n_inputs, record_size,
                               jnp.dtype(dtype).itemsize)

    n_act = actuator.pack(actuator.init(nu, dtype)).shape[0]

    def body(carry, inputs):
        row, noise = inputs
        x, aux, demand, cstate, start, k = carry
        act, sstate = aux[:n_act], aux[n_act:]  # the actuator's and the sensors' states: one buffer
        t = k.astype(dtype) * dt
        g0 = unpack_geometry(start, t, n_modes, **layout)
        g_mid, g_end = (unpack_geometry(row[i], t + stage_offsets[i + 1], n_modes, **layout) for i in range(2))
        kin = observe(system, x, g0)
        # the exact kinematics, or what the sensors measured up to the previous step (sensors.py)
        new_demand, new_cstate = c.controller.command(
            cstate, kin if chain is None else chain.measurement(chain.unpack(sstate)), ctx)
        update = (k % c.control_every) == 0
        demand = jnp.where(update, jnp.asarray(new_demand, dtype), demand)  # held between updates, unsaturated
        cstate = jax.tree_util.tree_map(lambda new, old: jnp.where(update, new, old), new_cstate, cstate)
        (f0, f_mid, f_end), act = actuator.respond(actuator.unpack(act), demand, stage_offsets, dt)
        stages = ((g0, f0), (g_mid, f_mid), (g_end, f_end))
        if chain is None:
            x_next = step_rk4(x, dt, stages)
        else:  # the sensors see this step's start: the body's acceleration is RK4's first stage
            x_next, slope = step_rk4(x, dt, stages)
            acc = point_acceleration(system, slope[system.n_body:2 * system.n_body])
            sstate = chain.step(sstate, acc, actuator_extension(system, kin)[0], f0, noise)
        # Record only the state, the force and the raw demand (one small write per step); everything
        # derived from them is evaluated after the chunk, vectorised (trajectory.from_records).
        aux = jnp.concatenate([actuator.pack(act), sstate])
        return (x_next, aux, demand, cstate, row[1], k + 1), jnp.concatenate([x, f0, demand])

    # Rematerialise each step in the backward pass: reverse mode then stores only the carry per step.
    step = jax.checkpoint(body, prevent_cse=False) if executor.remat else body

    def run_chunk(carry, index):
        ks = index * chunk + jnp.arange(chunk)
        # The barrier keeps XLA from sinking the vectorised geometry (and noise) back into the loop body.
        rows, noise = jax.lax.optimization_barrier((stage_rows(ks.astype(dtype)[:, None] * dt + stage_offsets[None, 1:]),
                                                   None if chain is None else chain.inputs(index, chunk, dtype)))
        starts = step_starts(carry[4], rows)
        mid, end, split = step_tables(rows, noise)
        if inner == 1:  # one flat loop: one table
            width = mid.shape[1]
            carry, records = jax.lax.scan(lambda cc, r: step(cc, split(r[:width], r[width:])), carry,
                                          jnp.concatenate([mid, end], axis=-1), unroll=executor.unroll)
            return carry, (records, starts)
        # Blocks of ``inner`` steps, each an inner loop whose every buffer is at most 512 bytes: XLA's CPU
        # runtime then runs both loop bodies on its sequential executor (see block_size).
        lead = (chunk // inner, inner)
        carry, records = jax.lax.scan(lambda cc, xs: jax.lax.scan(lambda c2, r: step(c2, split(*r)), cc, xs), carry,
                                      (mid.reshape(lead + mid.shape[1:]), end.reshape(lead + end.shape[1:])))
        return carry, (records.reshape((chunk,) + records.shape[2:]), starts)

    r0, rd0 = (jnp.asarray(a, dtype) for a in c.initial_body)
    zero_force = jnp.zeros((nu,), dtype)
    aux0 = jnp.concatenate([actuator.pack(actuator.init(nu, dtype)),
                            jnp.zeros((0,), dtype) if chain is None else chain.pack(chain.init(dtype))])
    carry0 = (jnp.concatenate([r0, rd0, jnp.zeros((2 * n_modes,), dtype)]), aux0, zero_force, c.controller.init(ctx),
              jax.tree_util.tree_map(lambda a: a[0], stage_rows(jnp.zeros((1,), dtype))), jnp.zeros((), jnp.int32))
    return Loop(carry0, run_chunk, chunk, -(-n_steps // chunk), record_size, layout)


@jax.custom_jvp
def tied(state, sources):
    """``state``, whose tangent is declared to depend on ``sources``' (numerically it does not: a zero
    where any source has a tangent).  JAX's rules for a scan find which carries have tangents (and, under
    ``vmap``, which are batched) by tracing the body again until nothing changes; a loop state tied to the
    parameters its steps will make it depend on has its tangent from the start, so the body is traced once."""
    return state


@tied.defjvp
def _tied_jvp(primals, tangents):
    state, sources = primals
    t_state, t_sources = tangents
    floats = [t for t in jax.tree_util.tree_leaves(t_sources) if jnp.issubdtype(jnp.result_type(t), jnp.inexact)]
    link = sum(jnp.sum(t) for t in floats) if floats else jnp.zeros(())
    return state, jax.tree_util.tree_map(
        lambda t: t + jnp.where(False, link, 0.0).astype(t.dtype) if jnp.issubdtype(t.dtype, jnp.inexact) else t,
        t_state)


def initial_state(c: Crossing, carry0, reduced0, invalid):
    """The chunks' first carry: the loop's ``carry0``, the reducer's state ``reduced0`` and the status.

    A parameter out of range (``invalid`` > 0: traced, so unchecked before) makes the state start NaN, so
    that the run's outputs and any gradient through them are NaN (a factor on the initial state, not on
    the loop's inputs, which would cost every step).  The factor (and a zero on the integers) also goes on
    the reducer's state and the status, which every chunk makes depend on the parameters: under ``vmap``
    they are then batched from the start, and JAX batches the chunks' body once, not again when a carry
    turns batched (the loop's step counter stays one scalar).  The state and the reducer's sums have
    tangents from the start as well (:func:`tied`)."""
    poison = jnp.where(invalid == 0, 1.0, jnp.nan).astype(jnp.result_type(c.dt))
    zero = invalid * 0  # not zeros_like: a constant would not depend on the parameters

    def poisoned(a):
        a = jnp.asarray(a)
        return a * poison.astype(a.dtype) if jnp.issubdtype(a.dtype, jnp.inexact) else a

    def depend(a):
        a = poisoned(a)
        if jnp.issubdtype(a.dtype, jnp.inexact):
            return a
        return a | (zero != 0) if a.dtype == jnp.bool_ else a + zero.astype(a.dtype)

    carry0 = jax.tree_util.tree_map(poisoned, carry0)
    reduced0, status0 = jax.tree_util.tree_map(depend, (reduced0, Status.ok()))
    dynamic, reduced0 = tied((carry0[:4], reduced0), (c.vehicle, c.bridge, c.controller, c.speed, c.track))
    return (*dynamic, *carry0[4:]), reduced0, status0


@partial(jax.jit, static_argnames=("executor",))
def rollout(crossing: Crossing, reducer, executor: Executor = Executor()):
    """Run ``crossing``'s time loop and return ``reducer``'s result (see the module docstring).

    Args:
      crossing: a :class:`Crossing` (``vbi_jax.plan`` validates and builds one).
      reducer: what to keep, e.g. ``vbi_jax.History()`` (the :class:`~vbi_jax.Trajectory`) or
        ``vbi_jax.Metrics(window=...)`` (windowed metrics); see :mod:`vbi_jax.reduce`.
      executor: the loop's layout (static; performance only).

    Returns:
      ``reducer.finalize``'s result, which carries the run's status.  Differentiable w.r.t. every
      numeric leaf of ``crossing`` (and the reducer's) except the step counts.
    """
    c = _one_dtype(crossing)
    invalid = first_invalid(c)  # a traced parameter out of its range: a status code, 0 if none
    actuator = actuator_of(c.controller)
    system = build_system(c.vehicle, c.bridge, c.speed, c.n_modes, track=c.track, approach=c.approach,
                          bump_stop=actuator.bump_stop)
    loop = time_loop(c, system, executor)
    dtype = jnp.result_type(c.dt)

    def to_samples(records, ks, starts):
        return from_records(system, records, ks, c.dt, actuator, starts, loop.layout)

    # the shapes of one sample (nothing traced into the program): the reducers only size their state by it
    sample = jax.eval_shape(to_samples, jax.ShapeDtypeStruct((1, loop.record_size), dtype),
                            jax.ShapeDtypeStruct((1,), jnp.int32),
                            jax.tree_util.tree_map(lambda a: jax.ShapeDtypeStruct((1,) + a.shape, a.dtype),
                                                   loop.carry0[4]))

    def sample_shapes(n: int):
        """The shapes of ``n`` samples: one sample's, ``n`` along every series (tracing the samples again for
        them would trace the dynamics once more)."""
        return sample._replace(**{f: jax.ShapeDtypeStruct((n,) + getattr(sample, f).shape[1:], getattr(sample, f).dtype)
                                  for f in SERIES if getattr(sample, f) is not None})
    ctx = Context(dt=c.dt, n_steps=c.n_steps, n_valid=c.n_valid, actuator=actuator, dtype=dtype, sample=sample)

    def chunk_step(acc, index):
        carry, state, status = acc
        ks = index * loop.chunk + jnp.arange(loop.chunk)
        carry, (records, starts) = loop.run_chunk(carry, index)
        samples = to_samples(records, ks, starts)
        valid = ks < c.n_valid
        state, out = reducer.update(state, samples, valid, ctx)
        return (carry, state, status.merge(first_failure(samples, ks, valid))), out

    start = initial_state(c, loop.carry0, reducer.init(ctx), invalid)
    if loop.n_chunks == 1:
        (_, state, status), out = chunk_step(start, 0)
        outs = jax.tree_util.tree_map(lambda a: a[None], out)
    elif c.n_run is not None:  # the chunks past n_run are skipped (a cond: differentiable both ways)
        n_run = jnp.asarray(c.n_run, jnp.int32)

        # a chunk's outputs as the reducer gives them, from the samples' shapes (tracing the chunk again
        # for them would trace its whole time loop once more)
        out_shapes = jax.eval_shape(lambda st, smp: reducer.update(st, smp, jnp.ones((loop.chunk,), bool), ctx)[1],
                                    start[1], sample_shapes(loop.chunk))

        def skip(acc, index):
            return acc, jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), out_shapes)

        (_, state, status), outs = jax.lax.scan(
            lambda acc, index: jax.lax.cond(index * loop.chunk < n_run, chunk_step, skip, acc, index), start,
            jnp.arange(loop.n_chunks))
    else:
        (_, state, status), outs = jax.lax.scan(chunk_step, start, jnp.arange(loop.n_chunks))
    # a parameter out of range comes first: it made the run what it is from step 0
    status = Status(jnp.where(invalid > 0, invalid, status.code), jnp.where(invalid > 0, 0, status.step))
    return reducer.finalize(state, outs, status, ctx)
