"""The coupled vehicle–bridge right-hand side of ``MODEL.md``, on one flat state vector.

State layout (``n_b`` body DOFs, ``n`` modes)::

    x = [r (n_b), ṙ (n_b), q (n), q̇ (n)]

Wheels are kinematic: ``z_j = Σ φ_i(ξ_j) q_i`` while axle ``j`` is on the span
and ``0`` on the rigid approach and exit track, plus the rail's irregularity
``r(ξ_j)`` everywhere when a track profile is given (``ż ⊃ v r'``, ``z̈ ⊃ v² r''``).  The beam's mass matrix
``N·I + Σ_j Ψ_j Mw_j φ(ξ_j) φ(ξ_j)ᵀ`` is inverted by the Woodbury identity
(an ``m × m`` solve) while there are no more axles than modes, and directly (an ``n × n``
inverse) beyond, so the cost per evaluation is ``O(n·m + min(n, m)³)`` — linear in the number of
axles for a train on a few modes; everything that
depends on time but not on the state (mode shapes at the axles, the Woodbury
weights) is a :class:`Geometry`, computed once per instant and shared.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from .pytree import pytree_dataclass, static_field
from .bridge import ModalBridge, ModalProperties, modal_properties, mode_shapes, wavenumbers
from .irregularity import rail_profile
from .assembly import Assembly, bmatvec, forces
from .params import Bridge
from .small_linalg import solve_positive


@pytree_dataclass
class CoupledSystem:
    """Everything the right-hand side needs, precomputed once per rollout (a pytree).

    Shapes: ``m`` axles, ``n_b`` body DOFs (all vehicles), ``n`` modes (static).
    """

    plant: Assembly             # the vehicle(s), lowered (:mod:`vbi_jax.assembly`)
    bridge: Any                 # a Bridge or a ModalBridge (vbi_jax.bridge)
    modal: ModalProperties
    speed: jnp.ndarray          # v [m/s]
    lead: jnp.ndarray           # (m,) [m]: axle j is at ξ_j = v t + lead_j (its place in the train − approach)
    track: Any = None           # an irregularity.Profile / TabulatedProfile r(x) [m] the wheels follow, or None
    fade: Any = None            # (start, length) [m]: the profile fades in from start over length, or None
    bump_stop: Any = None       # an actuator.BumpStop on every actuator's stroke, or None
    n_modes: int = static_field(default=4)

    @property
    def n_body(self) -> int:
        return self.plant.n_dofs

    @property
    def n_state(self) -> int:
        return 2 * self.n_body + 2 * self.n_modes

    @property
    def wheel_mass(self):
        """(m,) [kg]."""
        return jnp.ravel(self.plant.wheel_mass)

    @property
    def static_loads(self):
        """``P_j`` (m,) [N]."""
        return jnp.ravel(self.plant.static_loads)


def fade_for(approach):
    """The profile's fade-in on an approach of ``approach`` [m]: from the front axle's start ``−approach``
    over ``approach/2``; ``None`` without an approach (a concrete 0)."""
    if isinstance(approach, (int, float)) and approach == 0:
        return None
    approach = jnp.asarray(approach)
    return (-approach, 0.5 * approach)


def build_system(vehicle, bridge: Bridge, speed, n_modes: int, track=None, approach=0.0,
                 bump_stop=None) -> CoupledSystem:
    """Precompute the constant parts of the right-hand side for ``vehicle`` (a Vehicle, Car or Train)
    (``track``: the rail's profile, or None; ``approach`` [m]: how far before the left support the
    front axle starts; on it the profile fades in, :func:`fade_for`; ``bump_stop``: the actuators'
    :class:`~vbi_jax.actuator.BumpStop`, or None)."""
    plant = vehicle.assemble()
    return CoupledSystem(
        plant=plant,
        bridge=bridge,
        modal=modal_properties(bridge, n_modes),
        speed=jnp.asarray(speed),
        lead=jnp.ravel(plant.lead) - approach,
        track=track,
        fade=None if track is None else fade_for(approach),
        bump_stop=bump_stop,
        n_modes=n_modes,
    )


UNROLL_CONTRACTION = 16
"""Contractions over at most this many terms are written as unrolled sums (fusable elementwise work)."""


def matvec(A, x):
    """``A @ x`` for a small (r, c) matrix, as a fusable multiply-and-sum (no separate dot kernel)."""
    if A.shape[1] == 0:
        return jnp.zeros(A.shape[:1], A.dtype)
    if A.shape[1] <= UNROLL_CONTRACTION:
        return sum((A[:, i] * x[i] for i in range(1, A.shape[1])), A[:, 0] * x[0])
    return jnp.sum(A * x[None, :], axis=1)


def rmatvec(A, y):
    """``A.T @ y`` for a small (r, c) matrix, fusable."""
    if A.shape[0] == 0:
        return jnp.zeros(A.shape[1:], A.dtype)
    if A.shape[0] <= UNROLL_CONTRACTION:
        return sum((A[i] * y[i] for i in range(1, A.shape[0])), A[0] * y[0])
    return jnp.sum(A * y[:, None], axis=0)


def split_state(system: CoupledSystem, x):
    """``(r, ṙ, q, q̇)`` views of the flat state ``x`` (n_state,)."""
    nb, n = system.n_body, system.n_modes
    return x[:nb], x[nb:2 * nb], x[2 * nb:2 * nb + n], x[2 * nb + n:]


def axle_positions(system: CoupledSystem, t):
    """``ξ_j(t)`` (m,) [m] and the on-span indicator ``Ψ_j`` (m,) (1.0 or 0.0)."""
    xi = system.speed * t + system.lead
    on = ((xi >= 0) & (xi <= system.bridge.L)).astype(xi.dtype)
    return xi, on


class Geometry(NamedTuple):
    """Everything at one instant that depends on time and parameters but not on the state.

    ``t`` [s]; ``on_span`` Ψ_j (m,); ``phi`` φ_i(ξ_j) and ``dphi`` φ_i'(ξ_j)
    [1/m] at the axles (m, n), zero off the span (φ'' = −κ²φ is derived; a ModalBridge's ``ddphi`` is
    tabulated, (m, n));
    ``woodbury`` W = (N I + D ΦᵀΦ)⁻¹ D (m, m) with D = diag(Ψ Mw), so that the
    beam's mass matrix inverts as ``M⁻¹ y = (y − Φ W Φᵀ y) / N`` (while m ≤ n; else None);
    ``minv`` the inverse mass matrix (N I + Φᵀ D Φ)⁻¹ itself (n, n) when there are more axles than
    modes (else None); ``rail`` (m, 3): the track profile's ``r, r', r''`` at the axles [m, -, 1/m], or
    None on smooth track.
    """

    t: jnp.ndarray
    on_span: jnp.ndarray
    phi: jnp.ndarray
    dphi: jnp.ndarray
    woodbury: Any
    rail: Any = None
    minv: Any = None
    ddphi: Any = None


def _assemble_geometry(system: CoupledSystem, t, xi, on, shape, slope, curvature=None) -> Geometry:
    """Geometry from the axle positions ``xi`` and the shapes φ_i(ξ_j), slopes φ_i'(ξ_j) (and curvatures,
    for a ModalBridge) (m, n) before the on-span mask."""
    mask = on[:, None]
    phi = mask * shape
    m, n = phi.shape
    mw = on * system.wheel_mass
    N = system.modal.mass
    rail = None if system.track is None else jnp.stack(rail_profile(system.track, xi, fade=system.fade), axis=-1)
    dphi = mask * slope
    ddphi = None if curvature is None else mask * curvature
    if direct_inverse(m, n):
        mass = N * jnp.eye(n, dtype=phi.dtype) + (phi * mw[:, None]).T @ phi
        minv = solve_positive(mass, jnp.eye(n, dtype=phi.dtype))
        return Geometry(t=t, on_span=on, phi=phi, dphi=dphi, woodbury=None, rail=rail, minv=minv, ddphi=ddphi)
    gram = jnp.stack([matvec(phi, phi[j]) for j in range(m)], axis=1) if m <= UNROLL_CONTRACTION else phi @ phi.T
    coupling = N * jnp.eye(m, dtype=gram.dtype) + mw[:, None] * gram
    woodbury = solve_positive(coupling, jnp.diag(mw))
    return Geometry(t=t, on_span=on, phi=phi, dphi=dphi, woodbury=woodbury, rail=rail, ddphi=ddphi)


def direct_inverse(n_axles: int, n_modes: int) -> bool:
    """Whether the beam's mass matrix is inverted directly (n × n) rather than by Woodbury (m × m)."""
    return n_axles > n_modes


