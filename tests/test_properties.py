"""Property tests (hypothesis): over random physically valid parameter sets, every run stays finite and
in bounds, zero gains are the passive system, and a slow crossing follows the static influence line.

Every example of a test has the same number of steps and modes, so the rollout compiles once per test
and the parameters are traced data; the example counts keep the whole file to well under a minute.
"""

import math

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import vbi_jax as vj  # noqa: E402
from vbi_jax.trajectory import describe_status  # noqa: E402

SETTINGS = settings(max_examples=12, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def log_uniform(lo, hi):
    return st.floats(math.log(lo), math.log(hi)).map(math.exp)


@st.composite
def half_cars(draw):
    """Bogies within the range of railway vehicles: 1–10 t, axles 0.5–3 m from the centre, k 3e4–1e6 N/m,
    c 1e2–3e4 N·s/m, wheelsets 0.5–3 t."""
    m = draw(log_uniform(1e3, 1e4))
    return vj.half_car(m, m * draw(st.floats(0.3, 1.5)), draw(st.floats(0.5, 3.0)), draw(st.floats(0.5, 3.0)),
                       [draw(log_uniform(3e4, 1e6)) for _ in range(2)], [draw(log_uniform(1e2, 3e4)) for _ in range(2)],
                       [draw(log_uniform(500.0, 3000.0)) for _ in range(2)])


@st.composite
def bridges(draw):
    """Spans of 20–80 m with first frequencies roughly 1–10 Hz, 0–5 % modal damping."""
    L = draw(st.floats(20.0, 80.0))
    mu = draw(log_uniform(5e3, 4e4))
    f1 = draw(log_uniform(1.0, 10.0))
    EI = mu * (2 * f1 * L**2 / math.pi) ** 2
    return vj.Bridge(L=L, E=2.1e11, I=EI / 2.1e11, mu=mu, zeta=draw(st.floats(0.0, 0.05)))


@SETTINGS
@given(vehicle=half_cars(), bridge=bridges(), speed=st.floats(10.0, 100.0),
       gains=st.tuples(log_uniform(1e2, 1e5), log_uniform(1e2, 1e5), log_uniform(1e2, 1e5)))
def test_valid_parameters_give_finite_runs_within_bounds(vehicle, bridge, speed, gains):
    tr = vj.simulate(vehicle, bridge, vj.PID(*gains, actuator=vj.Actuator(force_limit=5e3)), speed=speed, run=vj.Run(dt=2e-4, duration=0.6))
    assert int(tr.status) == 0, describe_status(tr.status, tr.failed_step, 2e-4)
    for name in ("body_acc", "midspan", "contact_force", "force"):
        assert np.all(np.isfinite(np.asarray(getattr(tr, name)))), name


@SETTINGS
@given(vehicle=half_cars(), bridge=bridges(), speed=st.floats(10.0, 100.0))
def test_zero_gains_are_the_passive_system(vehicle, bridge, speed):
    kw = dict(speed=speed, run=vj.Run(dt=2e-4, duration=0.6))
    passive = vj.simulate(vehicle, bridge, vj.Passive(), **kw)
    for zero in (vj.PID(0.0, 0.0, 0.0), vj.Skyhook(0.0), vj.PID(0.0, 0.0, 0.0, actuator=vj.Actuator(force_limit=100.0, tau=0.01))):
        tr = vj.simulate(vehicle, bridge, zero, **kw)
        for name in ("body_acc", "body_pitch", "midspan", "contact_force"):
            np.testing.assert_array_equal(np.asarray(getattr(tr, name)), np.asarray(getattr(passive, name)), name)


@settings(max_examples=8, deadline=None, derandomize=True)
@given(bridge=bridges(), load=log_uniform(1e4, 1e6), stop=st.floats(0.2, 0.8))
def test_a_slow_force_follows_the_static_influence_line(bridge, load, stop):
    # Speed parameter α = v/(2 f1 L) = 0.002 (quasi-static); every example runs 20 000 steps to the position
    # `stop`·L (dt stays below the 6th mode's RK4 limit for every span).  Tolerance 1 % of the static midspan
    # deflection: 6-mode truncation (< 0.1 %), the O(α) dynamic part, and the start-up of a beam at rest.
    f1 = float(vj.natural_frequencies(bridge, 1)[0]) / (2 * math.pi)
    v = 0.002 * 2 * f1 * bridge.L
    n = 20000
    duration = stop * bridge.L / v
    tr = vj.simulate(vj.moving_force(load), bridge, speed=v, run=vj.Run(dt=duration / n, duration=duration, n_modes=6))
    x = np.asarray(tr.axle_position)[:, 0]
    xs = np.minimum(x, bridge.L - x)
    EI = float(bridge.E * bridge.I)
    influence = load * xs * (3 * bridge.L**2 - 4 * xs**2) / (48 * EI)
    w_static = load * bridge.L**3 / (48 * EI)
    err = np.max(np.abs(-np.asarray(tr.midspan) - influence)) / w_static
    assert err < 1e-2, err
