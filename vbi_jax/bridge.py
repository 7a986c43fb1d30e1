"""Modes of a simply supported Euler–Bernoulli beam.

``φ_i(x) = sin(iπx/L)`` for ``i = 1 … n``; modal mass ``N = μL/2``, modal
stiffness ``S_i = EI (iπ/L)⁴ L/2``, modal damping ``C_i = c·L/2 + 2ζ ω_i N``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .params import Bridge


def wavenumbers(bridge: Bridge, n_modes: int):
    """``iπ/L`` for ``i = 1 … n_modes`` (n_modes,) [rad/m]."""
    i = jnp.arange(1, n_modes + 1, dtype=jnp.result_type(bridge.L, float))
    return i * jnp.pi / bridge.L


def fastest_modal_rate(bridge: Bridge, n_modes: int):
    """The faster of the highest mode's ``ω_n`` and its damping rate ``c/μ + 2ζω_n`` [rad/s]: plain
    arithmetic, so it takes concrete numbers (numpy) and traced ones alike."""
    omega = (n_modes * np.pi / bridge.L) ** 2 * (bridge.E * bridge.I / bridge.mu) ** 0.5
    damped = bridge.c / bridge.mu + 2 * bridge.zeta * omega
    return np.maximum(omega, damped) if isinstance(omega, np.floating) else jnp.maximum(omega, damped)


def natural_frequencies(bridge: Bridge, n_modes: int):
    """``ω_i = (iπ/L)² √(EI/μ)`` (n_modes,) [rad/s]."""
    return wavenumbers(bridge, n_modes) ** 2 * jnp.sqrt(bridge.EI / bridge.mu)


class ModalProperties(NamedTuple):
    """Diagonal modal matrices: ``mass`` (scalar N) [kg], ``stiffness`` S_i and ``damping`` C_i (n_modes,)."""

    mass: jnp.ndarray
    stiffness: jnp.ndarray
    damping: jnp.ndarray


def modal_properties(bridge: Bridge, n_modes: int) -> ModalProperties:
    """Modal mass, stiffness [N/m] and damping [N·s/m] for ``φ_i = sin(iπx/L)``."""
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
    """``φ_i(x)``, ``φ_i'(x)`` [1/m], ``φ_i''(x)`` [1/m²] at positions ``x`` (...,) [m]."""
    x = jnp.asarray(x)
    kappa = wavenumbers(bridge, n_modes).reshape((1,) * x.ndim + (n_modes,))
    arg = x[..., None] * kappa
    s, c = jnp.sin(arg), jnp.cos(arg)
    return ModeShapes(s, kappa * c, -(kappa**2) * s)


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
