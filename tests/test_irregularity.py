"""Track irregularity: spectra, the sample's periodogram and variance, closed-form derivatives."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vbi_jax import irregularity as ir


def test_spectra_at_hand_computed_points():
    # Values worked by hand from the formulas in the module docstring (one-sided, SI).
    assert ir.german(1.0, "low") == pytest.approx(4.032e-7 * 0.8246**2 / ((1 + 0.0206**2) * (1 + 0.8246**2)),
                                                  rel=1e-12)
    assert ir.german(1.0, "high") / ir.german(1.0, "low") == pytest.approx(1.080e-6 / 4.032e-7)
    # FRA at Ω = Ω_c: k A_v / (2 Ω_c²), A_v of class 6 = 0.0339 cm²·rad/m = 3.39e-6 m²·rad/m.
    assert ir.fra(0.8245, 6) == pytest.approx(0.25 * 3.39e-6 / (2 * 0.8245**2), rel=1e-12)
    # ISO 8608: G(n0) = 16e-6 m³ for class A per cycle/m, i.e. 16e-6/2π per rad/m; ×4 per class.
    n0 = 2 * math.pi * 0.1
    assert ir.iso8608(n0, "A") == pytest.approx(16e-6 / (2 * math.pi), rel=1e-12)
    assert ir.iso8608(n0, "C") / ir.iso8608(n0, "A") == pytest.approx(16.0)
    assert ir.iso8608(2 * n0, "A") == pytest.approx(ir.iso8608(n0, "A") / 4)


@pytest.mark.parametrize("spectrum, kw", [("german", {"level": "low"}), ("fra", {"track_class": 5}),
                                          ("iso8608", {"road_class": "B"})])
def test_periodogram_of_a_sample_equals_the_target(spectrum, kw):
    # Components on the FFT's wavenumbers (band = (½, n + ½)·ΔΩ over one period L = 2π/ΔΩ): the
    # one-sided periodogram 2|X_m|²/(N² ΔΩ), computed independently with numpy's FFT, must equal
    # S(Ω_m) to rounding (1e-9), and the sample's variance must equal Σ S ΔΩ.
    n, d = 400, 2 * math.pi / 200.0
    prof = ir.sample(spectrum, band=(0.5 * d, (n + 0.5) * d), n_components=n, seed=7, **kw)
    L = 2 * math.pi / d
    N = 8192
    x = np.arange(N) * (L / N)
    r = np.asarray(ir.rail_profile(prof, x)[0])
    X = np.fft.rfft(r)
    per = 2 * np.abs(X[1:n + 1]) ** 2 / (N**2 * d)
    target = ir.SPECTRA[spectrum](d * np.arange(1, n + 1), **kw)
    np.testing.assert_allclose(per, target, rtol=1e-9, atol=1e-12 * target.max())
    assert np.var(r) == pytest.approx(np.sum(target) * d, rel=1e-9)


def test_sample_variance_matches_the_integral_of_the_spectrum():
    # Midpoint rule over 2000 components: relative error ~ΔΩ²·S''/(24 S) < 1e-3 here.
    quad = pytest.importorskip("scipy.integrate").quad
    band = (2 * math.pi / 80.0, 2 * math.pi / 1.0)
    prof = ir.sample("german", band=band, level="high", seed=1, n_components=2000)
    exact = quad(lambda w: float(ir.german(w, "high")), *band, limit=200)[0]
    assert float(np.sum(np.asarray(prof.amplitude) ** 2) / 2) == pytest.approx(exact, rel=1e-3)


def test_samples_are_seeded():
    a, b, c = (ir.sample("fra", track_class=4, seed=s, n_components=50) for s in (3, 3, 4))
    np.testing.assert_array_equal(a.phase, b.phase)
    assert not np.allclose(a.phase, c.phase)


def test_closed_form_derivatives_equal_autodiff():
    prof = ir.sample("german", n_components=300, seed=2)
    x = jnp.linspace(0.0, 50.0, 41)
    r, d1, d2 = ir.rail_profile(prof, x)
    f = lambda s: ir.rail_profile(prof, s)[0]  # noqa: E731
    g1 = jax.vmap(jax.grad(f))(x)
    g2 = jax.vmap(jax.grad(jax.grad(f)))(x)
    np.testing.assert_allclose(d1, g1, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(d2, g2, rtol=1e-10, atol=1e-14)


def test_step_ramp_and_sine():
    st = ir.step(0.01, at=10.0, length=2.0)
    r, d1, d2 = (np.asarray(v) for v in ir.rail_profile(st, np.array([0.0, 9.0, 10.0, 11.0, 30.0])))
    np.testing.assert_allclose(r, [0.0, 0.0, 0.005, 0.01, 0.01], atol=1e-15)
    assert d1[0] == 0 and d1[-1] == 0 and d1[2] == pytest.approx(math.pi * 0.01 / 4)  # πh/2ℓ
    rp = ir.ramp(0.02, at=5.0, length=4.0)
    np.testing.assert_allclose(np.asarray(ir.rail_profile(rp, np.array([5.0, 7.0, 9.0]))[0]), [0.0, 0.01, 0.02],
                               atol=1e-15)
    sn = ir.sine(0.001, wavelength=20.0)
    assert float(ir.rail_profile(sn, 10.0)[0]) == pytest.approx(-0.001)


def test_measured_profile_from_csv_passes_through_its_samples(tmp_path):
    rng = np.random.default_rng(0)
    x = 100.0 + np.arange(256) * 0.25
    r = np.cumsum(rng.standard_normal(256)) * 1e-4
    path = tmp_path / "profile.csv"
    path.write_text("x_m,r_m\n" + "".join(f"{a:.17g},{b:.17g}\n" for a, b in zip(x, r)))
    prof = ir.read_csv(path)
    np.testing.assert_allclose(np.asarray(ir.rail_profile(prof, x)[0]), r, atol=1e-13)
    assert float(ir.rail_profile(prof, 0.0)[0]) == pytest.approx(r[0], abs=1e-13)  # held before the record
    smooth = ir.read_csv(path, max_wavenumber=2 * math.pi / 2.0)  # wavelengths >= 2 m only
    assert 0 < smooth.bandwidth <= 2 * math.pi / 2.0
    assert prof.bandwidth == pytest.approx(math.pi / 0.25)  # unfiltered: up to the samples' Nyquist


def test_a_measured_profile_is_a_table_whose_derivatives_match_the_exact_profile():
    # Three cosines sampled at 1 cm over 200 m (not periodic in the record), against their closed form
    # between the samples, away from the record's ends.  The tolerances are the FFT's leakage of a
    # record that does not repeat (its end slopes differ): 1e-6 of the range in r and 1e-2 in r''
    # unfiltered; 1e-4 / 1e-2 band-limited at 0.5 m, where truncating the leaked tail adds to it.
    exact = ir.Profile(np.array([2e-3, 5e-4, 1e-4]), 2 * np.pi / np.array([20.0, 3.1, 0.7]), np.array([0.3, 1.1, 2.0]))
    x = -50.0 + 0.01 * np.arange(20001)
    r = np.asarray(ir.rail_profile(exact, x)[0])
    xm = np.linspace(0.0, 100.0, 20011)
    want = [np.asarray(v) for v in ir.rail_profile(exact, xm)]
    for table, tol in ((ir.from_samples(x, r), (1e-6, 1e-3, 1e-2)),
                       (ir.from_samples(x, r, max_wavenumber=2 * np.pi / 0.5), (1e-4, 1e-3, 1e-2))):
        assert isinstance(table, ir.TabulatedProfile)
        got = [np.asarray(v) for v in ir.rail_profile(table, xm)]
        for g, w, t in zip(got, want, tol):
            assert np.max(np.abs(g - w)) <= t * np.max(np.abs(w))
    # memory in proportion to the samples: a table, nodes at most TABLE_RESOLUTION/band apart
    banded = ir.from_samples(x, r, max_wavenumber=2 * np.pi / 0.05)
    assert banded.spacing <= ir.TABLE_RESOLUTION / (2 * np.pi / 0.05) and banded.values.shape[1] == 4


@pytest.mark.parametrize("call, match", [
    (lambda: ir.german(1.0, "medium"), "level"),
    (lambda: ir.fra(1.0, 7), "track_class"),
    (lambda: ir.iso8608(1.0, "Z"), "road_class"),
    (lambda: ir.sample("bumpy"), "spectrum"),
    (lambda: ir.sample(band=(1.0, 0.5)), "band"),
    (lambda: ir.sample(n_components=0), "n_components"),
    (lambda: ir.sine(0.01, 0.0), "wavelength"),
    (lambda: ir.step(0.01, 1.0, -1.0), "length"),
    (lambda: ir.from_samples([0, 1, 3, 4], [0, 0, 0, 0]), "evenly spaced"),
    (lambda: ir.from_samples([0, 1, 2, 3], [0, 0, 0, 0], max_wavenumber=-1.0), "max_wavenumber"),
    (lambda: ir.from_samples([0, 1, 2, 3], [0, 0, 0, 0], max_wavenumber=True), "max_wavenumber"),
])
def test_bad_input_is_refused_by_name(call, match):
    with pytest.raises(ValueError, match=match):
        call()
