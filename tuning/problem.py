"""The tuning problem: a grid of crossings, and its cost as a differentiable function of the gains.

A problem is a set of *entries* — (vehicle, bridge, speed, and a track and a noise seed where given) — each simulated over its own
duration with the same time step and controller.  Entries of similar length are stacked into
*groups* of one size; each group is one vmapped rollout that stops after the chunk of
:data:`CHUNK_STEPS` steps holding its longest entry's last sample (a count the compiled loop takes as
data: one rollout is compiled for every group, run in a loop over them), every entry's metrics taken
over its own samples and window (so each equals ``vj.simulate`` at its speed).
The rollout's reducer is the :class:`~vbi_jax.Metrics` of the objective's terms: no time history is
stored, so memory does not grow with the number of steps (forward mode).  The cost is the reduction
over entries of ``J_e · (1 + penalty · force_excess_e)``, and the optimiser sees its logarithm
(:func:`cost`).

Everything numeric here is traced data (:class:`Data`); :class:`Structure` holds the static choices
(shapes and names) and is hashable, so one compilation serves every problem of the same shape — a
different force limit, speed set of the same size or starting gains reuse it.
"""

from __future__ import annotations

import dataclasses
import itertools
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

import vbi_jax as vj
from vbi_jax.budget import STEP_BUDGET, check_budget
from vbi_jax.plan import (check_model, check_span_steps, check_track, check_track_resolution, check_window_samples,
                          default_duration, steps_for, tabulate_all, travelled_range, window_interval)
from vbi_jax.rollout import Crossing, Executor, rollout
from vbi_jax.sweep import equal_groups

from .constraints import NONE, RHO0, Constraints, augmented
from .gains import GainSpace
from .objectives import Objective


CHUNK_STEPS = 1024
"""Steps per chunk of the tuner's time loop: a group's loop ends at most this many steps past its
longest entry's last sample."""


class Group(NamedTuple):
    """The entries, stacked (leading axes (G, B): groups and entries per group; (G,) when every group has
    one entry): ``window``
    (t0, t1) [s], ``n_valid`` each entry's own samples; ``track`` the entries' rail profiles (tables on
    one grid) or None on smooth track; ``seed`` the entries' sensor-noise seeds (uint32) or None."""

    vehicle: Any
    bridge: Any
    speed: Any
    window: Any
    n_valid: Any
    track: Any = None
    seed: Any = None


class Data(NamedTuple):
    """Traced inputs of the cost: the controller template (its actuator included), the groups and each
    group's steps to run ``n_run`` (G,) (its longest entry's), ``dt``
    [s], the approach [m], the objective's penalty weight and soft-max temperature, and the
    constraints' ``limits`` (C,) [their units], ``multipliers`` (C,) and penalty ``rho`` (traced, so that
    another value, or another round of the augmented Lagrangian, reuses the compiled step)."""

    template: Any
    groups: Group
    n_run: Any
    dt: Any
    approach: Any = 0.0
    penalty: Any = 0.0
    temperature: Any = 0.1
    limits: Any = ()
    multipliers: Any = ()
    rho: Any = ()


class Structure(NamedTuple):
    """Static choices: gain space (its :meth:`~tuning.gains.GainSpace.structural` part), objective (its terms
    and reduction; the penalty and temperature it carries are the defaults: the values are :class:`Data`'s),
    the longest entry's steps, whether a group holds several entries, the entries (the groups' last ones
    past it pad the last group), control period in steps, modes, the loop's executor, body DOFs, and the
    constrained metrics' names."""

    space: GainSpace
    objective: Objective
    n_steps: int
    batched: bool
    n_entries: int
    control_every: int
    n_modes: int
    executor: Executor
    body_dofs: int
    constraints: tuple[str, ...] = ()


class Entry(NamedTuple):
    """One crossing: ``scenario`` index, parameters, speed [m/s], its steps and window [s]; ``track_index``
    into the problem's profiles (None: smooth) and ``track`` the profile as run (a table); ``seed`` the
    sensors' noise seed of this entry (None: the controller's own)."""

    scenario: int
    vehicle: Any
    bridge: Any
    speed: float
    n_steps: int
    window: tuple[float, float]
    track_index: int | None = None
    track: Any = None
    seed: int | None = None


