"""``simulate``: one crossing's full time history (the rollout with the history reducer)."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from . import controllers as ctl
from .budget import HISTORY_BUDGET, sample_bytes
from .plan import Run, plan
from .pytree import replace
from .reduce import History
from .rollout import Executor, cast_floats, rollout
from .trajectory import Trajectory, raise_if_failed
from .validate import check_positive


def history_bytes(crossing) -> float:
    """An upper bound [bytes] on the time history of ``crossing`` kept by :class:`~vbi_jax.History`
    (:func:`vbi_jax.budget.sample_bytes` per sample)."""
    return sample_bytes(crossing.vehicle, crossing.n_modes) * crossing.n_steps


def simulate(vehicle, bridge, controller=None, *, speed, run: Run = Run(), track=None, initial_body=None,
             dtype: Any = None, check: bool = False, max_bytes: float = HISTORY_BUDGET) -> Trajectory:
    """Run one crossing at constant ``speed`` [m/s] and return its :class:`~vbi_jax.Trajectory`.

    Args:
      vehicle, bridge: parameter pytrees (:class:`~vbi_jax.Vehicle`, :class:`~vbi_jax.Car` or
        :class:`~vbi_jax.Train`; :class:`~vbi_jax.Bridge`).
      controller: ``Passive()`` (default), ``PID``, ``SMC`` or ``Skyhook``, each with its
        :class:`~vbi_jax.Actuator`.
      speed: [m/s], > 0.  The front axle is ``run.approach`` metres before the left support at t = 0.
      run: a :class:`~vbi_jax.Run`: time step, duration, modes, approach (its window is not used here:
        :func:`~vbi_jax.summary` takes one).
      track: the rail's vertical irregularity, a :class:`vbi_jax.irregularity.Profile` or
        ``TabulatedProfile`` ``r(x)`` [m] in the axles' coordinate ``ξ`` (0 at the left support): the
        wheels follow beam + profile on the span and the profile on the approach and exit track.  A
        Profile of more than ``irregularity.TABULATE_ABOVE`` cosines is tabulated over the rail the
        axles travel (cubic Hermite, relative error ~1e-5).  ``None``: smooth rail.
      initial_body: optional ``(r0, ṙ0)``, each (body_dofs,): the body's initial displacement
        [m, rad] and velocity from static equilibrium (default at rest); the beam starts at rest.
      dtype: cast every parameter to this floating dtype (e.g. ``jnp.float32``).
      check: raise :class:`~vbi_jax.DivergedError` (with the step and time) if the run goes non-finite
        or leaves physical bounds; either way the trajectory's ``status`` and ``failed_step`` say so.
      max_bytes: refuse (before compiling) a run whose time history would need more memory than this
        [bytes] (:func:`history_bytes`; default :data:`HISTORY_BUDGET`).

    Returns:
      A :class:`~vbi_jax.Trajectory`.  Differentiable w.r.t. every numeric leaf of ``vehicle``,
      ``bridge``, ``controller`` and ``speed`` (``run`` sets the number of steps: pass
      ``Run(duration=...)`` when ``speed`` or ``bridge.L`` is traced).

    Raises:
      ValueError: bad input, naming the parameter and the accepted range, before anything is compiled.
    """
    controller = ctl.Passive() if controller is None else controller
    if dtype is not None:
        try:
            floating = jnp.issubdtype(jnp.dtype(dtype), jnp.floating)
        except TypeError:
            floating = False
        if not floating:
            raise ValueError(f"dtype must be a floating dtype (jnp.float32, jnp.float64) or None, got {dtype!r}")
    crossing = plan(vehicle, bridge, controller, speed=speed, run=run, track=track, initial_body=initial_body)
    check_positive("max_bytes", max_bytes)
    need = history_bytes(crossing)
    if need > max_bytes:
        raise ValueError(f"the time history of {crossing.n_steps} steps needs about {need / 1e9:.3g} GB, over "
                         f"max_bytes = {max_bytes / 1e9:.3g} GB: shorten Run.duration, raise Run.dt, pass a larger "
                         "max_bytes, or keep only windowed metrics (vj.rollout(vj.plan(...), vj.Metrics(...)) or "
                         "vj.sweep: memory independent of the steps)")
    if dtype is not None:
        parts = ("vehicle", "bridge", "controller", "speed", "dt", "initial_body", "track")
        cast = cast_floats(tuple(getattr(crossing, p) for p in parts), jnp.dtype(dtype))
        crossing = replace(crossing, **dict(zip(parts, cast)))
    traj = rollout(crossing, History(), Executor())
    if check:
        raise_if_failed(traj.status, traj.failed_step, run.dt)
    return traj
