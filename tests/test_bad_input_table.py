"""The validation table: bad input across the API, the config files and the CLI, each refused by name
with its value and the accepted range, before anything is compiled (the compiled entry points are
replaced by ones that fail the test if reached).  `python tests/test_bad_input_table.py` prints the
table of inputs and messages."""

import importlib
import math

import numpy as np
import pytest

import tuning
import vbi_jax as vj
from tuning import loop
from vbi_app import config
from vbi_app.cli import main
from vbi_jax import irregularity as ir

simulate_module = importlib.import_module("vbi_jax.simulate")
sweep_module = importlib.import_module("vbi_jax.sweep")
BOGIE, BRIDGE = vj.paper_bogie(), vj.paper_bridge()
B = dict(L=60.0, E=2.07e11, I=0.174, mu=2.0e4, c=1750.0)


RUN_FIELDS = ("dt", "duration", "n_modes", "approach", "window")


def sim(**kw):
    """``vj.simulate`` of the paper case at 80 m/s with the given changes (``dt`` … ``window``: the Run's)."""
    args = dict(speed=80.0, dt=1e-4)
    args.update(kw)
    vehicle = args.pop("vehicle", BOGIE)
    bridge = args.pop("bridge", BRIDGE)
    controller = args.pop("controller", None)
    run = vj.Run(**{k: args.pop(k) for k in RUN_FIELDS if k in args})
    return vj.simulate(vehicle, bridge, controller, run=run, **args)


def pid(force_limit=500.0, **actuator):
    return vj.paper_pid(vj.Actuator(force_limit=force_limit, **actuator))


def toml(text):
    def load(tmp_path):
        p = tmp_path / "scenario.toml"
        p.write_text(text)
        return config.load(p)
    return load


class LQR:  # not a controller the simulator knows
    pass


