"""The vehicle side of the coupled model in one linear multibody form, one block per vehicle.

Every vehicle the simulator runs — the paper's bogie (:class:`~vbi_jax.Vehicle`), a full railway car
(:class:`~vbi_jax.Car`), a train of either (:class:`~vbi_jax.Train`) — is lowered to an
:class:`Assembly` of ``V`` blocks of one structure (one block per vehicle), each with

* ``nb`` body DOFs ``r`` with diagonal masses (bounce [kg] and pitch [kg·m²] of each rigid body),
* ``na`` axles: the primary spring–damper of axle ``j`` joins the body point ``b_j = (T r)_j``
  (``T`` the axle map) to the wheel, which follows the rail (``z_j``),
* ``ns`` secondary spring–dampers between body points, of relative displacement ``S r``
  (upper minus lower attachment point; ``U r`` is the upper one).

Blocks interact only through the beam, so every operation is a batch over the leading vehicle axis
of small matrix–vector products: the cost grows linearly with the number of vehicles.

Actuators sit in parallel with the primary suspensions (one per axle: the paper's layout,
``actuation = "primary"``) or with the secondary ones (one per secondary element,
``"secondary"``).  Each measures its upper attachment point: the body point above its axle, or the
car-body point above its bogie.  Flattened vectors (axles, DOFs, actuators) list block 0 first.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .pytree import pytree_dataclass, static_field
from .small_linalg import solve_positive

ACTUATIONS = ("primary", "secondary")

UNROLL = 16
"""Contractions over at most this many terms are unrolled multiply–adds (fusable elementwise work)."""


@pytree_dataclass
class Assembly:
    """The lowered vehicle: ``V`` blocks; shapes per field, SI units.

    Attributes:
      mass: (V, nb) diagonal body masses [kg, kg·m²].
      weight: (V, nb) gravity load on each DOF [N] (``mass·g`` on bounce DOFs, 0 on pitch).
      axle_map: ``T`` (V, na, nb): primary upper points ``b = T r`` [m per m or rad].
      k, c: (V, na) primary stiffness [N/m] and damping [N·s/m].
      wheel_mass: (V, na) [kg]; axle_loads: (V, na) extra constant loads [N].
      static_loads: ``P_j`` (V, na) [N]: each axle's static load on rigid level track.
      lead: (V, na) [m]: axle ``j`` is ``-lead_j`` behind the train's front axle (``lead ≤ 0``).
      sec_map: ``S`` (V, ns, nb) relative displacement of each secondary element; ``sec_upper`` (V, ns, nb)
        its upper attachment point.
      ks, cs: (V, ns) secondary stiffness [N/m] and damping [N·s/m].
      actuation: static, ``"primary"`` or ``"secondary"``.
      slots: static ``(bounce, pitch)`` indices in a block of the passenger body's DOFs (``-1``: none).
    """

    mass: Any
    weight: Any
    axle_map: Any
    k: Any
    c: Any
    wheel_mass: Any
    axle_loads: Any
    static_loads: Any
    lead: Any
    sec_map: Any
    sec_upper: Any
    ks: Any
    cs: Any
    actuation: str = static_field(default="primary")
    slots: tuple = static_field(default=(-1, -1))

    @property
    def n_vehicles(self) -> int:
        return int(np.shape(self.mass)[0])

    @property
    def n_body(self) -> int:
        """DOFs per block ``nb``."""
        return int(np.shape(self.mass)[1])

    @property
    def n_dofs(self) -> int:
        """All body DOFs ``V·nb``."""
        return self.n_vehicles * self.n_body

    @property
    def axles_per_block(self) -> int:
        return int(np.shape(self.k)[1])

    @property
    def n_axles(self) -> int:
        return self.n_vehicles * self.axles_per_block

    @property
    def n_secondary(self) -> int:
        """Secondary elements per block ``ns``."""
        return int(np.shape(self.ks)[1])

    @property
    def actuators_per_block(self) -> int:
        return self.axles_per_block if self.actuation == "primary" else self.n_secondary

    @property
    def n_actuators(self) -> int:
        return self.n_vehicles * self.actuators_per_block

    def actuator_map(self):
        """(V, nu, nb): generalised body force per newton of each actuator (``T`` or ``S``)."""
        return self.axle_map if self.actuation == "primary" else self.sec_map

    def sensor_map(self):
        """(V, nu, nb): the point each actuator measures (``T`` or ``U``)."""
        return self.axle_map if self.actuation == "primary" else self.sec_upper


def bmatvec(A, x):
    """``A @ x`` per block: ``A`` (V, r, c), ``x`` (V, c) → (V, r), as fusable multiply–adds."""
    V, r, c = A.shape
    if c == 0:
        return jnp.zeros((V, r), A.dtype)
    if c <= UNROLL:
        return sum((A[:, :, i] * x[:, i:i + 1] for i in range(1, c)), A[:, :, 0] * x[:, 0:1])
    return jnp.einsum("vrc,vc->vr", A, x)


def brmatvec(A, y):
    """``Aᵀ @ y`` per block: ``A`` (V, r, c), ``y`` (V, r) → (V, c)."""
    V, r, c = A.shape
    if r == 0:
        return jnp.zeros((V, c), A.dtype)
    if r <= UNROLL:
        return sum((A[:, i, :] * y[:, i:i + 1] for i in range(1, r)), A[:, 0, :] * y[:, 0:1])
    return jnp.einsum("vrc,vr->vc", A, y)


def _quad(M, w):
    """``Mᵀ diag(w) M`` per block: ``M`` (V, j, nb), ``w`` (V, j) → (V, nb, nb)."""
    return jnp.einsum("vjr,vj,vjs->vrs", M, w, M)


def stiffness_matrices(asm: Assembly):
    """``K = Tᵀ diag(k) T + Sᵀ diag(ks) S`` and ``C`` alike, per block (V, nb, nb), on rigid wheels."""
    T, S = jnp.asarray(asm.axle_map), jnp.asarray(asm.sec_map)
    return _quad(T, asm.k) + _quad(S, asm.ks), _quad(T, asm.c) + _quad(S, asm.cs)


def static_axle_loads(mass_weight, axle_map, k, sec_map, ks, wheel_mass, axle_loads, gravity):
    """``P`` (na,) [N] of one block: solve ``K r_s = W`` on rigid ground (``W`` the weights (nb,)); the
    primary spring forces ``k·(T r_s)`` plus the wheels' weight and the axle loads."""
    nb = axle_map.shape[1]
    if nb == 0:
        return wheel_mass * gravity + axle_loads
    K = (_quad(axle_map[None], k[None]) + _quad(sec_map[None], ks[None]))[0]
    r_s = solve_positive(K, mass_weight)  # K is symmetric positive definite
    return k * (axle_map @ r_s) + wheel_mass * gravity + axle_loads


