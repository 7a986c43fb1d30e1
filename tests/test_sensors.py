"""The sensor layer (vbi_jax.sensors) against things it did not compute: the noise's spectral density
(scipy's Welch periodogram), the anti-aliasing filter (scipy's Butterworth design), the leaky integrator's
gain and phase (the closed forms), and the rollout with sensors: deterministic per seed, a sweep axis,
a near-perfect sensor set close to the exact measurement, and forward-mode gradients equal to central
differences in float64."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import signal

import vbi_jax as vj
from vbi_jax.sensors import MICRO_G, butterworth, chain, leaky_coefficients

BOGIE, BRIDGE = vj.paper_bogie(), vj.paper_bridge()
DT = 1e-4
QUIET = vj.Channel()  # no noise, bias or quantisation


def test_noise_has_the_stated_spectral_density():
    # 2¹⁷ steps in four chunks of the loop (fold_in per block of 1024 steps) of 100 µg/√Hz and 5 µm/√Hz: Welch's one-sided
    # PSD (256 segments of 1024) averaged over 10 Hz – 4 kHz has a relative standard error ≈ 1/√(256·400)
    # ≈ 0.3 %, so the mean must be S² within 3 % and no band of 500 Hz may stray by more than 15 %.
    sensors = vj.Sensors(seed=7)
    c = chain(sensors, 2, DT)
    noise = np.concatenate([np.asarray(c.inputs(i, 2**15, jnp.float64))[:, :4] for i in range(4)])
    f, psd = signal.welch(noise, fs=1 / DT, nperseg=1024, axis=0)
    band = (f > 10) & (f < 4000)
    for col, density in ((0, 100 * MICRO_G), (1, 100 * MICRO_G), (2, 5e-6), (3, 5e-6)):
        assert np.mean(psd[band, col]) == pytest.approx(density**2, rel=0.03)
        for lo in range(0, 4000, 500):
            sub = (f > max(lo, 10)) & (f < lo + 500)
            assert np.mean(psd[sub, col]) == pytest.approx(density**2, rel=0.15)
    assert np.all(noise[:, 4:] == 0)  # the load cells are ideal
    # independent chunks and channels, reproducible per seed, different across seeds
    assert abs(np.corrcoef(noise[:2**15, 0], noise[2**15:2 * 2**15, 0])[0, 1]) < 0.03
    assert abs(np.corrcoef(noise[:, 0], noise[:, 1])[0, 1]) < 0.02
    np.testing.assert_array_equal(noise[:100], np.asarray(chain(sensors, 2, DT).inputs(0, 100, jnp.float64))[:, :4])
    assert not np.allclose(noise[:100], np.asarray(chain(sensors.replace(seed=8), 2, DT).inputs(0, 100, jnp.float64))[:, :4])


def test_a_seed_is_one_realisation_whatever_the_loop_layout(track):
    # The noise of step k depends on the seed and k only: chunks of any length tile the same sequence, and a
    # rollout laid out in other chunks (as sweeps, the tuner and simulate each choose) sees the same noise.
    c = chain(vj.Sensors(seed=3), 2, DT)
    whole = np.asarray(c.inputs(0, 3000, jnp.float64))
    for length in (1, 7, 1000, 1024, 1500):
        tiled = np.concatenate([np.asarray(c.inputs(i, length, jnp.float64)) for i in range(-(-3000 // length))])
        np.testing.assert_array_equal(tiled[:3000], whole)
    pid = vj.PID(*vj.controllers.PAPER_PID_GAINS, vj.Actuator(force_limit=5e3, tau=3e-3), vj.Sensors(seed=3))
    crossing = vj.plan(vj.paper_bogie(), vj.paper_bridge(), pid, speed=80.0, run=vj.Run(dt=2e-4, duration=0.6),
                       track=track)
    ref = vj.rollout(crossing, vj.History()).body_acc
    for executor in (vj.Executor(chunk=700), vj.Executor(block=1, chunk=1100)):
        np.testing.assert_allclose(vj.rollout(crossing, vj.History(), executor).body_acc, ref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("order", [1, 2])
def test_anti_aliasing_filter_is_scipys_butterworth(order):
    b, a = butterworth(order, 250.0, DT)
    want_b, want_a = signal.butter(order, 250.0, fs=1 / DT)  # bilinear, pre-warped: scipy's own design
    np.testing.assert_allclose(np.asarray(b), want_b, rtol=1e-12)
    np.testing.assert_allclose(np.concatenate([[1.0], np.asarray(a)]), want_a, rtol=1e-12, atol=1e-15)


def _run_chain(sensors, acc, n=1):
    """Drive the signal chain with accelerations ``acc`` (T,) on ``n`` actuators; the measurement it
    gives the controller after each step (T,) of point_acc, point_vel and point_disp."""
    c = chain(sensors, n, DT)
    state = c.pack(c.init(jnp.float64))

    def step(state, inp):
        a, take = inp
        zero = jnp.zeros((n,))
        state = c.step(state, jnp.full((n,), a), zero, zero, jnp.concatenate([jnp.zeros((2 * n,)), take[None]]))
        m = c.measurement(c.unpack(state))
        return state, (m.point_acc[0], m.point_vel[0], m.point_disp[0])

    flags = np.asarray(c.inputs(0, acc.shape[0], jnp.float64))[:, -1]
    _, out = jax.lax.scan(step, state, (jnp.asarray(acc), jnp.asarray(flags)))
    return [np.asarray(o) for o in out]


def test_leaky_integrator_gain_and_phase():
    # A 2 Hz sine through the chain with no noise, filter or delay, sampled at 1 kHz.  On the samples
    # (t_n = nT) the velocity estimate must be the exact discrete response β/(1 − α e^{−jωT}) of the
    # leaky integrator to 1e-9 (the least-squares fit's rounding), and that is the closed form
    # 1/(jω + ω_c) of the continuous one to within its discretisation: gain 0.5 %, phase ωT (the
    # sample held over its period lags by at most one period).
    fc, f = 0.2, 2.0
    sensors = vj.Sensors(accelerometer=QUIET, deflection=QUIET, integrator_hz=fc, anti_alias_order=0, delay=0)
    T = 1e-3
    steps = int(20.0 / DT)
    k = np.arange(steps)
    a_meas, v_hat, y_hat = _run_chain(sensors, np.sin(2 * np.pi * f * k * DT))
    every = round(T / DT)
    samples = k[every - 1::every]  # the steps at which samples are taken; their value is a(t_k)
    tk = samples * DT
    vs = v_hat[samples]
    late = tk > 10.0  # past the transient (e^{-ω_c t} < 1e-5)
    omega, wc = 2 * np.pi * f, 2 * np.pi * fc
    basis = np.stack([np.sin(omega * tk[late]), np.cos(omega * tk[late])], axis=1)
    coef, *_ = np.linalg.lstsq(basis, vs[late], rcond=None)
    measured = coef[0] + 1j * coef[1]  # v̂ ≈ Im(measured · e^{jωt})
    alpha, beta = (float(x) for x in leaky_coefficients(fc, T))
    discrete = beta / (1 - alpha * np.exp(-1j * omega * T))
    assert abs(measured - discrete) < 1e-6 * abs(discrete)
    continuous = 1 / (1j * omega + wc)
    assert abs(abs(measured) / abs(continuous) - 1) < 5e-3
    assert abs(np.angle(measured / continuous)) < omega * T
    # the second integration, the displacement estimate, is the same filter applied twice
    ys = y_hat[samples]
    coef, *_ = np.linalg.lstsq(basis, ys[late], rcond=None)
    assert abs((coef[0] + 1j * coef[1]) - discrete**2) < 1e-5 * abs(discrete**2)


def test_bias_settles_and_delay_holds_samples():
    # A constant bias b: the chain starts settled (v̂ = b/ω_c, ŷ = b/ω_c²) and stays there; with delay d the
    # controller reads the sample taken d sample periods earlier.
    sensors = vj.Sensors(accelerometer=vj.Channel(bias=0.01), deflection=QUIET, anti_alias_order=0, delay=3)
    steps = 200
    ramp = np.arange(steps) * 1.0
    a_meas, v_hat, _ = _run_chain(sensors, ramp * 0.0)
    wc = 2 * np.pi * 0.2
    np.testing.assert_allclose(v_hat, 0.01 / wc, rtol=1e-12)
    a_meas, _, _ = _run_chain(sensors, ramp)
    every = 10
    k = np.arange(steps)
    n_taken = (k + 1) // every  # samples taken up to and including step k
    # the newest readable sample is number n_taken − 1 − 3, taken at step every·(n − 3) − 1 → its value there
    idx = n_taken - 1 - 3
    want = np.where(idx >= 0, every * (idx + 1) - 1, np.nan) + 0.01
    ok = idx >= 0
    np.testing.assert_allclose(a_meas[ok], want[ok], rtol=1e-12)
    np.testing.assert_allclose(a_meas[~ok], 0.01)


def test_quantisation_rounds_values_and_passes_gradients():
    q = 0.25
    x = jnp.asarray([0.1, 0.13, -0.4, 1.0])
    np.testing.assert_allclose(vj.sensors.quantise(x, q), [0.0, 0.25, -0.5, 1.0])
    np.testing.assert_allclose(jax.grad(lambda z: jnp.sum(vj.sensors.quantise(z, q)))(x), 1.0)
    np.testing.assert_allclose(vj.sensors.quantise(x, 0.0), x)


RUN = vj.Run(dt=DT, approach=100.0)


@pytest.fixture(scope="module")
def track():
    return vj.irregularity.sample("german", seed=2, level="low")


def test_a_near_perfect_sensor_set_measures_what_the_exact_kinematics_do(track):
    # No noise, bias or quantisation, no filter or delay, a sample every step and a 0.01 Hz corner: skyhook
    # on the estimate must do what skyhook on the exact velocity does, to within the estimate's error
    # (the corner's phase lead at the 1.2 Hz bounce, atan(0.01/1.2) ≈ 0.5°): 2 % on the Wk RMS.
    near = vj.Sensors(accelerometer=QUIET, deflection=QUIET, integrator_hz=0.01, anti_alias_order=0, delay=0,
                      sample_rate=1 / DT)
    exact = vj.simulate(BOGIE, BRIDGE, vj.Skyhook(2e4), speed=80.0, run=RUN, track=track)
    sensed = vj.simulate(BOGIE, BRIDGE, vj.Skyhook(2e4, sensors=near), speed=80.0, run=RUN, track=track)
    a, b = vj.summary(exact)["rms_body_acc_wk"], vj.summary(sensed)["rms_body_acc_wk"]
    assert b == pytest.approx(a, rel=0.02)
    passive = vj.summary(vj.simulate(BOGIE, BRIDGE, None, speed=80.0, run=RUN, track=track))["rms_body_acc_wk"]
    assert b < 0.9 * passive


def test_seeds_are_deterministic_and_a_sweep_axis(track):
    sky = vj.Skyhook(2e4, vj.Actuator(force_limit=2e3), sensors=vj.Sensors())
    one = vj.simulate(BOGIE, BRIDGE, sky, speed=80.0, run=RUN, track=track)
    again = vj.simulate(BOGIE, BRIDGE, sky, speed=80.0, run=RUN, track=track)
    np.testing.assert_array_equal(one.force, again.force)
    other = vj.simulate(BOGIE, BRIDGE, vj.noise_seeds(sky, [5])[0], speed=80.0, run=RUN, track=track)
    assert not np.allclose(one.force, other.force)
    result = vj.sweep(BOGIE, BRIDGE, vj.batch(vj.noise_seeds(sky, [0, 5])), 80.0, run=RUN, track=track)
    for i, traj in enumerate((one, other)):
        np.testing.assert_allclose(result.rms_force[i], vj.summary(traj)["rms_force"], rtol=1e-9)


def test_smc_reads_the_time_delay_estimate(track):
    # With perfect, undelayed sensors sampled every step, the time-delay estimate of f_y lags the true one by
    # one step only: SMC then slides nearly as the full-state SMC does (Wk RMS within a factor 3 of it, and
    # far below passive).
    near = vj.Sensors(accelerometer=QUIET, deflection=QUIET, integrator_hz=0.01, anti_alias_order=0, delay=0,
                      sample_rate=1 / DT)
    smc = vj.paper_smc(boundary="tanh", phi=1e-2, actuator=vj.Actuator(force_limit=5e3))
    exact = vj.summary(vj.simulate(BOGIE, BRIDGE, smc, speed=80.0, run=RUN, track=track))["rms_body_acc_wk"]
    sensed = vj.summary(vj.simulate(BOGIE, BRIDGE, dataclasses.replace(smc, sensors=near), speed=80.0, run=RUN,
                                    track=track))["rms_body_acc_wk"]
    passive = vj.summary(vj.simulate(BOGIE, BRIDGE, None, speed=80.0, run=RUN, track=track))["rms_body_acc_wk"]
    assert sensed < 0.2 * passive and sensed < 3 * exact + 1e-3


def test_forward_mode_gradient_through_the_sensors_is_central_differences(track):
    # Noise, bias, filter and delay on; quantisation off (its straight-through gradient is a surrogate, not the
    # derivative of a step function).  d(RMS force)/d(c_sky) by jax.jvp against central differences, h = 1e-4
    # relative: the truncation error is O(h²) ≈ 1e-8 relative, rounding ≈ 1e-16/h² ≈ 1e-8 relative, so 1e-5.
    sensors = vj.Sensors(accelerometer=dataclasses.replace(vj.sensors.ACCELEROMETER, quantum=0.0),
                         deflection=dataclasses.replace(vj.sensors.DEFLECTION, quantum=0.0))
    run = vj.Run(dt=DT, approach=20.0, duration=0.6)

    def rms_force(c_sky):
        sky = vj.Skyhook(c_sky, vj.Actuator(tau=3e-3), sensors=sensors)
        m = vj.rollout(vj.plan(BOGIE, BRIDGE, sky, speed=80.0, run=run, track=track), vj.Metrics(names=("rms_force",)))
        return m["rms_force"][0]

    c0 = 2e4
    _, tangent = jax.jvp(rms_force, (jnp.asarray(c0),), (jnp.asarray(1.0),))
    h = 1e-4 * c0
    fd = (rms_force(c0 + h) - rms_force(c0 - h)) / (2 * h)
    assert float(tangent) == pytest.approx(float(fd), rel=1e-5)
    assert float(tangent) > 0