def geometry(system: CoupledSystem, t) -> Geometry:
    """The :class:`Geometry` at time ``t`` [s] (a scalar), mode shapes evaluated directly."""
    xi, on = axle_positions(system, t)
    if isinstance(system.bridge, ModalBridge):
        return _assemble_geometry(system, t, xi, on, *mode_shapes(system.bridge, system.n_modes, xi))
    kappa = wavenumbers(system.bridge, system.n_modes)[None, :]
    arg = xi[:, None] * kappa
    return _assemble_geometry(system, t, xi, on, jnp.sin(arg), kappa * jnp.cos(arg))


RECURRENCE_MAX_MODES = 64
"""Up to this many modes, sin(iθ) and cos(iθ) come from the angle-addition recurrence
(two transcendental calls per axle); beyond it, from direct evaluation."""


def harmonics(theta, n_modes: int):
    """``sin(iθ)``, ``cos(iθ)`` for ``i = 1 … n_modes``: each (m, n_modes) for ``theta`` (m,).

    The angle-addition recurrence costs one sin and one cos per axle; its
    rounding error grows like ``i·ε`` (below 1e-14 in float64 at 64 modes).
    """
    s1, c1 = jnp.sin(theta), jnp.cos(theta)
    if n_modes > RECURRENCE_MAX_MODES:
        i = jnp.arange(1, n_modes + 1, dtype=theta.dtype)[None, :]
        return jnp.sin(theta[:, None] * i), jnp.cos(theta[:, None] * i)
    S, C = [s1], [c1]
    for _ in range(n_modes - 1):
        S.append(S[-1] * c1 + C[-1] * s1)
        C.append(C[-1] * c1 - S[-2] * s1)
    return jnp.stack(S, axis=1), jnp.stack(C, axis=1)


