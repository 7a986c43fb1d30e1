"""Active controllers and the actuator behind them (issue: PID, SMC, skyhook, limits, lag, period)."""

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vbi_jax as vj
from vbi_jax.controllers import input_matrix

SPEED = 300 / 3.6
simulate_module = importlib.import_module("vbi_jax.simulate")


@pytest.fixture(scope="module")
def pid_run():
    return vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), speed=SPEED, run=vj.Run(dt=1e-4, n_modes=4))


def test_pid_matches_paper(pid_run):
    s = vj.summary(pid_run)
    # MODEL.md: within ~14 % of the printed PID peaks (the paper's equations are misprinted); bridge 2 %.
    assert s["max_body_disp"] == pytest.approx(4.35e-3, rel=0.15)
    assert s["t_max_body_disp"] == pytest.approx(0.68, abs=0.05)
    assert s["max_body_acc"] == pytest.approx(0.193, rel=0.15)
    assert s["max_force"][0] == pytest.approx(332.0, rel=0.15)
    assert s["t_max_force"][0] == pytest.approx(0.53, abs=0.05)
    assert s["max_midspan"] == pytest.approx(11.11e-3, rel=0.02)


def test_pid_law_is_the_papers(pid_run):
    # U_j = kp e + ki Σ e dt + kd ė with e = −b_j, checked on the recorded histories (no lag, period = dt).
    kp, ki, kd = vj.controllers.PAPER_PID_GAINS
    e = -np.asarray(pid_run.point_disp)
    edot = -np.asarray(pid_run.point_vel)
    integral = np.vstack([np.zeros((1, 2)), np.cumsum(e, axis=0)[:-1] * 1e-4])
    np.testing.assert_allclose(np.asarray(pid_run.force), kp * e + ki * integral + kd * edot, rtol=1e-9, atol=1e-9)


def test_per_actuator_gains():
    c = vj.PID(np.array([11989.0, 0.0]), 0.0, 0.0)
    tr = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), c, speed=SPEED, run=vj.Run(duration=0.6))
    assert np.all(np.asarray(tr.force)[:, 1] == 0.0)
    assert np.max(np.abs(np.asarray(tr.force)[:, 0])) > 1.0


def test_saturation_bounds_the_force():
    c = vj.paper_pid(actuator=vj.Actuator(force_limit=100.0))
    tr = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), c, speed=SPEED, run=vj.Run(duration=1.2))
    f = np.abs(np.asarray(tr.force))
    assert f.max() <= 100.0 + 1e-9
    assert f.max() == pytest.approx(100.0)  # it does saturate


def test_anti_windup_freezes_the_integral_while_saturated():
    c = vj.PID(1e4, 1e5, 0.0, actuator=vj.Actuator(force_limit=50.0))
    ctx = vj.ControlContext(vehicle=vj.paper_bogie(), dt=1e-3)
    kin = vj.Kinematics(t=0.0, body_disp=jnp.zeros(2), body_vel=jnp.zeros(2), point_disp=jnp.array([-0.01, 0.0]),
                        point_vel=jnp.zeros(2), wheel_disp=jnp.zeros(2), wheel_vel=jnp.zeros(2))
    u, integral = c.command(jnp.zeros(2), kin, ctx)
    # Axle 1: demand 100 N > 50 N limit, same sign as the error: frozen. Axle 2: no error, integrates 0.
    assert float(u[0]) == pytest.approx(100.0)
    np.testing.assert_array_equal(np.asarray(integral), [0.0, 0.0])
    unlimited = vj.PID(1e4, 1e5, 0.0)
    _, grown = unlimited.command(jnp.zeros(2), kin, ctx)
    assert float(grown[0]) == pytest.approx(0.01 * 1e-3)


class StepDemand:
    """A test controller: demand `level` N on every actuator from `t_on` s."""

    def __init__(self, level, t_on, tau=0.0):
        self.level, self.t_on, self.actuator = level, t_on, vj.Actuator(tau=tau)

    def init(self, ctx):
        return ()

    def command(self, state, kin, ctx):
        return jnp.where(kin.t >= self.t_on, self.level, 0.0) * jnp.ones_like(kin.point_disp), state


