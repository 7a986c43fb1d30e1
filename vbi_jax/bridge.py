"""Modes of a bridge: the simply supported Euler–Bernoulli beam in closed form, or a :class:`ModalBridge`
of computed modes (:func:`vbi_jax.fe_beam.modal_bridge`: continuous spans, elastic supports, damage).

:class:`~vbi_jax.Bridge`: ``φ_i(x) = sin(iπx/L)`` for ``i = 1 … n``; modal mass ``N = μL/2``, modal
stiffness ``S_i = EI (iπ/L)⁴ L/2``, modal damping ``C_i = c·L/2 + 2ζ ω_i N``.  :class:`ModalBridge`:
mass-normalised shapes tabulated on an even grid (linear interpolation between its points), modal mass 1,
``S_i = ω_i²``, ``C_i = 2ζ_i ω_i``.  Every function here takes either.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .params import Bridge
from .pytree import pytree_dataclass
from .validate import NONNEGATIVE, POSITIVE, check_ranges, is_concrete


@pytree_dataclass
class ModalBridge:
    """A bridge given by its modes (build it with :func:`vbi_jax.fe_beam.modal_bridge`); SI units.

    Attributes:
      L: length [m] from the first support to the end: axles load the deck for ``0 ≤ ξ ≤ L``.
      omega: (n,) natural circular frequencies [rad/s], ascending; zeta: (n,) damping ratios.
      phi, dphi, ddphi: (G, n) mass-normalised shapes [1/√kg] and their slopes and curvatures on the even
        grid ``x_g = g·L/(G − 1)``.
      reference: where ``Trajectory.midspan`` is taken [m] (a continuous bridge's midspan may be a support).
      influence: (G,) or None: the static deflection at ``reference`` under a unit upward force at each
        grid point [m/N], every mode included (:func:`vbi_jax.fe_beam.influence_line`); where given,
        ``midspan`` adds the static share of the modes a run leaves out (:func:`truncation_share`).
    """

    L: Any
    omega: Any
    zeta: Any
    phi: Any
    dphi: Any
    ddphi: Any
    reference: Any
    influence: Any = None

    RANGES = {"L": POSITIVE, "omega": POSITIVE, "zeta": NONNEGATIVE, "reference": NONNEGATIVE}

    def __post_init__(self) -> None:
        check_ranges(self)
        if is_concrete(self.phi):
            G, n = np.shape(self.phi)
            if {np.shape(self.dphi), np.shape(self.ddphi)} != {(G, n)} or np.shape(self.omega) != (n,) or \
                    np.shape(self.zeta) != (n,) or G < 2:
                raise ValueError(f"ModalBridge: phi, dphi, ddphi must be (G ≥ 2, n) and omega, zeta (n,), got "
                                 f"{[np.shape(a) for a in (self.phi, self.dphi, self.ddphi, self.omega, self.zeta)]}")
            if self.influence is not None and np.shape(self.influence) != (G,):
                raise ValueError(f"ModalBridge.influence must be (G,) = ({G},) like the shape tables, got "
                                 f"{np.shape(self.influence)}")

    @property
    def n_modes(self) -> int:
        return int(np.shape(self.omega)[-1])


BRIDGE_TYPES = (Bridge, ModalBridge)


def reference_point(bridge):
    """Where ``midspan`` is taken [m]: ``L/2``, or a :class:`ModalBridge`'s ``reference``."""
    return bridge.reference if isinstance(bridge, ModalBridge) else bridge.L / 2


def wavenumbers(bridge: Bridge, n_modes: int):
    """``iπ/L`` for ``i = 1 … n_modes`` (n_modes,) [rad/m]."""
    i = jnp.arange(1, n_modes + 1, dtype=jnp.result_type(bridge.L, float))
    return i * jnp.pi / bridge.L


def fastest_modal_rate(bridge: Bridge, n_modes: int):
    """The faster of the highest mode's ``ω_n`` and its damping rate ``c/μ + 2ζω_n`` [rad/s]: plain
    arithmetic, so it takes concrete numbers (numpy) and traced ones alike."""
    if isinstance(bridge, ModalBridge):
        omega, damped = bridge.omega[n_modes - 1], 2 * bridge.zeta[:n_modes] * bridge.omega[:n_modes]
        return np.maximum(omega, np.max(damped)) if isinstance(omega, np.floating) else \
            jnp.maximum(omega, jnp.max(damped))
    omega = (n_modes * np.pi / bridge.L) ** 2 * (bridge.E * bridge.I / bridge.mu) ** 0.5
    damped = bridge.c / bridge.mu + 2 * bridge.zeta * omega
    return np.maximum(omega, damped) if isinstance(omega, np.floating) else jnp.maximum(omega, damped)


def natural_frequencies(bridge: Bridge, n_modes: int):
    """``ω_i = (iπ/L)² √(EI/μ)`` (n_modes,) [rad/s] (a :class:`ModalBridge`: its first ``n_modes``)."""
    if isinstance(bridge, ModalBridge):
        return jnp.asarray(bridge.omega)[:n_modes]
    return wavenumbers(bridge, n_modes) ** 2 * jnp.sqrt(bridge.EI / bridge.mu)


class ModalProperties(NamedTuple):
    """Diagonal modal matrices: ``mass`` (scalar N) [kg], ``stiffness`` S_i and ``damping`` C_i (n_modes,)."""

    mass: jnp.ndarray
    stiffness: jnp.ndarray
    damping: jnp.ndarray


def modal_properties(bridge: Bridge, n_modes: int) -> ModalProperties:
    """Modal mass, stiffness [N/m] and damping [N·s/m] for ``φ_i = sin(iπx/L)`` (a :class:`ModalBridge`:
    1 kg, ω², 2ζω)."""
    if isinstance(bridge, ModalBridge):
        omega = jnp.asarray(bridge.omega)[:n_modes]
        return ModalProperties(jnp.ones((), omega.dtype), omega**2, 2 * jnp.asarray(bridge.zeta)[:n_modes] * omega)
    N = bridge.mu * bridge.L / 2
    kappa = wavenumbers(bridge, n_modes)
    S = bridge.EI * kappa**4 * bridge.L / 2
    omega = natural_frequencies(bridge, n_modes)
    C = bridge.c * bridge.L / 2 + 2 * bridge.zeta * omega * N
    return ModalProperties(jnp.asarray(N), S, C)


class ModeShapes(NamedTuple):
    """Mode shapes and their x-derivatives at some points: each (..., n_modes)."""

    phi: jnp.ndarray
    dphi: jnp.ndarray
    ddphi: jnp.ndarray


def mode_shapes(bridge: Bridge, n_modes: int, x) -> ModeShapes:
    """``φ_i(x)``, ``φ_i'(x)`` [1/m], ``φ_i''(x)`` [1/m²] at positions ``x`` (...,) [m] (a :class:`ModalBridge`:
    interpolated from its tables, zero off the deck)."""
    x = jnp.asarray(x)
    if isinstance(bridge, ModalBridge):  # one gather of the three tables side by side
        table = jnp.concatenate([jnp.asarray(t)[:, :n_modes] for t in (bridge.phi, bridge.dphi, bridge.ddphi)], axis=1)
        rows = tabulated(bridge, table, 3 * n_modes, x)
        return ModeShapes(rows[..., :n_modes], rows[..., n_modes:2 * n_modes], rows[..., 2 * n_modes:])
    kappa = wavenumbers(bridge, n_modes).reshape((1,) * x.ndim + (n_modes,))
    arg = x[..., None] * kappa
    s, c = jnp.sin(arg), jnp.cos(arg)
    return ModeShapes(s, kappa * c, -(kappa**2) * s)


def tabulated(bridge: ModalBridge, table, n_modes: int, x):
    """``table`` (G, n) linearly interpolated at ``x`` (...,) [m] → (..., n_modes); zero outside [0, L]."""
    G = jnp.shape(table)[0]
    # One u for the index and the weight: XLA may otherwise evaluate it once per fusion with different
    # rounding, and at a point exactly on the grid pair one cell's index with the next one's weight.
    u = jax.lax.optimization_barrier(x / bridge.L * (G - 1))
    i = jnp.clip(jnp.floor(u), 0, G - 2).astype(jnp.int32)
    i, w = jax.lax.optimization_barrier((i, (u - i)[..., None]))
    t = jnp.asarray(table)[:, :n_modes]
    inside = ((x >= 0) & (x <= bridge.L))[..., None]
    return jnp.where(inside, (1 - w) * t[i] + w * t[i + 1], 0.0)


def truncation_share(bridge, n_modes: int, x, loads):
    """The static deflection at ``bridge.reference`` [m] (...,) of the modes beyond the first ``n_modes``
    under downward axle ``loads`` (..., m) [N] at ``x`` (..., m) [m] (zero off the deck): the
    mode-acceleration method's correction,

        −Σ_j R_j [G(x_ref, ξ_j) − Σ_{i ≤ n} φ_i(x_ref) φ_i(ξ_j) / ω_i²]

    with ``G`` the :class:`ModalBridge`'s ``influence``.  Quasi-static: the left-out modes follow the
    load without inertia or damping, which holds while they are well above the load's frequencies (the
    EN 1991-2 cut-off's premise).  Zero for a bridge without an influence line."""
    if not isinstance(bridge, ModalBridge) or bridge.influence is None:
        return jnp.zeros(jnp.shape(loads)[:-1], jnp.result_type(loads))
    omega2 = jnp.asarray(bridge.omega)[:n_modes] ** 2
    at_ref = tabulated(bridge, bridge.phi, n_modes, jnp.asarray(bridge.reference, jnp.result_type(x)))
    kept = tabulated(bridge, bridge.phi, n_modes, x) @ (at_ref / omega2)
    full = tabulated(bridge, jnp.asarray(bridge.influence)[:, None], 1, x)[..., 0]
    return -jnp.sum(loads * (full - kept), axis=-1)


def deflection(bridge: Bridge, q, x):
    """``w(x, t) = Σ φ_i(x) q_i(t)``: ``q`` (..., n_modes), ``x`` (P,) [m] → (..., P) [m]."""
    q = jnp.asarray(q)
    phi = mode_shapes(bridge, q.shape[-1], jnp.atleast_1d(jnp.asarray(x))).phi  # (P, n)
    return q @ phi.T


class CriticalSpeeds(NamedTuple):
    """Critical speeds [m/s].

    ``paper`` (n_modes,): the paper's Table 2 column, ``d·ω_j`` (Eq. 16b as printed,
    ``d`` the axle spread).  ``resonance`` (n_modes, n_harmonics): the usual
    resonance speeds of a periodic axle pattern, ``f_j·d/i`` for harmonic ``i``.
    """

    paper: jnp.ndarray
    resonance: jnp.ndarray


def critical_speeds(bridge: Bridge, spacing, n_modes: int = 5, n_harmonics: int = 3) -> CriticalSpeeds:
    """Critical speeds for axle spacing ``spacing`` [m] (the paper: ``d1 + d2 = 2.5 m``)."""
    omega = natural_frequencies(bridge, n_modes)
    f = omega / (2 * np.pi)
    i = jnp.arange(1, n_harmonics + 1, dtype=omega.dtype)
    return CriticalSpeeds(paper=spacing * omega, resonance=(f * spacing)[:, None] / i[None, :])
