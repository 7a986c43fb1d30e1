"""Rough track: the wheels follow beam + rail profile (vbi_jax.irregularity) in simulate."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vbi_jax as vj
from vbi_jax import irregularity as ir

BOGIE, BRIDGE = vj.paper_bogie(), vj.paper_bridge()


def test_a_zero_profile_changes_nothing():
    smooth = vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=300 / 3.6, run=vj.Run(dt=2e-4, duration=0.8))
    flat = vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=300 / 3.6, run=vj.Run(dt=2e-4, duration=0.8), track=ir.sine(0.0, 20.0))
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
    tr = vj.simulate(BOGIE, BRIDGE, speed=v, run=vj.Run(dt=dt, duration=12.0), track=ir.sine(A, lam))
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
        traj = vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=300 / 3.6, run=vj.Run(dt=2e-4, duration=0.8), track=p)
        return vj.rms(traj.body_acc, traj.t)

    g = float(jax.grad(rms_acc)(1.0))
    h = 1e-4  # central difference: truncation ~h², rounding ~1e-16/h, both below the 1e-6 tolerance
    fd = float((rms_acc(1 + h) - rms_acc(1 - h)) / (2 * h))
    assert g == pytest.approx(fd, rel=1e-6) and g > 0
    # A vmapped batch of profiles equals the rollouts one by one.  Under vmap the cosines are traced, so
    # the sum is evaluated directly; one by one, simulate tabulates a Profile of >16 cosines.  Stacking
    # tables on one grid compares like with like (to rounding); direct vs tabulated agree to 1e-6
    # (the table's stated accuracy, ~1e-5 of the highest component's amplitude).
    seeds = [ir.sample("german", n_components=100, seed=s) for s in (1, 2, 3)]

    def run(track):
        traj = vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=300 / 3.6, run=vj.Run(dt=2e-4, duration=0.8), track=track)
        return vj.rms(traj.body_acc, traj.t)

    tables = [ir.tabulate(p, -5.0, 70.0) for p in seeds]
    stack = jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *tables)
    batch = jax.vmap(run)(stack)
    np.testing.assert_allclose(batch, [run(t) for t in tables], rtol=1e-12)
    assert len({round(float(b), 10) for b in batch}) == 3
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *seeds)
    direct = jax.vmap(run)(stacked)
    np.testing.assert_allclose(direct, batch, rtol=1e-6)


@pytest.mark.parametrize("track, match", [
    ("german", "track must be None, a vbi_jax.irregularity.Profile or TabulatedProfile"),
    (ir.Profile(np.ones(3), np.ones(2), np.ones(3)), "one length"),
    (ir.Profile(np.array([np.nan]), np.ones(1), np.ones(1)), "track.amplitude must be finite"),
])
def test_bad_track_is_refused_by_name(track, match):
    with pytest.raises(ValueError, match=match):
        vj.simulate(BOGIE, BRIDGE, speed=80.0, track=track)


def test_a_table_reproduces_the_cosine_sum_to_its_stated_accuracy():
    # Cubic Hermite interpolation of each of r, r', r'' from its own value and slope errs by at most
    # (hΩ)⁴/384 of a component's amplitude (times Ω^order); at h = 0.25/Ω_max that is 1.0e-5 of the
    # highest component, and far less for the long waves that carry most of the variance.
    prof = ir.sample("german", level="high", n_components=256, seed=9)
    table = ir.tabulate(prof, -50.0, 150.0)
    assert table.spacing == pytest.approx(0.25 / prof.wavenumber.max())
    x = np.random.default_rng(0).uniform(-50.0, 150.0, 20000)
    for order, (exact, approx) in enumerate(zip(ir.rail_profile(prof, x), ir.rail_profile(table, x))):
        bound = 1.1e-5 * np.sum(prof.amplitude * prof.wavenumber**order)
        assert np.max(np.abs(np.asarray(approx) - np.asarray(exact))) < bound, order
    assert table.covers(-50.0, 150.0) and not table.covers(-51.0, 150.0)
    with pytest.raises(ValueError, match=r"track: the table covers \[-50, 150"):
        vj.simulate(BOGIE, BRIDGE, speed=120.0, track=table)  # the axles travel -2.5 ... 182.5 m


def test_the_approach_only_delays_a_smooth_crossing():
    # On smooth track nothing moves before the span: 40 m at 80 m/s is exactly 2500 steps of 2e-4 s, and
    # the run after them is the run without an approach (to rounding: the same arithmetic, shifted).
    v, dt, a = 80.0, 2e-4, 40.0
    ref = vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=v, run=vj.Run(dt=dt))
    late = vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=v, run=vj.Run(dt=dt, approach=a))
    shift = 2500
    assert late.t.shape[0] == ref.t.shape[0] + shift
    assert np.max(np.abs(np.asarray(late.body_acc[:shift]))) == 0.0
    for name in ("body_acc", "midspan", "force"):
        np.testing.assert_allclose(np.asarray(getattr(late, name))[shift:], np.asarray(getattr(ref, name)),
                                   rtol=1e-9, atol=1e-12 * float(np.max(np.abs(getattr(ref, name)))), err_msg=name)
    np.testing.assert_allclose(np.asarray(late.axle_position)[shift], [0.0, -2.5], atol=1e-9)
    res = vj.sweep(BOGIE, BRIDGE, vj.paper_pid(), v, run=vj.Run(dt=dt, approach=a, window="crossing"))
    np.testing.assert_allclose(res.rms_window[0], [a / v, (a + 62.5) / v])
    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match=r"Run.approach must be (finite and )?in \[0, inf\)"):
            vj.Run(approach=bad)


def test_the_profile_fades_in_over_the_approach():
    w, d1, d2 = (np.asarray(a) for a in ir.fade_in(np.array([-1.0, 0.0, 5.0, 10.0, 11.0]), 0.0, 10.0))
    np.testing.assert_allclose(w, [0, 0, 0.5, 1, 1], atol=1e-15)
    # the derivatives are those of w (autodiff of the smoothstep), zero at both ends
    g = jax.vmap(jax.grad(lambda x: ir.fade_in(x, 0.0, 10.0)[0]))(jnp.array([2.0, 5.0, 7.5]))
    np.testing.assert_allclose(ir.fade_in(jnp.array([2.0, 5.0, 7.5]), 0.0, 10.0)[1], g, rtol=1e-12)
    assert d1[1] == d1[3] == d2[1] == d2[3] == 0.0
    prof = ir.sample("german", level="high", n_components=64, seed=2)
    tr = vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=60.0, run=vj.Run(dt=2e-4, duration=1.0, approach=40.0), track=prof)
    # starts at rest on level rail, and the profile is at full height after 20 m (t = 1/3 s)
    assert float(tr.wheel_disp[0, 0]) == 0.0 and float(tr.body_acc[0]) == 0.0 and float(tr.force[0, 0]) == 0.0
    k = int(round((0.5 + 2.5 / 60.0) / 2e-4))
    # (64 cosines: simulate tabulates them, to ~1e-5 of the highest component)
    np.testing.assert_allclose(tr.wheel_disp[k], ir.rail_profile(prof, tr.axle_position[k])[0], rtol=0,
                               atol=1e-5 * float(np.sum(prof.amplitude)))


def test_a_batch_of_profiles_in_a_sweep_equals_single_runs():
    profiles = [ir.sample("german", level="low", seed=s) for s in (3, 4, 5)]
    kw = dict(run=vj.Run(dt=4e-4, approach=30.0))
    res = vj.sweep(BOGIE, BRIDGE, vj.paper_pid(), 250 / 3.6, track=vj.batch(profiles), **kw)
    for i, p in enumerate(profiles):
        s = vj.summary(vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=250 / 3.6, track=p, **kw))
        for f in ("max_body_acc", "rms_body_acc", "rms_body_acc_wk", "rms_body_acc_wb", "sperling_wz", "max_midspan"):
            assert getattr(res, f)[i] == pytest.approx(s[f], rel=1e-9), (f, i)
    assert len(set(np.round(res.rms_body_acc_wk, 12))) == 3
    with pytest.raises(ValueError, match="share one batch length"):
        vj.sweep(BOGIE, BRIDGE, vj.paper_pid(), [60.0, 70.0], track=vj.batch(profiles), **kw)


def test_monte_carlo_statistics_over_seeded_samples():
    from vbi_jax import montecarlo as mc

    kw = dict(n_samples=4, seed=7, run=vj.Run(dt=4e-4, approach=30.0, window="crossing"), level="low", progress=False)
    ens = mc.rough_track(BOGIE, BRIDGE, vj.paper_pid(), 250 / 3.6, **kw)
    assert ens.seeds.tolist() == [7, 8, 9, 10]
    for m in mc.SUMMARISED:
        v = ens.samples[m]
        assert v.shape == (4,) and np.all(np.isfinite(v))
        s = ens.stats[m]
        assert s["mean"] == pytest.approx(np.mean(v)) and s["p5"] <= s["p50"] <= s["p95"]
        assert s["sem"] == pytest.approx(np.std(v, ddof=1) / 2)
    one = vj.summary(vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=250 / 3.6, run=vj.Run(dt=4e-4, approach=30.0),
                                 track=ir.sample("german", level="low", seed=9)), window=tuple(ens.sweep.rms_window[2]))
    assert ens.samples["rms_body_acc_wk"][2] == pytest.approx(one["rms_body_acc_wk"], rel=1e-9)
    # the smooth crossing as one more entry of the same sweep: the samples unchanged, the smooth entry equal
    # to a sweep without track (to 1e-9: a different chunk layout of the loop changes the sums' order)
    again = mc.rough_track(BOGIE, BRIDGE, vj.paper_pid(), 250 / 3.6, smooth=True, **kw)
    np.testing.assert_array_equal(again.samples["sperling_wz"], ens.samples["sperling_wz"])
    assert ens.smooth is None and again.sweep.status.shape == (5,)
    flat = mc.samples_of(vj.sweep(BOGIE, BRIDGE, vj.paper_pid(), 250 / 3.6, run=kw["run"], progress=False))
    for m in mc.SUMMARISED:
        assert again.smooth[m] == pytest.approx(float(flat[m][0]), rel=1e-9), m
    assert again.smooth["rms_body_acc_wk"] < 0.5 * ens.stats["rms_body_acc_wk"]["min"]
    with pytest.raises(ValueError, match="smooth must be True or False"):
        mc.rough_track(BOGIE, BRIDGE, vj.paper_pid(), 250 / 3.6, smooth=1)
    assert "±" in ens.describe("sperling_wz")
    assert set(mc.comfort_labels(ens.stats)) == {"sperling_comfort", "sperling_quality", "en12299_class",
                                                  "iso2631_reactions"}
    with pytest.raises(ValueError, match="n_samples"):
        mc.rough_track(BOGIE, BRIDGE, vj.paper_pid(), 250 / 3.6, n_samples=0)


def test_a_batch_of_vehicles_on_rough_track_shares_one_table_covering_them_all():
    # The table must reach back to the longest vehicle's rear axle and forward to the fastest entry's end.
    long = vj.half_car(3.04e3, 2080.0, 8.0, 8.0, k=9e4, c=4.2e3, wheel_mass=1.78e3)
    prof = ir.sample("german", level="low", seed=1)
    res = vj.sweep(vj.batch([BOGIE, long]), BRIDGE, vj.paper_pid(), [100.0, 50.0], run=vj.Run(dt=4e-4), track=prof, progress=False)
    for i, (veh, v) in enumerate(((BOGIE, 100.0), (long, 50.0))):
        s = vj.summary(vj.simulate(veh, BRIDGE, vj.paper_pid(), speed=v, run=vj.Run(dt=4e-4), track=prof))
        assert res.max_body_acc[i] == pytest.approx(s["max_body_acc"], rel=1e-6), i
        assert res.rms_body_acc[i] == pytest.approx(s["rms_body_acc"], rel=1e-6), i