jax.tree_util.register_pytree_node(StepDemand, lambda c: ((), (c.level, c.t_on, float(c.actuator.tau))),
                                   lambda aux, _: StepDemand(*aux))


def test_actuator_lag_is_first_order():
    tau, dt, t_on = 0.02, 1e-4, 0.1
    tr = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), StepDemand(1000.0, t_on, tau=tau), speed=SPEED, run=vj.Run(dt=dt, duration=0.3))
    t = np.asarray(tr.t)
    f = np.asarray(tr.force)[:, 0]
    after = t >= t_on
    expected = 1000.0 * (1 - np.exp(-(t[after] - t_on) / tau))
    np.testing.assert_allclose(f[after], expected, atol=1e-9)
    np.testing.assert_array_equal(f[~after], 0.0)
    # Time constant from the 63.2 % crossing: the first sample at or above it is within one step after τ.
    t63 = t[after][np.argmax(f[after] >= 1000.0 * (1 - np.exp(-1)))] - t_on
    assert tau - 1e-9 <= t63 <= tau + dt + 1e-9


def test_control_period_holds_the_force():
    dt, m = 1e-4, 10
    tr = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(actuator=vj.Actuator(period=m * dt)), speed=SPEED, run=vj.Run(dt=dt, duration=0.6))
    f = np.asarray(tr.force)
    blocks = f[: (len(f) // m) * m].reshape(-1, m, 2)
    np.testing.assert_array_equal(blocks, np.repeat(blocks[:, :1, :], m, axis=1))
    assert np.count_nonzero(np.diff(blocks[:, 0, 0])) > 0.9 * (blocks.shape[0] - 1)


def test_skyhook_is_minus_c_sky_times_body_velocity():
    tr = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.Skyhook(3000.0), speed=SPEED, run=vj.Run(duration=1.0))
    np.testing.assert_allclose(np.asarray(tr.force), -3000.0 * np.asarray(tr.point_vel), rtol=1e-12, atol=1e-12)
    passive = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), speed=SPEED, run=vj.Run(duration=1.0))
    assert vj.rms(tr.body_acc, tr.t) < vj.rms(passive.body_acc, passive.t)


def test_smc_boundary_layer_reaches_and_stays_in_the_layer():
    veh = vj.paper_bogie()
    alpha, k, phi = 20.0, 500.0, 1e-3
    c = vj.SMC(alpha=alpha, k=k, boundary="sat", phi=phi)
    r0 = np.array([5e-3, 0.0])  # body 5 mm above equilibrium: s0 = −α·5 mm = −0.1 m/s on both actuators
    tr = vj.simulate(veh, vj.paper_bridge(), c, speed=SPEED, run=vj.Run(duration=1.2), initial_body=(r0, np.zeros(2)))
    s = np.asarray(c.sliding_variable(tr))
    s0 = alpha * 5e-3
    # Reaching time: outside the layer the switching term drives ṡ = −k·B·sgn(s); for equal s on both
    # axles that is the bounce direction with rate k·(2/Mc) [m/s²].  Allow 10 % for the model's coupling.
    rate = k * float(np.linalg.eigvalsh(np.asarray(input_matrix(veh)))[0])
    t_reach = (s0 - phi) / rate
    t = np.asarray(tr.t)
    assert np.abs(s[t < 0.5 * t_reach]).min() > phi  # genuinely off the surface at first
    assert np.all(np.abs(s[t >= 1.1 * t_reach]) <= phi * (1 + 1e-6))


def test_smc_sign_chatters_at_the_step_rate_with_bounded_force():
    veh = vj.paper_bogie()
    c = vj.paper_smc()
    tr = vj.simulate(veh, vj.paper_bridge(), c, speed=SPEED, run=vj.Run(duration=1.0))
    s = np.asarray(c.sliding_variable(tr))
    # Chattering: sgn(s) flips at a large fraction of steps (a sliding regime), and the switching part of
    # the force is exactly ±k, so |U| ≤ |u_eq| + k.
    flips = np.mean(np.sign(s[1:]) != np.sign(s[:-1]))
    assert flips > 0.3
    u_eq = np.asarray(tr.force) - c.k * np.sign(s)
    assert np.all(np.abs(np.asarray(tr.force)) <= np.abs(u_eq) + c.k + 1e-9)
    assert np.max(np.abs(np.asarray(tr.force))) < 2000.0
    # With an exact model the body stays on s = 0: displacement below a micrometre.
    assert np.max(np.abs(np.asarray(tr.body_disp))) < 1e-6