def geometry_fast(system: CoupledSystem, t) -> Geometry:
    """:func:`geometry` with the mode shapes from :func:`harmonics` (two transcendental calls per axle).

    Written for a scalar ``t``; ``jax.vmap`` it over many instants.
    """
    if isinstance(system.bridge, ModalBridge):
        return geometry(system, t)
    xi, on = axle_positions(system, t)
    S, C = harmonics(jnp.pi * xi / system.bridge.L, system.n_modes)
    return _assemble_geometry(system, t, xi, on, S, wavenumbers(system.bridge, system.n_modes)[None, :] * C)


def pack_geometry(geom: Geometry):
    """The per-axle rows (..., m, 2n + m + 1, plus 3 with a rail profile and n with curvatures)
    ``phi | dphi | woodbury | on_span | rail | ddphi`` (the last two where present), and with more axles
    than modes ``(rows without woodbury, minv (..., n, n))`` (``t`` is dropped)."""
    parts = [geom.phi, geom.dphi] + ([] if geom.woodbury is None else [geom.woodbury]) + [geom.on_span[..., None]]
    parts += ([] if geom.rail is None else [geom.rail]) + ([] if geom.ddphi is None else [geom.ddphi])
    rows = jnp.concatenate(parts, axis=-1)
    return rows if geom.minv is None else (rows, geom.minv)


def unpack_geometry(packed, t, n_modes: int, rail: bool = False, curvature: bool = False) -> Geometry:
    """Inverse of :func:`pack_geometry` for one instant, with its time ``t`` (``rail``, ``curvature``:
    whether the rows carry the track profile, the tabulated curvatures)."""
    rows, minv = packed if isinstance(packed, tuple) else (packed, None)
    m, n = rows.shape[-2], n_modes
    w = 0 if minv is not None else m
    base = 2 * n + w + 1
    tail = base + (3 if rail else 0)
    return Geometry(t=t, on_span=rows[:, 2 * n + w], phi=rows[:, :n], dphi=rows[:, n:2 * n],
                    woodbury=None if minv is not None else rows[:, 2 * n:2 * n + m],
                    rail=rows[:, base:base + 3] if rail else None, minv=minv,
                    ddphi=rows[:, tail:tail + n] if curvature else None)


