"""Beam modes against the paper's Table 2 and against their own definitions."""

import jax
import numpy as np
import pytest

import vbi_jax as vj


def test_table2_natural_frequencies():
    # Paper Table 2, rad/s, printed to 2 decimals: tolerance is half the last digit.
    omega = np.asarray(vj.natural_frequencies(vj.paper_bridge(), 5))
    np.testing.assert_allclose(omega, [3.68, 14.72, 33.11, 58.87, 91.98], atol=0.005 + 1e-12)
    hz = omega / (2 * np.pi)
    np.testing.assert_allclose(hz, [0.59, 2.34, 5.27, 9.37, 14.64], atol=0.005 + 1e-12)


def test_critical_speeds_paper_column_and_resonance():
    cs = vj.critical_speeds(vj.paper_bridge(), 2.5, n_modes=5, n_harmonics=2)
    # Paper Table 2 column is d·ω_j in km/h; printed values come from rounded ω (3.68·2.5·3.6 = 33.12),
    # so agreement is to the rounding of ω: 0.005 rad/s · 2.5 m · 3.6 = 0.045 km/h.
    np.testing.assert_allclose(np.asarray(cs.paper) * 3.6, [33.12, 132.48, 297.99, 529.83, 827.82], atol=0.05)
    f = np.asarray(vj.natural_frequencies(vj.paper_bridge(), 5)) / (2 * np.pi)
    np.testing.assert_allclose(np.asarray(cs.resonance), np.stack([f * 2.5, f * 2.5 / 2], axis=1), rtol=1e-14)


def test_mode_shape_derivatives_match_finite_differences():
    bridge = vj.paper_bridge()
    x = np.array([3.0, 17.5, 41.2])
    shapes = vj.mode_shapes(bridge, 6, x)
    h = 1e-5
    fd1 = (vj.mode_shapes(bridge, 6, x + h).phi - vj.mode_shapes(bridge, 6, x - h).phi) / (2 * h)
    fd2 = (vj.mode_shapes(bridge, 6, x + h).dphi - vj.mode_shapes(bridge, 6, x - h).dphi) / (2 * h)
    np.testing.assert_allclose(shapes.dphi, fd1, atol=1e-8)
    np.testing.assert_allclose(shapes.ddphi, fd2, atol=1e-8)
    # Simply supported: zero deflection and curvature at both supports.
    ends = vj.mode_shapes(bridge, 6, np.array([0.0, bridge.L]))
    np.testing.assert_allclose(ends.phi, 0.0, atol=1e-12)
    np.testing.assert_allclose(ends.ddphi, 0.0, atol=1e-12)


def test_modal_properties_against_quadrature():
    bridge = vj.Bridge(L=30.0, E=3e10, I=1.2, mu=9000.0, c=400.0, zeta=0.02)
    n = 5
    mp = vj.modal_properties(bridge, n)
    x = np.linspace(0.0, bridge.L, 20001)
    s = vj.mode_shapes(bridge, n, x)
    mass = np.trapezoid(bridge.mu * np.asarray(s.phi) ** 2, x, axis=0)
    stiff = np.trapezoid(bridge.EI * np.asarray(s.ddphi) ** 2, x, axis=0)
    np.testing.assert_allclose(mass, mp.mass, rtol=1e-7)
    np.testing.assert_allclose(stiff, mp.stiffness, rtol=1e-7)
    omega = np.sqrt(np.asarray(mp.stiffness) / float(mp.mass))
    np.testing.assert_allclose(omega, vj.natural_frequencies(bridge, n), rtol=1e-12)
    np.testing.assert_allclose(mp.damping, 400.0 * 15.0 + 2 * 0.02 * omega * float(mp.mass), rtol=1e-12)


def test_bridge_is_a_pytree_and_differentiable():
    g = jax.grad(lambda E: vj.natural_frequencies(vj.Bridge(L=60.0, E=E, I=0.174, mu=2e4), 1)[0])(2.07e11)
    omega1 = float(vj.natural_frequencies(vj.paper_bridge(), 1)[0])
    assert g == pytest.approx(omega1 / (2 * 2.07e11), rel=1e-12)


@pytest.mark.parametrize("n_modes", [4, 64, 80])
def test_fast_geometry_matches_direct_evaluation(n_modes):
    # The rollout's mode shapes come from the angle-addition recurrence (direct sin/cos beyond 64 modes).
    from vbi_jax.coupled import build_system, geometry, geometry_fast

    system = build_system(vj.paper_bogie(), vj.paper_bridge(), 300 / 3.6, n_modes)
    for t in (0.0, 0.0311, 0.37, 0.7195):
        fast, direct = geometry_fast(system, t), geometry(system, t)
        np.testing.assert_allclose(fast.phi, direct.phi, atol=1e-12)
        np.testing.assert_allclose(fast.dphi, direct.dphi, atol=1e-12 * n_modes * np.pi / 60.0)
        np.testing.assert_allclose(fast.woodbury, direct.woodbury, rtol=1e-10, atol=1e-18)
        np.testing.assert_array_equal(fast.on_span, direct.on_span)


@pytest.mark.parametrize("n_axles", [2, 8])
def test_direct_inverse_and_woodbury_give_the_same_beam_acceleration(n_axles, monkeypatch):
    # With more axles than modes the beam's mass matrix is inverted directly (n × n), else by Woodbury
    # (m × m): the same q̈ to rounding, for wheelsets with mass (the term both forms invert).
    import dataclasses

    from vbi_jax import coupled

    veh = dataclasses.replace(vj.moving_force(np.full(n_axles, 1e5), -2.0 * np.arange(n_axles)),
                              wheel_mass=np.full(n_axles, 1500.0))
    system = coupled.build_system(veh, vj.paper_bridge(), 80.0, 4)
    x = np.random.default_rng(1).standard_normal(system.n_state) * 1e-3
    t = 0.5  # every axle on the span
    out = {}
    for direct in (True, False):
        monkeypatch.setattr(coupled, "direct_inverse", lambda m, n, d=direct: d)
        g = coupled.geometry(system, t)
        assert (g.minv is None) != direct and (g.woodbury is None) == direct
        out[direct] = np.asarray(coupled.dynamics(system, x, g, np.zeros(n_axles)).xdot)
    np.testing.assert_allclose(out[True], out[False], rtol=1e-12, atol=1e-14 * np.abs(out[False]).max())
