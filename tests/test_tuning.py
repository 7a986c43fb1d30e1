"""tuning/: objectives' gradients, the evidence the issue asks for, safeguards and bad input."""

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tuning
import vbi_jax as vj
from tuning import loop, objectives, optimize, problem
from tuning.tuner import prepare
from vbi_jax import irregularity as ir

SPEED = 300 / 3.6
BOGIE, BRIDGE = vj.paper_bogie(), vj.paper_bridge()


def limited(controller, force_limit, tau=0.0, period=None):
    """``controller`` behind an actuator of that limit, lag and period."""
    return dataclasses.replace(controller, actuator=vj.Actuator(force_limit, tau, period))


def steps(n, **kw):
    return tuning.Optimizer(max_steps=n, **kw)


def central_fd(f, x, h):
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h))
    return np.stack(cols, axis=-1)


def _terms_fn(controller, names, force_limit=None, duration=0.3):
    """θ (log gains) -> vector of the named terms (and force_excess) on a 0.3 s crossing."""
    prep = prepare(BOGIE, BRIDGE, limited(controller, force_limit or 1e6), speeds=SPEED,
                   run=vj.Run(duration=duration))
    space, data, structure = prep.space, prep.data, prep.structure

    def f(theta):
        _, excess, terms = problem.entry_values(theta, data, structure, names)
        return jnp.concatenate([excess] + [terms[n] for n in names])

    return jax.jit(f), space.coordinates(prep.template)


def test_every_objective_gradient_matches_central_differences():
    # Tolerance 1e-6 relative (float64): central differences with h = 1e-5 in log-gain units have
    # truncation error ~h²·f''' ≈ 1e-10 and rounding error ~eps/h ≈ 1e-11 relative.
    names = tuple(objectives.TERMS)
    f, theta = _terms_fn(vj.paper_pid(), names)
    jac = np.asarray(jax.jacrev(f)(jnp.asarray(theta)))
    fd = central_fd(f, theta, 1e-5)
    for row, name in enumerate(("force_excess",) + names):
        if name in ("force_excess", "max_bump_force", "bump_contact_time"):
            # the limit (1 MN) is never reached, and there is no bump stop
            assert np.all(jac[row] == 0) and np.all(fd[row] == 0)
            continue
        err = np.linalg.norm(jac[row] - fd[row]) / np.linalg.norm(fd[row])
        assert err < 1e-6, (name, jac[row], fd[row], err)


def test_force_excess_penalty_gradient_matches_central_differences():
    # Skyhook (no integrator state, so no anti-windup switching) saturating at 40 N.
    f, theta = _terms_fn(vj.Skyhook(c_sky=3e4), ("rms_body_acc",), force_limit=40.0)
    jac = np.asarray(jax.jacrev(f)(jnp.asarray(theta)))
    fd = central_fd(f, theta, 1e-5)
    assert fd[0, 0] > 0  # the demand does exceed the limit
    np.testing.assert_allclose(jac, fd, rtol=1e-6)


@pytest.mark.parametrize("reduction", ["mean", "softmax"])
def test_reduced_log_cost_gradient_over_speeds_matches_central_differences(reduction):
    # SMC with a tanh boundary: all three of α, k, φ, over two speeds (one vmapped group).
    prep = prepare(BOGIE, BRIDGE, limited(vj.paper_smc(boundary="tanh", phi=0.02), 1e6), speeds=[250 / 3.6, SPEED],
                   run=vj.Run(duration=0.25), objective=tuning.parse("rms_body_acc", reduction=reduction, penalty=0.5))
    assert prep.structure.batched and prep.settings.groups == 1

    def f(theta):
        return problem.cost(theta, prep.data, prep.structure)

    theta = prep.space.coordinates(prep.template)
    g = np.asarray(jax.jit(jax.grad(f))(jnp.asarray(theta)))
    fd = central_fd(jax.jit(f), theta, 1e-5)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max())


@pytest.fixture(scope="module")
def paper_pid_run():
    return vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=SPEED)


def rms_acc(traj):
    return float(jnp.sqrt(jnp.mean(traj.body_acc**2)))


