"""Tuning the realistic control problem: the observer-feedback gain as tuning coordinates, noise seeds as an
entry axis, the held-out validation set and the generalisation gap, the actuator's limits kept through the
tuner, and the cost's gradient through sensors and observer against central differences (float64)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tuning
import vbi_jax as vj
from tuning import problem
from tuning.measure import memoised, metrics_at, union
from tuning.tuner import prepare
from vbi_jax import lqg

BOGIE, BRIDGE = vj.paper_bogie(), vj.paper_bridge()
SPEED = 300 / 3.6
DT = 1e-4
ACT = vj.Actuator(force_limit=3e3, tau=5e-3, period=1e-3, rate_limit=2e5, order=2, bump_stop=vj.BumpStop(0.03))
RUN = vj.Run(dt=DT, approach=20.0, duration=0.4)
QUIET_Q = vj.Sensors(accelerometer=dataclasses.replace(vj.sensors.ACCELEROMETER, quantum=0.0),
                     deflection=dataclasses.replace(vj.sensors.DEFLECTION, quantum=0.0))


@pytest.fixture(scope="module")
def tracks():
    return [vj.irregularity.sample("german", seed=s, level="low", n_components=64) for s in (1, 2)]


def test_observer_gain_is_tuned_relative_to_its_start():
    ctrl = lqg.lqg(BOGIE, SPEED, ACT, vj.Sensors(), DT)
    space = tuning.gain_space(ctrl, 2)
    K = np.asarray(ctrl.K)
    assert space.size == np.count_nonzero(K) == 16  # the bias columns stay zero
    np.testing.assert_allclose(space.coordinates(ctrl), 0.0, atol=1e-15)
    theta = np.linspace(-0.5, 0.5, space.size)
    moved = space.controller(ctrl, jnp.asarray(theta))
    np.testing.assert_allclose(space.coordinates(moved), theta, rtol=1e-12, atol=1e-15)
    assert np.all(np.asarray(moved.K)[K == 0] == 0)
    with pytest.raises(ValueError, match="'K' only"):
        tuning.gain_space(ctrl, 2, tuning.Gains(names=("A",)))
    # the start is not static: designs of other weights are one compiled problem, each relative to its own K
    other = lqg.lqg(BOGIE, SPEED, ACT, vj.Sensors(), DT, lqg.Weights(force=4000.0))
    a, b = (prepare(BOGIE, BRIDGE, c, speeds=SPEED, run=RUN) for c in (ctrl, other))
    assert a.structure == b.structure and hash(a.structure) == hash(b.structure) and a.space != b.space
    for prep, c in ((a, ctrl), (b, other)):
        got = prep.structure.space.controller(prep.template, jnp.asarray(theta)).K
        np.testing.assert_array_equal(got, tuning.gain_space(c, 2).controller(c, jnp.asarray(theta)).K)


def test_the_tuner_keeps_every_actuator_limit(tracks):
    prep = prepare(BOGIE, BRIDGE, vj.Skyhook(2e4, ACT, sensors=vj.Sensors()), speeds=SPEED, run=RUN, tracks=tracks)
    a = prep.template.actuator
    assert (a.rate_limit, a.order, a.bump_stop.clearance, a.period) == (2e5, 2, 0.03, 1e-3)
    s = prep.settings.to_json()
    assert s["rate_limit_N_s"] == 2e5 and s["lag_order"] == 2 and s["bump_stop"]["clearance_m"] == 0.03
    assert s["sensors"]["sample_rate_hz"] == 1000.0
    plain = prepare(BOGIE, BRIDGE, vj.paper_pid(vj.Actuator(force_limit=1e3)), speeds=SPEED, run=RUN)
    assert not {"rate_limit_N_s", "lag_order", "bump_stop", "sensors", "n_seeds"} & set(plain.settings.to_json())


def test_noise_seeds_are_an_entry_axis_equal_to_simulate(tracks):
    sky = vj.Skyhook(2e4, ACT, sensors=vj.Sensors())
    prep = prepare(BOGIE, BRIDGE, sky, speeds=SPEED, run=RUN, tracks=tracks[:1], seeds=[3, 9],
                   objective="rms_body_acc_wk")
    m = metrics_at(prep, prep.space.coordinates(prep.template))
    assert [r["seed"] for r in m["entries"]] == [3, 9] and prep.settings.n_seeds == 2
    for row in m["entries"]:
        c = vj.noise_seeds(sky, [row["seed"]])[0]
        window = prep.entries[0].window
        traj = vj.simulate(BOGIE, BRIDGE, c, speed=SPEED, run=RUN, track=tracks[0])
        assert row["objective"] == pytest.approx(vj.summary(traj, window)["rms_body_acc_wk"], rel=1e-9)
    assert m["entries"][0]["objective"] != m["entries"][1]["objective"]


def test_holdout_is_measured_not_tuned(tracks):
    sky = vj.Skyhook(2e4, ACT, sensors=vj.Sensors())
    held = tuning.Holdout(speeds=[280 / 3.6], tracks=tracks[1:], seeds=[11])
    r = tuning.tune(BOGIE, BRIDGE, sky, speeds=[SPEED], run=RUN, objective="rms_body_acc_wk", tracks=tracks[:1],
                    seeds=[0], validation=held, optimizer=tuning.Optimizer(max_steps=2))
    g = r.generalisation()
    assert g["training"] == r.metrics["after"]["cost"] and g["gap"] == pytest.approx(g["validation"] / g["training"] - 1)
    rows = r.metrics["validation"]["after"]["entries"]
    assert [(round(x["speed_kmh"]), x["seed"]) for x in rows] == [(280, 11)]
    # the validation cost is that of the tuned controller on the held-out crossing
    traj = vj.simulate(BOGIE, BRIDGE, vj.noise_seeds(r.controller, [11])[0], speed=280 / 3.6, run=RUN, track=tracks[1])
    window = vj.window_interval(RUN.window, BOGIE, BRIDGE, 280 / 3.6, RUN.approach)
    assert g["validation"] == pytest.approx(vj.summary(traj, window)["rms_body_acc_wk"], rel=1e-9)
    assert r.to_json()["metrics"]["validation"]["after"]["cost"] == g["validation"]
    no_holdout = tuning.tune(BOGIE, BRIDGE, sky, speeds=[SPEED], run=RUN, optimizer=tuning.Optimizer(max_steps=1))
    assert no_holdout.generalisation() is None
    # tuning.evaluate measures a controller as the tuning measured its start, by that tuning's compiled report
    # program: the start's reports to the last bit, and another gain's with nothing lowered
    lowered = []

    def listener(event, seconds, fun_name="", **_):
        if event.endswith("to_mlir_module_duration") and "entry_values" in fun_name:
            lowered.append(fun_name)

    kw = dict(speeds=[SPEED], run=RUN, objective="rms_body_acc_wk", tracks=tracks[:1], seeds=[0], validation=held,
              optimizer=tuning.Optimizer(max_steps=2))
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        start = tuning.evaluate(BOGIE, BRIDGE, sky, **kw)
        other = tuning.evaluate(BOGIE, BRIDGE, vj.Skyhook(3e4, ACT, sensors=vj.Sensors()), **kw)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert lowered == []
    assert start == {"training": r.metrics["before"], "validation": r.metrics["validation"]["before"]}
    assert other["training"]["cost"] != start["training"]["cost"] and set(other) == {"training", "validation"}


def test_training_and_held_out_reports_come_from_one_program(tracks):
    # The held-out set (other speed, track, seed and ±10 % body mass) is stacked after the training set into one
    # problem: one program is lowered for both reports, and every entry's figures are those its own set's
    # problem gives (each keeps its own rail table; 1e-9: the entries run in other batches, and the sensors'
    # quantisation turns a last-bit difference into a quantum).
    sky = vj.Skyhook(2e4, ACT, sensors=vj.Sensors())
    kw = dict(run=RUN, objective="rms_body_acc_wk", constraints={"max_stroke": 0.03})
    train = prepare(BOGIE, BRIDGE, sky, speeds=[SPEED], tracks=tracks[:1], seeds=[0], **kw)
    held = prepare(BOGIE, BRIDGE, sky, speeds=[280 / 3.6], tracks=tracks[1:], seeds=[11, 12],
                   scenarios=tuning.scenario_grid(BOGIE, BRIDGE, body_mass=0.1), **kw)
    assert np.shape(train.entries[0].track.values) != np.shape(held.entries[0].track.values)
    lowered = []

    def listener(event, seconds, fun_name="", **_):
        if event.endswith("to_mlir_module_duration") and "entry_values" in fun_name:
            lowered.append(fun_name)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        measure = memoised(train, held)
        theta = train.space.coordinates(train.template) + 0.1
        both = measure(theta), measure(theta, True)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert len(lowered) == 1 and union(train, held) is not None
    for got, prep in zip(both, (train, held)):
        alone = metrics_at(prep, theta)
        assert len(got["entries"]) == len(alone["entries"]) == len(prep.entries)
        assert got["cost"] == pytest.approx(alone["cost"], rel=1e-9)
        for a, b in zip(got["entries"], alone["entries"]):
            assert a.keys() == b.keys() and a["seed"] == b["seed"] and a["scenario"] == b["scenario"]
            for k in ("objective", "max_stroke", "rms_force", "max_wheel_unloading"):
                assert a[k] == pytest.approx(b[k], rel=1e-9)
    # sets that cannot be stacked (rough track on one, smooth on the other) are measured apart
    assert union(train, prepare(BOGIE, BRIDGE, sky, speeds=[280 / 3.6], seeds=[11], **kw)) is None


@pytest.mark.parametrize("kwargs, needle", [
    (dict(seeds=[0, 1]), "has no sensors"),
    (dict(seeds=[-1]), "seeds must be"),
    (dict(validation="held-out"), "tuning.Holdout"),
    (dict(validation=tuning.Holdout(speeds=[-3.0])), "validation: speeds"),
])
def test_bad_protocol_input_is_refused(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        tuning.tune(BOGIE, BRIDGE, vj.paper_pid(vj.Actuator(force_limit=1e3)), speeds=SPEED, run=RUN, **kwargs)


def test_cost_gradient_through_observer_and_sensors_is_central_differences(tracks):
    # The tuner's log-cost of the LQG controller (noise, bias, filter, delay; quantisation off, see
    # test_sensors) w.r.t. the 16 relative coordinates of K, by forward mode, against central differences,
    # h = 1e-4 (relative change of each entry): truncation ~h² ≈ 1e-8 and the cost's rounding (~1e-13 after
    # 4000 steps of a loop with an observer) over h ≈ 1e-9 (measured: 3e-8 at h = 1e-4, 4e-6 at 1e-6, where
    # rounding dominates), so 1e-6.  The actuator's second-order lag is on, its rate limit and bump stop
    # off: their kinks (a clip switching at some step) do not belong in a smoothness check.
    smooth = vj.Actuator(force_limit=3e3, tau=5e-3, period=1e-3, order=2)
    ctrl = lqg.lqg(BOGIE, SPEED, smooth, QUIET_Q, DT)
    prep = prepare(BOGIE, BRIDGE, ctrl, speeds=SPEED, run=RUN, tracks=tracks[:1], objective="rms_body_acc_wk")
    f = jax.jit(lambda th: problem.cost(th, prep.data, prep.structure))
    theta = jnp.zeros(prep.space.size)
    grad = np.asarray(jax.jacfwd(f)(theta))
    h = 1e-4
    fd = np.array([(f(theta.at[i].set(h)) - f(theta.at[i].set(-h))) / (2 * h) for i in range(0, 16, 3)])
    np.testing.assert_allclose(grad[::3], fd, rtol=1e-6, atol=1e-9 * np.max(np.abs(fd)))
