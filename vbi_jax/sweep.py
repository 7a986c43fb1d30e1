"""Sweeps: many rollouts in one vmapped batch — over speeds, or over batches of parameters.

``sweep(vehicle, bridge, controller, speeds)`` runs one crossing per entry; any of
``vehicle``, ``bridge``, ``controller`` (and ``track``) may be a :class:`Batch` (the same pytree with
a leading batch axis, built by :func:`batch`), and ``speeds`` a scalar or one speed per entry.  Each
entry is the rollout with the :class:`~vbi_jax.Metrics` reducer: its windowed peaks and RMS values
are accumulated inside the time loop.

**Time grid.** Different speeds need different durations (the crossing takes (L + d)/v).
A batch uses *one dt for every entry, with masking*: each entry runs the batch's largest
number of steps and its metrics are taken over its own first ``n_j`` samples, where ``n_j``
is exactly what :func:`~vbi_jax.simulate` would use for it.  So every entry equals
``simulate`` at that speed (same dt, same samples) to rounding.  The alternative — a fixed
number of steps per entry with ``dt_j = duration_j/N`` — costs the same per batch but makes the
fast entries' dt smaller than requested and breaks the equality with ``simulate``;
``benchmarks/sweep.py`` measures both.  Masking wastes the steps after an entry's own end;
sorting the entries by length and grouping them (``groups``, :func:`equal_groups`) recovers most of
that: each group's loop stops after its own longest entry, a count the compiled loop takes as an
argument, so every group of a sweep runs one compilation.

**Memory.** Entries are processed ``batch_size`` at a time (the same compiled function for
every chunk of the batch) and each rollout keeps only running peaks and sums; memory does not
grow with the number of entries or steps.  ``histories=True`` keeps the full
:class:`~vbi_jax.Trajectory` of every entry as well (memory ∝ entries × steps).

**Devices.** With more than one JAX device the batch axis of each chunk is sharded over a
1-D mesh (``NamedSharding``); results are identical.  On several hosts call
``jax.distributed.initialize()`` first: ``jax.devices()`` then lists every host's devices.
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import controllers as ctl
from .metrics import PEAKS, SUMMARY, Metrics
from .budget import HISTORY_BUDGET, STEP_BUDGET, check_budget, sample_bytes
from .plan import (Run, check_model, check_span_steps, check_track_resolution, check_window_samples, default_duration,
                   prepare_track, steps_for, travelled_range, window_interval)
from .progress import Progress
from .reduce import Both, History
from .rollout import CHUNK_ELEMENTS, FLAT, Crossing, rollout, stage_size
from .trajectory import Trajectory, describe_status
from .validate import check_int, check_positive

DEFAULT_BATCH_SIZE = 256


class Batch(NamedTuple):
    """A parameter pytree whose every leaf has a leading batch axis of length ``size``."""

    tree: Any
    size: int

    def __getitem__(self, i):
        return jax.tree_util.tree_map(lambda a: a[i], self.tree)


def batch(items) -> Batch:
    """Stack validated parameter pytrees (vehicles, bridges, controllers or track profiles) into a
    :class:`Batch`.

    >>> import vbi_jax as vj
    >>> b = vj.batch([vj.Bridge(L=60.0, E=E, I=0.174, mu=2e4) for E in (1.9e11, 2.07e11)])
    >>> b.size
    2
    """
    items = list(items)
    if not items:
        raise ValueError("batch needs at least one item, got an empty sequence")
    structs = {jax.tree_util.tree_structure(x) for x in items}
    if len(structs) > 1:
        raise ValueError("batch items must have the same structure (type, static fields and None-ness)")
    return Batch(jax.tree_util.tree_map(lambda *xs: np.stack([_leaf(x) for x in xs]), *items), len(items))


def _leaf(x):
    """A leaf as a float array (unsigned integers, the sensors' noise seeds, keep their type)."""
    arr = np.asarray(x)
    return arr if np.issubdtype(arr.dtype, np.unsignedinteger) else np.asarray(x, dtype=float)


class SweepResult(NamedTuple):
    """Per-entry metrics of a sweep; ``B`` entries, SI units (each metric as :data:`vbi_jax.metrics.METRICS`
    defines it, over the entry's ``rms_window``).

    ``speed`` (B,) [m/s]; ``n_steps`` (B,) samples each entry covers; ``dt`` [s]; ``status`` and
    ``failed_step`` (B,): each entry's run status (0 ok, 1 non-finite, 2 out of bounds:
    :data:`vbi_jax.STATUS`) and first failing sample (−1: none); ``rms_window`` (B, 2) [s]; the
    metrics — peaks ``max_*`` with their instants ``t_max_*``, per actuator (B, n_u) for ``force``, per
    vehicle (B, V) for ``car_acc``, per suspension element for ``stroke``, per wheel (B, m) for
    ``wheel_load`` (|ΔQ/Q|) and ``wheel_unloading``, per actuator for ``power`` and ``bump_force``; RMS
    values ``rms_*``, the mean power drawn ``mean_power`` and the time on the bump stop
    ``bump_contact_time`` [s] (B, n_u); the
    comfort-weighted ``rms_body_acc_wk``, ``rms_body_acc_wb``, ``rms_car_acc_wk``, Sperling's
    ``sperling_wz`` and EN 12299's ``en12299_nz``; ``histories``: the batched
    :class:`~vbi_jax.Trajectory` if requested (entries padded to the longest), else ``None``.
    """

    speed: np.ndarray
    n_steps: np.ndarray
    dt: float
    status: np.ndarray
    failed_step: np.ndarray
    rms_window: np.ndarray
    max_body_disp: np.ndarray
    t_max_body_disp: np.ndarray
    max_body_acc: np.ndarray
    t_max_body_acc: np.ndarray
    max_midspan: np.ndarray
    t_max_midspan: np.ndarray
    max_force: np.ndarray
    t_max_force: np.ndarray
    max_car_acc: np.ndarray
    t_max_car_acc: np.ndarray
    max_deck_acc: np.ndarray
    t_max_deck_acc: np.ndarray
    max_stroke: np.ndarray
    t_max_stroke: np.ndarray
    max_wheel_load: np.ndarray
    t_max_wheel_load: np.ndarray
    max_wheel_unloading: np.ndarray
    t_max_wheel_unloading: np.ndarray
    max_power: np.ndarray
    t_max_power: np.ndarray
    max_bump_force: np.ndarray
    t_max_bump_force: np.ndarray
    rms_body_disp: np.ndarray
    rms_body_acc: np.ndarray
    rms_body_acc_wk: np.ndarray
    rms_body_acc_wb: np.ndarray
    sperling_wz: np.ndarray
    en12299_nz: np.ndarray
    rms_force: np.ndarray
    rms_stroke: np.ndarray
    mean_power: np.ndarray
    bump_contact_time: np.ndarray
    rms_car_acc: np.ndarray
    rms_car_acc_wk: np.ndarray
    histories: Trajectory | None = None

    def failures(self) -> list[str]:
        """One line per failed entry: its index, speed and what happened where (empty: every run ok)."""
        return [f"entry {i} ({self.speed[i] * 3.6:g} km/h): "
                f"{describe_status(self.status[i], self.failed_step[i], self.dt)}"
                for i in np.flatnonzero(np.asarray(self.status) != 0)]


METRIC_FIELDS = SUMMARY + tuple(f"t_{name}" for name in PEAKS)
"""The fields of :class:`SweepResult` that are metrics (the reducer's names and peak instants)."""


def default_groups(n_entries: int) -> int:
    """The tuner's groups of entries of similar length at most: one up to 8 entries, else 4 (narrower
    batches of a tuning problem's few entries use the CPU less well than they save padded steps)."""
    return 1 if n_entries <= 8 else 4


SWEEP_GROUP_ENTRIES = 16
"""A sweep's default group holds at least this many entries (:func:`sweep_groups`)."""
SWEEP_MAX_GROUPS = 8


def sweep_groups(n_entries: int) -> int:
    """A sweep's groups when none are asked for: one group per :data:`SWEEP_GROUP_ENTRIES` entries, at
    most :data:`SWEEP_MAX_GROUPS` (every group shares one compilation; narrower batches use the CPU's
    vector units less well)."""
    return max(1, min(SWEEP_MAX_GROUPS, n_entries // SWEEP_GROUP_ENTRIES))


GROUPING_TOLERANCE = 0.02
""":func:`equal_groups` takes the fewest groups whose padded work is within this fraction of the least."""


def equal_groups(n_steps, groups: int) -> list[np.ndarray]:
    """The entries sorted by ``n_steps`` and split into groups of one size (the last may be shorter),
    shortest first, so that one compiled loop runs them all: of the splits into 1 … ``groups`` groups,
    the fewest whose padded work Σ_g size·(longest in g) is within :data:`GROUPING_TOLERANCE` of the
    least (entries of one length: one group).  Returns the entries' indices, one array per group."""
    n_steps = np.asarray(n_steps)
    order = np.argsort(n_steps, kind="stable")
    splits = []
    for g in range(1, max(1, min(int(groups), order.size)) + 1):
        size = -(-order.size // g)
        split = [order[i:i + size] for i in range(0, order.size, size)]
        splits.append((size * sum(int(n_steps[s].max()) for s in split), split))
    least = min(work for work, _ in splits)
    return next(split for work, split in splits if work <= least * (1 + GROUPING_TOLERANCE))


def _entries(vehicle, bridge, controller, speeds, track=None):
    """Batch length and the speeds broadcast against any :class:`Batch`."""
    sizes = {x.size for x in (vehicle, bridge, controller, track) if isinstance(x, Batch)}
    check_positive("speeds", speeds)  # as given: real numbers, not strings, bools or complex numbers
    speeds = np.atleast_1d(np.asarray(speeds, dtype=float))
    if speeds.ndim != 1 or speeds.size == 0:
        raise ValueError(f"speeds must be a number or a non-empty 1-D array [m/s], got shape {speeds.shape}")
    if speeds.size > 1:
        sizes.add(speeds.size)
    if len(sizes) > 1:
        raise ValueError(f"batched inputs and speeds must share one batch length, got lengths {sorted(sizes)}")
    n = sizes.pop() if sizes else 1
    if speeds.size == 1:
        speeds = np.full((n,), speeds[0])
    return n, speeds


def _item(x, i):
    return x[i] if isinstance(x, Batch) else x


def _stack_tree(x, idx):
    """The inputs of the entries ``idx``: a batched pytree (B_chunk, ...) or the shared one."""
    if isinstance(x, Batch):
        return jax.tree_util.tree_map(lambda a: np.asarray(a)[idx], x.tree), 0
    return x, None


class Plan(NamedTuple):
    """A checked sweep: per entry its speed, control period in steps, samples and window (t0, t1)."""

    speeds: np.ndarray
    control_every: np.ndarray
    n_valid: np.ndarray
    windows: np.ndarray
    track: Any


def plan_entries(vehicle, bridge, controller, speeds, run: Run, track) -> Plan:
    """Check every entry (the model once per distinct one) before anything is compiled."""
    n, speeds = _entries(vehicle, bridge, controller, speeds, track)
    checked = {}
    every, n_valid, windows = np.empty(n, np.int64), np.empty(n, np.int64), np.empty((n, 2))
    for i in range(n):
        v, b, c = _item(vehicle, i), _item(bridge, i), _item(controller, i)
        key = tuple(id(x) if not isinstance(x, Batch) else (id(x), i) for x in (vehicle, bridge, controller))
        if key not in checked:
            checked[key] = check_model(v, b, c, run.dt, run.n_modes)
        every[i] = checked[key]
        check_span_steps(b, speeds[i], run.dt)
        d = default_duration(v, b, speeds[i], run.approach) if run.duration is None else run.duration
        n_valid[i] = steps_for(d, run.dt)
        windows[i] = window_interval(run.window, v, b, speeds[i], run.approach)
        check_window_samples(run.window, *windows[i], int(n_valid[i]), run.dt, speeds[i])
    # One table for every entry: it covers the rail every entry's axles travel (each vehicle's rear axle
    # at the start, each entry's front axle at its end; the padded steps past an entry's end are masked).
    ranges = [travelled_range(_item(vehicle, i), speeds[i], int(n_valid[i]), run.dt, run.approach) for i in range(n)]
    span = (min(r[0] for r in ranges), max(r[1] for r in ranges))
    check_track_resolution(track.tree if isinstance(track, Batch) else track, np.max(speeds), run.dt)
    if isinstance(track, Batch):
        track = Batch(prepare_track(track.tree, span, batched=True), track.size)
    else:
        track = prepare_track(track, span)
    return Plan(speeds, every, n_valid, windows, track)


@partial(jax.jit, static_argnames=("axes", "n_steps", "n_modes", "executor", "histories"))
def _run_group(vehicle, bridge, controller, track, speed, control_every, n_valid, window, dt, initial_body,
               approach, n_run, *, axes, n_steps, n_modes, executor, histories):
    # n_run (unbatched) ends every entry's loop after the batch's longest entry: one compilation for all
    def one(vehicle, bridge, controller, track, speed, control_every, n_valid, window):
        crossing = Crossing(vehicle, bridge, controller, speed, dt, initial_body, track, approach, control_every,
                            n_valid, None if histories else n_run, n_steps=n_steps, n_modes=n_modes)
        metrics = Metrics(window=window, names=SUMMARY)
        return rollout(crossing, Both(metrics, History()) if histories else metrics, executor)

    return jax.vmap(one, in_axes=axes + (0, 0, 0, 0))(vehicle, bridge, controller, track, speed, control_every,
                                                    n_valid, window)


def _chunk_steps(vehicle, n_modes: int, rail: bool, n_steps: int, b_size: int) -> int:
    """Steps tabulated at once so that one chunk of ``b_size`` entries stays within
    :data:`vbi_jax.rollout.CHUNK_ELEMENTS` (an estimate of the per-step working set of the whole batch),
    and at least 64 (each chunk costs a fixed number of kernels).  The tuner's batches are narrower and
    keep longer chunks (``tuning.problem.CHUNK_STEPS``)."""
    m, n_dofs = vehicle.n_axles, vehicle.n_dofs
    per_step = 3 * stage_size(m, n_modes, rail) + 3 * (4 + 2 * n_dofs + 2 * n_modes + 4 * m) + 40
    return max(64, min(n_steps, CHUNK_ELEMENTS // (b_size * per_step)))


def sweep(vehicle, bridge, controller=None, speeds=None, *, run: Run = Run(), track=None, histories: bool = False,
          groups: int | None = None, batch_size: int | None = None, progress: bool | None = None,
          devices=None, max_steps: float = STEP_BUDGET, max_bytes: float = HISTORY_BUDGET) -> SweepResult:
    """One rollout per entry under ``jax.vmap``; see the module docstring for the time grid.

    Args:
      vehicle, bridge, controller: parameter pytrees, each optionally a :class:`Batch`.
      speeds: [m/s], > 0: a number or one per entry.
      run: a :class:`~vbi_jax.Run`, shared by every entry (``duration=None``: each entry's own
        default, exactly as :func:`~vbi_jax.simulate`; ``window``: where the metrics are taken).
      track: the rail's profile (as :func:`~vbi_jax.simulate`), shared or a :class:`Batch` of
        profiles with one number of cosines (or of tables on one grid): a Monte Carlo batch over
        samples (:func:`vbi_jax.montecarlo.rough_track` reports their mean and percentiles).
      histories: also return every entry's full :class:`~vbi_jax.Trajectory`.
      groups: sort entries by length and split them into this many groups of equal counts, each run
        up to its own longest entry (one compilation for all, :func:`equal_groups`); ``None``:
        :func:`sweep_groups` (one with ``histories``, whose records span the longest entry anyway).
      batch_size: entries per compiled chunk (default: all, up to 256); memory only.
      progress: ``True``/``False`` force the progress line on/off; ``None`` shows it after 2 s.
      devices: devices to shard the batch over (default ``jax.devices()``); one device = no sharding.
      max_steps: the most entry-steps the sweep may run (default :data:`vbi_jax.budget.STEP_BUDGET`);
        ``max_bytes``: the most memory [bytes] its time histories may take with ``histories``
        (default :data:`vbi_jax.budget.HISTORY_BUDGET`).  Past either, a ``ValueError`` before compiling.

    Returns:
      A :class:`SweepResult` (numpy arrays, entries in input order).
    """
    controller = ctl.Passive() if controller is None else controller
    if speeds is None:
        raise ValueError("speeds must be given: a number or a 1-D array [m/s]")
    if not isinstance(run, Run):
        raise ValueError(f"run must be a vbi_jax.Run, got {type(run).__name__}")
    p = plan_entries(vehicle, bridge, controller, speeds, run, track)
    n = p.speeds.size
    check_budget(f"the sweep of {n} entries", float(np.sum(p.n_valid)), max_steps,
                 n * float(np.max(p.n_valid)) * sample_bytes(_item(vehicle, 0), run.n_modes)  # one structure for all
                 if histories else 0.0, max_bytes)
    if groups is None:  # with histories every group runs the longest entry's steps: one group is enough
        groups = 1 if histories else sweep_groups(n)
    groups = check_int("groups", groups, lower=1)
    batch_size = check_int("batch_size", min(n, DEFAULT_BATCH_SIZE) if batch_size is None else batch_size, lower=1)
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("devices must name at least one JAX device")
    mesh = Mesh(np.asarray(devices), ("batch",)) if len(devices) > 1 else None
    initial_body = (np.zeros(_item(vehicle, 0).n_dofs), np.zeros(_item(vehicle, 0).n_dofs))
    out, hist = {}, []
    bar = Progress(n, "sweep", "runs", progress)
    grouped = equal_groups(p.n_valid, groups)
    n_steps = int(p.n_valid.max())  # one shape for every group: the longest entry's steps
    b_size = min(batch_size, len(grouped[0]))  # the first group is the largest
    b_size = b_size if mesh is None else -(-b_size // len(devices)) * len(devices)
    executor = FLAT.replace(chunk=_chunk_steps(_item(vehicle, 0), run.n_modes, p.track is not None, n_steps, b_size))
    for gidx in grouped:
        for start in range(0, len(gidx), b_size):
            idx = gidx[start:start + b_size]
            pad = np.concatenate([idx, np.repeat(idx[-1:], b_size - len(idx))])
            (v_in, v_ax), (b_in, b_ax), (c_in, c_ax), (t_in, t_ax) = (
                _stack_tree(x, pad) for x in (vehicle, bridge, controller, p.track))
            args = [v_in, b_in, c_in, t_in, p.speeds[pad], p.control_every[pad], p.n_valid[pad], p.windows[pad]]
            if mesh is not None:
                sharded = NamedSharding(mesh, PartitionSpec("batch"))
                args = [jax.device_put(a, sharded) if ax == 0 else a
                        for a, ax in zip(args, (v_ax, b_ax, c_ax, t_ax, 0, 0, 0, 0))]
            else:
                args = jax.device_put(args, devices[0])
            result = _run_group(*args, run.dt, initial_body, run.approach, np.int32(p.n_valid[idx].max()),
                                axes=(v_ax, b_ax, c_ax, t_ax), n_steps=n_steps, n_modes=run.n_modes,
                                executor=executor, histories=histories)
            metrics, traj = result if histories else (result, None)
            keep = len(idx)
            for name, value in metrics.items():
                out.setdefault(name, []).append((idx, np.asarray(value)[:keep]))
            if histories:
                hist.append((idx, jax.tree_util.tree_map(lambda a: np.asarray(a)[:keep], traj)))
            bar.update(sum(len(v[0]) for v in out["status"]))
    bar.close()
    gathered = {name: _gather(pieces, n) for name, pieces in out.items()}
    return SweepResult(speed=p.speeds, n_steps=p.n_valid, dt=float(run.dt),
                       histories=_gather_tree(hist, n) if histories else None, **gathered)


def _gather(pieces, n: int) -> np.ndarray:
    """Entries ``(idx, values)`` in input order (n, ...)."""
    first = pieces[0][1]
    full = np.empty((n,) + first.shape[1:], first.dtype)
    for idx, value in pieces:
        full[idx] = value
    return full


def _gather_tree(pieces, n: int):
    """As :func:`_gather`, for pytrees of entries."""
    leaves0, treedef = jax.tree_util.tree_flatten(pieces[0][1])
    columns = [[(idx, leaf) for idx, leaf in zip([p[0] for p in pieces], leaves)]
               for leaves in zip(*[jax.tree_util.tree_leaves(tr) for _, tr in pieces])]
    return jax.tree_util.tree_unflatten(treedef, [_gather(col, n) for col in columns])