def test_tuned_pid_beats_paper_gains_at_their_own_peak_force(paper_pid_run):
    limit = float(jnp.abs(paper_pid_run.force).max())  # the paper's gains, measured here: ~343 N
    result = tuning.tune(BOGIE, BRIDGE, limited(vj.paper_pid(), limit), speeds=SPEED)
    tuned = vj.simulate(BOGIE, BRIDGE, result.controller, speed=SPEED)
    paper, after = rms_acc(paper_pid_run), rms_acc(tuned)
    print(f"limit {limit:.1f} N: RMS body acceleration {paper:.5f} -> {after:.5f} m/s² "
          f"({100 * (1 - after / paper):.1f} % lower), {result.evaluations} evaluations, {result.gains()}")
    assert after <= 0.85 * paper
    assert float(jnp.abs(tuned.force).max()) <= limit * (1 + 1e-12)
    # The result's own metrics are the simulator's (same samples, same window).
    assert result.metrics["after"]["mean"]["rms_body_acc"] == pytest.approx(after, rel=1e-10)
    start = vj.simulate(BOGIE, BRIDGE, result.start, speed=SPEED)
    assert result.metrics["before"]["mean"]["rms_body_acc"] == pytest.approx(rms_acc(start), rel=1e-10)
    # The paper's gains with the limit at their own peak: the same run but for the anti-windup
    # freezing the integral at the one sample where |U| reaches the limit.
    assert rms_acc(start) == pytest.approx(paper, rel=1e-4)
    assert result.status == "converged"
    hist = result.history["cost"]
    assert np.all(np.diff(hist) <= 1e-15 * hist[0])  # L-BFGS steps are only accepted downhill
    json.dumps(result.to_json(), allow_nan=False)


# With a 1 kN limit, tuned PID reaches >= 80 % lower RMS body acceleration than the paper's PID: that
# evidence is the README's tuning example, run and checked by tests/test_docs.py (the same tuning run).


def test_step_compiles_once_across_iterations_and_force_limits():
    kw = dict(speeds=SPEED, run=vj.Run(duration=0.2))
    tuning.tune(BOGIE, BRIDGE, limited(vj.paper_pid(), 500.0), optimizer=steps(2, rtol=0.0), **kw)
    before = optimize.compiled_step._cache_size()
    r = tuning.tune(BOGIE, BRIDGE, limited(vj.paper_pid(), 800.0), optimizer=steps(4, rtol=0.0), **kw)
    assert len(r.history["cost"]) >= 3
    assert optimize.compiled_step._cache_size() == before


def test_the_lbfgs_step_calls_the_cost_back_instead_of_holding_the_rollout():
    # The zoom line search evaluates its value function in both branches of a cond: traced into the
    # step, the rollout was compiled twice.  The step's program now holds the line search alone and
    # calls back the evaluation, compiled once by itself; its value and gradient are the cost's (its
    # reverse-mode gradient traced inline; forward and reverse agree to rounding), one by one and vmapped.
    prep = prepare(BOGIE, BRIDGE, limited(vj.paper_pid(), 1000.0), speeds=SPEED, run=vj.Run(duration=0.2))
    theta = jnp.asarray(prep.space.coordinates(prep.template))
    state = optimize.init_state(prep.method, theta)
    text = optimize.compiled_step.lower(state, prep.data, jnp.asarray(True), structure=prep.structure,
                                        method=prep.method).as_text()
    assert "callback" in text and "@rollout" not in text
    f = optimize.evaluated_cost(prep.structure, "forward")
    value, grad = jax.jit(jax.value_and_grad(f))(theta, prep.data)
    direct, direct_grad = jax.jit(jax.value_and_grad(lambda th: problem.cost(th, prep.data, prep.structure)))(theta)
    np.testing.assert_allclose(value, direct, rtol=1e-12)
    np.testing.assert_allclose(grad, direct_grad, rtol=1e-9)
    thetas = jnp.stack([theta, theta + 0.1])
    data = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), prep.data)
    values, grads = jax.jit(jax.vmap(jax.value_and_grad(f)))(thetas, data)
    second, second_grad = jax.jit(jax.value_and_grad(f))(theta + 0.1, prep.data)
    np.testing.assert_allclose(values, [value, second], rtol=1e-12)
    np.testing.assert_allclose(grads, np.stack([grad, second_grad]), rtol=1e-12)


