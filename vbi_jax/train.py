"""Trains: vehicles of one kind in a row, at constant speed, entering the span one after another.

A :class:`Train` holds its vehicles stacked (every leaf with a leading vehicle axis: one structure,
any values — motor and trailer cars mix freely) and where each vehicle's front axle is, behind the
train's front axle.  The simulator lowers it to one block per vehicle (:mod:`vbi_jax.assembly`): the
cost per step grows linearly with the number of axles.

>>> import vbi_jax as vj
>>> t = vj.train([vj.zeng2014_motor_car(), vj.zeng2014_trailer_car()], spacing=vj.ZENG2014_CAR_LENGTH)
>>> t.n_axles, round(float(t.spread), 3)
(8, 44.525)
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .pytree import pytree_dataclass
from .validate import check_int, check_real, is_concrete
from .car import ZENG2014_CAR_LENGTH, Car, zeng2014_motor_car, zeng2014_trailer_car
from .params import Vehicle, moving_force

MEMBER_TYPES = (Vehicle, Car)


@pytree_dataclass
class Train:
    """``V`` vehicles of one structure in a row.

    Attributes:
      vehicles: a :class:`~vbi_jax.Vehicle` or :class:`~vbi_jax.Car` whose every leaf has a leading
        axis of length ``V`` (build it with :func:`train`).
      positions: (V,) [m]: how far each vehicle's front axle is behind the train's front axle
        (``positions[0] = 0``, increasing; each vehicle starts behind the previous one's last axle).
    """

    vehicles: Any
    positions: Any

    def __post_init__(self) -> None:
        if not isinstance(self.vehicles, MEMBER_TYPES):
            raise ValueError(f"Train.vehicles must be stacked Vehicles or Cars, got {type(self.vehicles).__name__}")
        shape = np.shape(self.positions)
        if len(shape) != 1 or shape[0] < 1:
            raise ValueError(f"Train.positions must be a 1-D array, one per vehicle, got shape {shape}")
        lengths = {np.shape(leaf)[0] if np.ndim(leaf) >= 1 else None for leaf in jax.tree_util.tree_leaves(self.vehicles)}
        if lengths != {shape[0]}:
            raise ValueError(f"Train.vehicles must carry a leading vehicle axis of length len(positions) = {shape[0]} "
                             f"on every leaf (build trains with vbi_jax.train), got leading lengths {lengths}")
        if is_concrete(self.positions):
            p = np.asarray(self.positions, dtype=float)
            check_real("Train.positions", p)
            if p[0] != 0.0:
                raise ValueError(f"Train.positions[0] must be 0 (the front vehicle), got {p[0]:g}")
        if is_concrete((self.positions, geometry(self.vehicles))):
            p = np.asarray(self.positions, dtype=float)
            with jax.ensure_compile_time_eval():
                spreads = np.asarray(jax.vmap(lambda v: jnp.asarray(v.spread))(self.vehicles), dtype=float)
            gaps = np.diff(p) - spreads[:-1]
            if np.any(gaps <= 0):
                i = int(np.argmax(gaps <= 0))
                raise ValueError(f"Train.positions: vehicle {i + 1} starts at {p[i + 1]:g} m, not behind vehicle "
                                 f"{i}'s last axle at {p[i] + spreads[i]:g} m; the spacing must exceed each "
                                 "vehicle's axle spread")

    @property
    def n_vehicles(self) -> int:
        return int(np.shape(self.positions)[0])

    def vehicle(self, i: int):
        """The ``i``-th vehicle (front = 0)."""
        return jax.tree_util.tree_map(lambda a: a[i], self.vehicles)

    @property
    def n_axles(self) -> int:
        return self.n_vehicles * self.vehicle(0).n_axles

    @property
    def n_dofs(self) -> int:
        return self.n_vehicles * self.vehicle(0).n_dofs

    @property
    def n_actuators(self) -> int:
        return self.n_vehicles * self.vehicle(0).n_actuators

    @property
    def spread(self):
        """Front axle to the last vehicle's last axle [m]."""
        last = self.vehicle(self.n_vehicles - 1).spread
        if is_concrete((self.positions, geometry(self.vehicles))):
            return float(np.asarray(self.positions, dtype=float)[-1]) + float(last)
        return jnp.asarray(self.positions)[-1] + last

    def assemble(self, statics: bool = True):
        """One block per vehicle (:mod:`vbi_jax.assembly`), each vehicle's axles shifted back by its position."""
        stacked = jax.vmap(lambda v: v.assemble(statics))(self.vehicles)
        asm = jax.tree_util.tree_map(lambda a: a[:, 0], stacked)
        return dataclasses.replace(asm, lead=asm.lead - jnp.asarray(self.positions, asm.lead.dtype)[:, None])


def geometry(vehicle):
    """The leaves a vehicle's axle positions depend on (a Vehicle's offsets, a Car's lengths, a Train's
    positions and its vehicles'): what must be concrete to set durations and track tables."""
    if isinstance(vehicle, Train):
        return (vehicle.positions, geometry(vehicle.vehicles))
    if isinstance(vehicle, Car):
        return (vehicle.bogie_half_distance, vehicle.half_wheelbase)
    return vehicle.axle_offsets


def train(vehicles: Sequence, spacing: Any = None, *, positions: Any = None) -> Train:
    """A :class:`Train` of ``vehicles`` (front first; all Vehicles with one number of axles and body DOFs,
    or all Cars with one actuation), their front axles ``spacing`` [m] apart (a number, or one per gap:
    the vehicle length for coupled cars) or at ``positions`` [m] behind the first.

    >>> import vbi_jax as vj
    >>> vj.train([vj.paper_bogie()] * 3, spacing=10.0).positions.tolist()
    [0.0, 10.0, 20.0]
    """
    vehicles = list(vehicles)
    if not vehicles:
        raise ValueError("train needs at least one vehicle, got an empty sequence")
    kinds = {type(v) for v in vehicles}
    if len(kinds) > 1 or not isinstance(vehicles[0], MEMBER_TYPES):
        raise ValueError("train: every vehicle must be of one kind, all vbi_jax.Vehicle or all vbi_jax.Car; got "
                         + ", ".join(sorted(k.__name__ for k in kinds)))
    structs = {jax.tree_util.tree_structure(v) for v in vehicles}
    shapes = {tuple(np.shape(x) for x in jax.tree_util.tree_leaves(v)) for v in vehicles}
    if len(structs) > 1 or len(shapes) > 1:
        raise ValueError("train: every vehicle must have one structure (number of axles, body DOFs, actuation "
                         "and per-axle array shapes)")
    n = len(vehicles)
    if (spacing is None) == (positions is None):
        raise ValueError("train: give exactly one of spacing [m] (between successive front axles) or positions [m]")
    if positions is None:
        if np.ndim(spacing) > 1 or (np.ndim(spacing) == 1 and np.shape(spacing)[0] != n - 1):
            raise ValueError(f"spacing must be a number or {n - 1} numbers (one per gap between {n} vehicles) [m], "
                             f"got shape {np.shape(spacing)}")
        if is_concrete(spacing):
            gaps = np.broadcast_to(np.asarray(spacing, dtype=float), (n - 1,)) if n > 1 else np.zeros(0)
            check_real("spacing", gaps, lower=0.0, lower_open=True)
            positions = np.concatenate([[0.0], np.cumsum(gaps)])
        else:  # traced (differentiated or vmapped): checked where it was concrete
            gaps = jnp.broadcast_to(jnp.asarray(spacing, float), (n - 1,))
            positions = jnp.concatenate([jnp.zeros((1,), gaps.dtype), jnp.cumsum(gaps)])
    if is_concrete(vehicles):
        stacked = jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x, dtype=float) for x in xs]), *vehicles)
    else:  # a parameter being differentiated or vmapped: stack with jnp (validation ran on the concrete values)
        stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x, float) for x in xs]), *vehicles)
    return Train(vehicles=stacked, positions=positions if not is_concrete(positions)
                 else np.asarray(positions, dtype=float))


