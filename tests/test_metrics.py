"""The metrics, defined once (vbi_jax.metrics), and the rollout's reducers: the in-loop reduction equals the
metric's definition on the recorded history, chunk by chunk, under vmap, and beside the history."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vbi_jax as vj
from vbi_jax import comfort
from vbi_jax.metrics import KINDS, METRICS, PEAKS, SIGNALS, SUMMARY, masked_sum_squares, pooled

SPEED = 300 / 3.6
COMFORT = ("rms_body_acc_wk", "rms_body_acc_wb", "sperling_wz", "en12299_nz", "rms_car_acc_wk")


def test_the_catalogue_is_consistent():
    assert all(m.kind in KINDS and m.signal in SIGNALS for m in METRICS.values())
    assert all(m.weighting in (None,) + comfort.NAMES for m in METRICS.values())
    assert set(PEAKS) == {n for n, m in METRICS.items() if m.kind == "peak"} and all(n.startswith("max_") for n in PEAKS)
    assert "force_excess" not in SUMMARY and set(SUMMARY) | {"force_excess"} == set(METRICS)


@pytest.fixture(scope="module")
def crossing():
    # a car with PID on its primaries behind a limiting actuator: every signal has several columns
    car = vj.zeng2014_trailer_car()
    # and a bump stop close enough to be hit
    pid = vj.PID(2e5, 1e4, 5e4, vj.Actuator(force_limit=30.0, tau=2e-3,
                                            bump_stop=vj.BumpStop(clearance=1e-4, stiffness=1e6, damping=1e3)))
    return vj.plan(car, vj.zeng2014_bridge(0.01), pid, speed=70.0, run=vj.Run(dt=2e-4, duration=0.9))


@pytest.fixture(scope="module")
def history(crossing):
    return vj.rollout(crossing, vj.History())


def _defined(traj, window, actuator):
    """Each metric from its definition, on the recorded history (numpy)."""
    t = np.asarray(traj.t)
    sel = (t >= window[0]) & (t <= window[1])
    dt = float(t[1] - t[0])

    def rms(x):
        return np.sqrt(np.mean(np.asarray(x)[sel] ** 2, axis=0))

    def peak(x):
        return np.max(np.abs(np.asarray(x)[sel]), axis=0)

    deck = np.max(np.abs(np.asarray(traj.deck_acceleration(np.asarray(vj.metrics.DECK_POINTS) * float(traj.bridge.L)))),
                  axis=1)
    stroke = np.concatenate([traj.primary_deflection, traj.secondary_deflection], axis=1)
    limit = np.inf if actuator.force_limit is None else actuator.force_limit
    excess = np.maximum(np.abs(np.asarray(traj.raw_demand)) - limit, 0) / limit
    wb = rms(comfort.weight(traj.body_acc, dt, "Wb"))
    dq = np.asarray(traj.wheel_load_ratio)
    power = np.asarray(traj.actuator_power)
    stop = actuator.bump_stop
    contact = np.zeros_like(power) if stop is None else (np.abs(np.asarray(traj.actuator_stroke)) > stop.clearance)
    return {"max_bump_force": peak(traj.bump_force), "bump_contact_time": np.sum(contact[sel], axis=0) * dt,"max_wheel_load": peak(dq), "max_wheel_unloading": np.max(np.maximum(-dq[sel], 0), axis=0),
            "max_power": peak(power), "mean_power": np.mean(np.maximum(power[sel], 0), axis=0), "rms_stroke": rms(stroke),
            "max_body_disp": peak(traj.body_disp), "max_body_acc": peak(traj.body_acc), "max_midspan": peak(traj.midspan),
            "max_force": peak(traj.force), "max_car_acc": peak(traj.car_acc), "max_deck_acc": peak(deck),
            "max_stroke": peak(stroke), "rms_body_disp": rms(traj.body_disp), "rms_body_acc": rms(traj.body_acc),
            "rms_body_acc_wk": rms(comfort.weight(traj.body_acc, dt, "Wk")), "rms_body_acc_wb": wb,
            "sperling_wz": comfort.sperling_from_rms(rms(comfort.weight(traj.body_acc, dt, "Wz"))),
            "en12299_nz": 6 * wb, "rms_force": rms(traj.force), "rms_car_acc": rms(traj.car_acc),
            "rms_car_acc_wk": rms(comfort.weight(traj.car_acc, dt, "Wk")),
            "force_excess": np.mean(excess[sel] ** 2, axis=0)}


@pytest.mark.parametrize("chunk", [None, 700])
def test_in_loop_metrics_are_their_definitions(crossing, history, chunk):
    # chunk=700: the 4500 steps in 7 chunks, the filters' state and the running sums carried across them
    window = (0.1, 0.8)
    got = vj.rollout(crossing, vj.Metrics(window=window, names=tuple(METRICS)), vj.Executor(block=1, chunk=chunk))
    want = _defined(history, window, crossing.controller.actuator)
    for name, value in want.items():
        rel = 1e-8 if name in COMFORT else 1e-10
        np.testing.assert_allclose(np.asarray(got[name]), value, rtol=rel, atol=1e-300, err_msg=name)
    assert float(np.asarray(got["force_excess"]).max()) > 0  # the limit is reached
    assert 0 < float(np.asarray(got["bump_contact_time"]).max()) < 0.7  # and the stop, part of the time
    t = np.asarray(history.t)
    for name in PEAKS:  # the instant of each peak is a sample inside the window, where the peak is
        assert np.all((np.asarray(got[f"t_{name}"]) >= window[0]) & (np.asarray(got[f"t_{name}"]) <= window[1])), name
    np.testing.assert_allclose(got["rms_window"], window)
    assert int(got["status"]) == 0 and int(got["failed_step"]) == -1
    assert t.shape == (4500,)


def test_summary_is_the_metrics_reducer_over_the_history(history):
    s = vj.summary(history, (0.1, 0.8))
    want = _defined(history, (0.1, 0.8), vj.Actuator())
    assert set(s) == set(SUMMARY) | {f"t_{n}" for n in PEAKS} | {"rms_window"}
    for name in SUMMARY:
        # the comfort filters' poles sit 2.5e-4 from z = 1: they amplify the rounding of one compiled
        # program against another (summary's against the reducer's) to ~1e-12
        rtol = 1e-10 if METRICS[name].weighting else 1e-12
        np.testing.assert_allclose(np.asarray(s[name]), want[name], rtol=rtol, atol=1e-300, err_msg=name)


def test_pooled_views_are_one_number_per_metric(crossing):
    m = vj.rollout(crossing, vj.Metrics(names=("max_force", "rms_force", "force_excess", "sperling_wz")))
    assert float(pooled("max_force", m["max_force"])) == pytest.approx(float(np.max(m["max_force"])))
    assert float(pooled("rms_force", m["rms_force"])) == pytest.approx(float(np.sqrt(np.mean(m["rms_force"] ** 2))))
    assert float(pooled("force_excess", m["force_excess"])) == pytest.approx(float(np.mean(m["force_excess"])))
    assert pooled("sperling_wz", m["sperling_wz"]).shape == ()


def test_both_gives_the_history_and_its_metrics(crossing, history):
    metrics, traj = vj.rollout(crossing, vj.Both(vj.Metrics(names=("max_body_acc",)), vj.History()))
    np.testing.assert_array_equal(np.asarray(traj.body_acc), np.asarray(history.body_acc))
    assert float(metrics["max_body_acc"]) == pytest.approx(float(np.max(np.abs(history.body_acc))), rel=1e-14)


def test_a_batch_of_windows_vmaps_with_the_reducer(crossing, history):
    windows = jnp.asarray([[0.0, 0.3], [0.3, 0.6], [0.6, 0.9]])
    names = ("rms_body_acc", "max_midspan")
    got = jax.vmap(lambda w: vj.rollout(crossing, vj.Metrics(window=w, names=names)))(windows)
    for i, w in enumerate(np.asarray(windows)):
        s = vj.summary(history, tuple(w))
        assert float(got["rms_body_acc"][i]) == pytest.approx(s["rms_body_acc"], rel=1e-10)
        assert float(got["max_midspan"][i]) == pytest.approx(s["max_midspan"], rel=1e-12)


def test_a_non_finite_sample_outside_the_window_does_not_reach_the_sums():
    values = jnp.asarray([1.0, 2.0, jnp.nan, jnp.inf])
    assert float(masked_sum_squares(values, jnp.asarray([True, True, False, False]))) == 5.0


def test_a_vehicle_without_a_body_has_no_stroke():
    crossing = vj.plan(vj.moving_force(1e5), vj.paper_bridge(), speed=SPEED, run=vj.Run(duration=0.5))
    m = vj.rollout(crossing, vj.Metrics(names=("max_stroke", "max_midspan")))
    assert float(np.max(m["max_stroke"])) == 0.0 and float(m["max_midspan"]) > 0


def _away_from_the_supports(traj, dt_steps=2):
    """Samples whose neighbours see no axle cross a support (the wheel's path has a kink there)."""
    x, L = np.asarray(traj.axle_position), float(traj.bridge.L)
    inside = (x >= 0) & (x <= L)
    change = np.any(inside[1:] != inside[:-1], axis=1)
    bad = np.zeros(x.shape[0], bool)
    for k in np.flatnonzero(change):
        bad[max(0, k - dt_steps):k + dt_steps + 2] = True
    return ~bad


@pytest.mark.parametrize("actuation", ["primary", "secondary"])
def test_actuator_power_is_force_times_the_stroke_rate(actuation):
    # P_j = U_j · d(stroke_j)/dt: the stroke's rate from a fourth-order central difference of the recorded
    # deflections (error ~(ω dt)⁴/30: 3e-7 of a 100 Hz wheel-hop component at dt = 1e-4 s; the tolerance,
    # 1e-5 of the peak power, leaves room for the RK4 samples' own error), away from the samples where an
    # axle crosses a support (the wheel's path has a kink there, so the difference is not a derivative)
    car = vj.zeng2014_trailer_car(actuation)
    pid = vj.PID(2e5, 1e4, 5e4, vj.Actuator(force_limit=500.0, tau=2e-3))
    rough = vj.irregularity.sine(1e-3, 5.0)
    tr = vj.simulate(car, vj.zeng2014_bridge(0.01), pid, speed=70.0, run=vj.Run(dt=1e-4, duration=0.9), track=rough)
    dt = 1e-4
    d = np.asarray(tr.primary_deflection if actuation == "primary" else tr.secondary_deflection)
    rate = (d[:-4] - 8 * d[1:-3] + 8 * d[3:-1] - d[4:]) / (12 * dt)
    power = np.asarray(tr.actuator_power)[2:-2]
    keep = _away_from_the_supports(tr, 3)[2:-2]
    scale = np.max(np.abs(power))
    assert scale > 0.1  # the actuators work [W]
    np.testing.assert_allclose(power[keep], np.asarray(tr.force)[2:-2][keep] * rate[keep], rtol=0, atol=1e-5 * scale)
    assert float(np.max(np.abs(vj.simulate(car, vj.zeng2014_bridge(0.01), speed=70.0,
                                           run=vj.Run(dt=1e-4, duration=0.3)).actuator_power))) == 0.0  # passive


def test_the_wheel_loads_obey_the_vehicles_momentum_balance():
    # Σ_j (R_j − P_j) = Σ_bodies m r̈ (bounce) + Σ_j m_w z̈_j: Newton's second law for the whole vehicle,
    # vertical, with the static loads carrying its weight (P = R/(1 + ΔQ/Q) must be constant).  Rounding only.
    v = vj.paper_bogie()
    tr = vj.simulate(v, vj.paper_bridge(), vj.paper_pid(actuator=vj.Actuator(force_limit=1e3, tau=5e-3)),
                     speed=SPEED, track=vj.irregularity.sine(5e-4, 3.0))
    R, ratio = np.asarray(tr.contact_force), np.asarray(tr.wheel_load_ratio)
    P = R / (1 + ratio)
    np.testing.assert_allclose(P, np.broadcast_to(P[0], P.shape), rtol=1e-12)
    assert float(np.sum(P[0])) == pytest.approx((v.body_mass + float(np.sum(v.wheel_mass))) * 9.81, rel=1e-12)
    lhs = np.sum(R - P, axis=1)
    rhs = v.body_mass * np.asarray(tr.body_acc) + np.sum(np.asarray(v.wheel_mass) * np.asarray(tr.wheel_acc), axis=1)
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-10 * np.max(np.abs(lhs)))
    s = vj.summary(tr)
    assert max(s["max_wheel_unloading"]) <= max(s["max_wheel_load"]) and max(s["max_wheel_unloading"]) > 0


@pytest.mark.parametrize("make, match", [
    (lambda: vj.Metrics(names=("max_speed",)), "metric names must be among"),
    (lambda: vj.Metrics(names="rms_body_acc"), "Metrics.names must be a sequence"),
    (lambda: vj.Metrics(window="crossing"), "Metrics.window is an interval"),
    (lambda: vj.Executor(block=0), r"Executor.block must be an integer in \[1, 64\]"),
    (lambda: vj.Executor(unroll=0), r"Executor.unroll must be an integer in \[1, 1024\]"),
    (lambda: vj.Executor(chunk=0), "Executor.chunk must be an integer"),
    (lambda: vj.Executor(remat="yes"), "Executor.remat must be True or False"),
])
def test_bad_reducers_and_executors_are_refused_by_name(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_a_list_of_names_is_a_hashable_choice(crossing):
    m = vj.rollout(crossing, vj.Metrics(names=["max_body_acc"]))
    assert set(m) == {"max_body_acc", "t_max_body_acc", "rms_window", "status", "failed_step"}
