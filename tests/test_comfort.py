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
        traj = vj.simulate(bogie, bridge, vj.PID(kp, 42264.0, 20765.0), speed=300 / 3.6, run=vj.Run(dt=2e-4, duration=0.4))
        return vj.metrics.weighted_rms(traj, "Wk")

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
        comfort.gain("Wq", 1.0)


# Sperling's vertical weighting in its published closed form (squared magnitude), f in Hz.
def _sperling_b(f):
    f = np.asarray(f, dtype=float)
    return 0.588 * np.sqrt((1.911 * f**2 + (0.25 * f**2) ** 2) / ((1 - 0.277 * f**2) ** 2 + (1.563 * f - 0.0368 * f**3) ** 2))


def test_sperling_weighting_is_the_published_closed_form():
    f = np.array([0.3, 0.5, 1.0, 2.0, 5.9, 10.0, 20.0, 30.0])
    np.testing.assert_allclose(comfort.gain("Wz", f), _sperling_b(f), rtol=1e-12)
    # ... and its digital form reproduces it (bilinear compression below 1e-4 to 40 Hz at dt 1e-4).
    for fr in (0.5, 2.0, 10.0, 40.0):
        assert _steady_amplitude("Wz", fr, 1e-4) == pytest.approx(comfort.gain("Wz", fr), rel=1e-3), fr


@pytest.mark.parametrize("f", [0.5, 1.0, 2.0, 4.0, 5.9, 10.0, 15.0, 20.0])
def test_sperling_index_of_a_harmonic_matches_the_classic_formula(f):
    # Sperling's original form for a harmonic of amplitude A [cm/s²]: Wz = 0.896 (A³ F(f) / f)^0.1 with the
    # piecewise frequency factor F = 0.325 f² (0.5-5.9 Hz), 400/f² (5.9-20 Hz).  B(f) is a smooth fit of it:
    # the two differ by at most 5.2 % in Wz over 0.5-20 Hz (computed from the two formulas), hence 6 %.
    dt, A = 1e-4, 0.5  # 0.5 m/s² = 50 cm/s²
    t = np.arange(0.0, max(20.0, 40.0 / f), dt)

    class Record:  # the fields vbi_jax.metrics.sperling reads
        pass

    rec = Record()
    rec.t, rec.body_acc = jnp.asarray(t), jnp.asarray(A * np.sin(2 * np.pi * f * t))
    wz = float(vj.metrics.sperling(rec, window=(t[len(t) // 2], t[-1])))
    F = 0.325 * f**2 if f < 5.9 else 400.0 / f**2
    classic = 0.896 * ((100 * A) ** 3 * F / f) ** 0.1
    assert wz == pytest.approx(classic, rel=0.06)


def test_comfort_scales_read_the_published_bands():
    assert comfort.sperling_label(0.5) == "below just noticeable"
    assert comfort.sperling_label(2.2) == "clearly noticeable"
    assert comfort.sperling_label(3.6) == "extremely irregular, unpleasant, annoying; prolonged exposure intolerable"
    assert comfort.sperling_label(2.2, "quality") == "good"
    assert [comfort.en12299_class(n) for n in (0.5, 1.5, 3.0, 4.5, 6.0)] == [
        "very comfortable", "comfortable", "medium", "uncomfortable", "very uncomfortable"]
    assert comfort.iso2631_reactions(0.2) == ["not uncomfortable"]
    assert comfort.iso2631_reactions(0.55) == ["a little uncomfortable", "fairly uncomfortable"]
    assert comfort.iso2631_reactions(3.0) == ["extremely uncomfortable"]
    for bad, call in ((-1.0, comfort.en12299_class), (float("nan"), comfort.iso2631_reactions)):
        with pytest.raises(ValueError, match=">= 0"):
            call(bad)
    with pytest.raises(ValueError, match="scale must be"):
        comfort.sperling_label(1.0, "ride")


def test_en12299_vertical_term_of_a_stationary_signal():
    # A stationary harmonic: every 5 s block has the same Wb-RMS, so N_z = 6 × that RMS (to the blocks'
    # partial periods, 1e-3); a record shorter than a block is one block.
    dt = 1e-3
    t = np.arange(0.0, 30.0, dt)

    class Record:
        pass

    rec = Record()
    rec.t, rec.body_acc = jnp.asarray(t), jnp.asarray(0.3 * np.sin(2 * np.pi * 1.3 * t))
    n = float(vj.metrics.en12299_vertical(rec, window=(5.0, 30.0)))
    assert n == pytest.approx(6 * 0.3 / np.sqrt(2) * comfort.gain("Wb", 1.3), rel=1e-3)
    short = float(vj.metrics.en12299_vertical(rec, window=(5.0, 7.0)))
    assert short == pytest.approx(6 * float(vj.metrics.weighted_rms(rec, "Wb", (5.0, 7.0))), rel=1e-12)