def test_robust_tuning_lowers_the_mean_cost_over_the_speed_set():
    speeds = np.array([150.0, 250.0, 350.0]) / 3.6
    run = vj.Run(window="crossing")
    single = tuning.tune(BOGIE, BRIDGE, limited(vj.paper_pid(), 306.0), speeds=SPEED, run=run)
    robust = tuning.tune(BOGIE, BRIDGE, single.controller, speeds=speeds, run=run)
    before, after = robust.metrics["before"]["cost"], robust.metrics["after"]["cost"]
    per_speed = [(round(a["speed_kmh"]), a["objective"], b["objective"])
                 for a, b in zip(robust.metrics["before"]["entries"], robust.metrics["after"]["entries"])]
    print(f"mean RMS acceleration over {speeds * 3.6} km/h: single-speed gains {before:.5f}, robust "
          f"{after:.5f} m/s² ({100 * (1 - after / before):.1f} % lower); per speed {per_speed}")
    assert after < before * (1 - 1e-3)
    assert len(robust.metrics["after"]["entries"]) == 3


def test_destabilising_start_ends_finite():
    # Kd = 1e9 N·s/m sampled every 0.1 ms: the discrete loop gain per step is ~60, the rollout
    # overflows.  The start is backed off, the run ends with finite gains and cost.
    start = vj.PID(11989.0, 42264.0, 1e9)
    raw = vj.simulate(BOGIE, BRIDGE, start, speed=SPEED, run=vj.Run(duration=0.3))
    assert not np.isfinite(np.asarray(raw.body_acc)).all()
    r = tuning.tune(BOGIE, BRIDGE, limited(start, math.inf), speeds=SPEED, run=vj.Run(duration=0.3),
                    optimizer=steps(8))
    assert r.backoffs > 0
    assert all(np.isfinite(v) for v in r.gains().values())
    assert np.isfinite(r.metrics["after"]["cost"]) and np.isfinite(r.history["cost"]).all()
    assert r.controller.actuator.force_limit == math.inf and r.settings.to_json()["force_limit_N"] is None


def test_adam_rejects_non_finite_steps_and_shrinks():
    # A learning rate of 20 (a factor e²⁰ per step in the gains) drives the loop unstable: such
    # steps are rejected, the step multiplier halves, the result stays finite.
    r = tuning.tune(BOGIE, BRIDGE, limited(vj.paper_pid(), math.inf), speeds=SPEED, run=vj.Run(duration=0.2),
                    optimizer=tuning.Optimizer("adam", max_steps=6, rtol=0.0, learning_rate=20.0))
    assert not r.history["accepted"].all()
    assert np.isfinite(r.history["cost"]).all()
    assert r.metrics["after"]["cost"] <= r.metrics["before"]["cost"]


