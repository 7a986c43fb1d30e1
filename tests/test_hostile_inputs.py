"""Hostile input (issue 19): values that used to pass validation as a converted copy and die inside JAX,
or run as something else (``speed=True`` at 1 m/s, a complex gain losing its imaginary part).  Each is
refused by name before anything is compiled, with the type it was given."""

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vbi_jax as vj
from vbi_app.cli import main

BOGIE, BRIDGE = vj.paper_bogie(), vj.paper_bridge()


def bridge(**changes):
    base = dict(L=BRIDGE.L, E=BRIDGE.E, I=BRIDGE.I, mu=BRIDGE.mu, c=BRIDGE.c)
    return vj.Bridge(**{**base, **changes})


HOSTILE = [
    ("speed as a string", lambda: vj.plan(BOGIE, BRIDGE, speed="80"), "speed", "a string"),
    ("speed as a bool", lambda: vj.plan(BOGIE, BRIDGE, speed=True), "speed", "a bool"),
    ("speed as a complex number", lambda: vj.plan(BOGIE, BRIDGE, speed=80 + 1j), "speed", "a complex number"),
    ("speed as bytes", lambda: vj.plan(BOGIE, BRIDGE, speed=b"80"), "speed", "bytes"),
    ("speed as an object array", lambda: vj.plan(BOGIE, BRIDGE, speed=np.array([80.0, None])), "speed", "ndarray"),
    ("a bool gain", lambda: vj.PID(True, 1.0, 1.0), "PID.kp", "a bool"),
    ("a string gain", lambda: vj.PID("1e4", 1.0, 1.0), "PID.kp", "a string"),
    ("a complex gain", lambda: vj.PID(1.0, 1.0, 2.0 + 0.5j), "PID.kd", "a complex number"),
    ("a string skyhook gain", lambda: vj.Skyhook("5e3"), "Skyhook.c_sky", "a string"),
    ("tau as a string", lambda: vj.Actuator(tau="0.01"), "Actuator.tau", "a string"),
    ("a complex force limit", lambda: vj.Actuator(force_limit=1e3 + 0j), "Actuator.force_limit", "a complex"),
    ("a bool rate limit", lambda: vj.Actuator(rate_limit=True), "Actuator.rate_limit", "a bool"),
    ("span as a string", lambda: bridge(L="30"), "Bridge.L", "a string"),
    ("stiffness as a bool", lambda: bridge(E=True), "Bridge.E", "a bool"),
    ("dt as a string", lambda: vj.Run(dt="1e-4"), "Run.dt", "a string"),
    ("duration as a complex number", lambda: vj.Run(duration=1.0 + 1j), "Run.duration", "must be a number"),
    ("a noise density as a string", lambda: vj.Sensors(accelerometer=vj.Channel(noise_density="1e-4")),
     "Sensors.accelerometer.noise_density", "a string"),
    ("a bump-stop clearance as a bool", lambda: vj.BumpStop(clearance=True), "BumpStop.clearance", "a bool"),
    ("a controller class", lambda: vj.plan(BOGIE, BRIDGE, vj.Passive, speed=80.0), "controller", "class Passive"),
]


@pytest.mark.parametrize("label, build, name, what", HOSTILE, ids=[h[0] for h in HOSTILE])
def test_a_value_that_is_not_real_numbers_is_refused_by_name(label, build, name, what):
    with pytest.raises(ValueError) as err:
        build()
    message = str(err.value)
    assert name in message and what in message, message


@pytest.mark.parametrize("value", [np.float32(1.0), np.int64(2), 3, jnp.asarray(4.0), np.asarray([1.0, 2.0])])
def test_real_numbers_of_any_numeric_type_are_accepted(value):
    vj.PID(value, 1.0, 1.0)