class Kinematics(NamedTuple):
    """What sensors see at one instant (``n_b`` body DOFs, ``m`` axles, ``n_u`` actuators).

    ``point_disp``/``point_vel`` are the points the actuators measure: the body point above each axle
    ``b_j = r1 + a_j r2`` for actuators in the primary suspension (the paper's), the car-body point
    above each bogie for actuators in the secondary.
    """

    t: jnp.ndarray
    body_disp: jnp.ndarray    # r (n_b,)
    body_vel: jnp.ndarray     # ṙ (n_b,)
    point_disp: jnp.ndarray   # y (n_u,) [m]
    point_vel: jnp.ndarray    # ẏ (n_u,) [m/s]
    wheel_disp: jnp.ndarray   # z_j (m,) [m]
    wheel_vel: jnp.ndarray    # ż_j (m,) [m/s]


class Dynamics(NamedTuple):
    """Right-hand side and the derived quantities at one instant."""

    xdot: jnp.ndarray           # (n_state,)
    kin: Kinematics
    body_acc: jnp.ndarray       # r̈ (n_b,)
    wheel_acc: jnp.ndarray      # z̈_j (m,)
    contact_force: jnp.ndarray  # R_j (m,) [N], upward on the wheel
    on_span: jnp.ndarray        # Ψ_j (m,)
    primary_deflection: Any = None    # b_j − z_j (m,) [m]
    secondary_deflection: Any = None  # S r (V·ns,) [m]
    actuator_rate: Any = None         # each actuator's extension rate (n_u,) [m/s]: ḃ_j − ż_j or S ṙ
    actuator_stroke: Any = None       # each actuator's extension from equilibrium (n_u,) [m]: b_j − z_j or S r
    bump_force: Any = None            # the bump stop's force along each actuator's line (n_u,) [N]


def _observe(system: CoupledSystem, x, geom: Geometry):
    """Kinematics, the body DOFs per block (V, nb) and the primary upper points (V, na)."""
    r, rd, q, qd = split_state(system, x)
    plant = system.plant
    V, nb = plant.n_vehicles, plant.n_body
    R, Rd = jnp.reshape(r, (V, nb)), jnp.reshape(rd, (V, nb))
    b, bd = bmatvec(plant.axle_map, R), bmatvec(plant.axle_map, Rd)
    wheel_disp = matvec(geom.phi, q)
    wheel_vel = matvec(geom.phi, qd) + system.speed * matvec(geom.dphi, q)
    if geom.rail is not None:
        wheel_disp = wheel_disp + geom.rail[:, 0]
        wheel_vel = wheel_vel + system.speed * geom.rail[:, 1]
    if plant.actuation == "primary":
        y, yd = jnp.ravel(b), jnp.ravel(bd)
    else:
        y, yd = jnp.ravel(bmatvec(plant.sec_upper, R)), jnp.ravel(bmatvec(plant.sec_upper, Rd))
    kin = Kinematics(t=geom.t, body_disp=r, body_vel=rd, point_disp=y, point_vel=yd, wheel_disp=wheel_disp,
                     wheel_vel=wheel_vel)
    return kin, R, Rd, b, bd


def observe(system: CoupledSystem, x, geom: Geometry) -> Kinematics:
    """The measured kinematics for state ``x`` at the instant of ``geom``."""
    return _observe(system, x, geom)[0]


def actuator_extension(system: CoupledSystem, kin: Kinematics):
    """Each actuator's stroke from equilibrium [m] and extension rate [m/s] (n_u,), between the two bodies
    it pushes apart: the body point minus its wheel for primary actuators, the secondary suspension's
    deflection for secondary ones."""
    plant = system.plant
    if plant.actuation == "primary":
        return kin.point_disp - kin.wheel_disp, kin.point_vel - kin.wheel_vel
    shape = (plant.n_vehicles, plant.n_body)
    return (jnp.ravel(bmatvec(plant.sec_map, jnp.reshape(kin.body_disp, shape))),
            jnp.ravel(bmatvec(plant.sec_map, jnp.reshape(kin.body_vel, shape))))