def test_lbfgs_stops_at_a_rejected_step_from_a_fresh_state_which_would_repeat_exactly():
    # Coarse accelerometer steps (5 mm/s²) make the cost piecewise constant at small scales, so line
    # searches fail.  A rejection resets L-BFGS's memory; the next step searches along the gradient, and
    # when that is rejected too the loop stops: a third step from the same point would repeat the second
    # to the last bit (checked with the compiled step itself), so it would only spend evaluations.
    sensors = vj.Sensors(accelerometer=vj.sensors.Channel(quantum=0.005), deflection=vj.sensors.Channel())
    controller = vj.Skyhook(2e4, vj.Actuator(force_limit=1000.0), sensors=sensors)
    run, opt = vj.Run(duration=0.3, dt=2e-4), tuning.Optimizer(max_steps=30, rtol=0.0)
    r = tuning.tune(BOGIE, BRIDGE, controller, speeds=SPEED, run=run, optimizer=opt)
    accepted = r.history["accepted"]
    assert r.status == "converged" and len(accepted) < opt.max_steps + 1
    assert not accepted[-1] and not accepted[-2]
    assert all(a or b for a, b in zip(accepted[1:-2], accepted[2:-1]))  # never two rejections before the end
    prep = prepare(BOGIE, BRIDGE, controller, speeds=SPEED, run=run, optimizer=opt)
    state = optimize.init_state(prep.method, jnp.asarray(prep.space.coordinates(prep.template)))

    def step(s):
        return optimize.compiled_step(optimize.strong(s), prep.data, jnp.asarray(True), structure=prep.structure,
                                      method=prep.method)

    states = [step(state)._replace(opt_state=state.opt_state)]  # the start evaluated, a fresh optimiser state
    for _ in range(len(accepted) - 1):  # the loop's iterations again, to its last (the second rejection)
        states.append(step(states[-1]))
    assert [bool(s.accepted) for s in states[1:]] == list(accepted[1:])
    third = step(states[-1])
    for a, b in zip(jax.tree_util.tree_leaves(states[-1]._replace(evaluations=0)),
                    jax.tree_util.tree_leaves(third._replace(evaluations=0))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    spent = [int(b.evaluations - a.evaluations) for a, b in zip(states[-2:], [states[-1], third])]
    assert spent[0] == spent[1] > 1


def test_gradient_norms_stay_finite_where_the_entries_are_past_the_square_roots_overflow():
    # a step into a destabilised loop gives entries past 1e154, whose squares overflow; the norm is finite
    g = np.array([[3.0, 4.0], [3e200, -4e200], [np.inf, 1.0], [np.nan, 1.0], [0.0, 0.0], [1e-300, 0.0]])
    with np.errstate(all="raise"):
        got = loop.grad_norms(g)
    np.testing.assert_allclose(got[[0, 1, 5]], [5.0, 5e200, 1e-300], rtol=1e-15)
    assert np.isposinf(got[2]) and np.isnan(got[3]) and got[4] == 0.0
    rows = np.random.default_rng(0).normal(size=(5, 7))
    np.testing.assert_array_equal(loop.grad_norms(rows), np.linalg.norm(rows, axis=-1))  # the published histories'


def test_adam_lowers_the_cost():
    r = tuning.tune(BOGIE, BRIDGE, limited(vj.Skyhook(c_sky=5000.0), 500.0), speeds=SPEED, run=vj.Run(duration=0.4),
                    optimizer=tuning.Optimizer("adam", max_steps=15, rtol=0.0))
    assert r.metrics["after"]["cost"] < 0.9 * r.metrics["before"]["cost"]


def test_the_direction_clip_and_memory_reach_the_compiled_step():
    """``max_norm`` and ``memory`` reach the compiled L-BFGS step (a tighter clip of the first search
    direction takes the line search elsewhere), and the settings carry them only when they are not the
    defaults (so a default tuning's ``tune.json`` and checkpoint signature are unchanged)."""
    start = limited(vj.Skyhook(c_sky=5000.0), 500.0)
    args = dict(speeds=SPEED, run=vj.Run(duration=0.4))
    held_opt = steps(1, max_norm=1e-3, memory=3)
    method = prepare(BOGIE, BRIDGE, start, optimizer=held_opt, **args).method
    assert (method.max_norm, method.memory) == (1e-3, 3)
    free = tuning.tune(BOGIE, BRIDGE, start, optimizer=steps(1), **args)
    held = tuning.tune(BOGIE, BRIDGE, start, optimizer=held_opt, **args)
    first = lambda r: float(np.ravel(r.history["gains"]["c_sky"])[1])
    assert first(held) != first(free)
    assert {"lbfgs_memory", "max_norm"}.isdisjoint(free.settings.to_json())
    assert held.settings.to_json()["lbfgs_memory"] == 3 and held.settings.to_json()["max_norm"] == 1e-3


def test_bounds_and_per_actuator_gains():
    r = tuning.tune(BOGIE, BRIDGE, limited(vj.paper_pid(), 306.0), speeds=SPEED, run=vj.Run(duration=0.4),
                    gains=tuning.Gains(("kd",), {"kd": (1e4, 2.5e4)}, per_actuator=True), optimizer=steps(10))
    kd = np.asarray(r.controller.kd)
    assert kd.shape == (2,) and np.all(kd > 1e4) and np.all(kd < 2.5e4)
    assert float(r.controller.kp) == 11989.0  # not tuned, unchanged


def test_pareto_front_respects_each_limit_and_trades_force_for_comfort():
    kw = dict(speeds=SPEED, run=vj.Run(duration=0.4), optimizer=steps(6))
    seq = tuning.pareto(BOGIE, BRIDGE, vj.paper_pid(), force_limits=[100.0, 400.0], **kw)
    assert np.all(seq.max_force <= seq.force_limits * (1 + 1e-12))
    assert seq.rms_body_acc[1] < seq.rms_body_acc[0]
    vec = tuning.pareto(BOGIE, BRIDGE, vj.paper_pid(), force_limits=[100.0, 400.0], vectorize=True, **kw)
    np.testing.assert_allclose(vec.rms_body_acc, seq.rms_body_acc, rtol=1e-3)


def test_scenario_grid_perturbs_mass_and_stiffness():
    grid = tuning.scenario_grid(BOGIE, BRIDGE, body_mass=0.1, stiffness=0.1)
    assert len(grid) == 5
    masses = sorted(float(v.body_mass) for v, _ in grid)
    assert masses[0] == pytest.approx(0.9 * 3040) and masses[-1] == pytest.approx(1.1 * 3040)
    assert {round(float(b.E) / float(BRIDGE.E), 6) for _, b in grid} == {0.9, 1.0, 1.1}


def test_objective_parsing():
    obj = tuning.parse("rms_body_acc + 1e-5*rms_force")
    assert obj.terms == (("rms_body_acc", 1.0), ("rms_force", 1e-5))
    assert tuning.parse("max_force").units == "N"
    assert tuning.parse("sperling_wz").units == "-"
    with pytest.raises(ValueError, match="peak_force"):
        tuning.parse("peak_force")  # the metric's one name is max_force


@pytest.mark.parametrize("kwargs, match", [
    (dict(controller=vj.Passive()), "controller"),
    (dict(objective="comfort"), "objective term 'comfort'"),
    (dict(objective="rms_body_acc+x*rms_force"), "weight"),
    (dict(objective="force_excess"), "objective term 'force_excess'"),
    (dict(controller=limited(vj.paper_pid(), None)), "force_limit is required"),
    (dict(speeds=[]), "speeds must not be empty"),
    (dict(speeds=[80.0, 0.0]), "speeds"),
    (dict(speeds=-3.0), "speeds"),
    (dict(optimizer=steps(0)), "max_steps"),
    (dict(optimizer=tuning.Optimizer("sgd")), "Optimizer.method"),
    (dict(optimizer=tuning.Optimizer(gradient="sideways")), "Optimizer.gradient"),
    (dict(optimizer="lbfgs"), "optimizer must be a tuning.Optimizer"),
    (dict(optimizer=tuning.Optimizer(memory=0)), r"Optimizer.memory.*\[1, 1000\]"),
    (dict(optimizer=tuning.Optimizer(max_norm=0.0)), "Optimizer.max_norm"),
    (dict(objective=tuning.Objective((("rms_body_acc", 1.0),), reduction="median")), "reduction"),
    (dict(objective=tuning.Objective((("rms_body_acc", 1.0),), reduction="softmax", temperature=0.0)),
     "temperature"),
    (dict(objective=tuning.Objective((("rms_body_acc", 1.0),), penalty=-1.0)), "penalty"),
    (dict(gains=tuning.Gains(("kx",))), "kx"),
    (dict(gains=tuning.Gains(bounds={"kp": (1e5, 1e6)})), "strictly inside"),
    (dict(gains=("kp",)), "gains must be a tuning.Gains"),
    (dict(controller=limited(vj.paper_pid(), 500.0, period=1.5e-4)), "period"),
    (dict(run=vj.Run(dt=0.1)), "dt"),
    (dict(run="not a run"), "run must be a vbi_jax.Run"),
    (dict(tracks="german"), "tracks must be None"),
    (dict(tracks=[]), "tracks must be None"),
    (dict(checkpoint="file.npz"), "checkpoint must be a tuning.Checkpoint"),
    (dict(checkpoint=tuning.Checkpoint("x.npz", every=0)), "Checkpoint.every"),
])
def test_bad_input_is_refused_before_compiling(monkeypatch, kwargs, match):
    def boom(*a, **k):
        raise AssertionError("reached the optimiser")
    monkeypatch.setattr(loop, "run", boom)
    args = dict(controller=limited(vj.paper_pid(), 500.0), speeds=SPEED)
    args.update(kwargs)
    controller = args.pop("controller")
    with pytest.raises(ValueError, match=match):
        tuning.tune(BOGIE, BRIDGE, controller, **args)


@pytest.mark.parametrize("make, match", [
    (lambda: vj.Actuator(force_limit=0.0), "Actuator.force_limit"),
    (lambda: vj.Actuator(force_limit=-5.0), "Actuator.force_limit"),
    (lambda: vj.Actuator(tau=-1e-3), "Actuator.tau"),
    (lambda: vj.Run(window="after"), "Run.window"),
    (lambda: vj.Run(window=(0.5, 0.2)), "Run.window"),
    (lambda: vj.Run(dt=-1e-4), "Run.dt"),
    (lambda: vj.Run(approach=-5.0), "Run.approach"),
])
def test_bad_options_are_refused_on_construction(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_zero_gain_cannot_be_tuned_in_log_space():
    with pytest.raises(ValueError, match="must be > 0"):
        tuning.tune(BOGIE, BRIDGE, vj.PID(1e4, 0.0, 2e4, vj.Actuator(500.0)), speeds=SPEED)


def test_tuning_over_parameter_samples():
    grid = tuning.scenario_grid(BOGIE, BRIDGE, body_mass=0.1, stiffness=0.1)
    r = tuning.tune(BOGIE, BRIDGE, limited(vj.paper_pid(), 306.0), speeds=SPEED, run=vj.Run(duration=0.2),
                    optimizer=steps(2), scenarios=grid, objective=tuning.parse("rms_body_acc", reduction="softmax"))
    entries = r.metrics["after"]["entries"]
    assert sorted(e["scenario"] for e in entries) == [0, 1, 2, 3, 4]
    # The heavier body moves less under the same bridge input: the samples are really different.
    costs = {e["scenario"]: e["objective"] for e in entries}
    assert len({round(c, 12) for c in costs.values()}) == 5
    assert r.metrics["after"]["cost"] <= r.metrics["before"]["cost"]
    assert max(costs.values()) <= r.metrics["after"]["cost"] * 1.5  # a soft maximum near the worst entry


def test_a_window_past_the_record_keeps_the_simulators_record_length():
    # A (t0, t1) window with no duration runs the rollout to t1 (causality), but never past the
    # record vj.simulate would run; the crossing window stops when the last axle leaves.
    sim_steps = vj.simulate(BOGIE, BRIDGE, speed=SPEED, run=vj.Run(dt=4e-4)).t.shape[0]
    pid = limited(vj.paper_pid(), 500.0)
    long = prepare(BOGIE, BRIDGE, pid, speeds=SPEED, run=vj.Run(dt=4e-4, window=(0.1, 50.0)))
    assert [e.n_steps for e in long.order] == [sim_steps]
    crossing = prepare(BOGIE, BRIDGE, pid, speeds=SPEED, run=vj.Run(dt=4e-4, window="crossing"))
    exit_time = (float(BRIDGE.L) + float(BOGIE.spread)) / SPEED
    assert crossing.order[0].n_steps < sim_steps
    assert (crossing.order[0].n_steps - 1) * 4e-4 >= exit_time


def test_tuning_on_rough_track_averages_over_fixed_samples():
    # Each (speed, sample) is one entry: the cost is the mean over the samples (common random numbers, so
    # the cost is deterministic); the crossing window starts after the approach.
    tracks = [ir.sample("german", level="low", seed=s) for s in (11, 12)]
    run = vj.Run(dt=4e-4, approach=40.0, window="crossing")
    kw = dict(speeds=SPEED, run=run, tracks=tracks, objective="rms_body_acc_wk")
    pid = limited(vj.paper_pid(), 1000.0, tau=5e-3)
    prep = prepare(BOGIE, BRIDGE, pid, **kw)
    assert [e.track_index for e in prep.order] == [0, 1]
    assert prep.order[0].window[0] == pytest.approx(40.0 / SPEED)
    r = tuning.tune(BOGIE, BRIDGE, pid, optimizer=steps(2), **kw)
    entries = r.metrics["after"]["entries"]
    assert [e["track"] for e in entries] == [0, 1]
    assert entries[0]["objective"] != pytest.approx(entries[1]["objective"], rel=1e-3)
    assert r.metrics["after"]["cost"] < r.metrics["before"]["cost"]
    assert r.settings.n_tracks == 2 and r.settings.to_json()["approach_m"] == 40.0
    # the per-entry objective is the simulator's own number on that sample
    tr = vj.simulate(BOGIE, BRIDGE, r.start, speed=SPEED, run=vj.Run(dt=4e-4, approach=40.0), track=tracks[1])
    w = prep.order[1].window
    assert r.metrics["before"]["entries"][1]["objective"] == pytest.approx(
        float(vj.metrics.weighted_rms(tr, "Wk", w)), rel=1e-6)
