"""General bridges by finite elements (issue 21, part 1): the FE modes against closed-form beam theory —
the simply supported beam's sine modes, the two-span continuous beam (tan λ = tanh λ), the fixed–fixed and
the cantilever beam (cos λ cosh λ = ∓1), springs in their rigid limits, damage against first-order
perturbation theory — and bad bridge definitions refused by name."""

import numpy as np
import pytest
from scipy.optimize import brentq

from vbi_jax import fe_beam as fb

EI, MU, L = 2.4e10, 15e3, 20.0
ANALYTIC = (np.arange(1, 7) * np.pi / L) ** 2 * np.sqrt(EI / MU) / (2 * np.pi)
"""The simply supported beam's first six frequencies [Hz]."""


def test_a_uniform_simply_supported_beam_has_the_sine_modes():
    m = fb.modes(fb.Beam(spans=(L,), EI=EI, mu=MU), n_modes=6)
    # Cubic elements converge as h⁴: at 100 per span the sixth mode is within 9e-7.
    np.testing.assert_allclose(m.frequencies, ANALYTIC, rtol=1e-6)
    x = m.grid
    for i in range(4):
        kappa = (i + 1) * np.pi / L
        amp = np.sqrt(2 / (MU * L))  # mass-normalised: ∫ μ φ² dx = 1
        np.testing.assert_allclose(m.phi[:, i], amp * np.sin(kappa * x), atol=1e-6 * amp)
        # the slope is quadratic inside an element: O((κh)³) off between the nodes
        np.testing.assert_allclose(m.dphi[:, i], amp * kappa * np.cos(kappa * x), atol=5e-5 * amp * kappa)
        # the curvature is linear inside each element: O((κh)²/12) off, 1.4e-3 for the fourth mode
        np.testing.assert_allclose(m.ddphi[:, i], -amp * kappa**2 * np.sin(kappa * x), atol=2e-3 * amp * kappa**2)
    assert np.trapezoid(MU * m.phi[:, 0] * m.phi[:, 1], x) == pytest.approx(0.0, abs=1e-9)


