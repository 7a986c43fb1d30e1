"""Physical parameters as pytrees, SI units throughout, validated on construction.

A :class:`Bridge` is a simply supported Euler–Bernoulli span.  A
:class:`Vehicle` is one rigid body (0, 1 or 2 DOFs: none, bounce, bounce and
pitch) on ``n_axles`` axles, each with a primary spring, damper, wheel mass, an
extra axle load and an actuator slot.  The moving force, the sprung mass and
the half-car bogie are all this one description with different data.

Numeric fields are pytree leaves: build a parameter set once (it is checked
then), and differentiate or vmap through it freely.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from .assembly import make_block
from .pytree import pytree_dataclass, static_field
from .validate import NONNEGATIVE, POSITIVE, REAL, Range, check_int, check_positive, check_ranges, is_concrete

STANDARD_GRAVITY = 9.81
"""m/s²; the default of :attr:`Vehicle.gravity`."""


@pytree_dataclass
class Bridge:
    """Simply supported Euler–Bernoulli beam.

    Attributes:
      L: span length [m], > 0.
      E: Young's modulus [Pa], > 0.
      I: second moment of area [m⁴], > 0.
      mu: mass per unit length [kg/m], > 0.
      c: distributed viscous damping [N·s/m²], ≥ 0 (the paper's ``c``);
        modal damping ``C = c·L/2``.
      zeta: modal damping ratio applied to every mode, ≥ 0 and < 1; adds
        ``2·zeta·ω_i·N`` to mode ``i``.  Both may be used together.
    """

    L: Any
    E: Any
    I: Any
    mu: Any
    c: Any = 0.0
    zeta: Any = 0.0

    RANGES = {"L": POSITIVE, "E": POSITIVE, "I": POSITIVE, "mu": POSITIVE, "c": NONNEGATIVE,
              "zeta": Range(lower=0.0, upper=1.0, upper_open=True)}

    def __post_init__(self) -> None:
        check_ranges(self)
        for name in ("L", "E", "I", "mu", "c", "zeta"):
            if is_concrete(getattr(self, name)) and np.ndim(getattr(self, name)) != 0:
                raise ValueError(f"Bridge.{name} must be a scalar, got shape {np.shape(getattr(self, name))}")

    @property
    def EI(self):
        """Flexural rigidity [N·m²]."""
        return self.E * self.I


BODY_DOFS = (0, 1, 2)


@pytree_dataclass
class Vehicle:
    """One rigid body on ``n_axles`` axles.

    Body coordinates are measured from static equilibrium on rigid ground:
    bounce ``r1`` [m, up] and pitch ``r2`` [rad, front end up].  The body point
    above axle ``j`` moves ``b_j = r1 + a_j·r2``.

    Attributes:
      body_mass: ``Mc`` [kg], ≥ 0 (must be > 0 when ``body_dofs`` ≥ 1).
      body_inertia: pitch inertia ``Ic`` [kg·m²] about the centre of mass,
        ≥ 0 (> 0 when ``body_dofs`` = 2).
      axle_offsets: ``a_j`` (n_axles,) [m], the axles' longitudinal
        positions relative to the body's centre of mass, positive forward,
        listed front to rear (strictly decreasing).
      k: primary spring stiffness (n_axles,) [N/m], ≥ 0.
      c: primary damping (n_axles,) [N·s/m], ≥ 0.
      wheel_mass: ``Mw_j`` (n_axles,) [kg], ≥ 0; the wheels follow the rail.
      axle_loads: extra constant downward load at each axle (n_axles,) [N],
        ≥ 0, on top of the weights (a moving force is a vehicle with only
        these).
      gravity: [m/s²], > 0.
      body_dofs: static; 0 (no body), 1 (bounce), 2 (bounce and pitch).
    """

    body_mass: Any
    body_inertia: Any
    axle_offsets: Any
    k: Any
    c: Any
    wheel_mass: Any
    axle_loads: Any
    gravity: Any = STANDARD_GRAVITY
    body_dofs: int = static_field(default=2)

    RANGES = {"body_mass": NONNEGATIVE, "body_inertia": NONNEGATIVE, "axle_offsets": REAL, "k": NONNEGATIVE,
              "c": NONNEGATIVE, "wheel_mass": NONNEGATIVE, "axle_loads": NONNEGATIVE, "gravity": POSITIVE}

    def __post_init__(self) -> None:
        if isinstance(self.body_dofs, bool) or not isinstance(self.body_dofs, (int, np.integer)) or \
                self.body_dofs not in BODY_DOFS:
            raise ValueError(f"Vehicle.body_dofs must be one of 0, 1, 2; got {self.body_dofs!r}")
        names = ("axle_offsets", "k", "c", "wheel_mass", "axle_loads")
        shapes = {}
        for name in names:
            value = getattr(self, name)
            if is_concrete(value):
                arr = np.asarray(value, dtype=float) if _is_numeric(value) else value
                if not _is_numeric(value) or np.ndim(arr) != 1 or np.shape(arr)[0] < 1:
                    raise ValueError(f"Vehicle.{name} must be a 1-D array with one entry per axle, got {value!r}")
                shapes[name] = np.shape(arr)[0]
        if len(set(shapes.values())) > 1:
            raise ValueError(f"Vehicle axle arrays must all have length n_axles; got lengths {shapes}")
        for name in ("body_mass", "body_inertia", "gravity"):
            if is_concrete(getattr(self, name)) and np.ndim(getattr(self, name)) != 0:
                raise ValueError(f"Vehicle.{name} must be a scalar, got shape {np.shape(getattr(self, name))}")
        check_ranges(self)
        if is_concrete(self.axle_offsets):
            a = np.asarray(self.axle_offsets, dtype=float)
            if a.size > 1 and not np.all(np.diff(a) < 0):
                raise ValueError(
                    "Vehicle.axle_offsets must be strictly decreasing (front axle first), "
                    f"got {np.array2string(a)}")
        if self.body_dofs >= 1:
            check_positive("Vehicle.body_mass (a vehicle with a body)", self.body_mass)
            if is_concrete(self.k) and not np.sum(np.asarray(self.k, dtype=float)) > 0:
                raise ValueError("Vehicle.k must have at least one positive spring to carry the body, got "
                                 f"{np.asarray(self.k)}")
        if self.body_dofs == 2:
            check_positive("Vehicle.body_inertia (a body with pitch)", self.body_inertia)
            if is_concrete(self.axle_offsets) and np.size(self.axle_offsets) < 2:
                raise ValueError("Vehicle.body_dofs = 2 (pitch) needs at least 2 axles, "
                                 f"got {np.size(self.axle_offsets)}")
            if is_concrete((self.k, self.axle_offsets)):
                kk = np.asarray(self.k, dtype=float)
                aa = np.asarray(self.axle_offsets, dtype=float)
                if np.count_nonzero(kk > 0) < 2 or len(set(aa[kk > 0])) < 2:
                    raise ValueError("Vehicle.k must be positive at two axles at different offsets "
                                     "to carry a pitching body")

    @property
    def n_axles(self) -> int:
        """Number of axles (static)."""
        return int(np.shape(self.axle_offsets)[0])

    @property
    def spread(self):
        """Distance from the front to the rear axle [m] (a float when the offsets are concrete)."""
        if is_concrete(self.axle_offsets):
            a = np.asarray(self.axle_offsets, dtype=float)
            return float(a[0] - a[-1])
        a = jnp.asarray(self.axle_offsets)
        return a[0] - a[-1]

    @property
    def n_dofs(self) -> int:
        """Body DOFs the simulator integrates (``body_dofs``)."""
        return self.body_dofs

    @property
    def n_actuators(self) -> int:
        """One actuator per axle, in parallel with its primary suspension."""
        return self.n_axles

    def assemble(self, statics: bool = True):
        """This vehicle as one block of the simulator's linear multibody form (:mod:`vbi_jax.assembly`);
        ``statics=False`` leaves the static axle loads at zero (a controller's model needs none)."""
        a = jnp.asarray(self.axle_offsets)
        nb = self.body_dofs
        dtype = jnp.result_type(a, self.body_mass, float)
        weight = jnp.zeros((nb,), dtype)
        if nb:
            weight = weight.at[0].set(self.body_mass * self.gravity)
        return make_block(mass=self.body_mass_diag().astype(dtype), weight=weight, axle_map=self.body_map(),
                          k=self.k, c=self.c, wheel_mass=self.wheel_mass, axle_loads=self.axle_loads, lead=a - a[0],
                          sec_map=jnp.zeros((0, nb), dtype), sec_upper=jnp.zeros((0, nb), dtype),
                          ks=jnp.zeros((0,), dtype), cs=jnp.zeros((0,), dtype), gravity=self.gravity,
                          actuation="primary", slots=(0 if nb >= 1 else -1, 1 if nb == 2 else -1), statics=statics)

    def body_map(self):
        """``T`` (n_axles, body_dofs): body point displacements ``b = T r``."""
        a = jnp.asarray(self.axle_offsets)
        cols = [jnp.ones_like(a), a][: self.body_dofs]
        if not cols:
            return jnp.zeros((a.shape[0], 0), a.dtype)
        return jnp.stack(cols, axis=1)

    def body_mass_diag(self):
        """Diagonal of the body mass matrix (body_dofs,): ``(Mc, Ic)``."""
        dtype = jnp.result_type(self.body_mass, self.body_inertia, float)
        m = jnp.stack([jnp.asarray(self.body_mass, dtype), jnp.asarray(self.body_inertia, dtype)])
        return m[: self.body_dofs]

    def static_axle_loads(self):
        """``P_j`` (n_axles,) [N]: static share of the weight plus wheel weight and axle load.

        The body's equilibrium on rigid ground (:func:`vbi_jax.assembly.static_axle_loads`); for two
        axles the springs' share is the lever rule ``Mc·g·d2/(d1+d2)``, ``Mc·g·d1/(d1+d2)``.
        """
        return self.assemble().static_loads[0]


def _is_numeric(value: Any) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


def _per_axle(name: str, value: Any, n: int) -> np.ndarray:
    if not _is_numeric(value):
        raise ValueError(f"{name} must be a number or {n} numbers, got {value!r}")
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full((n,), float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a number or {n} numbers (one per axle), got shape {arr.shape}")
    return arr


def moving_force(loads: Any, offsets: Any = (0.0,), *, gravity: float = STANDARD_GRAVITY) -> Vehicle:
    """Constant forces [N] moving with the vehicle: no body, no wheel mass.

    ``offsets`` [m] are front to rear (strictly decreasing), e.g. ``(0.0, -2.5)``.
    """
    a = np.atleast_1d(np.asarray(offsets, dtype=float))
    n = a.shape[0]
    check_int("number of axles", n, lower=1)
    return Vehicle(body_mass=0.0, body_inertia=0.0, axle_offsets=a, k=np.zeros(n), c=np.zeros(n),
                   wheel_mass=np.zeros(n), axle_loads=_per_axle("loads", loads, n), gravity=gravity,
                   body_dofs=0)


def sprung_mass(mass: float, k: float, c: float = 0.0, wheel_mass: float = 0.0, *,
                gravity: float = STANDARD_GRAVITY) -> Vehicle:
    """One body [kg] on one axle: bounce only (the paper's Biggs verification vehicle)."""
    return Vehicle(body_mass=float(mass), body_inertia=0.0, axle_offsets=np.zeros(1),
                   k=_per_axle("k", k, 1), c=_per_axle("c", c, 1), wheel_mass=_per_axle("wheel_mass", wheel_mass, 1),
                   axle_loads=np.zeros(1), gravity=gravity, body_dofs=1)


def half_car(body_mass: float, body_inertia: float, d1: float, d2: float, k: Any, c: Any,
             wheel_mass: Any, *, gravity: float = STANDARD_GRAVITY) -> Vehicle:
    """Two-axle body with bounce and pitch; front axle ``d1`` ahead of, rear ``d2`` behind the centre [m].

    ``k``, ``c``, ``wheel_mass`` are one value for both axles or ``(front, rear)``.
    """
    check_positive("d1", d1)
    check_positive("d2", d2)
    return Vehicle(body_mass=float(body_mass), body_inertia=float(body_inertia),
                   axle_offsets=np.array([float(d1), -float(d2)]), k=_per_axle("k", k, 2), c=_per_axle("c", c, 2),
                   wheel_mass=_per_axle("wheel_mass", wheel_mass, 2), axle_loads=np.zeros(2), gravity=gravity,
                   body_dofs=2)


def paper_bogie() -> Vehicle:
    """The paper's half-car bogie (Table 1): Mc 3040 kg, Ic 2080 kg·m², Mw 1780 kg,
    k 9e4 N/m, c 4.2e3 N·s/m, d1 = d2 = 1.25 m."""
    return half_car(3.04e3, 2080.0, 1.25, 1.25, k=9e4, c=4.2e3, wheel_mass=1.78e3)


def paper_bridge() -> Bridge:
    """The paper's bridge (Table 1): L 60 m, E 2.07e11 Pa, I 0.174 m⁴, μ 20000 kg/m, c 1750 N·s/m²."""
    return Bridge(L=60.0, E=2.07e11, I=0.174, mu=2.0e4, c=1750.0)


def biggs_vehicle() -> Vehicle:
    """The paper's Section 2.3 verification vehicle (Biggs 1964): 5.75 t on 1595 kN/m, undamped, Mw = 0."""
    return sprung_mass(5.75e3, 1.595e6, 0.0, 0.0)


def biggs_bridge() -> Bridge:
    """The paper's Section 2.3 verification beam: L 25 m, E 2.87 GPa, I 2.9 m⁴, μ 2303 kg/m, undamped."""
    return Bridge(L=25.0, E=2.87e9, I=2.9, mu=2303.0)