def forces(asm: Assembly, R, Rd, b, bd, z, zd, u):
    """Body forces of every block and the suspension forces.

    ``R``, ``Rd`` (V, nb) body displacements and velocities; ``b``, ``bd`` (V, na) primary upper
    points; ``z``, ``zd`` (V, na) the wheels; ``u`` (V, nu) actuator forces [N].  Returns
    ``(F (V, nb) generalised body forces [N, N·m], susp (V, na) primary forces k δ + c δ̇ [N],
    wheel_u (V, na) the actuator force each wheel carries [N])``.
    """
    susp = asm.k * (b - z) + asm.c * (bd - zd)
    if asm.actuation == "primary":
        F = brmatvec(asm.axle_map, u - susp)
        wheel_u = u
    else:
        F = -brmatvec(asm.axle_map, susp)
        wheel_u = jnp.zeros_like(susp)
    if asm.n_secondary:
        S = asm.sec_map
        sec = asm.ks * bmatvec(S, R) + asm.cs * bmatvec(S, Rd)
        F = F + brmatvec(S, (u - sec) if asm.actuation == "secondary" else -sec)
    return F, susp, wheel_u


def input_blocks(asm: Assembly):
    """``B`` (V, nu, nu): ``ÿ = f_y + B u`` for the measured points ``y`` (:meth:`Assembly.sensor_map`)."""
    P, A = asm.sensor_map(), asm.actuator_map()
    return jnp.einsum("vir,vr,vjr->vij", P, 1.0 / asm.mass, A)