def make_entries(scenarios, controller, speeds, run: vj.Run, tracks=None, seeds=None) -> tuple[list[Entry], int]:
    """Check every (vehicle, bridge, speed, track where given, seed where given) against the simulator's own checks; returns the
    entries and the control period in steps.  ``tracks``: rail profiles (each entry runs on every one;
    the average over fixed samples is a deterministic cost), tabulated on one grid that covers every
    entry's travel; ``seeds``: sensor-noise seeds (each entry runs with every one).  Raises
    ``ValueError`` by name before anything is compiled."""
    entries, every = [], None
    track_ids = [None] if not tracks else list(range(len(tracks)))
    seed_list = [None] if not seeds else list(seeds)
    for index, (vehicle, bridge) in enumerate(scenarios):
        every = check_model(vehicle, bridge, controller, run.dt, run.n_modes)
        for speed in speeds:
            check_span_steps(bridge, speed, run.dt)
            t0, t1 = window_interval(run.window, vehicle, bridge, speed, run.approach)
            run_for = run.duration
            if run_for is None:
                # The system is causal: nothing after the window's end changes the samples inside it, so
                # the rollout stops there, or at the end of vj.simulate's default record if it is earlier.
                run_for = min(t1 + run.dt, default_duration(vehicle, bridge, speed, run.approach))
            n_steps = steps_for(run_for, run.dt)
            t1 = min(t1, (n_steps - 0.5) * run.dt)
            check_window_samples(run.window, t0, t1, n_steps, run.dt, speed)
            for k in track_ids:
                for seed in seed_list:
                    entries.append(Entry(index, vehicle, bridge, float(speed), n_steps, (t0, t1), k, seed=seed))
    if tracks:
        for t in tracks:
            check_track(t)
            check_track_resolution(t, max(speeds), run.dt)
        ranges = [travelled_range(e.vehicle, e.speed, e.n_steps, run.dt, run.approach) for e in entries]
        tables = tabulate_all(tracks, min(r[0] for r in ranges), max(r[1] for r in ranges))
        entries = [e._replace(track=tables[e.track_index]) for e in entries]
    check_budget(f"one evaluation of the tuning problem ({len(entries)} crossings)",
                 float(sum(e.n_steps for e in entries)), STEP_BUDGET)
    return entries, every


def group_entries(entries: list[Entry], groups: int) -> list[list[Entry]]:
    """At most ``groups`` groups of one size of entries of similar length, each run up to its longest
    entry (:func:`vbi_jax.sweep.equal_groups`: as few as do nearly the least padded work).  The last
    group is padded to the size with copies of its last entry (:func:`build` drops their results)."""
    return pad_groups(entries, equal_groups([e.n_steps for e in entries], groups))


def pad_groups(entries: list[Entry], indices: list[list[int]]) -> list[list[Entry]]:
    """The entries in groups of ``indices`` (:func:`vbi_jax.sweep.equal_groups`), the shorter last one
    padded to the first's size with copies of its last entry."""
    size = len(indices[0])
    return [[entries[i] for i in g] + [entries[g[-1]]] * (size - len(g)) for g in indices]


def _stack(items):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *items)


def build(entries: list[Entry], grouped: list[list[Entry]], template, space: GainSpace, objective: Objective,
          run: vj.Run, control_every: int, executor: Executor, constraints: Constraints = NONE) -> tuple[Data, Structure]:
    """Stack the grouped entries into :class:`Data` and settle the :class:`Structure` (``constraints``:
    their limits start with zero multipliers and ρ = :data:`tuning.constraints.RHO0`)."""
    if len({len(members) for members in grouped}) != 1:
        raise ValueError("build needs groups of one size (group_entries pads the last)")
    groups = []
    for members in grouped:
        fields = [(e.vehicle, e.bridge, jnp.asarray(e.speed), jnp.asarray(e.window), jnp.asarray(e.n_steps, jnp.int32),
                   e.track, None if e.seed is None else jnp.asarray(e.seed, jnp.uint32)) for e in members]
        batched = len(members) > 1
        groups.append(Group(*([_stack(col) if col[0] is not None else None for col in zip(*fields)]
                              if batched else fields[0])))
    n_run = jnp.asarray([max(e.n_steps for e in members) for members in grouped], jnp.int32)
    data = Data(template=template, groups=_stack(groups), n_run=n_run, dt=jnp.asarray(float(run.dt)),
                approach=jnp.asarray(float(run.approach)), penalty=jnp.asarray(objective.penalty),
                temperature=jnp.asarray(objective.temperature))
    if constraints:  # (without, the data has no such leaves: an unconstrained problem's digest is unchanged)
        data = data._replace(limits=jnp.asarray(constraints.limits, float),
                             multipliers=jnp.zeros((len(constraints.names),)), rho=jnp.asarray(RHO0))
    static = objective._replace(penalty=Objective._field_defaults["penalty"],
                                temperature=Objective._field_defaults["temperature"])
    structure = Structure(space=space.structural(), objective=static, n_steps=max(e.n_steps for e in entries),
                          batched=batched, n_entries=len(entries),
                          control_every=control_every, n_modes=run.n_modes, executor=executor,
                          body_dofs=entries[0].vehicle.n_dofs, constraints=constraints.names)
    return data, structure


