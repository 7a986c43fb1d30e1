"""Hostile input (issue 19): values that used to pass validation as a converted copy and die inside JAX,
or run as something else (``speed=True`` at 1 m/s, a complex gain losing its imaginary part).  Each is
refused by name before anything is compiled, with the type it was given."""

import importlib
import json
import os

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
    with pytest.raises(ValueError, match=r"1000000000 steps needs about 640 GB, over max_bytes = 8 GB"):
        vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=80.0, run=vj.Run(duration=1e5))
    with pytest.raises(ValueError, match=r"is 1e\+10 steps, more than the 2147483646 a rollout counts"):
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


def test_a_sweep_or_a_tuning_past_its_step_budget_is_refused_before_compiling():
    import tuning

    long = vj.Run(dt=1e-4, duration=1e5)
    with pytest.raises(ValueError, match=r"the sweep of 3 entries needs 3e\+09 steps in all, over max_steps = 1e\+09"):
        vj.sweep(BOGIE, BRIDGE, vj.paper_pid(), [60.0, 70.0, 80.0], run=long, progress=False)
    with pytest.raises(ValueError, match=r"time histories need about .* GB, over max_bytes = 0\.001 GB"):
        vj.sweep(BOGIE, BRIDGE, vj.paper_pid(), [60.0, 80.0], run=vj.Run(dt=1e-3, duration=5.0), histories=True,
                 max_bytes=1e6, progress=False)
    with pytest.raises(ValueError, match="max_steps = 100"):
        vj.sweep(BOGIE, BRIDGE, vj.paper_pid(), [80.0], run=vj.Run(dt=1e-3, duration=1.0), max_steps=100,
                 progress=False)
    with pytest.raises(ValueError, match="one evaluation of the tuning problem"):
        tuning.tune(BOGIE, BRIDGE, vj.paper_pid(vj.Actuator(force_limit=1e3)), speeds=[70.0, 80.0], run=long)