def point_acceleration(system: CoupledSystem, body_acc):
    """The acceleration (n_u,) [m/s²] of the points the actuators measure, from every body DOF's (n_b,)."""
    plant = system.plant
    return jnp.ravel(bmatvec(plant.sensor_map(), jnp.reshape(body_acc, (plant.n_vehicles, plant.n_body))))


def dynamics(system: CoupledSystem, x, geom: Geometry, force) -> Dynamics:
    """The coupled equations of motion at the instant of ``geom`` with actuator forces ``force`` (n_u,) [N].

    A primary actuator pushes the body point up and its wheel (into the beam) down; a secondary one
    the car body up and its bogie down.  A bump stop (``system.bump_stop``) acts along the same line.
    """
    r, rd, q, qd = split_state(system, x)
    kin, R, Rd, b, bd = _observe(system, x, geom)
    plant = system.plant
    stroke, rate = actuator_extension(system, kin)
    bump = None if system.bump_stop is None else system.bump_stop.force(stroke, rate)
    line = force if bump is None else force + bump
    V = plant.n_vehicles
    phi, on = geom.phi, geom.on_span
    v = system.speed
    # z̈ − φ·q̈ = 2v φ'·q̇ + v² φ''·q with φ'' = −κ² φ (m,) (tabulated on a ModalBridge), zero off the
    # span; + v² r'' on rough track.
    if geom.ddphi is None:
        curvature = -matvec(phi, wavenumbers(system.bridge, system.n_modes) ** 2 * q)
    else:
        curvature = matvec(geom.ddphi, q)
    convective = v * (2.0 * matvec(geom.dphi, qd) + v * curvature)
    if geom.rail is not None:
        convective = convective + v * v * geom.rail[:, 2]
    z = jnp.reshape(kin.wheel_disp, b.shape)
    zd = jnp.reshape(kin.wheel_vel, b.shape)
    F, susp, wheel_u = forces(plant, R, Rd, b, bd, z, zd, jnp.reshape(line, (V, plant.actuators_per_block)))
    body_acc = jnp.ravel(F / plant.mass)
    susp, wheel_u = jnp.ravel(susp), jnp.ravel(wheel_u)
    modal = system.modal
    wheel_mass, static_loads = system.wheel_mass, system.static_loads

    # Beam: (N I + Φ D Φᵀ) q̈ = rhs, inverted with the precomputed Woodbury weights (or inverse).
    load = on * (static_loads - susp + wheel_u + wheel_mass * convective)
    rhs = -modal.damping * qd - modal.stiffness * q - rmatvec(phi, load)
    if geom.minv is not None:
        qdd = matvec(geom.minv, rhs)
    else:
        qdd = (rhs - rmatvec(phi, matvec(geom.woodbury, matvec(phi, rhs)))) / modal.mass

    wheel_acc = matvec(phi, qdd) + convective
    contact = static_loads + wheel_mass * wheel_acc - susp + wheel_u
    xdot = jnp.concatenate([rd, body_acc, qd, qdd])
    secondary = jnp.ravel(bmatvec(plant.sec_map, R)) if plant.n_secondary else jnp.zeros((0,), x.dtype)
    return Dynamics(xdot=xdot, kin=kin, body_acc=body_acc, wheel_acc=wheel_acc, contact_force=contact,
                    on_span=on, primary_deflection=jnp.ravel(b) - kin.wheel_disp, secondary_deflection=secondary,
                    actuator_rate=rate, actuator_stroke=stroke,
                    bump_force=jnp.zeros_like(rate) if bump is None else bump)


def vector_field(system: CoupledSystem):
    """``f(x, (geom, force)) -> ẋ`` for the integrator: the stage input is the instant's
    :class:`Geometry` and the actuator force held or lagging at that instant."""

    def f(x, stage_input):
        geom, force = stage_input
        return dynamics(system, x, geom, force).xdot

    return f