# (label, call, names that must appear in the message: the parameter, its value, the accepted range)
API = [
    ("negative body mass", lambda: vj.half_car(-3040.0, 2080.0, 1.25, 1.25, 9e4, 4.2e3, 1780.0),
     ("body_mass", "-3040", "[0, inf)")),
    ("NaN stiffness", lambda: vj.sprung_mass(1000.0, float("nan")), ("Vehicle.k", "nan", "finite")),
    ("infinite damping", lambda: vj.half_car(3040.0, 2080.0, 1.25, 1.25, 9e4, math.inf, 1780.0),
     ("Vehicle.c", "inf", "finite")),
    ("zero span length", lambda: vj.Bridge(**{**B, "L": 0.0}), ("Bridge.L", "0.0", "(0, inf)")),
    ("negative Young's modulus (EI)", lambda: vj.Bridge(**{**B, "E": -2.07e11}), ("Bridge.E", "-207000000000.0", "(0, inf)")),
    ("NaN mass per length", lambda: vj.Bridge(**{**B, "mu": float("nan")}), ("Bridge.mu", "nan", "finite")),
    ("zero speed", lambda: sim(speed=0.0), ("speed", "0.0", "(0, inf)")),
    ("infinite speed", lambda: sim(speed=math.inf), ("speed", "inf", "finite")),
    ("dt = 0", lambda: sim(dt=0.0), ("dt", "0.0", "(0, inf)")),
    ("negative dt", lambda: sim(dt=-1e-4), ("dt", "-0.0001", "(0, inf)")),
    ("dt above the RK4 stability limit", lambda: sim(dt=0.1), ("dt = 0.1", "RK4 stability limit", "use dt in (0,")),
    ("n_modes = 0", lambda: sim(n_modes=0), ("n_modes", "got 0", "[1, 4096]")),
    ("n_modes absurd for dt", lambda: sim(n_modes=200), ("dt = 0.0001", "n_modes = 200", "use dt in (0,")),
    ("duration shorter than a step", lambda: sim(duration=1e-6), ("duration", "1e-06", "dt = 0.0001")),
    ("unknown controller", lambda: sim(controller=LQR()), ("controller", "LQR", "Passive, PID, SMC, Skyhook")),
    ("unknown SMC boundary", lambda: vj.paper_smc(boundary="smooth"), ("SMC.boundary", "'smooth'", "'tanh'")),
    ("force limit 0", lambda: vj.Actuator(force_limit=0.0), ("Actuator.force_limit", "0.0", "(0, inf]")),
    ("stroke limit 0", lambda: vj.BumpStop(clearance=0.0), ("BumpStop.clearance", "0.0", "(0, inf)")),
    ("negative noise density", lambda: vj.Sensors(accelerometer=vj.Channel(noise_density=-1.0)),
     ("Sensors.accelerometer.noise_density", "-1.0", "[0, inf)")),
    ("sample rate not a whole fraction of 1/dt", lambda: sim(controller=vj.Skyhook(2e4, sensors=vj.Sensors(sample_rate=3e3))),
     ("Sensors.sample_rate", "3000", "divided by a whole number")),
    ("anti-aliasing corner above Nyquist", lambda: sim(controller=vj.Skyhook(2e4, sensors=vj.Sensors(anti_alias_hz=6e3))),
     ("Sensors.anti_alias_hz", "6000", "(0, 5000)")),
    ("negative sensor delay", lambda: vj.Sensors(delay=-1), ("Sensors.delay", "-1", "[0, 1000]")),
    ("sensors of the wrong type", lambda: vj.PID(1.0, 0.0, 0.0, sensors="ideal"), ("PID.sensors", "Sensors", "None")),
    ("negative bump-stop damping", lambda: vj.BumpStop(clearance=0.03, damping=-1.0),
     ("BumpStop.damping", "-1.0", "[0, inf)")),
    ("negative rate limit", lambda: vj.Actuator(rate_limit=-5e4), ("Actuator.rate_limit", "-50000", "(0, inf]")),
    ("third-order lag", lambda: vj.Actuator(order=3), ("Actuator.order", "3", "1 or 2")),
    ("bump stop too stiff for dt", lambda: sim(controller=vj.Passive(vj.Actuator(
        bump_stop=vj.BumpStop(clearance=0.03, stiffness=1e12)))), ("dt", "0.0001", "RK4 stability limit")),
    ("non-integer control period", lambda: sim(controller=vj.paper_pid(actuator=vj.Actuator(period=1.5e-4))),
     ("period", "0.00015", "whole multiple of dt")),
    ("negative approach", lambda: sim(approach=-10.0), ("Run.approach", "-10.0", "[0, inf)")),
    ("track of the wrong type", lambda: sim(track="german"), ("track", "str", "Profile")),
    ("profile with NaN amplitude", lambda: sim(track=ir.Profile(np.array([np.nan]), np.ones(1), np.ones(1))),
     ("track.amplitude", "finite", "finite")),
    ("unknown spectrum", lambda: ir.sample("chinese"), ("spectrum", "'chinese'", "'german'")),
    ("unknown comfort weighting", lambda: vj.comfort.gain("Wq", 1.0), ("weighting", "'Wq'", "'Wk'")),
    ("empty sweep speeds", lambda: vj.sweep(BOGIE, BRIDGE, None, []), ("speeds", "(0,)", "1-D")),
    ("unknown tuning objective", lambda: tuning.tune(BOGIE, BRIDGE, pid(), speeds=80.0, objective="comfort"),
     ("comfort", "objective", "rms_body_acc")),
    ("negative tuning force limit", lambda: tuning.tune(BOGIE, BRIDGE, pid(-5.0), speeds=80.0),
     ("force_limit", "-5.0", "(0, inf]")),
    ("tuning without a force limit", lambda: tuning.tune(BOGIE, BRIDGE, vj.paper_pid(), speeds=80.0),
     ("actuator.force_limit is required", "Actuator(force_limit=", "math.inf")),
    ("unknown tuning window", lambda: tuning.tune(BOGIE, BRIDGE, pid(), speeds=80.0, run=vj.Run(window="after")),
     ("window", "'after'", "crossing")),
    ("unknown optimiser", lambda: tuning.tune(BOGIE, BRIDGE, pid(), speeds=80.0, optimizer=tuning.Optimizer("sgd")),
     ("Optimizer.method", "'sgd'", "lbfgs")),
    ("zero optimiser iterations", lambda: tuning.tune(BOGIE, BRIDGE, pid(), speeds=80.0,
                                                      optimizer=tuning.Optimizer(max_steps=0)),
     ("Optimizer.max_steps", "0", "[1, 100000]")),
    ("negative penalty", lambda: tuning.parse("rms_body_acc", penalty=-1.0), ("Objective.penalty", "-1.0", ">= 0")),
    ("unknown metric name", lambda: vj.Metrics(names=("max_speed",)), ("metric names", "max_speed", "max_body_acc")),
    ("negative constraint limit", lambda: tuning.tune(BOGIE, BRIDGE, pid(), speeds=80.0, constraints={"max_stroke": -0.02}),
     ("max_stroke", "-0.02", "> 0 [m]")),
    ("unknown constraint", lambda: tuning.tune(BOGIE, BRIDGE, pid(), speeds=80.0, constraints={"stroke": 0.02}),
     ("constraint 'stroke'", "max_stroke")),
]

