"""Ride-comfort weightings against ISO 2631-1's tables, scipy's filters and finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vbi_jax as vj
from vbi_jax import comfort

# ISO 2631-1:1997 Table 3, weighting factors (×1000 in the standard) at the nominal one-third-octave
# band frequencies.  The table prints three significant digits and cuts rather than rounds at some
# bands (16 Hz: 0.7687 printed 768), so the analog weighting must agree to one unit in the last printed
# digit: 1e-3 (1e-4 for 0.0312 at 0.1 Hz), i.e. 0.1-0.3 % relative.
WK = {0.1: 0.0312, 0.5: 0.418, 1.0: 0.482, 1.25: 0.484, 1.6: 0.494, 2.0: 0.531, 2.5: 0.631, 3.15: 0.804,
      4.0: 0.967, 5.0: 1.039, 6.3: 1.054, 8.0: 1.036, 10.0: 0.988, 12.5: 0.902, 16.0: 0.768, 20.0: 0.636,
      25.0: 0.513, 31.5: 0.405, 40.0: 0.314, 50.0: 0.246, 63.0: 0.186, 80.0: 0.132}
WD = {0.5: 0.853, 1.0: 1.011, 2.0: 0.890, 4.0: 0.512, 8.0: 0.253, 16.0: 0.125}


@pytest.mark.parametrize("name, table", [("Wk", WK), ("Wd", WD)])
def test_analog_weighting_matches_the_iso_table(name, table):
    f = np.array(list(table))
    ref = np.array(list(table.values()))
    tol = np.where(ref < 0.1, 1e-4, 1e-3)
    g = comfort.gain(name, f)
    assert np.all(np.abs(g - ref) <= tol), dict(zip(f, g - ref))


def test_wb_has_its_upward_step_and_band_limits():
    # EN 12299 Wb: the step (2.5 Hz -> 4 Hz) lifts the gain from (2.5/4)² = 0.39 to 1; above 16 Hz the
    # velocity transition and the 100 Hz low pass take it down (1/f to 100 Hz, 1/f³ beyond).
    g = comfort.gain("Wb", [1.5, 8.0, 100.0, 1000.0])
    assert 0.38 < g[0] < 0.41 and g[1] == pytest.approx(1.0, abs=0.02)
    assert 0.1 < g[2] < 0.13 and g[3] < 2e-4


def _steady_amplitude(name, f, dt):
    t = np.arange(0.0, max(20.0, 40.0 / f), dt)
    y = np.asarray(comfort.weight(np.sin(2 * np.pi * f * t), dt, name))
    half = len(t) // 2
    return np.sqrt(2 * np.mean(y[half:] ** 2))


@pytest.mark.parametrize("dt, tol", [(1e-4, 1e-3), (4e-4, 1.5e-2)])
def test_digital_filter_reproduces_the_analog_gain(dt, tol):
    # Tolerance: the bilinear transform's frequency compression tan(πf·dt)/(πf·dt) - 1 at 80 Hz is
    # 2.1e-4 (dt 1e-4) and 3.4e-3 (dt 4e-4), plus the sampling of a 20 s steady state.
    for name in ("Wk", "Wb"):
        for f in (0.5, 2.0, 6.3, 20.0, 80.0):
            assert _steady_amplitude(name, f, dt) == pytest.approx(comfort.gain(name, f), rel=tol), (name, f)


def test_filter_equals_scipy_second_order_sections():
    # An independent implementation of the same bilinear transform and cascade (scipy.signal).
    signal = pytest.importorskip("scipy.signal")
    dt = 2e-4
    rng = np.random.default_rng(3)
    x = rng.standard_normal(20000)
    sos = []
    for b, a in comfort.analog_sections("Wk"):
        bz, az = signal.bilinear(np.trim_zeros(np.asarray(b), "f"), np.trim_zeros(np.asarray(a), "f"), fs=1 / dt)
        bz, az = np.pad(bz, (0, 3 - len(bz))), np.pad(az, (0, 3 - len(az)))
        sos.append(np.concatenate([bz, az]))
    ref = signal.sosfilt(np.array(sos), x)
    # Tolerance 1e-9 of the signal's scale: with K = 2/dt = 1e4 the biquads' coefficients are sums of
    # terms ~K² ≈ 1e8 that must resolve ω₁² ≈ 6, so either implementation keeps ~8 digits of the
    # 0.4 Hz pole; the outputs then agree to ~1e-11 of their scale, not to machine precision.
    np.testing.assert_allclose(np.asarray(comfort.weight(x, dt, "Wk")), ref, rtol=0, atol=1e-9 * np.abs(ref).max())


def test_weighted_rms_gradient_matches_central_differences():
    # d(Wk-weighted RMS body acceleration)/d(Kp) through a 0.4 s PID run; h = 1e-4 relative:
    # truncation ~h² and rounding ~1e-16/h, both far below the 1e-6 tolerance.
    bogie, bridge = vj.paper_bogie(), vj.paper_bridge()

    def f(kp):
        traj = vj.simulate(bogie, bridge, vj.PID(kp, 42264.0, 20765.0), speed=300 / 3.6, dt=2e-4, duration=0.4)
        return comfort.weighted_rms(traj, "Wk")

    kp = 11989.0
    g = float(jax.grad(f)(kp))
    fd = float((f(kp * (1 + 1e-4)) - f(kp * (1 - 1e-4))) / (2e-4 * kp))
    assert g == pytest.approx(fd, rel=1e-6) and g != 0


def test_weighting_lowers_a_low_frequency_signal_and_handles_columns():
    dt = 1e-3
    t = np.arange(0.0, 30.0, dt)
    x = np.stack([np.sin(2 * np.pi * 1.0 * t), np.sin(2 * np.pi * 6.3 * t)], axis=1)
    y = np.asarray(comfort.weight(jnp.asarray(x), dt, "Wk"))
    assert y.shape == x.shape
    ratio = np.sqrt(np.mean(y[15000:] ** 2, axis=0) / np.mean(x[15000:] ** 2, axis=0))
    np.testing.assert_allclose(ratio, comfort.gain("Wk", [1.0, 6.3]), rtol=2e-3)


def test_unknown_weighting_is_refused_by_name():
    with pytest.raises(ValueError, match="weighting must be one of"):
        comfort.gain("Wz", 1.0)
