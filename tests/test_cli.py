"""The command line: files written, bad input as one line and exit status 2."""

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from vbi_app.cli import main


def test_simulate_writes_csv_json_png(tmp_path, capsys):
    out = tmp_path / "sim"
    rc = main(["simulate", "--vehicle", "bogie", "--speed-kmh", "300", "--modes", "4", "--dt", "2e-4",
               "--duration", "1.0", "--controller", "pid", "--out", str(out)])
    assert rc == 0
    data = np.genfromtxt(out / "time_history.csv", delimiter=",", names=True)
    assert data.shape == (5000,)
    assert {"t_s", "body_disp_m", "body_acc_m_s2", "midspan_m", "force_1_N"} <= set(data.dtype.names)
    peaks = json.loads((out / "peaks.json").read_text())
    assert peaks["peaks"]["max_midspan"] == pytest.approx(np.max(np.abs(data["midspan_m"])), rel=1e-12)
    assert peaks["provenance"]["parameters"]["speed_kmh"] == 300.0
    assert (out / "response.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "max midspan deflection" in capsys.readouterr().out


@pytest.mark.parametrize("args, needle", [
    (["simulate", "--speed-kmh", "-5"], "--speed-kmh"),
    (["simulate", "--dt", "0"], "dt"),
    (["simulate", "--modes", "0"], "--modes must be an integer in [1, 4096]"),
    (["simulate", "--controller", "pid", "--kp", "-1"], "PID.kp"),
    (["simulate", "--controller", "smc", "--boundary", "smooth"], "SMC.boundary"),
    (["simulate", "--controller", "pid", "--period", "2.5e-4"], "period"),
    (["simulate", "--track", "cobblestone"], "--track must be smooth"),
    (["simulate", "--track", "sine:1e-3"], "--track sine"),
    (["simulate", "--track", "csv:/no/such/file.csv"], "no such file"),
    (["simulate", "--track", "german-low", "--approach", "-3"], "approach"),
])
def test_bad_input_is_one_line_exit_2(args, needle, tmp_path, capsys):
    rc = main(args + ["--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert needle in err and "\n" not in err and "Traceback" not in err


def test_unwritable_output_directory(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    rc = main(["simulate", "--duration", "0.1", "--out", str(blocker / "sub")])
    assert rc == 2
    assert "output directory" in capsys.readouterr().err


def test_module_entry_point_and_argparse_errors():
    r = subprocess.run([sys.executable, "-m", "vbi_app", "simulate", "--vehicle", "tram"], capture_output=True,
                       text=True)
    assert r.returncode == 2
    assert "invalid choice" in r.stderr and "Traceback" not in r.stderr


def test_sweep_command(tmp_path, capsys):
    out = tmp_path / "sw"
    rc = main(["sweep", "--controller", "passive", "--from-kmh", "200", "--to-kmh", "300", "--step-kmh", "50",
               "--dt", "2e-4", "--groups", "1", "--out", str(out)])
    assert rc == 0
    data = np.genfromtxt(out / "sweep.csv", delimiter=",", names=True)
    np.testing.assert_allclose(data["speed_kmh"], [200.0, 250.0, 300.0])
    import vbi_jax as vj
    one = vj.summary(vj.simulate(vj.paper_bogie(), vj.paper_bridge(), speed=250 / 3.6, run=vj.Run(dt=2e-4)))
    assert data["max_body_disp_m"][1] == pytest.approx(one["max_body_disp"], rel=1e-12)
    assert (out / "sweep.png").exists() and json.loads((out / "sweep.json").read_text())["peaks"]
    assert main(["sweep", "--from-kmh", "300", "--to-kmh", "200", "--out", str(out)]) == 2
    assert "--to-kmh" in capsys.readouterr().err


def test_tune_command_writes_json_and_figures(tmp_path, capsys):
    out = tmp_path / "tune"
    rc = main(["tune", "--controller", "skyhook", "--speeds-kmh", "250", "300", "--dt", "4e-4", "--max-steps", "2",
               "--force-limit", "500", "--window", "crossing", "--gradient", "reverse", "--quiet", "--out", str(out)])
    assert rc == 0
    data = json.loads((out / "tune.json").read_text())
    assert data["controller"] == "Skyhook" and data["settings"]["force_limit_N"] == 500.0
    assert data["settings"]["gradient"] == "reverse"
    assert data["settings"]["speeds_kmh"] == pytest.approx([250.0, 300.0])
    assert data["metrics"]["after"]["cost"] <= data["metrics"]["before"]["cost"]
    assert len(data["history"]["cost"]) == len(data["history"]["gains"]["c_sky"])
    for name in ("convergence.png", "body_acc.png", "sweep.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG", name
    rows = np.genfromtxt(out / "sweep.csv", delimiter=",", names=True)
    np.testing.assert_allclose(rows["speed_kmh"], [250.0, 300.0])
    assert "tuned: c_sky" in capsys.readouterr().out


def test_tune_the_realistic_problem_prints_training_and_validation(tmp_path, capsys):
    out = tmp_path / "real"
    rc = main(["tune", "--controller", "skyhook", "--speeds-kmh", "250", "--dt", "5e-4", "--max-steps", "1",
               "--sensors", "--rate-limit", "2e5", "--lag-order", "2", "--actuator-tau", "3e-3", "--stroke-limit", "0.03",
               "--track", "german-low", "--track-seeds", "1", "--approach", "30", "--noise-seeds", "0",
               "--holdout-speeds-kmh", "280", "--holdout-track-seeds", "7", "--holdout-noise-seeds", "5",
               "--window", "crossing", "--objective", "rms_body_acc_wk", "--quiet", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "validation (held out)" in text and "generalisation gap" in text
    data = json.loads((out / "tune.json").read_text())
    s = data["settings"]
    assert s["sensors"]["sample_rate_hz"] == 1000.0 and s["lag_order"] == 2 and s["bump_stop"]["clearance_m"] == 0.03
    rows = data["metrics"]["validation"]["after"]["entries"]
    assert [(round(r["speed_kmh"]), r["track"], r["seed"]) for r in rows] == [(280, 0, 5)]


@pytest.mark.parametrize("args, needle", [
    (["tune", "--force-limit", "-1"], "--force-limit"),
    (["tune", "--stroke-limit", "0"], "--stroke-limit"),
    (["tune", "--rate-limit", "-2"], "--rate-limit"),
    (["tune", "--noise-seeds", "1"], "no sensors"),
    (["tune", "--holdout-track-seeds", "3"], "rough --track"),
    (["tune", "--holdout-speeds-kmh", "-3"], "--holdout-speeds-kmh"),
    (["tune", "--force-limit", "0"], "--force-limit"),
    (["tune", "--actuator-tau", "-0.1"], "tau"),
    (["tune", "--max-steps", "0"], "--max-steps"),
    (["tune", "--speed-kmh", "0"], "--speed-kmh"),
    (["tune", "--speeds-kmh", "100", "-3"], "--speeds-kmh"),
    (["tune", "--robust", "--speeds-kmh", "100"], "--robust"),
    (["tune", "--objective", "comfort"], "comfort"),
    (["tune", "--perturb-mass", "1.5"], "body_mass"),
])
def test_tune_bad_input_is_one_line_exit_2(args, needle, tmp_path, capsys):
    out = tmp_path / "never"
    rc = main(args + ["--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert needle in err and "\n" not in err and "Traceback" not in err
    assert not out.exists()


def test_simulate_on_rough_track(tmp_path, capsys):
    out = tmp_path / "rough"
    rc = main(["simulate", "--speed-kmh", "250", "--dt", "4e-4", "--track", "german-high", "--seed", "3",
               "--approach", "40", "--out", str(out)])
    assert rc == 0
    peaks = json.loads((out / "peaks.json").read_text())
    params = peaks["provenance"]["parameters"]
    assert params["track"] == "german-high" and params["seed"] == 3 and params["approach_m"] == 40.0
    import vbi_jax as vj
    from vbi_jax import irregularity as ir

    tr = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), speed=250 / 3.6, run=vj.Run(dt=4e-4, approach=40.0), track=ir.sample("german", level="high", seed=3))
    assert peaks["peaks"]["sperling_wz"] == pytest.approx(vj.summary(tr)["sperling_wz"], rel=1e-12)


def test_simulate_a_car_with_secondary_actuators(tmp_path, capsys):
    out = tmp_path / "car"
    rc = main(["simulate", "--vehicle", "car", "--actuation", "secondary", "--controller", "pid", "--speed-kmh",
               "300", "--dt", "4e-4", "--duration", "0.8", "--out", str(out)])
    assert rc == 0
    data = np.genfromtxt(out / "time_history.csv", delimiter=",", names=True)
    names = set(data.dtype.names)
    assert {"wheel_disp_4_m", "contact_force_4_N", "force_2_N"} <= names and "force_3_N" not in names
    peaks = json.loads((out / "peaks.json").read_text())["peaks"]
    assert peaks["max_deck_acc"] > 0 and len(peaks["max_car_acc"]) == 1
    assert json.loads((out / "peaks.json").read_text())["provenance"]["parameters"]["vehicle"] == "car"


def test_compilation_cache_location_and_a_second_run_reusing_it(tmp_path):
    import os
    import subprocess
    import sys

    from vbi_app.cli import compilation_cache_dir

    assert compilation_cache_dir({"VBI_JAX_CACHE": "off"}) is None
    assert compilation_cache_dir({"VBI_JAX_CACHE": "/some/dir"}) == "/some/dir"
    assert compilation_cache_dir({"XDG_CACHE_HOME": "/x"}) == os.path.join("/x", "vbi-jax", "xla")
    cache = tmp_path / "cache"
    env = dict(os.environ, VBI_JAX_CACHE=str(cache))
    cmd = [sys.executable, "-m", "vbi_app", "simulate", "--speed-kmh", "250", "--dt", "4e-4", "--controller", "pid",
           "--out", str(tmp_path / "run")]
    subprocess.run(cmd, env=env, check=True, capture_output=True, timeout=600)
    entries = sorted(p.name for p in cache.iterdir())
    assert entries, "the first run wrote no compiled program"
    first = (tmp_path / "run" / "peaks.json").read_text()
    subprocess.run(cmd, env=env, check=True, capture_output=True, timeout=600)
    # the second run loads what the first compiled (nothing new to write) and writes the same peaks
    assert sorted(p.name for p in cache.iterdir()) == entries
    second = (tmp_path / "run" / "peaks.json").read_text()
    import json
    a, b = json.loads(first), json.loads(second)
    a.pop("provenance", None), b.pop("provenance", None)
    assert a == b


@pytest.mark.parametrize("extra, flag", [
    (["--speed-kmh", "300"], "--speed-kmh"),       # the parser's default value: still given, still refused
    (["--speed", "250"], "--speed-kmh"),           # an abbreviation argparse accepts
    (["--dt=1e-4"], "--dt"),
    (["--controller", "passive", "--kp", "11989"], "--controller, --kp"),
])
def test_an_option_beside_config_is_refused_even_at_its_default(tmp_path, capsys, extra, flag):
    out = tmp_path / "sim"
    config = str(pathlib.Path(__file__).resolve().parents[1] / "configs" / "paper_pid.toml")
    rc = main(["simulate", "--config", config, *extra, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and flag in err and "--config" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()  # refused before anything is created
