"""Parameter ranges checked inside a traced run: the twin of the checks made before compiling.

Every parameter class declares its accepted ranges once, as ``RANGES = {field: Range}``
(:class:`~vbi_jax.validate.Range`).  On concrete values the constructors raise a ``ValueError``
naming the parameter.  Under ``jax.grad``, ``jax.vmap`` or ``jax.jit`` a parameter is a tracer, the
constructor cannot look at it, and the same ranges are checked here, inside the rollout: the run's
status becomes ``"invalid parameter"`` with the parameter's name (:func:`status_name`), and the
rollout's outputs, and so any gradient through them, are NaN instead of a plausible number.

What is checked inside a run (:data:`PARAMETERS`): the speed (> 0), the rail profile's numbers
(finite), the time step against the RK4 stability limit of the bridge's highest mode, and every field
in a ``RANGES`` table of the vehicle, the bridge, the controller and what it holds (actuator, bump stop,
sensors).  A vehicle made too stiff for the time step under a trace is not in this list: its run grows
without bound and ends with the status ``"non-finite"``.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .actuator import Actuator, BumpStop
from .bridge import fastest_modal_rate
from .car import Car
from .controllers import PID, SMC, Skyhook
from .integrate import RK4_STABILITY_LIMIT
from .irregularity import TabulatedProfile
from .params import Bridge, Vehicle
from .sensors import Channel, Sensors
from .validate import POSITIVE, REAL, Range

RANGED = (Bridge, Vehicle, Car, PID, Skyhook, SMC, Actuator, BumpStop, Sensors, Channel)
"""The classes whose ``RANGES`` are checked inside a run."""
PARAMETERS = (("speed", str(POSITIVE)), ("track", "finite numbers"),
              ("dt", f"at most {RK4_STABILITY_LIMIT}/ω_max of the bridge's highest mode (RK4 stability)"),
              *((f"{cls.__name__}.{field}", str(accepted)) for cls in RANGED for field, accepted in cls.RANGES.items()))
"""``(name, accepted range)`` of every parameter checked inside a run, in the order of their codes."""
FIRST_CODE = 3
"""The status code of the first entry of :data:`PARAMETERS` (codes 0–2: ok, non-finite, out of bounds)."""
INDEX = {name: i for i, (name, _) in enumerate(PARAMETERS)}
SMALL = 64
"""Values of at most this many elements are tested element by element with their bounds stored per element
(:func:`first_invalid`)."""
STABLE = Range(upper=RK4_STABILITY_LIMIT)
"""``dt · ω_max`` of the bridge's highest mode: at most the RK4 stability limit (a NaN counts as infinite)."""


def status_name(code: int) -> str:
    """``"invalid parameter PID.kp (accepted: [0, inf))"`` for a parameter's code; ``None`` for 0–2."""
    i = int(code) - FIRST_CODE
    if not 0 <= i < len(PARAMETERS):
        return None
    name, accepted = PARAMETERS[i]
    return f"invalid parameter {name} (accepted: {accepted})"


def _ranged(obj):
    """``(name, value, Range)`` for every ranged field of ``obj`` and of the parameter objects it holds."""
    if isinstance(obj, (tuple, list)):
        for item in obj:
            yield from _ranged(item)
        return
    if not dataclasses.is_dataclass(obj) or isinstance(obj, type):
        return
    ranges = type(obj).RANGES if isinstance(obj, RANGED) else {}
    for field in dataclasses.fields(obj):
        value = getattr(obj, field.name)
        if value is None or field.metadata.get("static"):
            continue
        if field.name in ranges:
            yield f"{type(obj).__name__}.{field.name}", value, ranges[field.name]
        else:
            yield from _ranged(value)


def checks(crossing) -> list:
    """``(code, value, Range)`` for every parameter of ``crossing`` (a :class:`~vbi_jax.rollout.Crossing`)
    that :data:`PARAMETERS` lists, in the order they are reported (the first one out of its range wins)."""
    found = [("speed", crossing.speed, POSITIVE)]
    if crossing.track is not None:
        track = crossing.track
        numbers = (track.values,) if isinstance(track, TabulatedProfile) else (
            track.amplitude, track.wavenumber, track.phase)  # a Profile's start/stop may be ±inf: no bounds
        found += [("track", a, REAL) for a in numbers]
    found += _ranged((crossing.vehicle, crossing.bridge, crossing.controller))
    rate = fastest_modal_rate(crossing.bridge, crossing.n_modes)  # after the ranges: a NaN or negative μ is named
    found.append(("dt", jnp.nan_to_num(rate * crossing.dt, nan=jnp.inf), STABLE))
    return [(FIRST_CODE + INDEX[name], value, accepted) for name, value, accepted in found]


def _bounds(accepted: Range) -> tuple:
    """``(lower, upper, lower_open, upper_open, allow_inf)`` of a range, its missing bounds infinite."""
    return (-np.inf if accepted.lower is None else accepted.lower,
            np.inf if accepted.upper is None else accepted.upper,
            accepted.lower_open, accepted.upper_open, accepted.allow_inf)


def _within(x, lower, upper, lower_open, upper_open, allow_inf):
    """Elementwise: ``x`` lies in the range given by the bounds (scalars, or arrays of ``x``'s shape)."""
    ok = jnp.isfinite(x) | (allow_inf & (x == jnp.inf))
    return ok & jnp.where(lower_open, x > lower, x >= lower) & jnp.where(upper_open, x < upper, x <= upper)


def first_invalid(crossing):
    """The status code of the first parameter of ``crossing`` out of its range, 0 if none (int32).

    The parameters' elements are tested at once, each against its own bounds: one fused test instead of
    one per parameter (each a kernel of its own in the compiled program).  A value of more than
    :data:`SMALL` elements (a rail profile) is tested alone against its range's scalar bounds and enters
    as one element, so that no bound is stored per element of it."""
    found = checks(crossing)
    dtype = jnp.result_type(*(value for _, value, _ in found), float)
    values, ranges = [], []
    for _, value, accepted in found:
        v = jnp.ravel(jnp.asarray(value)).astype(dtype)
        if v.size > SMALL:
            v, accepted = jnp.where(jnp.all(_within(v, *_bounds(accepted))), 0.0, jnp.nan)[None].astype(dtype), REAL
        values.append(v)
        ranges.append(_bounds(accepted))
    per_element = [np.concatenate([np.full(v.shape, bound[i]) for v, bound in zip(values, ranges)]) for i in range(5)]
    lower, upper = (jnp.asarray(b, dtype) for b in per_element[:2])  # in the values' dtype, as a Python float
    ok = _within(jnp.concatenate(values), lower, upper, *per_element[2:])
    position = np.concatenate([np.full(v.shape, i) for i, v in enumerate(values)])
    first = jnp.min(jnp.where(ok, len(found), position))
    return jnp.asarray([code for code, _, _ in found] + [0], jnp.int32)[first]
