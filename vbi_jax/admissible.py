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

from .actuator import Actuator, BumpStop
from .bridge import fastest_modal_rate
from .car import Car
from .controllers import PID, SMC, Skyhook
from .integrate import RK4_STABILITY_LIMIT
from .irregularity import TabulatedProfile
from .params import Bridge, Vehicle
from .sensors import Channel, Sensors
from .validate import POSITIVE, REAL

RANGED = (Bridge, Vehicle, Car, PID, Skyhook, SMC, Actuator, BumpStop, Sensors, Channel)
"""The classes whose ``RANGES`` are checked inside a run."""
PARAMETERS = (("speed", str(POSITIVE)), ("track", "finite numbers"),
              ("dt", f"at most {RK4_STABILITY_LIMIT}/ω_max of the bridge's highest mode (RK4 stability)"),
              *((f"{cls.__name__}.{field}", str(accepted)) for cls in RANGED for field, accepted in cls.RANGES.items()))
"""``(name, accepted range)`` of every parameter checked inside a run, in the order of their codes."""
FIRST_CODE = 3
"""The status code of the first entry of :data:`PARAMETERS` (codes 0–2: ok, non-finite, out of bounds)."""
INDEX = {name: i for i, (name, _) in enumerate(PARAMETERS)}


def status_name(code: int) -> str:
    """``"invalid parameter PID.kp (accepted: [0, inf))"`` for a parameter's code; ``None`` for 0–2."""
    i = int(code) - FIRST_CODE
    if not 0 <= i < len(PARAMETERS):
        return None
    name, accepted = PARAMETERS[i]
    return f"invalid parameter {name} (accepted: {accepted})"


def _ranged(obj):
    """``(name, holds)`` for every ranged field of ``obj`` and of the parameter objects it holds."""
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
            yield f"{type(obj).__name__}.{field.name}", ranges[field.name].holds(value)
        else:
            yield from _ranged(value)


def checks(crossing) -> list:
    """``(code, holds)`` for every parameter of ``crossing`` (a :class:`~vbi_jax.rollout.Crossing`)
    that :data:`PARAMETERS` lists; ``holds`` a traced bool scalar."""
    found = [("speed", POSITIVE.holds(crossing.speed))]
    if crossing.track is not None:
        track = crossing.track
        numbers = (track.values,) if isinstance(track, TabulatedProfile) else (
            track.amplitude, track.wavenumber, track.phase)  # a Profile's start/stop may be ±inf: no bounds
        found.append(("track", jnp.all(jnp.stack([REAL.holds(a) for a in numbers]))))
    found += _ranged((crossing.vehicle, crossing.bridge, crossing.controller))
    rate = fastest_modal_rate(crossing.bridge, crossing.n_modes)  # after the ranges: a NaN or negative μ is named
    found.append(("dt", jnp.all(jnp.nan_to_num(rate * crossing.dt, nan=jnp.inf) <= RK4_STABILITY_LIMIT)))
    return [(FIRST_CODE + INDEX[name], holds) for name, holds in found]


def first_invalid(crossing):
    """The status code of the first parameter of ``crossing`` out of its range, 0 if none (int32)."""
    found = checks(crossing)
    codes = jnp.asarray([code for code, _ in found], jnp.int32)
    bad = ~jnp.stack([holds for _, holds in found])
    return jnp.where(jnp.any(bad), codes[jnp.argmax(bad)], 0).astype(jnp.int32)
