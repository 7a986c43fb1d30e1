"""Rough track: the wheels follow beam + rail profile (vbi_jax.irregularity) in simulate."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vbi_jax as vj
from vbi_jax import irregularity as ir

BOGIE, BRIDGE = vj.paper_bogie(), vj.paper_bridge()


def test_a_zero_profile_changes_nothing():
    smooth = vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=300 / 3.6, dt=2e-4, duration=0.8)
    flat = vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=300 / 3.6, dt=2e-4, duration=0.8,
                       track=ir.sine(0.0, 20.0))
    # Equal to the last bits: the added (zero) terms only change how XLA fuses the arithmetic.
    for name in ("body_acc", "body_disp", "wheel_disp", "midspan", "force", "contact_force"):
        ref = np.asarray(getattr(smooth, name))
        np.testing.assert_allclose(np.asarray(getattr(flat, name)), ref, rtol=1e-14, atol=1e-14 * np.abs(ref).max(),
                                   err_msg=name)


def test_sine_track_gives_the_half_cars_analytic_transmissibility():
    # After the span (exit at 3.1 s at 20 m/s) the bogie runs on rigid track with r = A cos(Ωx): a
    # linear base excitation whose steady state is the frequency-domain solution of
    # (−ω²M + jωTᵀCT + TᵀKT) R = Tᵀ(K + jωC) Z, Z_j = A e^{jΩ lead_j}, ω = Ωv (computed here with numpy).
    # Tolerance 1e-3: the exit transient decays as exp(−ζω_b t) (ζ ≈ 0.18, ω_b ≈ 7.7 rad/s) over the 5 s
    # before the fit window, to ~1e-3 of its size; RK4's error at ω·dt = 6e-3 is ~1e-12.
    A, lam, v, dt = 1e-3, 20.0, 20.0, 1e-3
    tr = vj.simulate(BOGIE, BRIDGE, speed=v, dt=dt, duration=12.0, track=ir.sine(A, lam))
    t, acc = np.asarray(tr.t), np.asarray(tr.body_acc)
    om = 2 * np.pi / lam
    w = om * v
    sel = t >= 8.0
    basis = np.stack([np.cos(w * t[sel]), np.sin(w * t[sel])], axis=1)
    amp = np.hypot(*np.linalg.lstsq(basis, acc[sel], rcond=None)[0])
    M = np.diag(np.asarray(BOGIE.body_mass_diag()))
    T = np.asarray(BOGIE.body_map())
    K, C = np.diag(np.asarray(BOGIE.k)), np.diag(np.asarray(BOGIE.c))
    lead = np.asarray(BOGIE.axle_offsets) - BOGIE.axle_offsets[0]
    R = np.linalg.solve(-w**2 * M + 1j * w * T.T @ C @ T + T.T @ K @ T, T.T @ (K + 1j * w * C) @ (A * np.exp(1j * om * lead)))
    assert amp == pytest.approx(w**2 * abs(R[0]), rel=1e-3)
    # On rigid track the wheels are the profile itself.
    xi = v * t[sel]
    np.testing.assert_allclose(np.asarray(tr.wheel_disp)[sel, 0], A * np.cos(om * xi), atol=1e-12)


def test_gradient_through_a_rough_crossing_and_a_vmapped_batch_of_profiles():
    prof = ir.sample("german", level="low", n_components=100, seed=4)

    def rms_acc(scale, profile=prof):
        p = profile._replace(amplitude=profile.amplitude * scale)
        traj = vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=300 / 3.6, dt=2e-4, duration=0.8, track=p)
        return vj.rms(traj.body_acc, traj.t)

    g = float(jax.grad(rms_acc)(1.0))
    h = 1e-4  # central difference: truncation ~h², rounding ~1e-16/h, both below the 1e-6 tolerance
    fd = float((rms_acc(1 + h) - rms_acc(1 - h)) / (2 * h))
    assert g == pytest.approx(fd, rel=1e-6) and g > 0
    seeds = [ir.sample("german", n_components=100, seed=s) for s in (1, 2, 3)]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *seeds)
    batch = jax.vmap(lambda p: rms_acc(1.0, p))(stacked)
    np.testing.assert_allclose(batch, [rms_acc(1.0, p) for p in seeds], rtol=1e-12)
    assert len({round(float(b), 10) for b in batch}) == 3


@pytest.mark.parametrize("track, match", [
    ("german", "track must be None or a vbi_jax.irregularity.Profile"),
    (ir.Profile(np.ones(3), np.ones(2), np.ones(3)), "one length"),
    (ir.Profile(np.array([np.nan]), np.ones(1), np.ones(1)), "track.amplitude must be finite"),
])
def test_bad_track_is_refused_by_name(track, match):
    with pytest.raises(ValueError, match=match):
        vj.simulate(BOGIE, BRIDGE, speed=80.0, track=track)
