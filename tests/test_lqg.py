"""The LQR/LQG baselines (vbi_jax.lqg): the linear model against the simulator's own right-hand side, the
track model against the spectrum, the gains against independent Riccati solutions (scipy), the noise
model against the sensor chain, and the closed loops on the bridge."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import vbi_jax as vj
from vbi_jax import irregularity as ir
from vbi_jax import lqg
from vbi_jax.coupled import build_system, dynamics, geometry

BOGIE, BRIDGE = vj.paper_bogie(), vj.paper_bridge()
SPEED = 300 / 3.6
DT = 1e-4
ACT = vj.Actuator(force_limit=3e3, tau=5e-3, period=1e-3)


@pytest.mark.parametrize("vehicle", [vj.paper_bogie(), vj.zeng2014_trailer_car()], ids=["bogie", "car"])
def test_linear_model_is_the_simulators_right_hand_side_on_rigid_track(vehicle):
    # On the approach (rigid track) with a rail profile under the wheels, the simulator's body accelerations
    # and the actuators' strokes equal the linear model's for any state and force, to rounding (1e-10).
    model = lqg.linear_model(vehicle, SPEED)
    track = ir.sine(2e-3, 17.0)
    system = build_system(vehicle, BRIDGE, SPEED, 4, track=track, approach=400.0)
    rng = np.random.default_rng(0)
    nb, nu = vehicle.n_dofs, vehicle.n_actuators
    for t in (0.1, 0.37):
        geom = geometry(system, jnp.asarray(t))
        assert float(jnp.max(geom.on_span)) == 0.0
        rail = np.asarray(geom.rail)  # (m, 3): r, r', r'' at the wheels
        r, rd = rng.normal(0, 1e-2, nb), rng.normal(0, 1e-1, nb)
        u = rng.normal(0, 500.0, nu)
        x = jnp.concatenate([jnp.asarray(r), jnp.asarray(rd), jnp.zeros(8)])
        ev = dynamics(system, x, geom, jnp.asarray(u))
        state = np.concatenate([r, rd, rail[:, 0], SPEED * rail[:, 1]])
        acc = model.A @ state + model.B @ u
        np.testing.assert_allclose(np.asarray(ev.body_acc), acc[nb:2 * nb], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(np.asarray(ev.actuator_stroke), model.stroke @ state, rtol=1e-10, atol=1e-15)
        y = model.C @ state + model.D @ u
        np.testing.assert_allclose(y[nu:], np.asarray(ev.actuator_stroke), rtol=1e-10, atol=1e-15)


def test_track_model_has_the_german_spectrum():
    # The shaping filter's one-sided temporal spectrum W|H(jω)|²/π equals the spectrum S(ω/v)/v (closed form).
    model = lqg.linear_model(BOGIE, SPEED)
    a, W = model.A[4:, 4:], model.W[0, 0]
    for omega in (0.5, 3.0, 20.0, 150.0):
        H = np.linalg.solve(1j * omega * np.eye(4) - a, np.eye(4)[:, 2:])[0, 0]  # z of wheel 1 per unit w₁
        got = W * abs(H) ** 2 / math.pi
        want = ir.german(omega / SPEED, "low") / SPEED
        assert got == pytest.approx(want, rel=1e-10)


def test_lqr_gain_is_an_independent_riccati_solution():
    # K from python-control's dlqr equals (R + BᵀSB)⁻¹(BᵀSA + Nᵀ) with S from scipy's DARE with the cross
    # term, and the zero-order-hold model equals scipy's matrix exponential.
    model = lqg.linear_model(BOGIE, SPEED)
    T = 1e-3
    Ad, Bd, _ = lqg.discretise(model, T)
    n, nu = model.B.shape
    F = scipy.linalg.expm(np.block([[model.A, model.B], [np.zeros((nu, n + nu))]]) * T)
    np.testing.assert_allclose(Ad, F[:n, :n], rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(Bd, F[:n, n:], rtol=1e-10, atol=1e-18)
    Q, R, N = lqg.cost_matrices(model, lqg.Weights())
    S = scipy.linalg.solve_discrete_are(Ad, Bd, Q, R, s=N)
    K = np.linalg.solve(R + Bd.T @ S @ Bd, Bd.T @ S @ Ad + N.T)
    ctrl = lqg.lqr(BOGIE, SPEED, ACT)
    np.testing.assert_allclose(ctrl.K, K, rtol=1e-8)
    assert np.max(np.abs(np.linalg.eigvals(Ad - Bd @ K))) < 1  # the closed loop is stable


def test_kalman_predictor_is_an_independent_riccati_solution():
    sensors = vj.Sensors()
    ctrl = lqg.lqg(BOGIE, SPEED, ACT, sensors, DT)
    A, C = np.asarray(ctrl.A), np.asarray(ctrl.C)
    n = A.shape[0]
    model = lqg.linear_model(BOGIE, SPEED)
    _, _, Qd = lqg.discretise(model, 1e-3)
    drift = np.repeat([0.01, 5e-4], 2) ** 2 * 1e-3 / 1.0
    Qa = scipy.linalg.block_diag(Qd, np.diag(drift))
    Rn = lqg.measurement_noise(sensors, 2, DT)
    P = scipy.linalg.solve_discrete_are(A.T, C.T, Qa, Rn)
    L = A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + Rn)
    np.testing.assert_allclose(ctrl.L, L, rtol=1e-6, atol=1e-12 * np.max(np.abs(L)))
    assert np.max(np.abs(np.linalg.eigvals(A - L @ C))) < 1
    assert n == 8 + 4 and np.all(np.asarray(ctrl.K)[:, 8:] == 0)


def test_measurement_noise_is_the_sensor_chains():
    # The variance of the chain's samples (noise only, through the 250 Hz Butterworth, quantised) against
    # the design's S²·ENBW + q²/12: 2¹⁸ steps give 26 000 samples, correlated over a few samples by the filter,
    # so a 5 % tolerance is several standard errors.
    sensors = vj.Sensors(accelerometer=vj.Channel(noise_density=100 * vj.sensors.MICRO_G, quantum=1e-3),
                         deflection=vj.Channel(noise_density=5e-6, quantum=2e-5))
    c = vj.sensors.chain(sensors, 2, DT)
    steps = 2**18
    rows = c.inputs(0, steps, jnp.float64)
    state = c.pack(c.init(jnp.float64))
    zero = jnp.zeros(2)

    def run(flat, row):
        flat = c.step(flat, zero, zero, zero, row)
        m = c.measurement(c.unpack(flat))
        return flat, jnp.stack([m.point_acc[0], m.stroke[0]])

    _, out = jax.lax.scan(run, state, rows)
    taken = np.asarray(rows[:, -1]) > 0
    samples = np.asarray(out)[taken][100:]
    want = np.diag(lqg.measurement_noise(sensors, 1, DT))
    np.testing.assert_allclose(np.var(samples, axis=0), want, rtol=0.05)


@pytest.fixture(scope="module")
def rough():
    return ir.sample("german", seed=11, level="low")


def test_lqr_and_lqg_on_the_bridge(rough):
    # The designs hold on the flexible bridge with rough track: both stable and far better than passive;
    # LQG (the sensors' noise, bias, filter and delay) no better than LQR on the exact state.
    run = vj.Run(dt=DT, approach=100.0)
    wk = {}
    for name, c in (("passive", None), ("lqr", lqg.lqr(BOGIE, SPEED, ACT)),
                    ("lqg", lqg.lqg(BOGIE, SPEED, ACT, vj.Sensors(), DT))):
        traj = vj.simulate(BOGIE, BRIDGE, c, speed=SPEED, run=run, track=rough)
        assert int(traj.status) == 0
        wk[name] = vj.summary(traj)["rms_body_acc_wk"]
    assert wk["lqr"] < wk["lqg"] < 0.5 * wk["passive"]


def test_lqg_refuses_what_it_cannot_design():
    with pytest.raises(ValueError, match="period"):
        lqg.lqg(BOGIE, SPEED, vj.Actuator(), vj.Sensors(), DT)
    with pytest.raises(ValueError, match="sample period"):
        lqg.lqg(BOGIE, SPEED, vj.Actuator(period=2e-3), vj.Sensors(), DT)
    with pytest.raises(ValueError, match="one vehicle"):
        lqg.linear_model(vj.train([BOGIE, BOGIE], 20.0), SPEED)
    with pytest.raises(ValueError, match="Weights.force"):
        lqg.lqr(BOGIE, SPEED, ACT, lqg.Weights(force=0.0))