def _mass_normalised(M, m):
    """``M⁻½ A M⁻½`` per block for diagonal masses ``m`` (V, nb): symmetric, eigenvalues ω² (or rates)."""
    scale = 1.0 / np.sqrt(np.asarray(m, dtype=float))
    return np.asarray(M, dtype=float) * scale[:, :, None] * scale[:, None, :]


def rigid_track_frequencies(asm: Assembly) -> np.ndarray:
    """Undamped natural frequencies [Hz] of every block on rigid track (wheels fixed), (V, nb), ascending."""
    K, _ = stiffness_matrices(asm)
    return np.sqrt(np.clip(np.linalg.eigvalsh(_mass_normalised(K, asm.mass)), 0.0, None)) / (2 * np.pi)


@jax.jit
def _rigid_track_matrices(vehicle):
    asm = vehicle.assemble(statics=False)
    K, C = stiffness_matrices(asm)
    A = asm.actuator_map()
    return asm.mass, K, C, input_blocks(asm), jnp.einsum("vir,vis->vrs", A, A)


def rigid_track_matrices(vehicle):
    """``(M (V, nb), K, C (V, nb, nb), B (V, nu, nu), L (V, nb, nb))`` of a concrete vehicle as numpy
    arrays: its masses, stiffness and damping on rigid track, its actuators' input matrix
    (:func:`input_blocks`) and ``L = Σ_j a_j a_jᵀ`` over the actuators' lines (a unit spring along every
    actuator adds ``L`` to the stiffness).  Compiled once per vehicle structure: validation calls it on
    every run, so it must cost microseconds: the jitted call.  Under an outer trace that call only stages
    the program into the outer one, so there the compiled program is run itself (ahead of time), which
    returns numbers; ``jax.ensure_compile_time_eval`` would instead run every constant of the model's
    assembly eagerly while tracing, each compiling a program of its own."""
    out = _rigid_track_matrices(vehicle)
    if any(isinstance(a, jax.core.Tracer) for a in out):
        out = _rigid_track_matrices.lower(vehicle).compile()(vehicle)
    return tuple(np.asarray(a, dtype=float) for a in out)


def fastest_rate(vehicle, line_stiffness: float = 0.0, line_damping: float = 0.0) -> float:
    """An upper estimate of a concrete vehicle's fastest rate [rad/s]: the largest ``√eig(M⁻½KM⁻½)``
    and ``eig(M⁻½CM⁻½)`` over the blocks, with a spring ``line_stiffness`` [N/m] and a damper
    ``line_damping`` [N·s/m] added along every actuator (a bump stop in contact)."""
    m, K, C, _, L = rigid_track_matrices(vehicle)
    if m.shape[1] == 0:
        return 0.0
    K, C = K + line_stiffness * L, C + line_damping * L
    stiff, damped = (float(np.max(np.linalg.eigvalsh(_mass_normalised(M, m)))) for M in (K, C))
    return max(float(np.sqrt(max(stiff, 0.0))), damped)


def make_block(*, mass, weight, axle_map, k, c, wheel_mass, axle_loads, lead, sec_map, sec_upper, ks, cs, gravity,
               actuation: str, slots: tuple, statics: bool = True) -> Assembly:
    """One vehicle as an :class:`Assembly` of one block (arrays without the vehicle axis in, with it out);
    the static axle loads are solved here (:func:`static_axle_loads`) unless ``statics`` is False."""
    arrays = dict(mass=mass, weight=weight, axle_map=axle_map, k=k, c=c, wheel_mass=wheel_mass,
                  axle_loads=axle_loads, lead=lead, sec_map=sec_map, sec_upper=sec_upper, ks=ks, cs=cs)
    dtype = jnp.result_type(*arrays.values(), float)
    arrays = {name: jnp.asarray(value, dtype) for name, value in arrays.items()}
    if statics:
        P = static_axle_loads(arrays["weight"], arrays["axle_map"], arrays["k"], arrays["sec_map"], arrays["ks"],
                              arrays["wheel_mass"], arrays["axle_loads"], gravity)
    else:
        P = jnp.zeros_like(arrays["k"])
    arrays["static_loads"] = jnp.asarray(P, dtype)
    return Assembly(**{name: value[None] for name, value in arrays.items()}, actuation=actuation, slots=slots)