def _rms_acc(controller):
    tr = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), controller, speed=SPEED, run=vj.Run(duration=1.0))
    return vj.rms(tr.body_acc, tr.t)


@pytest.mark.parametrize("name, make, x0", [
    ("kp", lambda g: vj.PID(g, 42264.0, 20765.0), 11989.0),
    ("ki", lambda g: vj.PID(11989.0, g, 20765.0), 42264.0),
    ("kd", lambda g: vj.PID(11989.0, 42264.0, g), 20765.0),
    ("alpha", lambda g: vj.SMC(alpha=g, k=50.0, boundary="tanh", phi=0.05), 20.0),
    ("k", lambda g: vj.SMC(alpha=20.0, k=g, boundary="tanh", phi=0.05), 50.0),
])
def test_controller_gradients_match_finite_differences(name, make, x0):
    f = lambda g: _rms_acc(make(g))  # noqa: E731
    g = float(jax.grad(f)(x0))
    h = 1e-4 * x0
    fd = float((f(x0 + h) - f(x0 - h)) / (2 * h))
    assert g == pytest.approx(fd, rel=1e-6), name
    assert g != 0.0


BAD = [
    (lambda: vj.PID(-1.0, 0.0, 0.0), "PID.kp"), (lambda: vj.PID(1.0, float("nan"), 0.0), "PID.ki"),
    (lambda: vj.PID(1.0, 0.0, np.inf), "PID.kd"), (lambda: vj.SMC(alpha=0.0, k=1.0), "SMC.alpha"),
    (lambda: vj.SMC(alpha=1.0, k=-1.0), "SMC.k"), (lambda: vj.SMC(alpha=1.0, k=1.0, phi=0.0), "SMC.phi"),
    (lambda: vj.SMC(alpha=1.0, k=1.0, boundary="smooth"), "SMC.boundary"),
    (lambda: vj.Skyhook(-5.0), "Skyhook.c_sky"), (lambda: vj.Actuator(tau=-0.1), "Actuator.tau"),
    (lambda: vj.Actuator(force_limit=0.0), "Actuator.force_limit"), (lambda: vj.Actuator(period=-1e-3), "Actuator.period"),
    (lambda: vj.Actuator(force_limit=float("nan")), "Actuator.force_limit"),
    (lambda: vj.Actuator(tau=np.ones(2)), "Actuator.tau"),
    (lambda: vj.PID(1.0, 0.0, 0.0, actuator=1000.0), "PID.actuator"),
]


@pytest.mark.parametrize("make, name", BAD)
def test_bad_controller_input(make, name):
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        make()


def test_period_must_be_a_whole_multiple_of_dt(monkeypatch):
    monkeypatch.setattr(simulate_module, "rollout", lambda *a, **k: pytest.fail("compiled before validating"))
    with pytest.raises(ValueError, match="period"):
        vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(actuator=vj.Actuator(period=2.5e-4)), speed=SPEED, run=vj.Run(dt=1e-4))
    with pytest.raises(ValueError, match="PID.kp has 3 entries"):
        vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.PID(np.ones(3), 0.0, 0.0), speed=SPEED)
    with pytest.raises(ValueError, match="SMC needs at most one actuator per body DOF"):
        vj.simulate(vj.moving_force(1e5), vj.paper_bridge(), vj.paper_smc(), speed=SPEED)


def test_gradient_through_a_controller_with_a_control_period():
    # The period is a static setting, so the gains stay differentiable when it is set.
    f = lambda kp: _rms_acc(vj.PID(kp, 42264.0, 20765.0, actuator=vj.Actuator(period=5e-4)))  # noqa: E731
    g = float(jax.grad(f)(11989.0))
    h = 1e-4 * 11989.0
    assert g == pytest.approx(float((f(11989.0 + h) - f(11989.0 - h)) / (2 * h)), rel=1e-6)
