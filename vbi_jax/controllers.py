"""Suspension controllers as pure ``(init, command)`` pairs on pytrees.

A controller is a frozen pytree dataclass: its gains are leaves (so
``jax.grad`` reaches them), its choices (the switching function) are static.
Each has two pure methods, in the spirit of optax's ``(init, update)``:

* ``init(ctx) -> state``: the controller's own state (a PID integral, …);
* ``command(state, kin, ctx) -> (demand, state)``: the demanded actuator
  forces (n_actuators,) [N] from the measured kinematics at the start of a
  control period.

Every active controller carries the :class:`~vbi_jax.Actuator` behind it (its
``actuator`` field: force limit, first-order lag, control period); the simulator
applies it uniformly, and a controller only reads its force limit for anti-windup.
The default actuator reproduces the paper: no limit, no lag, control at every step.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from . import assembly as asm_ops
from .actuator import Actuator, check_actuator
from .car import Car
from .coupled import Kinematics
from .params import Vehicle
from .pytree import pytree_dataclass, static_field
from .sensors import Measurement, Sensors, check_sensors
from .small_linalg import solve_blocks
from .train import Train
from .validate import NONNEGATIVE, POSITIVE, check_choice, check_ranges, is_concrete


class ControlContext(NamedTuple):
    """What a controller knows besides the measurement.

    ``vehicle``: the plant's vehicle (a Vehicle, Car or Train; a model-based controller may carry its
    own copy instead); ``dt``: the control period [s]; ``plant``: the vehicle lowered to
    :class:`~vbi_jax.assembly.Assembly` (``None``: lowered on demand).
    """

    vehicle: Any
    dt: Any
    plant: Any = None

    @property
    def n_actuators(self) -> int:
        return self.vehicle.n_actuators

    def assembly(self):
        """The plant's :class:`~vbi_jax.assembly.Assembly`."""
        return self.plant if self.plant is not None else self.vehicle.assemble(statics=False)


def _per_actuator(name: str, value) -> None:
    if is_concrete(value) and np.ndim(value) > 1:
        raise ValueError(f"{name} must be a scalar or one value per actuator, got shape {np.shape(value)}")


@pytree_dataclass
class Passive:
    """No actuator force: the paper's passive suspension system (PSS).

    ``actuator``: an unpowered :class:`~vbi_jax.Actuator`, there only for its bump stop (the plant's
    stroke limit, so that a passive vehicle meets the same rattle space as an active one)."""

    actuator: Actuator = Actuator()

    def __post_init__(self) -> None:
        check_actuator("Passive", self.actuator)

    def init(self, ctx: ControlContext):
        return ()

    def command(self, state, kin: Kinematics, ctx: ControlContext):
        return jnp.zeros_like(kin.point_disp), state


@pytree_dataclass
class PID:
    """PID on the body point above each axle, reference 0 (paper Eq. 19); with actuators in a car's
    secondary suspension, on the car-body point above each bogie (``Kinematics.point_disp``).

    ``U_j = kp·e_j + ki·∫e_j dt + kd·ė_j`` with ``e_j = −(r1 + a_j r2)`` and
    ``ė_j = −ḃ_j`` (the derivative of the measurement: no derivative kick).
    The integral is the rectangle rule ``Σ e·dt`` over past control periods.
    With a ``force_limit`` the integral is frozen while the actuator saturates
    in the direction the error pushes (conditional-integration anti-windup).

    Gains [N/m, N/(m·s), N·s/m] are scalars (all actuators) or (n_actuators,).
    Paper: ``kp = 11989, ki = 42264, kd = 20765``.  ``actuator``: the :class:`~vbi_jax.Actuator`;
    ``sensors``: ``None`` (exact ``b_j``, ``ḃ_j``) or a :class:`~vbi_jax.Sensors` set (their estimates).
    """

    kp: Any
    ki: Any
    kd: Any
    actuator: Actuator = Actuator()
    sensors: Sensors | None = None

    RANGES = {"kp": NONNEGATIVE, "ki": NONNEGATIVE, "kd": NONNEGATIVE}

    def __post_init__(self) -> None:
        check_ranges(self)
        for name in ("kp", "ki", "kd"):
            _per_actuator(f"PID.{name}", getattr(self, name))
        check_actuator("PID", self.actuator)
        check_sensors("PID", self.sensors)

    def init(self, ctx: ControlContext):
        return jnp.zeros((ctx.n_actuators,), jnp.result_type(ctx.dt, float))

    def command(self, integral, kin: Kinematics, ctx: ControlContext):
        e = -kin.point_disp
        edot = -kin.point_vel
        u = self.kp * e + self.ki * integral + self.kd * edot
        grown = integral + e * ctx.dt
        limit = self.actuator.force_limit
        if limit is None:
            return u, grown
        winding = (jnp.abs(u) >= limit) & (e * u > 0)
        return u, jnp.where(winding, integral, grown)


