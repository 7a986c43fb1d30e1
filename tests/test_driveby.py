"""Drive-by identification (vbi_jax.driveby): the signal's derivative through the rollout and the
eigen-solve agrees with central differences; differencing pairs samples at one point of the rail; the
estimator recovers a 20 % stiffness loss over 10 % of a span from one noisy crossing (issue 21's
criterion), with an uncertainty that covers its error."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vbi_jax as vj
from vbi_jax import beam_model, driveby, fe_beam, irregularity

SPAN = 20.0
VIADUCT = fe_beam.Beam(spans=(SPAN, SPAN), EI=2.4e10, mu=15e3, zeta=0.01)


@pytest.fixture(scope="module")
def short():
    """The paper's bogie over one 15 m span, 4 modes: the cheapest survey with every part in it."""
    fe = beam_model.model(fe_beam.Beam(spans=(15.0,), EI=2.4e10, mu=15e3, zeta=0.01), n_modes=4, per_span=20)
    return driveby.survey(vj.paper_bogie(), fe, 25.0, driveby.Recording(difference=True, average=4))


def test_the_signal_derivative_agrees_with_central_differences(short):
    # Forward mode through eigh, the tables and the rollout against central differences in float64;
    # h = 1e-5 of each scale: the signal varies on the scale of an element (0.75 m), so the truncation
    # O((h/0.75 m)²) is ~1e-8 of the derivative at the centre's h, rounding ε·|f|/h ~1e-11.
    fe = short.fe

    def signal(theta):
        return driveby.predict(short, beam_model.damaged(fe, theta[0], 1.5, theta[1]), short.crossing, fe)

    theta = np.array([9.3, 0.25])
    f = jax.jit(signal)
    J = np.asarray(jax.jit(jax.jacfwd(signal))(jnp.asarray(theta)))
    for k, h in enumerate((1e-5 * 15.0, 1e-5)):
        e = np.zeros(2)
        e[k] = h
        fd = (np.asarray(f(jnp.asarray(theta + e))) - np.asarray(f(jnp.asarray(theta - e)))) / (2 * h)
        assert np.max(np.abs(J[:, k])) > 0
        assert np.max(np.abs(J[:, k] - fd)) <= 1e-6 * np.max(np.abs(J[:, k])), k


def test_differencing_pairs_one_point_of_the_rail_and_cancels_its_profile(short):
    sv = driveby.survey(vj.paper_bogie(), short.fe, 25.0, driveby.Recording(difference=True))
    traj = vj.simulate(vj.paper_bogie(), beam_model.modal_bridge(sv.fe, beam_model.as_built(sv.fe)), speed=25.0,
                       run=vj.Run(dt=float(sv.crossing.dt), duration=sv.crossing.n_steps * float(sv.crossing.dt),
                                  n_modes=4, approach=float(sv.crossing.approach)))
    xi = np.asarray(traj.axle_position)[::sv.sample_every]
    np.testing.assert_allclose(xi[sv.rows[:, 0], sv.axles[:, 0]], xi[sv.rows[:, 1], sv.axles[:, 1]], atol=1e-9)
    assert np.all((xi[sv.rows[:, 0], 0] >= 0) & (xi[sv.rows[:, 0], 0] <= 15.0))
    # The rail's curvature term v²·r''(ξ) cancels; what is left is the bridge's response to the rail's
    # dynamic wheel forces: a small share of what the rail adds to one axle alone.
    plain = driveby.survey(vj.paper_bogie(), short.fe, 25.0, driveby.Recording())
    track = irregularity.sample("german", level="low", seed=1, n_components=64)
    bridge = beam_model.modal_bridge(sv.fe, beam_model.as_built(sv.fe))
    added = {}
    for name, s in (("difference", sv), ("axles", plain)):
        quiet = dataclasses.replace(s, recording=dataclasses.replace(s.recording, noise_density=0.0))
        rough = driveby.record(quiet, bridge, track=track, bias=0.0).signals[0]
        smooth = driveby.record(quiet, bridge, bias=0.0).signals[0]
        added[name] = np.sqrt(np.mean((rough - smooth) ** 2))
    assert added["difference"] < 0.1 * added["axles"]


def test_the_whitening_removes_a_bias_and_scales_the_noise(short):
    white = driveby.whitening(short, 4)
    bias = np.zeros((short.n_samples, short.n_sensors))
    bias[:, 0], bias[:, 1] = 0.3, -0.1
    assert np.max(np.abs(np.asarray(white(jnp.asarray(np.asarray(driveby.combine(short, jnp.asarray(bias)))))))) < 1e-9
    # the whitened noise of 4 averaged crossings has unit variance (block means of differences)
    rng = np.random.default_rng(0)
    noise = np.mean([np.asarray(driveby.combine(short, jnp.asarray(short.sigma * rng.standard_normal(bias.shape))))
                     for _ in range(4)], axis=0)
    z = np.asarray(white(jnp.asarray(noise)))
    assert 0.85 < np.sum(z**2) / (short.size - 2) < 1.15


