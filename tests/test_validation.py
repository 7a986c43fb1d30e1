"""Bad input is refused by name, with the accepted range, before anything is compiled."""

import importlib

import jax.numpy as jnp
import numpy as np
import pytest

import vbi_jax as vj

simulate_module = importlib.import_module("vbi_jax.simulate")

B = dict(L=60.0, E=2.07e11, I=0.174, mu=2.0e4, c=1750.0)


def bogie(**changes):
    v = vj.paper_bogie()
    return vj.Vehicle(**{**v.__dict__, **changes})


BAD_BRIDGES = [
    ({"L": -60.0}, "Bridge.L"), ({"L": 0.0}, "Bridge.L"), ({"E": float("nan")}, "Bridge.E"),
    ({"I": float("inf")}, "Bridge.I"), ({"mu": 0.0}, "Bridge.mu"), ({"c": -1.0}, "Bridge.c"),
    ({"zeta": 1.0}, "Bridge.zeta"), ({"zeta": -0.1}, "Bridge.zeta"),
]


@pytest.mark.parametrize("change, name", BAD_BRIDGES)
def test_bad_bridge(change, name):
    with pytest.raises(ValueError, match=name.replace(".", r"\.")) as info:
        vj.Bridge(**{**B, **change})
    assert "got" in str(info.value)


BAD_VEHICLES = [
    (dict(body_mass=-1.0), "body_mass"), (dict(body_mass=0.0), "body_mass"),
    (dict(body_inertia=float("nan")), "body_inertia"), (dict(k=np.array([9e4, -1.0])), "Vehicle.k"),
    (dict(c=np.array([np.inf, 1.0])), "Vehicle.c"), (dict(wheel_mass=np.array([-1.0, 1.0])), "wheel_mass"),
    (dict(axle_offsets=np.array([-1.25, 1.25])), "axle_offsets"),
    (dict(axle_offsets=np.array([1.0, 1.0])), "axle_offsets"),
    (dict(k=np.array([9e4, 9e4, 9e4])), "n_axles"), (dict(gravity=0.0), "gravity"),
    (dict(body_dofs=3), "body_dofs"),
]


@pytest.mark.parametrize("change, name", BAD_VEHICLES)
def test_bad_vehicle(change, name):
    with pytest.raises(ValueError, match=name):
        bogie(**change)


def test_bad_vehicle_constructors():
    with pytest.raises(ValueError, match="d1"):
        vj.half_car(3000.0, 2000.0, -1.0, 1.25, 9e4, 4e3, 1e3)
    with pytest.raises(ValueError, match="Vehicle.k"):
        vj.sprung_mass(1000.0, -5.0)
    with pytest.raises(ValueError, match="loads"):
        vj.moving_force([1.0, 2.0], (0.0,))
    with pytest.raises(ValueError, match="axle_loads"):
        vj.moving_force(-1.0)


@pytest.fixture
def no_compile(monkeypatch):
    """Fail the test if the jitted rollout is reached."""
    def boom(*args, **kwargs):
        raise AssertionError("compiled before validating")
    monkeypatch.setattr(simulate_module, "rollout", boom)


BAD_RUNS = [
    (dict(speed=-10.0), "speed"), (dict(speed=0.0), "speed"), (dict(speed=float("nan")), "speed"),
    (dict(dt=0.0), "dt"), (dict(dt=-1e-4), "dt"), (dict(dt=float("inf")), "dt"),
    (dict(n_modes=0), "n_modes"), (dict(n_modes=2.5), "n_modes"), (dict(duration=5e-5), "duration"),
    (dict(duration=-1.0), "duration"), (dict(dt=0.05), "stability limit"),
    (dict(n_modes=100), "stability limit"),
]


@pytest.mark.parametrize("kwargs, name", BAD_RUNS)
def test_bad_simulate_arguments(kwargs, name, no_compile):
    run = dict(dt=1e-4, n_modes=4)
    run.update(kwargs)
    speed = run.pop("speed", 80.0)
    with pytest.raises(ValueError, match=name):  # refused by Run (its own fields) or by simulate (the model's)
        vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.Passive(), speed=speed, run=vj.Run(**run))


def test_wrong_types_are_refused(no_compile):
    with pytest.raises(ValueError, match="vehicle"):
        vj.simulate(vj.paper_bridge(), vj.paper_bridge(), speed=80.0)
    with pytest.raises(ValueError, match="bridge"):
        vj.simulate(vj.paper_bogie(), vj.paper_bogie(), speed=80.0)
    with pytest.raises(ValueError, match="controller"):
        vj.simulate(vj.paper_bogie(), vj.paper_bridge(), "pid", speed=80.0)


def test_more_bad_shapes_and_windows():
    with pytest.raises(ValueError, match="Vehicle.body_mass must be a scalar"):
        bogie(body_mass=np.array([3040.0]))
    with pytest.raises(ValueError, match="Actuator.tau must be one time constant"):
        vj.paper_pid(actuator=vj.Actuator(tau=np.array([0.01, 0.02])))
    with pytest.raises(ValueError, match="Run.window"):
        vj.Run(window=(1.0, 0.5))
    with pytest.raises(ValueError, match="Run.window"):
        vj.Run(window=np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="Run.dt must be a real number"):
        vj.Run(dt="1e-4")


def test_mixed_float_dtypes_are_promoted():
    bridge = vj.Bridge(L=jnp.float32(60.0), E=2.07e11, I=0.174, mu=2e4, c=1750.0)
    tr = vj.simulate(vj.paper_bogie(), bridge, speed=80.0, run=vj.Run(duration=0.05))
    ref = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), speed=80.0, run=vj.Run(duration=0.05))
    assert tr.midspan.dtype == jnp.float64
    np.testing.assert_allclose(tr.midspan, ref.midspan, rtol=1e-12, atol=1e-16)