@pytree_dataclass
class Skyhook:
    """Skyhook damping: ``U_j = −c_sky·ḃ_j`` [c_sky in N·s/m, scalar or (n_actuators,)], behind
    ``actuator`` (:class:`~vbi_jax.Actuator`); ``sensors``: ``None`` (the exact absolute velocity) or a
    :class:`~vbi_jax.Sensors` set (its leaky-integrator estimate)."""

    c_sky: Any
    actuator: Actuator = Actuator()
    sensors: Sensors | None = None

    RANGES = {"c_sky": NONNEGATIVE}

    def __post_init__(self) -> None:
        check_ranges(self)
        _per_actuator("Skyhook.c_sky", self.c_sky)
        check_actuator("Skyhook", self.actuator)
        check_sensors("Skyhook", self.sensors)

    def init(self, ctx: ControlContext):
        return ()

    def command(self, state, kin: Kinematics, ctx: ControlContext):
        return -self.c_sky * kin.point_vel, state


BOUNDARIES = ("sign", "sat", "tanh")


def switching(boundary: str, s, phi):
    """The SMC switching function of the sliding variable ``s``.

    ``sign``: sgn(s) (the paper; zero derivative); ``sat``: clip(s/φ, −1, 1);
    ``tanh``: tanh(s/φ).  ``phi`` is the boundary-layer width (units of s).
    """
    if boundary == "sign":
        return jnp.sign(s)
    if boundary == "sat":
        return jnp.clip(s / phi, -1.0, 1.0)
    return jnp.tanh(s / phi)


def passive_point_acceleration(plant, kin: Kinematics):
    """``f_y`` (n_u,) [m/s²]: the acceleration of the measured points ``y`` with no actuator force
    (``plant``: an :class:`~vbi_jax.assembly.Assembly`)."""
    V, nb, na = plant.n_vehicles, plant.n_body, plant.axles_per_block
    R, Rd = jnp.reshape(kin.body_disp, (V, nb)), jnp.reshape(kin.body_vel, (V, nb))
    b, bd = asm_ops.bmatvec(plant.axle_map, R), asm_ops.bmatvec(plant.axle_map, Rd)
    z, zd = jnp.reshape(kin.wheel_disp, (V, na)), jnp.reshape(kin.wheel_vel, (V, na))
    F, _, _ = asm_ops.forces(plant, R, Rd, b, bd, z, zd, jnp.zeros((V, plant.actuators_per_block), R.dtype))
    return jnp.ravel(asm_ops.bmatvec(plant.sensor_map(), F / plant.mass))


def input_matrix(vehicle):
    """``B`` (n_u, n_u): ``ÿ = f_y + B U`` for a vehicle (MODEL.md's B for the bogie); block diagonal,
    one block per vehicle of a train."""
    blocks = asm_ops.input_blocks(vehicle.assemble(statics=False))
    V, nu = blocks.shape[0], blocks.shape[1]
    eye = jnp.eye(V, dtype=blocks.dtype)
    return jnp.reshape(eye[:, None, :, None] * blocks[:, :, None, :], (V * nu, V * nu))


