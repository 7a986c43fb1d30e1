"""Scenario files (TOML): the examples in configs/ load, and a run from a file equals the same run from Python."""

import json
import pathlib

import numpy as np
import pytest

import vbi_jax as vj
from vbi_app import config
from vbi_jax import irregularity as ir
from vbi_app.cli import main

CONFIGS = sorted((pathlib.Path(__file__).resolve().parents[1] / "configs").glob("*.toml"))


def test_there_are_example_configs_for_the_paper_cases():
    names = {p.stem for p in CONFIGS}
    assert {"paper_passive", "paper_pid", "paper_smc", "biggs", "rough_german_low"} <= names


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_every_example_config_loads(path):
    sc = config.load(path)
    assert isinstance(sc.vehicle, vj.Vehicle) and isinstance(sc.bridge, (vj.Bridge, vj.ModalBridge))
    assert sc.speed > 0 and isinstance(sc.run, vj.Run) and sc.run.dt > 0


def test_explicit_parameters_equal_the_presets():
    sc = config.load([p for p in CONFIGS if p.stem == "rough_german_low"][0])
    for name in ("body_mass", "body_inertia", "axle_offsets", "k", "c", "wheel_mass"):
        np.testing.assert_allclose(getattr(sc.vehicle, name), getattr(vj.paper_bogie(), name), rtol=0)
    for name in ("L", "E", "I", "mu", "c"):
        assert getattr(sc.bridge, name) == getattr(vj.paper_bridge(), name)
    assert sc.controller.actuator == vj.Actuator(force_limit=1000.0, tau=0.005)
    assert sc.run.approach == 200.0
    np.testing.assert_array_equal(sc.track.phase, ir.sample("german", level="low", seed=0).phase)


def test_a_run_from_a_file_equals_the_run_from_python(tmp_path):
    path = tmp_path / "pid.toml"
    path.write_text('[controller]\ntype = "pid"\nforce_limit = 800.0\n\n[run]\nspeed_kmh = 250\ndt = 4e-4\n'
                    'approach = 20.0\ntrack = "sine:0.001:25"\n')
    out = tmp_path / "run"
    assert main(["simulate", "--config", str(path), "--out", str(out)]) == 0
    peaks = json.loads((out / "peaks.json").read_text())
    tr = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(actuator=vj.Actuator(force_limit=800.0)), speed=250 / 3.6, run=vj.Run(dt=4e-4, approach=20.0), track=ir.sine(1e-3, 25.0))
    assert peaks["peaks"]["max_body_acc"] == pytest.approx(vj.summary(tr)["max_body_acc"], rel=1e-12)
    params = peaks["provenance"]["parameters"]
    assert params["config"] == str(path) and params["controller"] == "pid" and params["track"] == "sine:0.001:25"


def test_relative_csv_paths_are_taken_from_the_config_file(tmp_path):
    x = np.linspace(0.0, 100.0, 201)
    (tmp_path / "rail.csv").write_text("x_m,r_m\n" + "".join(f"{a},{1e-3 * np.sin(a / 5)}\n" for a in x))
    (tmp_path / "s.toml").write_text('[run]\ntrack = "csv:rail.csv"\n')
    sc = config.load(tmp_path / "s.toml")
    assert isinstance(sc.track, ir.TabulatedProfile) and sc.names["track"] == "csv:" + str(tmp_path / "rail.csv")


@pytest.mark.parametrize("text, needle", [
    ("[bridge]\nL = [25.0, 30.0]\nE = 2e11\nI = 0.1\nmu = 1e4\n", "[bridge].L must be a number"),
    ("[run]\ndt = [1e-4]\n", "[run].dt must be a number"),
    ("[run]\nspeed_kmh = [300.0, 200.0]\n", "[run].speed_kmh must be a number"),
    ("[vehicle]\npreset = [1]\n", "[vehicle].preset must be one of"),
    ("[bridge]\npreset = 3\n", "[bridge].preset must be one of"),
    ("[controller]\ntype = 'pid'\nforce_limit = [1.0]\n", "[controller].force_limit must be a number"),
    ("[run]\ntrack = 'cobbles'\n", "[run].track must be smooth"),
    ("[bridge]\nspans = [20.0, 20.0]\nmu = 1e4\n", "needs EI"),
    ("[bridge]\nspans = [20.0]\nEI = 1e10\nmu = 1e4\nwidth = 3\n", "[bridge] (with spans)"),
    ("[bridge]\nspans = [20.0]\nEI = 1e10\nmu = 1e4\n[[bridge.damage]]\nx0 = 18.0\nx1 = 22.0\nfraction = 0.2\n",
     "reaches past the bridge"),
    ("[bridge]\nspans = [20.0]\nEI = 1e10\nmu = 1e4\n[[bridge.damage]]\nx0 = 8.0\nx1 = 9.0\nfraction = 1.0\n",
     "Damage.fraction"),
    ("[bridge]\nspans = [20.0]\nEI = 1e10\nmu = 1e4\n[[bridge.supports]]\nx = 0.0\nkind = 'pinned'\n", "mechanism"),
    ("[bridge]\nspans = [20.0]\nEI = 1e10\nmu = 1e4\n[[bridge.supports]]\nx = 0.0\nstiff = 1\n",
     "[bridge.supports]"),
    ("[bridge]\nspans = [0.0, 20.0]\nEI = 1e10\nmu = 1e4\n", "Beam.spans"),
    ("[bridge]\nspans = [20.0]\nEI = 1e10\nmu = 1e4\nstatic_correction = 1\n", "static_correction must be true or false"),
])
def test_malformed_values_are_refused_by_name(text, needle, tmp_path):
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(ValueError) as info:
        config.load(tmp_path / "s.toml")
    assert needle in str(info.value)