def test_one_crossing_on_smooth_rail_finds_a_20_percent_loss_over_a_tenth_of_a_span():
    # Issue 21's criterion: within ±5 % severity and ±0.05 L location, from one crossing with the default
    # accelerometer noise.  The truth is a finer mesh (80 elements per span, sharp damage edges) than the
    # estimator's model (40), so the estimator does not see its own discretisation.
    fe = beam_model.model(VIADUCT, n_modes=8, per_span=40)
    truth = fe_beam.modal_bridge(dataclasses.replace(VIADUCT, damage=(fe_beam.Damage(26.0, 28.0, 0.2),)), n_modes=8,
                                 per_span=80)
    sv = driveby.survey(vj.zeng2014_trailer_car(), fe, 25.0, driveby.Recording(difference=True))
    records = driveby.record(sv, truth, seeds=(7,))
    est = driveby.identify(sv, records, beam_model.damaged(fe, 28.5, 2.0, 0.1))
    center, fraction = est.values
    assert est.converged
    assert abs(fraction - 0.2) <= 0.05 and abs(center - 27.0) <= 0.05 * SPAN
    assert abs(fraction - 0.2) <= 4 * est.std[1] + 0.005 and abs(center - 27.0) <= 4 * est.std[0] + 0.1
    assert 0.95 < est.cost < 1.1  # the model explains the record to the noise
    assert est.names == ("center[0]", "fraction[0]")


def test_bad_surveys_are_refused_by_name(short):
    with pytest.raises(ValueError, match="Recording.channel"):
        driveby.Recording(channel="wheel")
    with pytest.raises(ValueError, match="difference needs channel='axle'"):
        driveby.Recording(channel="body", difference=True)
    with pytest.raises(ValueError, match="Recording.average"):
        driveby.Recording(average=0)
    with pytest.raises(ValueError, match="sample_rate"):
        driveby.survey(vj.paper_bogie(), short.fe, 25.0, driveby.Recording(sample_rate=3000.0))
    with pytest.raises(ValueError, match="whole number"):
        driveby.survey(vj.paper_bogie(), short.fe, 24.3, driveby.Recording(difference=True))
    with pytest.raises(ValueError, match="free"):
        driveby.identify(short, driveby.Records(np.zeros((1, short.n_samples, 2)), np.zeros((1, short.size)), (0,)),
                         beam_model.damaged(short.fe, 7.0, 1.5, 0.1), free=("stiffness",))
    with pytest.raises(ValueError, match="records.signals must be"):
        driveby.identify(short, driveby.Records(np.zeros((1, 3, 2)), np.zeros((1, 3)), (0,)),
                         beam_model.damaged(short.fe, 7.0, 1.5, 0.1))
    with pytest.raises(ValueError, match="centers"):
        driveby.scan(short, driveby.Records(np.zeros((1, short.n_samples, 2)), np.zeros((1, short.size)), (0,)), [0.1], width=1.5)


@pytest.mark.slow
def test_on_rough_rail_the_rail_from_the_leading_axle_removes_most_of_the_bias():
    # German low-disturbance rail: differencing alone leaves the bridge's response to the rail's dynamic
    # wheel forces, and the estimate is biased far outside ±5 %; with the model run on the rail the leading
    # axle saw, the location is found again and the severity's bias is less than half (measured: -0.008 at
    # this seed, -0.064 at another; notebook 04).
    fe = beam_model.model(VIADUCT, n_modes=8, per_span=40)
    truth = fe_beam.modal_bridge(dataclasses.replace(VIADUCT, damage=(fe_beam.Damage(26.0, 28.0, 0.2),)), n_modes=8,
                                 per_span=80)
    sv = driveby.survey(vj.zeng2014_trailer_car(), fe, 25.0, driveby.Recording(difference=True))
    records = driveby.record(sv, truth, seeds=(0,), track=irregularity.sample("german", level="low", seed=3))
    start = beam_model.damaged(fe, 28.5, 2.0, 0.1)
    biased = driveby.identify(sv, records, start)
    assert abs(biased.values[1] - 0.2) > 0.05
    est = driveby.identify(driveby.on_rail(sv, driveby.rail(sv, records)), records, start)
    assert abs(est.values[0] - 27.0) <= 0.05 * SPAN
    assert abs(est.values[1] - 0.2) < 0.5 * abs(biased.values[1] - 0.2)