def entry_metrics(theta, data: Data, structure: Structure, names: tuple[str, ...]):
    """Per-entry metrics ``{name: (E, ...)}`` (and ``status`` (E,)) at gains ``θ``, entries in group order."""
    controller = structure.space.controller(data.template, theta)
    zeros = (jnp.zeros((structure.body_dofs,)), jnp.zeros((structure.body_dofs,)))

    def run_group(args):
        group, n_run = args

        def one(vehicle, bridge, speed, window, n_valid, track=None, seed=None):
            c = controller if seed is None else dataclasses.replace(
                controller, sensors=dataclasses.replace(controller.sensors, seed=seed))
            crossing = Crossing(vehicle, bridge, c, speed, data.dt, zeros, track, data.approach,
                                structure.control_every, n_valid, n_run, n_steps=structure.n_steps,
                                n_modes=structure.n_modes)
            return rollout(crossing, vj.Metrics(window=window, names=names), structure.executor)

        return jax.vmap(one)(*group) if structure.batched else jax.tree_util.tree_map(lambda v: v[None], one(*group))

    # one compiled rollout, looped over the groups; the padding at the last group's end is dropped
    out = jax.lax.map(run_group, (data.groups, data.n_run))
    return {k: v.reshape((-1,) + v.shape[2:])[:structure.n_entries] for k, v in out.items()}


def entry_values(theta, data: Data, structure: Structure, names: tuple[str, ...] = ()):
    """Per-entry ``(objective (E,), force_excess (E,), {name: (E,) pooled})`` at gains ``θ``.  A run that
    went non-finite or out of physical bounds is infeasible: an infinite objective, which the optimiser
    rejects (the iterate is kept) and the start's back-off shrinks the gains away from."""
    objective = structure.objective
    m = entry_metrics(theta, data, structure, tuple(dict.fromkeys(objective.names + tuple(names))))
    j = jnp.where(m["status"] == 0, jax.vmap(objective)(m), jnp.inf)
    pooled = {n: jax.vmap(partial(vj.metrics.pooled, n))(m[n]) for n in ("force_excess",) + tuple(names)}
    return j, pooled["force_excess"], {n: pooled[n] for n in names}


def cost(theta, data: Data, structure: Structure):
    """The scalar the optimiser minimises: the log of the reduced cost (dimensionless, scale-free).

    ``log mean_e J_e·(1 + penalty·excess_e)``, or for ``softmax`` the soft maximum of the entries'
    log-costs ``τ·log mean_e exp(log J_e / τ)``.  Working on the log makes the gradient relative
    (∇J/J): a cost of 10⁻¹⁴ (a body held still) and one of 10²⁴ (a destabilised loop) are both well
    scaled, and the relative-improvement stop is a difference.

    With constraints, the augmented Lagrangian's term :func:`tuning.constraints.augmented` of their
    relative violations ``g_i = max_e m_{i,e} / limit_i − 1`` is added (the data's multipliers and ρ)."""
    j, excess, values = entry_values(theta, data, structure, structure.constraints)
    per_entry = j * (1.0 + data.penalty * excess)
    tiny = jnp.finfo(per_entry.dtype).tiny
    if structure.objective.reduction == "mean":
        log_cost = jnp.log(jnp.mean(per_entry) + tiny)
    else:
        tau = data.temperature
        log_cost = tau * (jax.nn.logsumexp(jnp.log(per_entry + tiny) / tau) - jnp.log(per_entry.shape[0]))
    if not structure.constraints:
        return log_cost
    g = jnp.stack([jnp.max(values[n]) for n in structure.constraints]) / data.limits - 1.0
    return log_cost + augmented(g, data.multipliers, data.rho)


def scenario_grid(vehicle, bridge, *, body_mass: float = 0.0, stiffness: float = 0.0) -> list[tuple]:
    """The nominal ``(vehicle, bridge)`` and its perturbed corners, as a list of pairs.

    ``body_mass``: fraction by which the body mass (and the pitch inertia with it: a rigid body of the
    same shape) is lowered and raised; ``stiffness``: the same for the bending stiffness EI (through E).
    Every sign combination of the nonzero perturbations is included: 1 + 2^k scenarios for k of them
    (``body_mass=0.1, stiffness=0.1`` gives the nominal and its four ±10 % corners)."""
    for name, frac in (("body_mass", body_mass), ("stiffness", stiffness)):
        if not 0.0 <= float(frac) < 1.0:
            raise ValueError(f"{name} perturbation must be a fraction in [0, 1), got {frac!r}")
    axes = [a for a in (("body_mass", body_mass), ("stiffness", stiffness)) if a[1] > 0]
    out = [(vehicle, bridge)]
    for signs in itertools.product((-1.0, 1.0), repeat=len(axes)):
        v, b = vehicle, bridge
        for (name, frac), s in zip(axes, signs):
            f = 1.0 + s * frac
            if name == "body_mass":
                v = _scale_body(v, f)
            else:
                b = dataclasses.replace(b, E=b.E * f)
        out.append((v, b))
    return out if axes else out[:1]


def _scale_body(vehicle, f: float):
    """``vehicle`` with its (every car's) body mass and pitch inertia scaled by ``f``."""
    if isinstance(vehicle, vj.Train):
        members = [_scale_body(vehicle.vehicle(i), f) for i in range(vehicle.n_vehicles)]
        return vj.train(members, positions=vehicle.positions)
    return dataclasses.replace(vehicle, body_mass=vehicle.body_mass * f, body_inertia=vehicle.body_inertia * f)