def test_cli_refuses_run_flags_next_to_a_config(tmp_path, capsys):
    path = [p for p in CONFIGS if p.stem == "paper_pid"][0]
    rc = main(["simulate", "--config", str(path), "--speed-kmh", "200", "--out", str(tmp_path / "x")])
    assert rc == 2 and "--speed-kmh" in capsys.readouterr().err


def test_sensors_and_actuator_limits_from_a_scenario(tmp_path):
    p = tmp_path / "realistic.toml"
    p.write_text("[controller]\ntype = 'skyhook'\nc_sky = 2e4\nforce_limit = 2000.0\ntau = 5e-3\norder = 2\n"
                 "rate_limit = 2e5\nstroke_limit = 0.03\nbump_damping = 1e3\n"
                 "[sensors]\nsample_rate = 500.0\ndelay = 2\nseed = 4\n[sensors.accelerometer]\nnoise_density = 2e-4\n"
                 "[run]\nspeed_kmh = 200\ndt = 1e-4\n")
    sc = config.load(p)
    c = sc.controller
    assert c.actuator.order == 2 and c.actuator.rate_limit == 2e5 and c.actuator.bump_stop.clearance == 0.03
    assert c.actuator.bump_stop.damping == 1e3 and c.actuator.bump_stop.stiffness == vj.BumpStop(0.03).stiffness
    s = c.sensors
    assert (s.sample_rate, s.delay, int(s.seed), s.accelerometer.noise_density) == (500.0, 2, 4, 2e-4)
    assert s.accelerometer.bias == vj.Sensors().accelerometer.bias  # unnamed keys keep the defaults
    assert s.deflection == vj.Sensors().deflection and sc.names["sensors"] == "measured"
    passive = tmp_path / "passive.toml"
    passive.write_text("[controller]\ntype = 'passive'\nstroke_limit = 0.02\n")
    assert config.load(passive).controller.actuator.bump_stop.clearance == 0.02


def test_a_continuous_damaged_viaduct_from_a_file_equals_the_one_from_python(tmp_path):
    # configs/two_span_viaduct.toml: the FE bridge the file describes is the one fe_beam builds.
    from vbi_jax import fe_beam

    sc = config.load([p for p in CONFIGS if p.stem == "two_span_viaduct"][0])
    beam = fe_beam.Beam(spans=(20.0, 20.0), EI=2.4e10, mu=15e3, zeta=0.01, damage=(fe_beam.Damage(26.0, 28.0, 0.2),))
    ref = fe_beam.modal_bridge(beam, sc.run.n_modes)
    assert isinstance(sc.bridge, vj.ModalBridge) and sc.names["bridge"] == "fe"
    np.testing.assert_array_equal(np.asarray(sc.bridge.omega), ref.omega)
    np.testing.assert_array_equal(np.asarray(sc.bridge.ddphi), ref.ddphi)
    springs = tmp_path / "s.toml"
    springs.write_text("[bridge]\nspans = [20.0, 20.0]\nEI = 2.4e10\nmu = 15000.0\n[[bridge.supports]]\nx = 0.0\n"
                       "[[bridge.supports]]\nx = 20.0\nkind = 'spring'\nkv = 5e8\n[[bridge.supports]]\nx = 40.0\n"
                       "[run]\nn_modes = 3\n")
    elastic = config.load(springs).bridge
    stiff = fe_beam.modal_bridge(fe_beam.Beam(spans=(20.0, 20.0), EI=2.4e10, mu=15e3), 3)
    assert float(elastic.omega[0]) < float(stiff.omega[0])  # a soft middle bearing lowers the first mode