@pytest.mark.parametrize("args, needle", [
    (["simulate", "--duration", "1e6"], "a rollout counts (int32)"),    # used to hang the command line
    (["simulate", "--duration", "1e4"], "needs about"),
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


# --- class 1, more of the API: every constructor and entry point refuses by name, before compiling ---
CAR = vj.zeng2014_trailer_car()
MORE_API = [
    ("n_modes = 2.5", lambda: vj.Run(n_modes=2.5), "Run.n_modes"),
    ("n_modes as a string", lambda: vj.Run(n_modes="4"), "Run.n_modes"),
    ("a window that ends before it starts", lambda: vj.Run(window=(2.0, 1.0)), "Run.window"),
    ("a window by an unknown name", lambda: vj.Run(window="bridge"), "Run.window"),
    ("a window of strings", lambda: vj.Run(window=("a", "b")), "Run.window"),
    ("approach = inf", lambda: vj.Run(approach=float("inf")), "Run.approach"),
    ("a 2x2 force limit", lambda: vj.Actuator(force_limit=np.ones((2, 2))), "Actuator.force_limit"),
    ("a negative lag", lambda: vj.Actuator(tau=-1e-3), "Actuator.tau"),
    ("a period as a string", lambda: vj.Actuator(period="1e-3"), "Actuator.period"),
    ("a zero bump-stop stiffness", lambda: vj.BumpStop(0.03, stiffness=0.0), "BumpStop.stiffness"),
    ("a bump stop of the wrong type", lambda: vj.Actuator(bump_stop=0.03), "Actuator.bump_stop"),
    ("a 2-D gain", lambda: vj.PID(np.ones((2, 2)), 0.0, 0.0), "PID.kp"),
    ("a negative integral gain", lambda: vj.PID(1.0, -1.0, 0.0), "PID.ki"),
    ("an infinite derivative gain", lambda: vj.PID(1.0, 0.0, float("inf")), "PID.kd"),
    ("a negative skyhook gain", lambda: vj.Skyhook(-1.0), "Skyhook.c_sky"),
    ("SMC alpha = 0", lambda: vj.SMC(alpha=0.0, k=1.0), "SMC.alpha"),
    ("SMC phi negative", lambda: vj.SMC(alpha=1.0, k=1.0, phi=-1.0), "SMC.phi"),
    ("SMC k NaN", lambda: vj.SMC(alpha=1.0, k=float("nan")), "SMC.k"),
    ("SMC model of the wrong type", lambda: vj.SMC(alpha=1.0, k=1.0, model="bogie"), "SMC.model"),
    ("three gains on a two-actuator bogie", lambda: vj.plan(BOGIE, BRIDGE, vj.PID([1.0, 2.0, 3.0], 0.0, 0.0),
                                                             speed=80.0), "PID.kp"),
    ("a damping ratio of 1", lambda: bridge(zeta=1.0), "Bridge.zeta"),
    ("a negative bridge damping", lambda: bridge(c=-1.0), "Bridge.c"),
    ("a span given as an array", lambda: bridge(L=np.array([30.0, 40.0])), "Bridge.L"),
    ("axle offsets front-to-rear increasing", lambda: vj.half_car(3e3, 2e3, -1.25, -1.25, 9e4, 4e3, 1.8e3), "d1"),
    ("a negative wheel mass", lambda: vj.half_car(3e3, 2e3, 1.25, 1.25, 9e4, 4e3, -1.0), "Vehicle.wheel_mass"),
    ("gravity = 0", lambda: vj.sprung_mass(1e3, 1e5, gravity=0.0), "Vehicle.gravity"),
    ("body_dofs = 2.0", lambda: vj.Vehicle(3e3, 2e3, np.array([1.0, -1.0]), np.ones(2), np.ones(2), np.ones(2),
                                           np.zeros(2), body_dofs=2.0), "Vehicle.body_dofs"),
    ("bogies that overlap", lambda: vj.pytree.replace(CAR, bogie_half_distance=1.0), "Car.bogie_half_distance"),
    ("a car's negative secondary damping", lambda: vj.pytree.replace(CAR, c2=-1.0), "Car.c2"),
    ("a car's zero primary spring", lambda: vj.pytree.replace(CAR, k1=0.0), "Car.k1"),
    ("a car actuated at the roof", lambda: vj.pytree.replace(CAR, actuation="roof"), "Car.actuation"),
    ("a train's vehicles overlapping", lambda: vj.train([BOGIE, BOGIE], spacing=1.0), "spacing"),
    ("a negative sensor seed", lambda: vj.Sensors(seed=-1), "Sensors.seed"),
    ("a sensor seed as a float", lambda: vj.Sensors(seed=1.5), "Sensors.seed"),
    ("a sensor delay of 2000 samples", lambda: vj.Sensors(delay=2000), "Sensors.delay"),
    ("an integrator corner above Nyquist", lambda: vj.Sensors(integrator_hz=600.0), "Sensors.integrator_hz"),
    ("a negative quantum", lambda: vj.Sensors(deflection=vj.Channel(quantum=-1e-6)), "Sensors.deflection.quantum"),
    ("a bias of inf", lambda: vj.Sensors(accelerometer=vj.Channel(bias=float("inf"))), "Sensors.accelerometer.bias"),
    ("initial_body of the wrong shape", lambda: vj.plan(BOGIE, BRIDGE, speed=80.0,
                                                        initial_body=(np.zeros(3), np.zeros(3))), "initial_body"),
    ("initial_body with NaN", lambda: vj.plan(BOGIE, BRIDGE, speed=80.0,
                                              initial_body=(np.array([np.nan, 0.0]), np.zeros(2))), "initial_body"),
    ("sweep speeds empty", lambda: vj.sweep(BOGIE, BRIDGE, speeds=[], progress=False), "speeds"),
    ("sweep speeds 2-D", lambda: vj.sweep(BOGIE, BRIDGE, speeds=np.ones((2, 2)) * 80, progress=False), "speeds"),
    ("sweep speeds with a negative one", lambda: vj.sweep(BOGIE, BRIDGE, speeds=[80.0, -1.0], progress=False),
     "speeds"),
    ("sweep speeds as strings", lambda: vj.sweep(BOGIE, BRIDGE, speeds=["80"], progress=False), "speeds"),
    ("a run of the wrong type", lambda: vj.simulate(BOGIE, BRIDGE, speed=80.0, run={"dt": 1e-4}), "run"),
    ("a vehicle of the wrong type", lambda: vj.simulate("bogie", BRIDGE, speed=80.0), "vehicle"),
    ("a bridge of the wrong type", lambda: vj.simulate(BOGIE, 60.0, speed=80.0), "bridge"),
    ("a measured record with NaN heights", lambda: vj.irregularity.from_samples(np.arange(8.0), np.full(8, np.nan)),
     "r must be finite"),
    ("a measured record with an infinite x", lambda: vj.irregularity.from_samples(
        np.array([0.0, 1.0, 2.0, np.inf]), np.zeros(4)), "x must be finite"),
    ("a measured record of 3 samples", lambda: vj.irregularity.from_samples([0, 1, 2], [0, 0, 0]), "at least 4"),
    ("a measured record too long for its band", lambda: vj.irregularity.from_samples(
        np.arange(5_000_000) * 0.01, np.zeros(5_000_000), max_wavenumber=300.0), "table nodes"),
    ("a crossing that leaves the measured record", lambda: vj.plan(
        BOGIE, BRIDGE, speed=20.0, track=vj.irregularity.from_samples(np.arange(0.0, 30.0, 0.05), np.zeros(600))),
     "the table covers"),
    ("a measured record too short-waved for dt", lambda: vj.plan(
        BOGIE, BRIDGE, speed=80.0, track=vj.irregularity.from_samples(
            -10 + 0.01 * np.arange(20000), 1e-6 * np.random.default_rng(0).standard_normal(20000))),
     "shortest wavelength"),
    ("dtype = int32", lambda: vj.simulate(BOGIE, BRIDGE, speed=80.0, dtype=jnp.int32), "dtype"),
    ("dtype as a word", lambda: vj.simulate(BOGIE, BRIDGE, speed=80.0, dtype="double precision"), "dtype"),
    ("2.7 forces", lambda: vj.force_train(1e5, 2.7, 10.0), "force_train n"),
    ("a table with a NaN node", lambda: vj.plan(BOGIE, BRIDGE, speed=20.0, track=vj.irregularity.TabulatedProfile(
        np.full((10, 4), np.nan), -10.0, 10.0)), "track.values"),
]


@pytest.mark.parametrize("label, build, name", MORE_API, ids=[h[0] for h in MORE_API])
def test_every_public_parameter_is_refused_by_name(label, build, name):
    with pytest.raises(ValueError, match=None) as err:
        build()
    assert name in str(err.value), str(err.value)


# --- class 2: traced values (under jax.jit / grad / vmap) out of range give the status "invalid parameter" ---
RUN = vj.Run(dt=5e-4, duration=0.3, n_modes=2)
NOMINAL = dict(kp=1e4, ki=1e3, kd=2e4, tau=2e-3, force_limit=5e3, rate_limit=2e5, clearance=0.03, stop_k=2e6,
               stop_c=2e3, L=60.0, E=2.07e11, I=0.174, mu=2e4, c=1750.0, zeta=0.01, k=9e4, damping=4.2e3,
               body_mass=3040.0, wheel_mass=1780.0, gravity=9.81, speed=80.0, amplitude=1e-3, noise=1e-3,
               integrator_hz=0.2)


def traced_case(p):
    stop = vj.BumpStop(p["clearance"], p["stop_k"], p["stop_c"])
    actuator = vj.Actuator(force_limit=p["force_limit"], tau=p["tau"], rate_limit=p["rate_limit"], bump_stop=stop)
    sensors = vj.Sensors(accelerometer=vj.Channel(noise_density=p["noise"]), integrator_hz=p["integrator_hz"])
    vehicle = vj.Vehicle(p["body_mass"], 2080.0, jnp.array([1.25, -1.25]), p["k"] * jnp.ones(2),
                         p["damping"] * jnp.ones(2), p["wheel_mass"] * jnp.ones(2), jnp.zeros(2), p["gravity"])
    br = vj.Bridge(p["L"], p["E"], p["I"], p["mu"], p["c"], p["zeta"])
    track = vj.irregularity.Profile(p["amplitude"] * jnp.ones(1), jnp.array([2 * np.pi / 20]), jnp.zeros(1))
    tr = vj.simulate(vehicle, br, vj.PID(p["kp"], p["ki"], p["kd"], actuator, sensors), speed=p["speed"], run=RUN,
                     track=track)
    return tr.status, tr.failed_step, vj.rms(tr.body_acc, tr.t)


traced_run = jax.jit(traced_case)
TRACED = [
    ("a negative proportional gain", "kp", -5e3, "PID.kp"),
    ("a negative integral gain", "ki", -1.0, "PID.ki"),
    ("a NaN derivative gain", "kd", np.nan, "PID.kd"),
    ("a negative lag", "tau", -1e-3, "Actuator.tau"),
    ("a zero force limit", "force_limit", 0.0, "Actuator.force_limit"),
    ("a negative rate limit", "rate_limit", -1.0, "Actuator.rate_limit"),
    ("a negative stroke limit", "clearance", -0.01, "BumpStop.clearance"),
    ("a zero bump-stop stiffness", "stop_k", 0.0, "BumpStop.stiffness"),
    ("a negative bump-stop damping", "stop_c", -1.0, "BumpStop.damping"),
    ("a negative span", "L", -60.0, "Bridge.L"),
    ("a zero Young's modulus", "E", 0.0, "Bridge.E"),
    ("a NaN second moment", "I", np.nan, "Bridge.I"),
    ("a negative mass per length", "mu", -2e4, "Bridge.mu"),
    ("a negative bridge damping", "c", -1.0, "Bridge.c"),
    ("a damping ratio of 1.5", "zeta", 1.5, "Bridge.zeta"),
    ("a negative primary spring", "k", -9e4, "Vehicle.k"),
    ("a negative primary damper", "damping", -1.0, "Vehicle.c"),
    ("a negative body mass", "body_mass", -1.0, "Vehicle.body_mass"),
    ("a negative wheel mass", "wheel_mass", -1.0, "Vehicle.wheel_mass"),
    ("zero gravity", "gravity", 0.0, "Vehicle.gravity"),
    ("a negative speed", "speed", -80.0, "speed"),
    ("a NaN speed", "speed", np.nan, "speed"),
    ("a NaN rail amplitude", "amplitude", np.nan, "track"),
    ("a negative noise density", "noise", -1.0, "Channel.noise_density"),
    ("a negative integrator corner", "integrator_hz", -0.2, "Sensors.integrator_hz"),
    ("a Young's modulus that puts dt 3x past RK4's limit", "E", 2.07e11 * 1.3e6, "dt"),  # ω₂·dt = 8.4
]


def test_a_traced_run_with_valid_parameters_is_ok():
    status, failed, value = traced_run(NOMINAL)
    assert int(status) == 0 and int(failed) == -1 and np.isfinite(float(value))


@pytest.mark.parametrize("label, key, value, name", TRACED, ids=[t[0] for t in TRACED])
def test_a_traced_parameter_out_of_range_is_an_invalid_parameter_status(label, key, value, name):
    status, failed, rms = traced_run({**NOMINAL, key: value})
    described = vj.trajectory.describe_status(status, failed, RUN.dt)
    assert vj.status_kind(status) == "invalid parameter" and f"invalid parameter {name} " in described, described
    assert np.isnan(float(rms))  # the outputs are NaN, not a plausible number


def test_traced_bounds_are_closed_or_open_as_declared_and_the_first_bad_parameter_is_named():
    # PID.kp's range [0, inf) is closed at 0, the speed's (0, inf) open: one fused test, element by element
    status, _, _ = traced_run({**NOMINAL, "kp": 0.0})
    assert int(status) == 0
    status, failed, _ = traced_run({**NOMINAL, "speed": 0.0})
    assert "invalid parameter speed " in vj.trajectory.describe_status(status, failed, RUN.dt)
    # two parameters out of range: the one listed first (the speed, before the controller's) is reported
    status, failed, _ = traced_run({**NOMINAL, "kp": -1.0, "speed": -80.0})
    assert "invalid parameter speed " in vj.trajectory.describe_status(status, failed, RUN.dt)
    status, failed, _ = traced_run({**NOMINAL, "kp": -1.0, "tau": -1e-3})
    assert "invalid parameter PID.kp " in vj.trajectory.describe_status(status, failed, RUN.dt)
    # a profile of more than admissible.SMALL numbers is tested as one value: a NaN among 200 is still named

    def rough(amplitude):
        track = vj.irregularity.Profile(amplitude, jnp.linspace(0.1, 2.0, 200), jnp.zeros(200))
        tr = vj.simulate(BOGIE, BRIDGE, speed=80.0, run=RUN, track=track)
        return tr.status, tr.failed_step

    amplitudes = jnp.full(200, 1e-4)
    assert int(jax.jit(rough)(amplitudes)[0]) == 0
    status, failed = jax.jit(rough)(amplitudes.at[150].set(jnp.nan))
    assert "invalid parameter track " in vj.trajectory.describe_status(status, failed, RUN.dt)


def test_a_gradient_at_an_invalid_traced_parameter_is_nan_and_check_raises():
    # jax.grad(lambda kp: rms(...))(-5000.) used to return -1.5e-8
    grad = jax.grad(lambda kp: traced_case({**NOMINAL, "kp": kp})[2])
    assert np.isfinite(float(grad(5e3))) and np.isnan(float(grad(-5e3)))
    traj = jax.jit(lambda kp: vj.simulate(BOGIE, BRIDGE, vj.PID(kp, 0.0, 0.0), speed=80.0, run=RUN))(-5e3)
    with pytest.raises(vj.InvalidParameterError, match=r"invalid parameter PID\.kp \(accepted: \[0, inf\)\)"):
        traj.check()
    # in a vmapped batch only the bad entry is flagged, and a sweep names it
    codes = jax.vmap(lambda kp: traced_case({**NOMINAL, "kp": kp})[0])(jnp.array([1e4, -1.0, 2e4]))
    assert [vj.status_kind(c) for c in codes] == ["ok", "invalid parameter", "ok"]


# --- class 3: a measured profile of realistic length runs in bounded memory ---
@pytest.mark.parametrize("samples", [
    100_001,  # 1 km at 1 cm, in the default run
    pytest.param(1_000_001, marks=pytest.mark.slow),  # 10 km at 1 cm: issue 19's case (0.78 GB here)
])
@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads the peak from Linux's /proc")
def test_a_long_measured_profile_at_one_centimetre_runs_a_crossing_in_under_2_gb(samples):
    import subprocess
    import sys
    import textwrap

    # The peak is this process's own high-water mark (VmHWM of its address space). ru_maxrss would not do:
    # Linux carries the parent's peak across exec, so a child of a 4 GB pytest worker reports 4 GB.
    script = textwrap.dedent(f"""
        import math, jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        import vbi_jax as vj
        x = -100.0 + 0.01 * np.arange({samples})  # 1 cm samples
        r = np.cumsum(np.random.default_rng(1).standard_normal(x.size)) * 2e-6
        table = vj.irregularity.from_samples(x, r, max_wavenumber=2 * math.pi / 0.1)
        tr = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), speed=80.0, track=table,
                         run=vj.Run(approach=20.0), check=True)
        hwm = next(line for line in open("/proc/self/status") if line.startswith("VmHWM:"))
        print(int(hwm.split()[1]) * 1024, float(vj.rms(tr.body_acc, tr.t)))
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    peak, rms = (float(v) for v in out.stdout.split())
    assert peak < 2e9 and 0 < rms < 10, (peak, rms)


# --- class 5: every study's result set is staged and written whole ---
def test_a_study_that_fails_half_way_leaves_the_previous_set(tmp_path):
    out = tmp_path / "study"
    out.mkdir()
    (out / "summary.json").write_text("previous")
    files = vj.io.Staged(out)
    files.csv("table.csv", ["a"], [[1.0]])
    files.json("summary.json", {"a": 1})
    assert (out / "summary.json").read_text() == "previous" and not (out / "table.csv").exists()
    with pytest.raises(ValueError, match="staged twice"):
        files.text("table.csv", "again")
    paths = files.commit()
    assert [p.name for p in paths] == ["table.csv", "summary.json"]
    assert json.loads((out / "summary.json").read_text()) == {"a": 1} and (out / "table.csv").exists()
    # a folder that cannot be written is refused when the set is begun, before the study's work
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="is a file"):
        vj.io.Staged(tmp_path / "file" / "study")


@pytest.mark.parametrize("args, needle", [
    (["tune", "--max-steps", "0"], "--max-steps"),
    (["tune", "--speeds-kmh", "-10"], "speed"),
    (["tune", "--force-limit", "-1"], "--force-limit"),
    (["simulate", "--track", "csv:/no/such/file.csv:0.1"], "no such file"),
    (["simulate", "--track", "sine:1e-3"], "sine:AMPLITUDE_M:WAVELENGTH_M"),
    (["simulate", "--speed-kmh", "inf"], "--speed-kmh"),
    (["sweep", "--from-kmh", "300", "--to-kmh", "100"], "to-kmh"),
])
def test_the_command_line_refuses_bad_options_in_one_line_before_writing(tmp_path, capsys, args, needle):
    assert main([*args, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and not (tmp_path / "out").exists(), err


def test_a_measured_profile_on_the_command_line_with_its_shortest_wavelength(tmp_path, capsys):
    path = tmp_path / "record.csv"
    x = -20.0 + 0.01 * np.arange(20001)
    path.write_text("x_m,r_m\n" + "".join(f"{float(a)!r},{1e-3 * float(np.sin(2 * np.pi * a / 7.0))!r}\n" for a in x))
    args = ["simulate", "--speed-kmh", "144", "--dt", "2e-4", "--duration", "1.0", "--out", str(tmp_path / "o")]
    assert main([*args, "--track", f"csv:{path}"]) == 2  # 2 cm wavelengths at 40 m/s: refused in one line
    assert "shortest wavelength" in capsys.readouterr().err
    assert main([*args, "--track", f"csv:{path}:0.5"]) == 0
    assert (tmp_path / "o" / "time_history.csv").exists()
    assert main([*args, "--track", f"csv:{path}:-1"]) == 2


@pytest.mark.parametrize("text, needle", [
    ('[run]\nspeed_kmh = "300"\n', "speed_kmh"),
    ("[run]\nspeed_kmh = -300.0\n", "speed"),
    ("[run]\nspeed_kmh = 300.0\nspeed = 80.0\n", "not both"),
    ("[run]\nspeed_kmh = 300.0\ndt = true\n", "dt"),
    ('[controller]\ntype = "pid"\nkp = -1.0\nki = 0.0\nkd = 0.0\n[run]\nspeed_kmh = 300.0\n', "kp"),
    ('[controller]\ntype = "lqr"\n[run]\nspeed_kmh = 300.0\n', "type"),
    ("[bridge]\nL = 0.0\nE = 2e11\nI = 0.1\nmu = 2e4\n[run]\nspeed_kmh = 300.0\n", "L"),
    ("[run]\nspeed_kmh = 300.0\nmodes = 4\n", "modes"),
])
def test_a_hostile_scenario_file_is_refused_in_one_line(tmp_path, capsys, text, needle):
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    assert main(["simulate", "--config", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and not (tmp_path / "out").exists(), err