def test_a_two_span_continuous_beam_has_the_classical_frequency_ratio():
    m = fb.modes(fb.Beam(spans=(L, L), EI=EI, mu=MU), n_modes=2)
    lam = brentq(lambda x: np.tan(x) - np.tanh(x), 3.5, 4.5)  # 3.92660…
    assert m.frequencies[0] == pytest.approx(ANALYTIC[0], rel=1e-6)  # each span's own first mode
    assert m.frequencies[1] / m.frequencies[0] == pytest.approx((lam / np.pi) ** 2, rel=1e-6)
    # The 1.5625 is (3.927/π)²: λ rounded to four figures (2.2e-4 from the exact ratio).
    assert m.frequencies[1] / m.frequencies[0] == pytest.approx(1.5625, rel=4e-4)
    # The first mode is antisymmetric (one span up, the other down), the second symmetric.
    mid = m.grid.size // 2
    assert m.phi[mid // 2, 0] * m.phi[-mid // 2, 0] < 0 < m.phi[mid // 2, 1] * m.phi[-mid // 2, 1]


def test_fixed_and_cantilever_beams_match_their_characteristic_equations():
    fixed = fb.modes(fb.Beam(spans=(L,), EI=EI, mu=MU, supports=(fb.Support(0, "fixed"), fb.Support(L, "fixed"))), 1)
    lam = brentq(lambda x: np.cos(x) * np.cosh(x) - 1, 4.0, 5.0)  # 4.73004…
    assert fixed.frequencies[0] / ANALYTIC[0] == pytest.approx((lam / np.pi) ** 2, rel=1e-6)
    cant = fb.modes(fb.Beam(spans=(L,), EI=EI, mu=MU, supports=(fb.Support(0, "fixed"), fb.Support(L, "free"))), 1)
    lam = brentq(lambda x: np.cos(x) * np.cosh(x) + 1, 1.5, 2.5)  # 1.87510…
    assert cant.frequencies[0] == pytest.approx(lam**2 * np.sqrt(EI / MU) / L**2 / (2 * np.pi), rel=1e-6)


def test_springs_reach_their_rigid_limits_and_soften_the_bridge():
    def f1(*supports):
        return fb.modes(fb.Beam(spans=(L,), EI=EI, mu=MU, supports=supports), 1).frequencies[0]

    stiff = f1(fb.Support(0, "spring", kv=1e16), fb.Support(L, "spring", kv=1e16))
    assert stiff == pytest.approx(ANALYTIC[0], rel=1e-6)
    clamped = f1(fb.Support(0, "spring", kr=1e16), fb.Support(L, "spring", kr=1e16))
    fixed = f1(fb.Support(0, "fixed"), fb.Support(L, "fixed"))
    assert clamped == pytest.approx(fixed, rel=1e-6)
    soft = [f1(fb.Support(0, "spring", kv=k), fb.Support(L, "spring", kv=k)) for k in (1e10, 1e9, 1e8)]
    assert ANALYTIC[0] > soft[0] > soft[1] > soft[2]
    # Very soft bearings: the beam bounces almost rigidly on its springs, ω² = 2k/(μL); its own bending
    # (ω₁² 1500× higher) lowers that by ~(ω²/ω₁²)/2 ≈ 3e-4.
    k = 1e5
    assert f1(fb.Support(0, "spring", kv=k), fb.Support(L, "spring", kv=k)) == pytest.approx(
        np.sqrt(2 * k / (MU * L)) / (2 * np.pi), rel=1e-3)


def test_damage_lowers_the_frequency_as_perturbation_theory_says():
    # First order: δ(ω²)/ω² = −α ∫_damage EI φ''² / ∫ EI φ''² = −α ∫_{x0}^{x1} sin²(πx/L) dx / (L/2).
    x0, x1, alpha = 8.0, 10.0, 1e-3
    m = fb.modes(fb.Beam(spans=(L,), EI=EI, mu=MU, damage=(fb.Damage(x0, x1, alpha),)), 1)
    x = np.linspace(x0, x1, 2001)
    share = np.trapezoid(np.sin(np.pi * x / L) ** 2, x) / (L / 2)
    assert (m.frequencies[0] / ANALYTIC[0]) ** 2 - 1 == pytest.approx(-alpha * share, rel=2e-3)
    severe = fb.modes(fb.Beam(spans=(L,), EI=EI, mu=MU, damage=(fb.Damage(9.0, 11.0, 0.2),)), 1)
    assert severe.frequencies[0] < m.frequencies[0]


def test_varying_sections_and_the_mode_cutoff():
    same = fb.modes(fb.Beam(spans=(L,), EI=lambda x: np.full_like(x, EI), mu=lambda x: np.full_like(x, MU)), 3)
    np.testing.assert_allclose(same.frequencies, ANALYTIC[:3], rtol=1e-6)
    per_span = fb.modes(fb.Beam(spans=(L, L), EI=(EI, 2 * EI), mu=(MU, MU)), 2)
    assert per_span.frequencies[0] > ANALYTIC[0]  # the stiffer span holds the other
    auto = fb.modes(fb.Beam(spans=(L,), EI=EI, mu=MU))
    f = auto.frequencies
    assert auto.f_cut == pytest.approx(max(30.0, 1.5 * f[0], f[2]))
    assert f.size == 3 and f[-1] <= auto.f_cut  # 5.0, 19.9, 44.7 Hz; the fourth (79.5 Hz) is past it
    soft = fb.modes(fb.Beam(spans=(60.0,), EI=EI, mu=MU))  # f3 ≈ 5 Hz: every mode up to 30 Hz
    assert soft.frequencies[-1] <= 30.0 < fb.modes(fb.Beam(spans=(60.0,), EI=EI, mu=MU), soft.frequencies.size + 1
                                                    ).frequencies[-1]


@pytest.mark.parametrize("make, message", [
    (lambda: fb.Beam(spans=(L,), EI=EI, mu=MU, supports=()), "at least one support"),
    (lambda: fb.modes(fb.Beam(spans=(L,), EI=EI, mu=MU, supports=(fb.Support(10.0),))), "mechanism"),
    (lambda: fb.modes(fb.Beam(spans=(L, L), EI=EI, mu=MU, supports=(fb.Support(0.0), fb.Support(40.0)))), None),
    (lambda: fb.Beam(spans=(L, 0.0), EI=EI, mu=MU), "Beam.spans"),
    (lambda: fb.Beam(spans=(L,), EI=-EI, mu=MU), "Beam.EI"),
    (lambda: fb.Beam(spans=(L,), EI=EI, mu=MU, damage=(fb.Damage(15.0, 25.0, 0.2),)), "past the bridge"),
    (lambda: fb.Damage(5.0, 6.0, 1.0), "Damage.fraction"),
    (lambda: fb.Damage(5.0, 4.0, 0.1), "Damage.x1"),
    (lambda: fb.Support(0.0, "roller"), "Support.kind"),
    (lambda: fb.Beam(spans=(L,), EI=EI, mu=MU, supports=(fb.Support(25.0),)), "outside the bridge"),
    (lambda: fb.Beam(spans=(L,), EI=(EI, EI), mu=MU), "one per span"),
])
def test_bad_bridge_definitions_are_refused_by_name(make, message):
    if message is None:  # two supports at the ends of a two-span beam: a valid (if long) simple span
        assert make().frequencies[0] > 0
        return
    with pytest.raises(ValueError, match=message):
        make()


# --- the computed modes in the simulator -------------------------------------------------------------

import jax  # noqa: E402
import scipy.linalg  # noqa: E402

import vbi_jax as vj  # noqa: E402
from vbi_jax.pytree import replace  # noqa: E402


def test_the_fe_path_equals_the_analytic_path_in_a_crossing():
    br = vj.paper_bridge()
    omega = np.asarray(vj.natural_frequencies(br, 4))
    beam = fb.Beam(spans=(float(br.L),), EI=float(br.E * br.I), mu=float(br.mu),
                   zeta=tuple(float(br.c) / (2 * float(br.mu) * omega)))  # the paper's c as modal damping
    modal = fb.modal_bridge(beam, n_modes=4)
    run = vj.Run(dt=1e-4)
    a = vj.simulate(vj.paper_bogie(), br, vj.paper_pid(), speed=300 / 3.6, run=run)
    b = vj.simulate(vj.paper_bogie(), modal, vj.paper_pid(), speed=300 / 3.6, run=run)
    # The 1e-4 of the peak; measured 6e-8 (midspan) and 6e-7 (body acceleration): the FE frequencies
    # (≤ 2e-7 off) and the tables' interpolation.
    for field in ("midspan", "body_acc", "contact_force"):
        x, y = np.asarray(getattr(a, field)), np.asarray(getattr(b, field))
        assert np.max(np.abs(x - y)) <= 1e-4 * np.max(np.abs(x - (0 if field != "contact_force" else x[0]))), field


def newmark_two_span(span, EI, mu, P, v, dt, duration, per_span=80):
    """w(span/2, t) under a force P moving at v over a two-span continuous beam: the full FE model (cubic
    elements, closed-form element matrices, no modal truncation) by Newmark's average acceleration."""
    n_el = 2 * per_span
    l = span / per_span
    ke = EI / l**3 * np.array([[12, 6 * l, -12, 6 * l], [6 * l, 4 * l**2, -6 * l, 2 * l**2],
                               [-12, -6 * l, 12, -6 * l], [6 * l, 2 * l**2, -6 * l, 4 * l**2]])
    me = mu * l / 420 * np.array([[156, 22 * l, 54, -13 * l], [22 * l, 4 * l**2, 13 * l, -3 * l**2],
                                  [54, 13 * l, 156, -22 * l], [-13 * l, -3 * l**2, -22 * l, 4 * l**2]])
    ndof = 2 * (n_el + 1)
    K, M = np.zeros((ndof, ndof)), np.zeros((ndof, ndof))
    for e in range(n_el):
        K[2 * e:2 * e + 4, 2 * e:2 * e + 4] += ke
        M[2 * e:2 * e + 4, 2 * e:2 * e + 4] += me
    keep = np.setdiff1d(np.arange(ndof), [0, 2 * per_span, 2 * n_el])  # deflections at the three supports
    K, M = K[np.ix_(keep, keep)], M[np.ix_(keep, keep)]

    def load(t):
        f = np.zeros(ndof)
        x = v * t
        if 0 <= x < 2 * span:
            e = min(int(x // l), n_el - 1)
            s = x / l - e
            f[2 * e:2 * e + 4] = -P * np.array([1 - 3 * s**2 + 2 * s**3, l * (s - 2 * s**2 + s**3),
                                                3 * s**2 - 2 * s**3, l * (-s**2 + s**3)])
        return f[keep]

    eff = scipy.linalg.cho_factor(K + 4 / dt**2 * M)
    u, ud, udd = np.zeros(keep.size), np.zeros(keep.size), np.zeros(keep.size)
    probe = list(keep).index(2 * (per_span // 2))  # the deflection of the first span's middle node
    out = [0.0]
    for k in range(1, int(round(duration / dt)) + 1):
        rhs = load(k * dt) + M @ (4 / dt**2 * u + 4 / dt * ud + udd)
        u_new = scipy.linalg.cho_solve(eff, rhs)
        ud_new = 2 / dt * (u_new - u) - ud
        udd = 4 / dt**2 * (u_new - u) - 4 / dt * ud - udd
        u, ud = u_new, ud_new
        out.append(u[probe])
    return np.asarray(out)


def test_a_moving_force_on_two_spans_converges_to_a_full_fe_newmark_solution():
    # The reference keeps every element DOF (no modal truncation), integrated by Newmark at the same step.
    # Without a correction the error is the modes left out: the deflection under a point load at the probe
    # needs the higher modes' static share. With EN 1991-2's cut-off (30 Hz here: 4 modes) 1.7 % of the
    # peak, 8 modes 0.29 %, 16 modes 0.04 %. With the static correction (the mode-acceleration method:
    # the left-out modes' share from the full stiffness's influence line) the issue's 1 % with the
    # cut-off's modes: measured 0.11 % (4 modes) and 0.017 % (8); what is left is those modes' inertia.
    span, P, v, dt = 20.0, 1e5, 40.0, 2e-4
    beam = fb.Beam(spans=(span, span), EI=EI, mu=MU)
    run = vj.Run(dt=dt, duration=2 * span / v + 0.5, n_modes=16)
    ref = None
    for n_modes, corrected, tolerance in ((None, False, 0.02), (8, False, 0.004), (16, False, 0.0006),
                                          (None, True, 0.002), (8, True, 0.0004)):
        # None: the EN cut-off's modes, max(30 Hz, 1.5 f1, f3)
        modal = fb.modal_bridge(beam, n_modes, static_correction=corrected)
        traj = vj.simulate(vj.moving_force(P), modal, speed=v, run=run.replace(n_modes=modal.n_modes))
        mine = np.asarray(traj.midspan)  # w(10 m): the first span's middle (ModalBridge.reference)
        ref = newmark_two_span(span, EI, MU, P, v, dt, dt * (mine.size - 1)) if ref is None else ref
        assert np.max(np.abs(mine - ref)) <= tolerance * np.max(np.abs(ref)), (n_modes, corrected)
    assert modal.n_modes == 8 and fb.modal_bridge(beam).n_modes == 4
    assert np.min(ref) < 0 < np.max(ref)  # the far span's load lifts the first: a genuinely continuous beam


def test_the_influence_line_is_the_closed_form_one():
    # Maxwell: the deflection at midspan under a unit force at ξ is the deflection at ξ under a unit force
    # at midspan, ξ(3L² − 4ξ²)/(48 EI) (simply supported) and ξ²(3L − 4ξ)/(48 EI) (fixed–fixed), ξ ≤ L/2.
    # Cubic elements are exact for nodal loads, between the nodes too: 1e-9 of the peak is rounding
    # (the stiffness' condition number at 20 elements).
    L = 20.0
    x = np.linspace(0.0, L / 2, 23)
    fixed = (fb.Support(0.0, "fixed"), fb.Support(L, "fixed"))
    for supports, exact in ((None, x * (3 * L**2 - 4 * x**2) / (48 * EI)), (fixed, x**2 * (3 * L - 4 * x) / (48 * EI))):
        beam = fb.Beam(spans=(L,), EI=EI, mu=MU, supports=supports)
        line = fb.influence_line(fb.discretise(beam, 20), L / 2, x)
        np.testing.assert_allclose(line, exact, rtol=0, atol=1e-9 * np.max(exact))
    # a vehicle on a corrected bridge: the correction is the left-out modes' share of the contact forces'
    # static deflection, and the single run equals the batched one
    modal = fb.modal_bridge(fb.Beam(spans=(L, L), EI=EI, mu=MU, zeta=0.01), 4, per_span=20, static_correction=True)
    plain = replace(modal, influence=None)
    run = vj.Run(dt=2e-4)
    a = vj.simulate(vj.paper_bogie(), modal, vj.paper_pid(), speed=200 / 3.6, run=run)
    b = vj.simulate(vj.paper_bogie(), plain, vj.paper_pid(), speed=200 / 3.6, run=run)
    np.testing.assert_array_equal(np.asarray(a.body_acc), np.asarray(b.body_acc))  # the output only
    share = np.asarray(a.midspan - b.midspan)
    assert 0 < np.max(np.abs(share)) < 0.05 * np.max(np.abs(np.asarray(b.midspan)))
    res = vj.sweep(vj.paper_bogie(), modal, vj.paper_pid(), np.asarray([200 / 3.6]), run=run, progress=False)
    assert float(res.max_midspan[0]) == pytest.approx(float(np.max(np.abs(np.asarray(a.midspan)))), rel=1e-10)
    with pytest.raises(ValueError, match="ModalBridge.influence must be"):
        replace(modal, influence=np.zeros(3))


def test_computed_modes_sweep_as_a_batch_and_refuse_too_many_modes():
    bridges = [fb.modal_bridge(fb.Beam(spans=(L, L), EI=EI, mu=MU, zeta=0.01,
                                       damage=() if a == 0 else (fb.Damage(8.0, 10.0, a),)), n_modes=4)
               for a in (0.0, 0.2)]
    res = vj.sweep(vj.paper_bogie(), vj.batch(bridges), vj.paper_pid(), 250 / 3.6, run=vj.Run(dt=2e-4),
                   progress=False)
    for i, b in enumerate(bridges):
        one = vj.summary(vj.simulate(vj.paper_bogie(), b, vj.paper_pid(), speed=250 / 3.6, run=vj.Run(dt=2e-4)))
        # At this speed some axles fall exactly on points of the shape tables: the interpolation's index
        # and weight come from one u there (vbi_jax.bridge.tabulated), so the batched and the single
        # program agree (they were 8e-7 apart when XLA rounded u differently in two fusions).
        assert float(res.max_midspan[i]) == pytest.approx(float(one["max_midspan"]), rel=1e-10)
    assert res.max_midspan[1] > res.max_midspan[0]  # the damaged span deflects more
    with pytest.raises(ValueError, match="n_modes = 5 is more than the ModalBridge's 4 modes"):
        vj.simulate(vj.paper_bogie(), bridges[0], speed=50.0, run=vj.Run(n_modes=5))
    # The leaves are differentiable: the deflection's sensitivity to the first frequency, against central
    # differences (float64, relative step 1e-6: 1e-6 agreement).
    def sag(w1):
        b = replace(bridges[0], omega=jax.numpy.asarray(bridges[0].omega).at[0].set(w1))
        return jax.numpy.sum(vj.simulate(vj.moving_force(1e5), b, speed=30.0, run=vj.Run(dt=5e-4, n_modes=4)).midspan ** 2)

    w1 = float(bridges[0].omega[0])
    fd = (sag(w1 * (1 + 1e-6)) - sag(w1 * (1 - 1e-6))) / (2e-6 * w1)
    assert float(jax.grad(sag)(w1)) == pytest.approx(float(fd), rel=1e-6)
    assert float(fd) < 0  # stiffer: less deflection


def test_the_tuner_takes_a_continuous_viaduct():
    import tuning

    deck = fb.modal_bridge(fb.Beam(spans=(30.0, 30.0), EI=1.2e11, mu=2e4, zeta=0.01), n_modes=4)
    pid = vj.paper_pid(vj.Actuator(force_limit=1000.0, tau=5e-3))
    r = tuning.tune(vj.paper_bogie(), deck, pid, speeds=300 / 3.6, run=vj.Run(dt=2e-4, n_modes=4),
                    optimizer=tuning.Optimizer(max_steps=4))
    assert r.metrics["after"]["cost"] < 0.5 * r.metrics["before"]["cost"]
