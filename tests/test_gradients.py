"""jax.grad through the whole rollout against central finite differences (float64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vbi_jax as vj

SPEED = 300 / 3.6
DURATION = 1.0  # covers the crossing and the peak accelerations; keeps the test quick


def rms_acc_bridge(E):
    b = vj.paper_bridge()
    bridge = vj.Bridge(L=b.L, E=E, I=b.I, mu=b.mu, c=b.c)
    traj = vj.simulate(vj.paper_bogie(), bridge, speed=SPEED, run=vj.Run(duration=DURATION))
    return vj.rms(traj.body_acc, traj.t)


def rms_acc_vehicle(k):
    v = vj.paper_bogie()
    vehicle = vj.Vehicle(**{**v.__dict__, "k": k * jnp.ones(2)})
    traj = vj.simulate(vehicle, vj.paper_bridge(), speed=SPEED, run=vj.Run(duration=DURATION))
    return vj.rms(traj.body_acc, traj.t)


def central_difference(f, x, rel_step):
    h = rel_step * x
    return (f(x + h) - f(x - h)) / (2 * h)


@pytest.mark.parametrize("f, x0", [(rms_acc_bridge, 2.07e11), (rms_acc_vehicle, 9e4)], ids=["bridge.E", "vehicle.k"])
def test_grad_matches_central_differences(f, x0):
    g = float(jax.grad(f)(x0))
    # Step 1e-4 relative: truncation ~ h² ≈ 1e-8, round-off ~ 1e-16/1e-4 = 1e-12 relative.
    fd = float(central_difference(f, x0, 1e-4))
    assert g == pytest.approx(fd, rel=1e-6)
    assert abs(g) > 0


def test_grad_wrt_speed_and_jit_vmap():
    def peak_mid(v):
        traj = vj.simulate(vj.moving_force(1e5), vj.paper_bridge(), speed=v, run=vj.Run(duration=0.8))
        return jnp.max(jnp.abs(traj.midspan))

    speeds = jnp.array([70.0, 80.0])
    vm = jax.vmap(peak_mid)(speeds)
    np.testing.assert_allclose(vm, [peak_mid(70.0), peak_mid(80.0)], rtol=1e-12)
    g = jax.grad(lambda v: vj.rms(vj.simulate(vj.moving_force(1e5), vj.paper_bridge(), speed=v, run=vj.Run(duration=0.5)).midspan, jnp.arange(5000) * 1e-4))(80.0)
    assert np.isfinite(float(g))


def test_simulate_inside_jit_with_default_duration():
    # Parameters closed over by an outer jit stay concrete: validation and the default duration work.
    @jax.jit
    def peak_acc(kp):
        traj = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.PID(kp, 42264.0, 20765.0), speed=SPEED)
        return jnp.max(jnp.abs(traj.body_acc)), traj.t.shape[0]

    value, n = peak_acc(11989.0)
    assert int(n) == 17500
    direct = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), speed=SPEED)
    assert float(value) == pytest.approx(float(jnp.max(jnp.abs(direct.body_acc))), rel=1e-12)
