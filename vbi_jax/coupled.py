"""The coupled vehicle–bridge right-hand side of ``MODEL.md``, on one flat state vector.

State layout (``n_b`` body DOFs, ``n`` modes)::

    x = [r (n_b), ṙ (n_b), q (n), q̇ (n)]

Wheels are kinematic: ``z_j = Σ φ_i(ξ_j) q_i`` while axle ``j`` is on the span
and ``0`` on the rigid approach and exit track.  The beam's mass matrix
``N·I + Σ_j Ψ_j Mw_j φ(ξ_j) φ(ξ_j)ᵀ`` is inverted by the Woodbury identity,
so the cost per evaluation is ``O(n·n_axles + n_axles³)``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from .bridge import ModalProperties, mode_shapes, modal_properties
from .params import Bridge, Vehicle


class CoupledSystem(NamedTuple):
    """Everything the right-hand side needs, precomputed once per rollout.

    Shapes: ``m`` axles, ``n_b`` body DOFs, ``n`` modes.
    """

    vehicle: Vehicle
    bridge: Bridge
    modal: ModalProperties
    speed: jnp.ndarray          # v [m/s]
    body_map: jnp.ndarray       # T (m, n_b)
    body_mass: jnp.ndarray      # (n_b,) [kg, kg·m²]
    static_loads: jnp.ndarray   # P_j (m,) [N]
    lead: jnp.ndarray           # a_j − a_1 (m,) [m]: axle j is at ξ_j = v t + lead_j
    n_modes: int

    @property
    def n_body(self) -> int:
        return self.body_map.shape[1]

    @property
    def n_state(self) -> int:
        return 2 * self.n_body + 2 * self.n_modes


def build_system(vehicle: Vehicle, bridge: Bridge, speed, n_modes: int) -> CoupledSystem:
    """Precompute the constant parts of the right-hand side."""
    a = jnp.asarray(vehicle.axle_offsets)
    return CoupledSystem(
        vehicle=vehicle,
        bridge=bridge,
        modal=modal_properties(bridge, n_modes),
        speed=jnp.asarray(speed),
        body_map=vehicle.body_map(),
        body_mass=vehicle.body_mass_diag(),
        static_loads=vehicle.static_axle_loads(),
        lead=a - a[0],
        n_modes=n_modes,
    )


def split_state(system: CoupledSystem, x):
    """``(r, ṙ, q, q̇)`` views of the flat state ``x`` (n_state,)."""
    nb, n = system.n_body, system.n_modes
    return x[:nb], x[nb:2 * nb], x[2 * nb:2 * nb + n], x[2 * nb + n:]


def axle_positions(system: CoupledSystem, t):
    """``ξ_j(t)`` (m,) [m] and the on-span indicator ``Ψ_j`` (m,) (1.0 or 0.0)."""
    xi = system.speed * t + system.lead
    on = ((xi >= 0) & (xi <= system.bridge.L)).astype(xi.dtype)
    return xi, on


class Kinematics(NamedTuple):
    """What sensors see at one instant; every field (m,) unless stated."""

    t: jnp.ndarray
    body_disp: jnp.ndarray    # r (n_b,)
    body_vel: jnp.ndarray     # ṙ (n_b,)
    point_disp: jnp.ndarray   # b_j = r1 + a_j r2 [m]
    point_vel: jnp.ndarray    # ḃ_j [m/s]
    wheel_disp: jnp.ndarray   # z_j [m]
    wheel_vel: jnp.ndarray    # ż_j [m/s]


class Evaluation(NamedTuple):
    """Right-hand side and the derived quantities at one instant."""

    xdot: jnp.ndarray           # (n_state,)
    kin: Kinematics
    body_acc: jnp.ndarray       # r̈ (n_b,)
    wheel_acc: jnp.ndarray      # z̈_j (m,)
    contact_force: jnp.ndarray  # R_j (m,) [N], upward on the wheel
    on_span: jnp.ndarray        # Ψ_j (m,)


def _wheel_kinematics(system: CoupledSystem, x, t):
    r, rd, q, qd = split_state(system, x)
    xi, on = axle_positions(system, t)
    shapes = mode_shapes(system.bridge, system.n_modes, xi)          # each (m, n)
    v = system.speed
    z = on * (shapes.phi @ q)
    zd = on * (shapes.phi @ qd + v * (shapes.dphi @ q))
    convective = v * (2.0 * (shapes.dphi @ qd) + v * (shapes.ddphi @ q))   # z̈ − φ·q̈ (m,)
    T = system.body_map
    kin = Kinematics(t=t, body_disp=r, body_vel=rd, point_disp=T @ r, point_vel=T @ rd,
                     wheel_disp=z, wheel_vel=zd)
    return kin, shapes, on, convective, (r, rd, q, qd)


def observe(system: CoupledSystem, x, t) -> Kinematics:
    """The measured kinematics at time ``t`` [s] for state ``x``."""
    return _wheel_kinematics(system, x, t)[0]


def evaluate(system: CoupledSystem, x, t, force) -> Evaluation:
    """The coupled equations of motion at time ``t`` with actuator forces ``force`` (m,) [N].

    ``force`` acts upward on the body and downward on the wheel (into the beam).
    """
    kin, shapes, on, convective, (r, rd, q, qd) = _wheel_kinematics(system, x, t)
    veh, modal = system.vehicle, system.modal
    susp = veh.k * (kin.point_disp - kin.wheel_disp) + veh.c * (kin.point_vel - kin.wheel_vel)
    T = system.body_map
    body_acc = (T.T @ (force - susp)) / system.body_mass

    # Beam: (N I + Φ D Φᵀ) q̈ = rhs, with D = Ψ Mw and Φ = shapes.phi.T (n, m).
    mw = on * veh.wheel_mass
    load = on * (system.static_loads - susp + force + veh.wheel_mass * convective)
    rhs = -modal.damping * qd - modal.stiffness * q - shapes.phi.T @ load
    N = modal.mass
    gram = shapes.phi @ shapes.phi.T                                   # (m, m)
    m = gram.shape[0]
    coupling = N * jnp.eye(m, dtype=gram.dtype) + mw[:, None] * gram
    corr = jnp.linalg.solve(coupling, mw * (shapes.phi @ rhs))
    qdd = (rhs - shapes.phi.T @ corr) / N

    wheel_acc = on * (shapes.phi @ qdd + convective)
    contact = system.static_loads + veh.wheel_mass * wheel_acc - susp + force
    xdot = jnp.concatenate([rd, body_acc, qd, qdd])
    return Evaluation(xdot=xdot, kin=kin, body_acc=body_acc, wheel_acc=wheel_acc,
                      contact_force=contact, on_span=on)


def vector_field(system: CoupledSystem):
    """``f(x, t, force) -> ẋ`` for the integrator."""

    def f(x, t, force):
        return evaluate(system, x, t, force).xdot

    return f