CONFIGS = [
    ("config: unknown section", toml("[vehicel]\npreset = 'paper_bogie'\n"), ("'vehicel'", "accepted", "vehicle")),
    ("config: unknown key", toml("[run]\nspeed_kmh = 300\nspeeed = 3\n"), ("[run]", "'speeed'", "speed_kmh")),
    ("config: malformed TOML", toml("[run\nspeed_kmh = 300\n"), ("scenario.toml", "not valid TOML", "line")),
    ("config: unknown controller type", toml("[controller]\ntype = 'lqr'\n"), ("[controller].type", "'lqr'", "pid")),
    ("config: string where a number goes", toml("[run]\ndt = 'small'\n"), ("[run].dt", "'small'", "number")),
    ("config: negative speed", toml("[run]\nspeed_kmh = -300\n"), ("[run].speed_kmh", "-300", "(0, inf)")),
    ("config: bad vehicle value", toml("[vehicle]\nmodel = 'sprung_mass'\nmass = 1000.0\nk = -5.0\n"),
     ("Vehicle.k", "-5", "[0, inf)")),
    ("config: missing bridge keys", toml("[bridge]\nL = 60.0\n"), ("[bridge]", "missing", "E, I, mu")),
    ("config: unknown sensor", toml("[controller]\ntype = 'skyhook'\n[sensors.gyroscope]\nnoise_density = 1e-4\n"),
     ("[sensors]", "'gyroscope'", "accelerometer")),
    ("config: negative noise density", toml("[controller]\ntype = 'pid'\n[sensors.accelerometer]\nnoise_density = -1e-4\n"),
     ("[sensors].accelerometer.noise_density", "-0.0001", "[0, inf)")),
    ("config: sample rate not a fraction of 1/dt", toml("[controller]\ntype = 'pid'\n[sensors]\nsample_rate = 3000.0\n"),
     ("[sensors].sample_rate", "3000", "divided by a whole number")),
    ("config: stroke limit 0", toml("[controller]\ntype = 'pid'\nstroke_limit = 0.0\n"),
     ("BumpStop.clearance", "0.0", "(0, inf)")),
]