def force_train(load: float, n: int, spacing: float) -> Train:
    """``n`` equal moving forces ``load`` [N] at ``spacing`` [m]: the classical train-resonance benchmark
    (resonance at ``v = f_j·spacing/i``)."""
    n = check_int("force_train n (the number of forces)", n, lower=1, upper=10_000)
    return train([moving_force(load)] * n, spacing=spacing)


CRH2_FORMATION = "TMMTTMMT"
"""An 8-car, 4-motor 4-trailer formation (the CRH2 type's), front car first: T trailer, M motor."""


def zeng2014_train(formation: str = CRH2_FORMATION, actuation: str = "primary") -> Train:
    """Cars of :data:`vbi_jax.car.ZENG2014_SOURCE` coupled in ``formation`` (``"T"`` trailer, ``"M"`` motor,
    front first), front axles :data:`~vbi_jax.car.ZENG2014_CAR_LENGTH` apart; ``actuation`` of every car.

    >>> zeng2014_train().n_axles
    32
    """
    if not isinstance(formation, str) or not formation or set(formation) - {"T", "M"}:
        raise ValueError(f"formation must be a non-empty string of 'T' (trailer) and 'M' (motor) cars, got {formation!r}")
    make = {"T": zeng2014_trailer_car, "M": zeng2014_motor_car}
    return train([make[c](actuation) for c in formation], spacing=ZENG2014_CAR_LENGTH)
