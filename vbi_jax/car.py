"""The full railway car: a car body on secondary suspension over two bogies over four wheelsets.

The standard vertical 10-DOF car: car-body bounce ``z_c`` and pitch ``θ_c``, each bogie's bounce
``z_bi`` and pitch ``θ_bi`` (i = 1 front, 2 rear) and four wheelset bounces.  As in the paper's
bogie (``MODEL.md``) the wheelsets never leave the rail: their bounce is the rail's, so the
simulator integrates six DOFs ``r = (z_c, θ_c, z_b1, θ_b1, z_b2, θ_b2)`` and the wheelsets' inertia
acts on the beam.  Pitch is positive when the front rises; coordinates are from static equilibrium.

Geometry: bogie centres ``±l_c`` from the car body's centre of mass (``bogie_half_distance``),
wheelsets ``±l_t`` from each bogie centre (``half_wheelbase``); the axles, front to rear, are at
``l_c + l_t, l_c − l_t, −l_c + l_t, −l_c − l_t``.  The secondary suspension of bogie ``i`` (one
spring–damper per bogie, both sides together) joins the car-body point above the bogie centre to the
bogie centre; the primary of axle ``j`` (both sides together) joins the bogie-frame point above the
wheelset to it.  Actuators (``actuation``) sit in parallel with the four primaries or with the two
secondaries.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from .pytree import pytree_dataclass, static_field
from .validate import NONNEGATIVE, POSITIVE, check_choice, check_ranges, is_concrete
from .assembly import ACTUATIONS, make_block
from .params import STANDARD_GRAVITY, Bridge


def _check_shape(name: str, value, n: int) -> None:
    if is_concrete(value) and np.ndim(value) not in (0,) and np.shape(value) != (n,):
        raise ValueError(f"{name} must be a number or {n} numbers, got shape {np.shape(value)}")


@pytree_dataclass
class Car:
    """A railway car with two bogies (see the module docstring); SI units.

    Attributes:
      body_mass: car body ``M_c`` [kg], > 0; body_inertia: its pitch inertia ``I_c`` [kg·m²], > 0.
      bogie_mass: each bogie frame ``M_t`` [kg], > 0; bogie_inertia: its pitch inertia ``I_t`` [kg·m²], > 0.
      wheel_mass: each wheelset ``M_w`` [kg], ≥ 0: a number or (4,) front to rear.
      bogie_half_distance: ``l_c`` [m], > ``half_wheelbase``; half_wheelbase: ``l_t`` [m], > 0.
      k1, c1: primary stiffness [N/m] (> 0) and damping [N·s/m] (≥ 0) per wheelset: a number or (4,).
      k2, c2: secondary stiffness [N/m] (> 0) and damping [N·s/m] (≥ 0) per bogie: a number or (2,).
      gravity: [m/s²], > 0.
      actuation: static, ``"primary"`` (four actuators, the paper's layout per bogie) or ``"secondary"``
        (two, between car body and bogies).
    """

    body_mass: Any
    body_inertia: Any
    bogie_mass: Any
    bogie_inertia: Any
    wheel_mass: Any
    bogie_half_distance: Any
    half_wheelbase: Any
    k1: Any
    c1: Any
    k2: Any
    c2: Any
    gravity: Any = STANDARD_GRAVITY
    actuation: str = static_field(default="primary")

    RANGES = {"body_mass": POSITIVE, "body_inertia": POSITIVE, "bogie_mass": POSITIVE, "bogie_inertia": POSITIVE,
              "wheel_mass": NONNEGATIVE, "bogie_half_distance": POSITIVE, "half_wheelbase": POSITIVE, "k1": POSITIVE,
              "c1": NONNEGATIVE, "k2": POSITIVE, "c2": NONNEGATIVE, "gravity": POSITIVE}

    def __post_init__(self) -> None:
        check_choice("Car.actuation", self.actuation, ACTUATIONS)
        for name in ("body_mass", "body_inertia", "bogie_mass", "bogie_inertia", "bogie_half_distance",
                     "half_wheelbase", "gravity"):
            if is_concrete(getattr(self, name)) and np.ndim(getattr(self, name)) != 0:
                raise ValueError(f"Car.{name} must be a scalar, got shape {np.shape(getattr(self, name))}")
        for name, n in (("wheel_mass", 4), ("k1", 4), ("c1", 4), ("k2", 2), ("c2", 2)):
            _check_shape(f"Car.{name}", getattr(self, name), n)
        check_ranges(self)
        if is_concrete((self.bogie_half_distance, self.half_wheelbase)) and not (
                float(self.bogie_half_distance) > float(self.half_wheelbase)):
            raise ValueError("Car.bogie_half_distance must exceed Car.half_wheelbase (the bogies may not "
                             f"overlap), got {float(self.bogie_half_distance):g} <= {float(self.half_wheelbase):g} m")

    n_axles = 4
    n_dofs = 6

    @property
    def n_actuators(self) -> int:
        return 4 if self.actuation == "primary" else 2

    @property
    def axle_offsets(self):
        """(4,) [m] axle positions relative to the car body's centre of mass, front to rear."""
        lc, lt = self.bogie_half_distance, self.half_wheelbase
        return jnp.stack([lc + lt, lc - lt, -lc + lt, -lc - lt])

    @property
    def spread(self):
        """Front to rear axle [m]."""
        if is_concrete((self.bogie_half_distance, self.half_wheelbase)):
            return 2.0 * (float(self.bogie_half_distance) + float(self.half_wheelbase))
        return 2.0 * (self.bogie_half_distance + self.half_wheelbase)

    def assemble(self, statics: bool = True):
        """The car as one block of :mod:`vbi_jax.assembly` (DOFs ``z_c, θ_c, z_b1, θ_b1, z_b2, θ_b2``)."""
        dtype = jnp.result_type(self.body_mass, self.bogie_mass, self.bogie_half_distance, float)
        lc, lt = jnp.asarray(self.bogie_half_distance, dtype), jnp.asarray(self.half_wheelbase, dtype)
        one, zero = jnp.ones((), dtype), jnp.zeros((), dtype)
        row = lambda *v: jnp.stack([jnp.asarray(x, dtype) for x in v])  # noqa: E731
        T = jnp.stack([row(zero, zero, one, lt, zero, zero), row(zero, zero, one, -lt, zero, zero),
                       row(zero, zero, zero, zero, one, lt), row(zero, zero, zero, zero, one, -lt)])
        U = jnp.stack([row(one, lc, zero, zero, zero, zero), row(one, -lc, zero, zero, zero, zero)])
        lower = jnp.stack([row(zero, zero, one, zero, zero, zero), row(zero, zero, zero, zero, one, zero)])
        mass = row(self.body_mass, self.body_inertia, self.bogie_mass, self.bogie_inertia, self.bogie_mass,
                   self.bogie_inertia)
        g = self.gravity
        weight = row(self.body_mass * g, zero, self.bogie_mass * g, zero, self.bogie_mass * g, zero)
        offsets = self.axle_offsets

        def per(value, n):
            return jnp.broadcast_to(jnp.asarray(value, dtype), (n,))

        return make_block(mass=mass, weight=weight, axle_map=T, k=per(self.k1, 4), c=per(self.c1, 4),
                          wheel_mass=per(self.wheel_mass, 4), axle_loads=jnp.zeros((4,), dtype),
                          lead=offsets - offsets[0], sec_map=U - lower, sec_upper=U, ks=per(self.k2, 2),
                          cs=per(self.c2, 2), gravity=g, actuation=self.actuation, slots=(0, 1), statics=statics)

    def static_axle_loads(self):
        """``P_j`` (4,) [N]: each wheelset's static load (the car's weight shared by the bogies, the
        bogies' by their wheelsets, plus the wheelsets' own)."""
        return self.assemble().static_loads[0]


ZENG2014_SOURCE = ("Z.-P. Zeng, Z.-W. Yu, Y.-G. Zhao, W.-T. Xu, L.-K. Chen, P. Lou, \"Numerical simulation of "
                   "vertical random vibration of train-slab track-bridge interaction system by PEM\", Shock and "
                   "Vibration 2014, 304219 (doi:10.1155/2014/304219), Tables 1 and 2")
"""Where :func:`zeng2014_trailer_car`, :func:`zeng2014_motor_car` and :func:`zeng2014_bridge` come from."""

ZENG2014_CAR_LENGTH = 2 * (8.6875 + 3.45)
"""Car length [m]: twice (half the bogie distance + the bogie centre's distance to the car end, 3.45 m)
= 24.275 m; the distance between successive cars' front axles in a coupled train."""


def zeng2014_trailer_car(actuation: str = "primary") -> Car:
    """The trailer car of :data:`ZENG2014_SOURCE` (Table 1): M_c 44 t, I_c 2.7e6 kg·m², M_t 2.4 t,
    I_t 2.2e3 kg·m², M_w 2.4 t, k2 6e5 N/m, c2 8e4 N·s/m, k1 1.4e6 N/m, c1 8e4 N·s/m, l_c 8.6875 m,
    l_t 1.25 m.  Its printed natural frequencies (car body 0.75 / 0.84 Hz bounce / pitch, bogie
    6.00 / 7.10 Hz) are those of this model on rigid track (``tests/test_train.py``)."""
    return Car(body_mass=4.4e4, body_inertia=2.7e6, bogie_mass=2.4e3, bogie_inertia=2.2e3, wheel_mass=2.4e3,
               bogie_half_distance=8.6875, half_wheelbase=1.25, k1=1.4e6, c1=8.0e4, k2=6.0e5, c2=8.0e4,
               actuation=actuation)


def zeng2014_motor_car(actuation: str = "primary") -> Car:
    """The motor car of :data:`ZENG2014_SOURCE` (Table 1): M_c 48 t, I_c 2.7e6 kg·m², M_t 3.2 t,
    I_t 7.2e3 kg·m², M_w 2.4 t, k2 8e5 N/m, c2 9e4 N·s/m, k1 2.08e6 N/m, c1 6e4 N·s/m, l_c 8.6875 m,
    l_t 1.25 m.  (The table's bogie frequencies for this car, 4.78 / 6.28 Hz, are this model's pitch and
    bounce: printed in swapped rows.)"""
    return Car(body_mass=4.8e4, body_inertia=2.7e6, bogie_mass=3.2e3, bogie_inertia=7.2e3, wheel_mass=2.4e3,
               bogie_half_distance=8.6875, half_wheelbase=1.25, k1=2.08e6, c1=6.0e4, k2=8.0e5, c2=9.0e4,
               actuation=actuation)


ZENG2014_SPAN = 32.5
"""[m]: the span for which the girder of :data:`ZENG2014_SOURCE` (Table 2; the span is not printed there)
has its printed first two frequencies, 5.72 and 22.89 Hz, as a simply supported Euler–Bernoulli beam."""


def zeng2014_bridge(zeta: float = 0.05) -> Bridge:
    """The simply supported girder of :data:`ZENG2014_SOURCE` (Table 2): E 3.45e10 Pa, I 12.744 m⁴,
    μ 2.972e4 kg/m, damping ratio 0.05 (``zeta``; EN 1991-2 Table 6.6 prescribes 1 % for a prestressed
    span of 20 m or more in the deck-acceleration check), on :data:`ZENG2014_SPAN`: f1 = 5.72 Hz."""
    return Bridge(L=ZENG2014_SPAN, E=3.45e10, I=12.744, mu=2.972e4, zeta=zeta)
