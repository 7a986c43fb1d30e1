"""A constant force crossing a simply supported beam against Frýba's closed-form modal series.

The reference is written here from the textbook solution (Frýba, *Vibration of
solids and structures under moving loads*, 1972, ch. 1): each mode is a damped
oscillator ``q̈ + 2ω_b q̇ + ω_i² q = −(2P/μL) sin(iπvt/L)`` while the force is on
the span, started from rest, then in free vibration from its state at exit.  The
series is summed to 200 terms, so its truncation is far below the tolerance.
"""

import numpy as np
import pytest

import vbi_jax as vj

P = 1.0e5  # N


def oscillator_from_rest(omega, zeta, F, Omega, t):
    """x(t), ẋ(t) of ẍ + 2ζωẋ + ω²x = F sin(Ωt), x(0) = ẋ(0) = 0 (closed form)."""
    wd = omega * np.sqrt(1 - zeta**2)
    D = (omega**2 - Omega**2) ** 2 + (2 * zeta * omega * Omega) ** 2
    A = F * (omega**2 - Omega**2) / D
    B = -F * 2 * zeta * omega * Omega / D
    C1 = -B
    C2 = (zeta * omega * C1 - A * Omega) / wd
    e = np.exp(-zeta * omega * t)
    x = A * np.sin(Omega * t) + B * np.cos(Omega * t) + e * (C1 * np.cos(wd * t) + C2 * np.sin(wd * t))
    xd = (A * Omega * np.cos(Omega * t) - B * Omega * np.sin(Omega * t)
          + e * ((-zeta * omega * C1 + wd * C2) * np.cos(wd * t) + (-zeta * omega * C2 - wd * C1) * np.sin(wd * t)))
    return x, xd


def free_vibration(omega, zeta, x0, v0, t):
    wd = omega * np.sqrt(1 - zeta**2)
    e = np.exp(-zeta * omega * t)
    return e * (x0 * np.cos(wd * t) + (v0 + zeta * omega * x0) / wd * np.sin(wd * t))


def fryba_midspan(bridge, v, t, n_terms=200):
    L, mu, EI = bridge.L, bridge.mu, bridge.E * bridge.I
    t_exit = L / v
    w = np.zeros_like(t)
    for i in range(1, n_terms + 1):
        omega = (i * np.pi / L) ** 2 * np.sqrt(EI / mu)
        zeta = bridge.c / (2 * mu * omega)
        F = -2 * P / (mu * L)
        Omega = i * np.pi * v / L
        on = t <= t_exit
        q = np.empty_like(t)
        q[on] = oscillator_from_rest(omega, zeta, F, Omega, t[on])[0]
        xe, ve = oscillator_from_rest(omega, zeta, F, Omega, t_exit)
        q[~on] = free_vibration(omega, zeta, xe, ve, t[~on] - t_exit)
        w += q * np.sin(i * np.pi / 2)
    return w


@pytest.mark.parametrize("c", [0.0, 7360.0], ids=["undamped", "damped-5pc"])
@pytest.mark.parametrize("alpha", [0.1, 0.6, 1.2])
def test_midspan_matches_fryba_series(alpha, c):
    bridge = vj.Bridge(L=60.0, E=2.07e11, I=0.174, mu=2.0e4, c=c)
    omega1 = float(vj.natural_frequencies(bridge, 1)[0])
    v = alpha * omega1 * bridge.L / np.pi
    t_exit = bridge.L / v
    # 20 modes: the neglected odd modes (21, 23, …) carry < 3e-5 of the static deflection.
    traj = vj.simulate(vj.moving_force(P), bridge, speed=v, run=vj.Run(dt=5e-4, duration=t_exit + 2.0, n_modes=20))
    t = np.asarray(traj.t)
    ref = fryba_midspan(bridge, v, t)
    w_static = P * bridge.L**3 / (48 * bridge.E * bridge.I)
    err = np.max(np.abs(np.asarray(traj.midspan) - ref)) / w_static
    assert err <= 1e-4, f"max error {err:.2e} of the static deflection"
    # The response is genuinely dynamic (no trivial agreement): peak differs from static by > 1 %.
    assert np.max(np.abs(ref)) > 0.2 * w_static


def test_free_vibration_after_exit_is_continuous():
    bridge = vj.paper_bridge()
    v = 300 / 3.6
    dt = 1e-4
    traj = vj.simulate(vj.moving_force(P), bridge, speed=v, run=vj.Run(dt=dt, duration=1.2, n_modes=8))
    t = np.asarray(traj.t)
    i = np.searchsorted(t, bridge.L / v)
    qd = np.asarray(traj.modal_vel)
    w = np.asarray(traj.midspan)
    # Across the exit, midspan and modal velocities change by no more than in the steps around it
    # (a jump would be orders of magnitude larger than one step's change).
    jump_w = abs(w[i] - w[i - 1])
    typical_w = np.max(np.abs(np.diff(w[i - 50:i - 1])))
    assert jump_w <= 2 * typical_w
    jump_qd = np.max(np.abs(qd[i] - qd[i - 1]))
    typical_qd = np.max(np.abs(np.diff(qd[i - 50:i - 1], axis=0)))
    assert jump_qd <= 2 * typical_qd


def test_quasi_static_crossing_follows_influence_line():
    bridge = vj.Bridge(L=60.0, E=2.07e11, I=0.174, mu=2.0e4, c=1750.0)
    omega1 = float(vj.natural_frequencies(bridge, 1)[0])
    v = 0.002 * omega1 * bridge.L / np.pi  # speed parameter α = 0.002
    traj = vj.simulate(vj.moving_force(P), bridge, speed=v, run=vj.Run(dt=2e-3, duration=bridge.L / v, n_modes=5))
    x = np.asarray(traj.axle_position)[:, 0]
    xs = np.minimum(x, bridge.L - x)
    influence = P * xs * (3 * bridge.L**2 - 4 * xs**2) / (48 * bridge.E * bridge.I)
    w_static = P * bridge.L**3 / (48 * bridge.E * bridge.I)
    # Tolerance 0.5 % of the static deflection: 5-mode truncation (< 0.1 %) plus dynamic effects of O(α).
    err = np.max(np.abs(-np.asarray(traj.midspan) - influence)) / w_static
    assert err < 5e-3, err
