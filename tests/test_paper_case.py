"""The paper's passive case (v = 300 km/h, Table 1, 4 modes, dt = 1e-4) against MODEL.md's table."""

import jax.numpy as jnp
import numpy as np
import pytest

import vbi_jax as vj
from vbi_jax.rollout import block_size, loop_layout

SPEED = 300 / 3.6


@pytest.fixture(scope="module")
def passive():
    return vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.Passive(), speed=SPEED, run=vj.Run(dt=1e-4, n_modes=4))


def test_passive_peaks_match_paper(passive):
    s = vj.summary(passive)
    # MODEL.md: the consistent formulation lands within ~14 % of the printed body peaks (the paper's
    # own equations are misprinted); the bridge is insensitive to those details: 2 %.
    assert s["max_body_disp"] == pytest.approx(8.75e-3, rel=0.15)
    assert s["t_max_body_disp"] == pytest.approx(0.69, abs=0.05)
    assert s["max_body_acc"] == pytest.approx(0.466, rel=0.15)
    assert s["t_max_body_acc"] == pytest.approx(0.72, abs=0.05)
    assert s["max_midspan"] == pytest.approx(11.15e-3, rel=0.02)
    assert s["t_max_midspan"] == pytest.approx(0.80, abs=0.05)
    assert s["max_force"] == [0.0, 0.0]


def test_default_duration_is_one_second_after_exit(passive):
    assert float(passive.t[-1]) == pytest.approx((60.0 + 2.5) / SPEED + 1.0, abs=1.5e-4)
    on = np.asarray(passive.on_span)
    assert on[0].tolist() == [1.0, 0.0]
    assert on[-1].tolist() == [0.0, 0.0]


def test_static_loads_and_contact_force(passive):
    veh = vj.paper_bogie()
    P = np.asarray(veh.static_axle_loads())
    # Lever rule (MODEL.md): P_j = (Mc·d_other/(d1+d2) + Mw)·g.
    np.testing.assert_allclose(P, [(3040 / 2 + 1780) * 9.81] * 2, rtol=1e-14)
    # Total contact force balances the weight once the vehicle is at rest on rigid ground ...
    total = np.asarray(passive.contact_force).sum(axis=1)
    before = np.asarray(passive.t) < 0.02
    np.testing.assert_allclose(total[before], P.sum(), rtol=2e-3)
    # ... and the beam's deflection is exactly the modal sum evaluated at midspan.
    np.testing.assert_allclose(passive.deflection(30.0), passive.midspan, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(passive.deflection(jnp.array([30.0]))[:, 0], passive.midspan, rtol=1e-12, atol=1e-15)


def test_wheels_follow_the_beam(passive):
    xi = np.asarray(passive.axle_position)
    on = np.asarray(passive.on_span).astype(bool)
    w_at_axle = np.stack([np.asarray(passive.deflection(jnp.asarray(xi[k]))) for k in (0,)])  # shape check only
    assert w_at_axle.shape == (1, passive.t.shape[0], 2)
    for j in range(2):
        k = np.flatnonzero(on[:, j])[::500]
        w = np.array([float(vj.deflection(passive.bridge, passive.modal[i], xi[i, j])[0]) for i in k])
        np.testing.assert_allclose(np.asarray(passive.wheel_disp)[k, j], w, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(np.asarray(passive.wheel_disp)[~on], 0.0)


def test_float32_agrees_with_float64(passive):
    s64 = vj.summary(passive)
    t32 = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.Passive(), speed=SPEED, run=vj.Run(dt=1e-4, n_modes=4), dtype=jnp.float32)
    assert t32.body_disp.dtype == jnp.float32
    s32 = vj.summary(t32)
    for key in ("max_body_disp", "max_body_acc", "max_midspan"):
        assert s32[key] == pytest.approx(s64[key], rel=0.01), key


def test_wheel_inertia_is_in_the_model():
    # MODEL.md: the wheel-inertia terms change the paper case by well under 1 %, but they are there.
    bridge = vj.paper_bridge()
    full = vj.simulate(vj.paper_bogie(), bridge, speed=SPEED, run=vj.Run(duration=1.0))
    veh = vj.paper_bogie()
    light = vj.Vehicle(**{**veh.__dict__, "wheel_mass": np.zeros(2), "axle_loads": np.full(2, 1780 * 9.81)})
    no_inertia = vj.simulate(light, bridge, speed=SPEED, run=vj.Run(duration=1.0))
    rel = float(jnp.max(jnp.abs(full.midspan - no_inertia.midspan)) / jnp.max(jnp.abs(full.midspan)))
    assert 1e-5 < rel < 1e-2


def test_blocked_time_loop_equals_the_flat_loop():
    """``simulate`` runs its time loop in blocks of steps sized for XLA's sequential executor; the
    sweeps and the tuner run one flat loop.  Same arithmetic in the same order: equal to rounding, for
    a step count that is not a whole number of blocks too (the last block runs past it)."""
    assert block_size(16, 22, 8) == 2 and block_size(16, 22, 4) == 4 and block_size(40, 22, 8) == 1
    # The steps spread evenly over the fewest chunks the bound allows: 8001 steps under a bound of 1000
    # are 9 chunks of 890 (in blocks of 2), not 9 of 1000 with 999 steps computed only to be dropped.
    assert loop_layout(vj.Executor(chunk=1000), 8001, 22, 16, 8) == (890, 2)
    assert loop_layout(vj.Executor(chunk=4854, block=1), 5000, 22, 16, 8) == (2500, 1)
    assert loop_layout(vj.Executor(), 300, 22, 16, 8) == (300, 2)
    veh, br, c = vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid()
    crossing = vj.plan(veh, br, c, speed=SPEED, run=vj.Run(dt=1e-4, duration=0.8001, n_modes=4))  # 8001 steps
    blocked = vj.simulate(veh, br, c, speed=SPEED, run=vj.Run(dt=1e-4, duration=0.8001, n_modes=4))
    flat = vj.rollout(crossing, vj.History(), vj.Executor(block=1))
    chunked = vj.rollout(crossing, vj.History(), vj.Executor(chunk=1000))  # 9 chunks of blocks
    assert blocked.t.shape == flat.t.shape == chunked.t.shape == (8001,)
    for name in ("body_acc", "modal", "force", "contact_force"):
        for other in (flat, chunked):
            a, b = np.asarray(getattr(blocked, name)), np.asarray(getattr(other, name))
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max(), err_msg=name)