def test_a_time_history_past_the_memory_budget_is_refused_before_compiling():
    # duration = 1e6 s used to pass validation and abort the process with std::bad_alloc
    with pytest.raises(ValueError, match=r"10000000000 steps needs about 6\.4e\+03 GB, over max_bytes = 8 GB"):
        vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=80.0, run=vj.Run(duration=1e6))
    with pytest.raises(ValueError, match="max_bytes = 0.001 GB"):
        vj.simulate(BOGIE, BRIDGE, speed=80.0, run=vj.Run(dt=1e-3, duration=2.0), max_bytes=1e6)
    with pytest.raises(ValueError, match="max_bytes"):
        vj.simulate(BOGIE, BRIDGE, speed=80.0, run=vj.Run(dt=1e-3, duration=0.1), max_bytes=-1.0)
    # the bound holds: the bogie's and the train's actual histories are within it
    for vehicle in (BOGIE, vj.zeng2014_train("TMMTTMMT")):
        crossing = vj.plan(vehicle, BRIDGE, vj.paper_pid(), speed=80.0, run=vj.Run(dt=1e-3, duration=0.2))
        traj = jax.eval_shape(lambda c: vj.rollout(c, vj.History()), crossing)
        actual = sum(getattr(traj, f).size * 8 for f in vj.trajectory.SERIES)
        assert actual <= importlib.import_module("vbi_jax.simulate").history_bytes(crossing) <= 1.5 * actual


@pytest.mark.parametrize("args, needle", [
    (["simulate", "--duration", "1e6"], "needs about"),                 # used to hang the command line
    (["sweep", "--step-kmh", "1e-7"], "over 100000: use a larger step"),  # used to allocate 33 GB
    (["simulate", "--speed-kmh", "nan"], "--speed-kmh"),
])
def test_the_command_line_refuses_resource_hungry_runs_in_one_line(tmp_path, capsys, args, needle):
    assert main([*args, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and not (tmp_path / "out").exists()


def test_messages_name_the_real_cause():
    import tuning
    from tuning.tuner import prepare

    pid = vj.paper_pid(vj.Actuator(force_limit=1e3))
    # an overflowing E·I is not blamed on dt
    with pytest.raises(ValueError, match="fastest rate overflows") as err:
        vj.plan(BOGIE, bridge(E=1e308, I=10.0), speed=80.0)
    assert "dt in (0, 0]" not in str(err.value)
    # a numpy float weight of 1 is a fine weight; weights whose sum overflows are refused
    prepare(BOGIE, BRIDGE, pid, speeds=80.0, objective={"rms_body_acc": np.float32(1.0)})
    with pytest.raises(ValueError, match="sum to a finite number"):
        prepare(BOGIE, BRIDGE, pid, speeds=80.0, objective={"rms_body_acc": 1e308, "max_body_acc": 1e308})
    with pytest.raises(ValueError, match="must be a number"):
        tuning.objectives.parse({"rms_body_acc": "1"})


def test_a_profile_file_with_blank_lines_reads(tmp_path):
    path = tmp_path / "profile.csv"
    x = np.linspace(0.0, 10.0, 11)
    path.write_text("x_m,r_m\n" + "".join(f"{float(a)!r},{1e-3 * float(np.sin(a))!r}\n" for a in x) + "\n\n")
    profile = vj.irregularity.read_csv(path)
    assert np.isfinite(np.asarray(vj.irregularity.rail_profile(profile, jnp.asarray(x)))).all()


def test_under_resolved_crossings_are_refused_not_reported_ok():
    import tuning

    # speed = 1e6 m/s crossed the span in less than one step and reported status ok
    with pytest.raises(ValueError, match=r"crosses the 60 m span in 0\.6 steps, fewer than 50"):
        vj.plan(BOGIE, BRIDGE, speed=1e6)
    # a 2 cm rail wavelength at 300 km/h and dt = 1e-4 s passes in 2.4 steps: aliased, refused everywhere
    short = vj.irregularity.sine(1e-4, 0.02)
    v = 300 / 3.6
    with pytest.raises(ValueError, match=r"shortest wavelength 0\.02 m passes in 2\.4 steps"):
        vj.plan(BOGIE, BRIDGE, speed=v, track=short)
    with pytest.raises(ValueError, match="shortest wavelength"):
        vj.sweep(BOGIE, BRIDGE, vj.paper_pid(), [v / 2, v], track=short, progress=False)
    with pytest.raises(ValueError, match="shortest wavelength"):
        tuning.tune(BOGIE, BRIDGE, vj.paper_pid(vj.Actuator(force_limit=1e3)), speeds=v, tracks=[short])
    # resolved: a smaller dt, or the same profile at walking pace
    vj.plan(BOGIE, BRIDGE, speed=v, track=short, run=vj.Run(dt=2e-5))
    vj.plan(BOGIE, BRIDGE, speed=10.0, track=short, run=vj.Run(dt=2e-4))
