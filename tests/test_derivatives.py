"""Forward-mode gradients (vbi_jax.derivatives): the same gradient as reverse mode and as central
finite differences (float64), through the rollout, under jit, vmap and the tuner."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tuning
import vbi_jax as vj
from tuning.tuner import prepare
from vbi_jax.derivatives import FORWARD_MAX_PARAMETERS, forward_mode, value_and_grad_forward
from vbi_jax.rollout import tied

SPEED = 300 / 3.6


def rms_acc(log_gains, bridge_E):
    """RMS body acceleration over 0.6 s of the paper case (PID, 1 kN, 5 ms lag) at gains exp(log_gains)."""
    kp, ki, kd = jnp.exp(log_gains)
    b = vj.paper_bridge()
    bridge = vj.Bridge(L=b.L, E=bridge_E, I=b.I, mu=b.mu, c=b.c)
    traj = vj.simulate(vj.paper_bogie(), bridge, vj.PID(kp, ki, kd, actuator=vj.Actuator(force_limit=1e3, tau=5e-3)), speed=SPEED, run=vj.Run(duration=0.6))
    return jnp.sqrt(jnp.mean(traj.body_acc ** 2))


THETA = jnp.log(jnp.asarray([1.2e4, 4.2e4, 2.1e5]))
E0 = float(vj.paper_bridge().E)


def test_rollout_gradient_equals_reverse_mode_and_central_differences():
    value, grad = jax.jit(value_and_grad_forward(rms_acc))(THETA, E0)
    rvalue, rgrad = jax.jit(jax.value_and_grad(rms_acc))(THETA, E0)
    # One primal computation, the same arithmetic (XLA may fuse it differently beside the tangents:
    # the last bits).
    np.testing.assert_allclose(float(value), float(rvalue), rtol=1e-14)
    # Forward and reverse accumulate the same chain rule in another order: rounding only.
    np.testing.assert_allclose(grad, rgrad, rtol=1e-10, atol=1e-14 * float(jnp.max(jnp.abs(rgrad))))
    # Central differences in log gains, step 1e-5: truncation ~1e-10, round-off ~1e-16/1e-5 relative.
    h = 1e-5
    fd = [(rms_acc(THETA.at[i].add(h), E0) - rms_acc(THETA.at[i].add(-h), E0)) / (2 * h) for i in range(3)]
    np.testing.assert_allclose(grad, fd, rtol=1e-6)
    assert np.all(np.abs(np.asarray(grad)) > 0)


def test_forward_mode_wrapper_serves_reverse_mode_jvp_vmap_and_other_arguments():
    cost = forward_mode(rms_acc)
    assert float(cost(THETA, E0)) == float(rms_acc(THETA, E0))
    v1, g1 = jax.jit(jax.value_and_grad(cost))(THETA, E0)
    v2, g2 = jax.value_and_grad(rms_acc)(THETA, E0)
    np.testing.assert_allclose(g1, g2, rtol=1e-10)
    # keyword call (optax's line search calls value_fn(params, **extra)) and a vmap over starts
    thetas = jnp.stack([THETA, THETA + 0.1])
    gb = jax.vmap(jax.grad(lambda th: cost(th, bridge_E=E0)))(thetas)
    np.testing.assert_allclose(gb[1], jax.grad(rms_acc)(THETA + 0.1, E0), rtol=1e-10)
    # a tangent in the other argument adds its ordinary JVP
    t = (jnp.asarray([0.3, -0.2, 0.1]), 1e9)
    _, jt = jax.jvp(cost, (THETA, E0), t)
    _, jr = jax.jvp(rms_acc, (THETA, E0), t)
    np.testing.assert_allclose(jt, jr, rtol=1e-9)
    # the gradient w.r.t. the other argument alone (x's tangent a symbolic zero)
    np.testing.assert_allclose(jax.grad(cost, argnums=1)(THETA, E0), jax.grad(rms_acc, argnums=1)(THETA, E0),
                               rtol=1e-9)


def test_pytree_arguments_and_second_order():
    def f(x, n):
        def body(c, _):
            return c * x["a"] + jnp.sin(c) * x["b"][0] + x["b"][1], None
        c, _ = jax.lax.scan(body, jnp.asarray(0.3), None, length=n)
        return c ** 2

    x = {"a": jnp.asarray(0.9), "b": jnp.asarray([0.2, 0.1])}
    g = forward_mode(lambda x, n: f(x, 40))
    value, grad = value_and_grad_forward(lambda x: f(x, 40))(x)
    ref_v, ref_g = jax.value_and_grad(lambda x: f(x, 40))(x)
    assert float(value) == float(ref_v)
    for k in x:
        np.testing.assert_allclose(grad[k], ref_g[k], rtol=1e-12)
    # an integer second argument and reverse-over-forward for the Hessian
    h = jax.hessian(g)(x, 3)["a"]["a"]
    np.testing.assert_allclose(h, jax.hessian(lambda x: f(x, 40))(x)["a"]["a"], rtol=1e-10)


def test_non_scalar_outputs_and_integer_parameters_are_refused():
    with pytest.raises(ValueError, match="real scalar"):
        value_and_grad_forward(lambda x: x * 2.0)(jnp.ones(3))
    with pytest.raises(ValueError, match="floating leaves"):
        value_and_grad_forward(lambda x: jnp.sum(x) * 1.0)(jnp.arange(3))


def test_tuner_forward_and_reverse_reach_the_same_gains():
    # The whole record at 300 km/h (well conditioned: converges in 7 evaluations); the two gradients
    # differ by rounding, which three L-BFGS iterations do not amplify beyond 1e-8.
    pid = vj.paper_pid(vj.Actuator(force_limit=1e3, tau=5e-3))
    fwd, rev = (tuning.tune(vj.paper_bogie(), vj.paper_bridge(), pid, speeds=SPEED,
                            optimizer=tuning.Optimizer(max_steps=3, gradient=mode)) for mode in ("forward", "reverse"))
    assert fwd.settings.optimizer.gradient == "forward" and rev.settings.optimizer.gradient == "reverse"
    assert fwd.evaluations == rev.evaluations
    for name in ("kp", "ki", "kd"):
        assert getattr(fwd.controller, name) == pytest.approx(getattr(rev.controller, name), rel=1e-8)
    np.testing.assert_allclose(fwd.history["cost"], rev.history["cost"], rtol=1e-10)


def test_auto_gradient_chooses_by_the_number_of_coordinates():
    base = dict(speeds=SPEED, run=vj.Run(duration=0.3))
    pid = vj.paper_pid(vj.Actuator(force_limit=1e3))
    few = prepare(vj.paper_bogie(), vj.paper_bridge(), pid, **base)
    assert few.space.size == 3 and few.method.gradient == "forward"
    assert few.structure.executor.unroll == 1 and few.structure.executor.block == 1  # one flat loop, not unrolled
    trn = vj.zeng2014_train("TMMTTM")  # 24 primary actuators × 3 gains each
    many = prepare(trn, vj.zeng2014_bridge(), pid, gains=tuning.Gains(per_actuator=True), **base)
    assert many.space.size == 72 > FORWARD_MAX_PARAMETERS and many.method.gradient == "reverse"
    assert many.structure.executor.unroll == 1
    forced = prepare(vj.paper_bogie(), vj.paper_bridge(), pid, optimizer=tuning.Optimizer(gradient="reverse"), **base)
    assert forced.method.gradient == "reverse" and forced.structure.executor.unroll == 1
    with pytest.raises(ValueError, match="gradient must be one of auto, forward, reverse"):
        prepare(vj.paper_bogie(), vj.paper_bridge(), pid, optimizer=tuning.Optimizer(gradient="backward"), **base)


def test_the_tuner_step_differentiates_by_the_chosen_mode(monkeypatch):
    # The step's evaluation (called back from the L-BFGS step, inline in Adam's) takes its cost's value
    # and gradient from value_and_grad_forward exactly when asked to (traced, not run).
    from functools import partial

    from tuning import optimize

    calls = []

    def counting(f):
        calls.append(f)
        return value_and_grad_forward(f)

    monkeypatch.setattr(optimize, "value_and_grad_forward", counting)
    prep = prepare(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(vj.Actuator(force_limit=1e3)), speeds=SPEED,
                   run=vj.Run(duration=0.05))
    theta = prep.space.coordinates(prep.template)
    state = optimize.init_state(prep.method, theta)
    for mode, wrapped in (("forward", 1), ("reverse", 0)):
        calls.clear()
        jax.make_jaxpr(partial(optimize.value_and_grad, structure=prep.structure, gradient=mode))(theta, prep.data)
        assert len(calls) == wrapped, mode
        calls.clear()
        method = prep.method._replace(name="adam", gradient=mode)
        jax.make_jaxpr(partial(optimize.step, structure=prep.structure, method=method))(
            optimize.init_state(method, theta), prep.data, True)
        assert len(calls) == wrapped, mode
    with pytest.raises(ValueError, match="Method.gradient must be one of forward, reverse"):
        optimize.step(state, prep.data, True, structure=prep.structure, method=prep.method._replace(gradient="auto"))


def test_mixed_integer_and_float_parameters_are_refused():
    with pytest.raises(ValueError, match="floating leaves only"):
        value_and_grad_forward(lambda x: x["a"] * 2.0)({"a": jnp.ones(()), "n": jnp.arange(2)})


def test_a_tied_state_keeps_its_values_and_gets_a_dense_zero_tangent_from_its_sources():
    """``rollout.tied`` (the loop state declared to depend on the crossing's parameters, so that JAX traces
    the scan body once): the same values, a dense tangent that the sources add nothing to, and reverse mode
    through it unchanged."""
    state = (jnp.arange(3.0), jnp.asarray(2, jnp.int32))

    def f(a, s):
        x, k = tied((state[0] * s, state[1]), {"a": a, "n": jnp.int32(4)})
        return x, k

    (x, k), (tx, tk) = jax.jvp(lambda a: f(a, 2.0), (1.5,), (1.0,))
    np.testing.assert_array_equal(x, [0.0, 2.0, 4.0])
    assert int(k) == 2 and tk.dtype == jax.dtypes.float0
    np.testing.assert_array_equal(tx, 0.0)  # the sources' tangent adds nothing ...
    # ... but the tangent is computed from it (a symbolic zero would not use the input tangent at all)
    linear = jax.make_jaxpr(jax.linearize(lambda a: f(a, 2.0)[0], 1.5)[1])(1.0).jaxpr
    assert any(linear.invars[0] in eqn.invars for eqn in linear.eqns)
    _, ts = jax.jvp(lambda s: f(1.5, s)[0], (2.0,), (1.0,))
    np.testing.assert_array_equal(ts, [0.0, 1.0, 2.0])  # the state's own tangent passes through
    ga, gs = jax.grad(lambda a, s: jnp.sum(f(a, s)[0] ** 2), argnums=(0, 1))(1.5, 2.0)
    assert float(ga) == 0.0 and float(gs) == float(2 * 2.0 * np.sum(np.arange(3.0) ** 2))