@pytree_dataclass
class SMC:
    """Sliding-mode control (paper Section 2.5, as MODEL.md resolves it).

    Sliding variable ``s_j = α e_j + ė_j`` [m/s], ``e = −y``, ``y = b``.  The
    equivalent control ``u_eq = B⁻¹(−α ẏ − f_y)`` makes ``ṡ = 0`` for the
    controller's own vehicle model; the total demand is
    ``U = u_eq + k·switch(s)``.

    With ``sensors`` the full state behind ``f_y`` is not measured; ``f_y`` is then the time-delay
    estimate ``f̂_y = ÿ_meas − B U_meas`` from the measured acceleration and the load cells (both
    through the same filters, so the estimate is consistent), and ``y``, ``ẏ`` the leaky-integrator
    estimates.

    Attributes:
      alpha: sliding-surface slope α [1/s], > 0.
      k: switching gain [N], ≥ 0; scalar or (n_actuators,).
      phi: boundary-layer width [m/s], > 0 (ignored by ``sign``).
      model: the controller's vehicle model (``None``: the plant's own);
        a different one studies robustness to model error.
      actuator: the :class:`~vbi_jax.Actuator`.
      sensors: ``None`` (the exact state) or a :class:`~vbi_jax.Sensors` set.
      boundary: static; ``"sign"`` (the paper), ``"sat"`` or ``"tanh"``.
    """

    alpha: Any
    k: Any
    phi: Any = 1e-3
    model: Vehicle | None = None
    actuator: Actuator = Actuator()
    sensors: Sensors | None = None
    boundary: str = static_field(default="sign")

    RANGES = {"alpha": POSITIVE, "k": NONNEGATIVE, "phi": POSITIVE}

    def __post_init__(self) -> None:
        check_choice("SMC.boundary", self.boundary, BOUNDARIES)
        check_ranges(self)
        _per_actuator("SMC.k", self.k)
        check_actuator("SMC", self.actuator)
        check_sensors("SMC", self.sensors)
        if self.model is not None and not isinstance(self.model, (Vehicle, Car, Train)):
            raise ValueError(f"SMC.model must be a Vehicle, Car, Train or None, got {type(self.model).__name__}")

    def init(self, ctx: ControlContext):
        return ()

    def sliding_variable(self, kin):
        """``s = α e + ė`` [m/s] from anything with ``point_disp`` and ``point_vel`` (a
        :class:`~vbi_jax.Kinematics` (n_actuators,) or a :class:`~vbi_jax.Trajectory` (T, n_actuators))."""
        return -self.alpha * kin.point_disp - kin.point_vel

    def command(self, state, kin: Kinematics, ctx: ControlContext):
        plant = ctx.assembly() if self.model is None else self.model.assemble(statics=False)
        V, nu = plant.n_vehicles, plant.actuators_per_block
        blocks = asm_ops.input_blocks(plant)  # (V, nu, nu): each block's point accelerations per unit force
        if isinstance(kin, Measurement):  # time-delay estimate from the measured acceleration and force
            applied = jnp.reshape(kin.force, (V, nu, 1))
            f_y = kin.point_acc - jnp.ravel(jnp.matmul(blocks, applied))
        else:
            f_y = passive_point_acceleration(plant, kin)
        rhs = jnp.reshape(-self.alpha * kin.point_vel - f_y, (V, nu))
        u_eq = jnp.ravel(solve_blocks(blocks, rhs))
        s = self.sliding_variable(kin)
        return u_eq + self.k * switching(self.boundary, s, self.phi), state


PAPER_PID_GAINS = (11989.0, 42264.0, 20765.0)
"""The paper's PID gains (Kp [N/m], Ki [N/(m·s)], Kd [N·s/m]), Section 2.4."""

PAPER_SMC_GAINS = (40.0, 80.0)
"""(α [1/s], k [N]) for the paper's SMC with ``sign`` switching.  The paper does not print them;
these were found by the grid search in ``vbi_app.studies.paper.search_smc_gains`` (α in 5–40 1/s,
k in 10–150 N; see ``results/paper/README.md``): k sets the step-rate chattering and so the peak
body acceleration (0.056 m/s² in the paper); α barely matters once the body slides on s = 0."""


def paper_pid(actuator: Actuator = Actuator()) -> PID:
    """``PID`` with the paper's gains (both actuators), behind ``actuator``."""
    return PID(*PAPER_PID_GAINS, actuator=actuator)


def paper_smc(boundary: str = "sign", **kwargs) -> SMC:
    """``SMC`` with the gains used to reproduce the paper (``sign`` switching by default)."""
    alpha, k = PAPER_SMC_GAINS
    return SMC(alpha=kwargs.pop("alpha", alpha), k=kwargs.pop("k", k), boundary=boundary, **kwargs)
