"""The actuator's dynamics against their closed forms: the second-order lag's step response, the rate
limiter's ramp, and the bump stop (its force law, and energy conserved when it is undamped)."""

from typing import Any

import jax.numpy as jnp
import numpy as np
import pytest

import vbi_jax as vj
from vbi_jax.pytree import pytree_dataclass

BOGIE, BRIDGE = vj.paper_bogie(), vj.paper_bridge()


@pytree_dataclass
class Constant:
    """Demands ``level`` [N] on every actuator from t = 0."""

    level: Any
    actuator: vj.Actuator = vj.Actuator()

    def init(self, ctx):
        return ()

    def command(self, state, kin, ctx):
        return jnp.full_like(kin.point_disp, self.level), state


def forces(actuator, level=1000.0, steps=400, dt=1e-4):
    run = vj.Run(dt=dt, duration=steps * dt, approach=50.0)
    traj = vj.simulate(BOGIE, BRIDGE, Constant(level, actuator), speed=80.0, run=run)
    return np.asarray(traj.t), np.asarray(traj.force)[:, 0]


def test_first_order_lag_is_the_exponential():
    t, u = forces(vj.Actuator(tau=5e-3))
    np.testing.assert_allclose(u, 1000.0 * (1 - np.exp(-t / 5e-3)), rtol=1e-12, atol=1e-9)


def test_second_order_lag_is_the_critically_damped_step_response():
    # two lags τ in series: U(t) = D (1 − (1 + t/τ) e^{−t/τ}), sampled exactly (the response is closed-form)
    tau = 4e-3
    t, u = forces(vj.Actuator(tau=tau, order=2))
    np.testing.assert_allclose(u, 1000.0 * (1 - (1 + t / tau) * np.exp(-t / tau)), rtol=1e-12, atol=1e-9)
    assert vj.Actuator(tau=tau, order=2).bandwidth(1e-4)["lag_corner_hz"] == pytest.approx(
        np.sqrt(np.sqrt(2) - 1) / (2 * np.pi * tau))


def test_rate_limit_ramps_the_force():
    # 2e6 N/s at dt = 1e-4: 200 N per step, so the 1 kN step is reached after 5 steps, then held
    t, u = forces(vj.Actuator(rate_limit=2e6), steps=20)
    np.testing.assert_allclose(u, np.minimum(200.0 * (np.arange(20) + 1), 1000.0), rtol=1e-12)
    # behind a lag the lag's input ramps: the force never changes faster than the limit
    t, u = forces(vj.Actuator(rate_limit=2e5, tau=2e-3), steps=400)
    assert np.max(np.diff(u)) / 1e-4 <= 2e5 * (1 + 1e-9) and u[-1] > 900.0


def test_saturation_comes_before_the_rate_limit():
    t, u = forces(vj.Actuator(force_limit=300.0, rate_limit=2e6), steps=10)
    np.testing.assert_allclose(u, np.minimum(200.0 * (np.arange(10) + 1), 300.0), rtol=1e-12)


def test_bump_stop_force_law():
    stop = vj.BumpStop(clearance=0.01, stiffness=5e5, damping=3e3)
    s = jnp.asarray([-0.03, -0.01, 0.0, 0.005, 0.012, 0.04])
    rate = jnp.asarray([1.0, -2.0, 3.0, 0.5, -0.4, 0.2])
    want = np.where(np.abs(s) > 0.01, -5e5 * (np.abs(s) - 0.01) * np.sign(s) - 3e3 * rate, 0.0)
    np.testing.assert_allclose(stop.force(s, rate), want, rtol=1e-14)
    np.testing.assert_array_equal(stop.in_contact(s), np.abs(s) > 0.01)


def _swing(dt, stop):
    m, k = 5750.0, 1.595e6
    run = vj.Run(dt=dt, duration=2.0, approach=100.0)
    traj = vj.simulate(vj.sprung_mass(m, k), vj.biggs_bridge(), vj.Passive(vj.Actuator(bump_stop=stop)), speed=1e-3,
                       run=run, initial_body=(np.asarray([0.01]), np.zeros(1)))
    x, v = np.asarray(traj.body_disp), np.asarray(traj.body_vel)
    energy = 0.5 * m * v**2 + 0.5 * k * x**2 + 0.5 * float(stop.stiffness) * np.maximum(np.abs(x) - stop.clearance, 0) ** 2
    return traj, x, np.max(np.abs(energy / energy[0] - 1))


def test_undamped_bump_stop_conserves_energy():
    # A sprung mass (5.75 t on 1.595 MN/m) on rigid track (the whole run on the approach, at 1 mm/s) with an
    # undamped stop (2 MN/m) beyond ±2 mm, started 10 mm from equilibrium: a conservative system,
    # E = ½mẋ² + ½kx² + ½k_s(|x| − s₀)₊².  Its energy drifts only by the integrator's error, which the
    # stop's kinks (a jump in the force's slope at each contact) bring from RK4's O(dt⁵) per step to
    # O(dt³) per contact: 2.2e-6 over 2 s at dt = 1e-4 (1e-14 without the stop).  So: below 1e-5, and
    # at least 6× smaller at dt/2 (third order predicts 8×; measured 10×), which a modelling error would
    # not be.
    stop = vj.BumpStop(clearance=2e-3, stiffness=2.0e6, damping=0.0)
    traj, x, drift = _swing(1e-4, stop)
    _, _, drift_half = _swing(5e-5, stop)
    assert drift < 1e-5 and drift_half < drift / 6
    assert np.all(np.asarray(traj.wheel_disp) == 0.0)
    contact = np.abs(x) > stop.clearance
    assert contact.any() and (~contact).any()  # it did hit the stop, and leave it, repeatedly
    np.testing.assert_allclose(traj.bump_force[:, 0], np.where(contact, -2e6 * (np.abs(x) - 2e-3) * np.sign(x), 0.0),
                               rtol=1e-12, atol=1e-9)


def test_bump_stop_limits_the_stroke_on_rough_track():
    track = vj.irregularity.sample("german", seed=3, level="low")
    run = vj.Run(dt=1e-4, approach=100.0)
    free = vj.simulate(BOGIE, BRIDGE, None, speed=80.0, run=run, track=track)
    s0 = 0.5 * float(np.max(np.abs(free.actuator_stroke)))
    stopped = vj.simulate(BOGIE, BRIDGE, vj.Passive(vj.Actuator(bump_stop=vj.BumpStop(clearance=s0))), speed=80.0,
                          run=run, track=track)
    m = vj.rollout(vj.plan(BOGIE, BRIDGE, vj.Passive(vj.Actuator(bump_stop=vj.BumpStop(clearance=s0))), speed=80.0,
                           run=run, track=track), vj.Metrics())
    assert float(np.max(np.abs(stopped.actuator_stroke))) < 2 * s0 * 0.9
    assert float(np.max(m["bump_contact_time"])) > 0 and float(np.max(m["max_bump_force"])) > 0