CLI = [
    ("CLI: unknown vehicle", ["simulate", "--vehicle", "tram"], ("--vehicle", "'tram'", "bogie")),
    ("CLI: negative speed", ["simulate", "--speed-kmh", "-5"], ("--speed-kmh", "-5", "(0, inf)")),
    ("CLI: unknown track", ["simulate", "--track", "cobbles"], ("--track", "'cobbles'", "german-low")),
    ("CLI: negative approach", ["simulate", "--track", "german-low", "--approach", "-3"],
     ("--approach", "-3", "[0, inf)")),
    ("CLI: negative seed", ["simulate", "--track", "german-low", "--seed", "-1"], ("--seed", "-1", "[0,")),
    ("CLI: missing config file", ["simulate", "--config", "/no/such/scenario.toml"],
     ("/no/such/scenario.toml", "does not exist", "config file")),
    ("CLI: tune with zero force limit", ["tune", "--force-limit", "0"], ("--force-limit", "0", "(0, inf)")),
    ("CLI: resume without checkpoint", ["tune", "--resume"], ("--resume", "no checkpoint", "checkpoint.npz")),
    ("CLI: constraint without a limit", ["tune", "--constraint", "max_force"], ("--constraint", "METRIC=LIMIT", "max_force")),
    ("CLI: constraint with a zero limit", ["tune", "--constraint", "max_force=0"], ("max_force", "> 0 [N]")),
]


@pytest.fixture
def no_compilation(monkeypatch):
    def reached(*a, **k):
        raise AssertionError("reached a compiled entry point before the input was refused")
    monkeypatch.setattr(simulate_module, "rollout", reached)
    monkeypatch.setattr(sweep_module, "_run_group", reached)
    monkeypatch.setattr(loop, "run", reached)


def _check_message(msg, needles):
    for needle in needles:
        assert needle in msg, f"{needle!r} not in {msg!r}"
    assert "\n" not in msg.strip()


@pytest.mark.parametrize("label, call, needles", API, ids=[row[0] for row in API])
def test_api_refuses_bad_input_by_name(label, call, needles, no_compilation):
    with pytest.raises(ValueError) as info:
        call()
    _check_message(str(info.value), needles)


@pytest.mark.parametrize("label, load, needles", CONFIGS, ids=[row[0] for row in CONFIGS])
def test_config_files_are_validated(label, load, needles, tmp_path, no_compilation):
    with pytest.raises(ValueError) as info:
        load(tmp_path)
    _check_message(str(info.value), needles)


@pytest.mark.parametrize("label, argv, needles", CLI, ids=[row[0] for row in CLI])
def test_cli_turns_bad_input_into_one_line_and_status_2(label, argv, needles, tmp_path, capsys, no_compilation):
    out = ["--out", str(tmp_path / "out")]
    try:
        rc = main(argv + out)
    except SystemExit as exc:  # argparse's own refusals (unknown choices) exit from the parser
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    line = err.splitlines()[-1]
    _check_message(line, needles)


def test_the_table_is_at_least_twenty_inputs():
    assert len(API) + len(CONFIGS) + len(CLI) >= 20


if __name__ == "__main__":  # print the table of inputs and messages (for the notes)
    import contextlib
    import io
    import pathlib
    import tempfile

    import jax
    jax.config.update("jax_enable_x64", True)
    tmp = pathlib.Path(tempfile.mkdtemp())
    print("| input | message |\n|---|---|")
    for label, call, _ in API:
        try:
            call()
        except ValueError as exc:
            print(f"| {label} | {exc} |")
    for label, load, _ in CONFIGS:
        try:
            load(tmp)
        except ValueError as exc:
            print(f"| {label} | {exc} |")
    for label, argv, _ in CLI:
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                main(argv + ["--out", str(tmp / "out")])
            except SystemExit:
                pass
        print(f"| {label} `{' '.join(argv)}` | {err.getvalue().strip().splitlines()[-1]} |")
    # the hostile inputs of issue 19's fuzz classes (tests/test_hostile_inputs.py)
    import sys
    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from test_hostile_inputs import HOSTILE, MORE_API, NOMINAL, RUN, TRACED, traced_run
    for label, build, *_ in HOSTILE + MORE_API:
        try:
            build()
        except ValueError as exc:
            print(f"| {label} | {exc} |")
    # traced values (under jax.jit): the run's status
    for label, key, value, _ in TRACED:
        status, failed, _ = traced_run({**NOMINAL, key: value})
        print(f"| traced: {label} ({key} = {value:g}) | status: "
              f"{vj.trajectory.describe_status(status, failed, RUN.dt)} |")
