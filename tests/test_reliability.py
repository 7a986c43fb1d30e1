"""Diverging runs reported, results written strictly and atomically, tuning that survives being killed."""

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import tuning
import vbi_jax as vj
from tuning import loop
from vbi_app.cli import main
from vbi_jax import io
from vbi_jax.trajectory import MAX_STROKE

BOGIE, BRIDGE = vj.paper_bogie(), vj.paper_bridge()
SPEED = 300 / 3.6
WILD = vj.PID(1e9, 1.0, 1e9)  # far beyond RK4's stability at dt = 1e-4 s: the loop blows up in a few steps


def test_a_diverging_rollout_is_flagged_with_its_step():
    ok = vj.simulate(BOGIE, BRIDGE, vj.paper_pid(), speed=SPEED, run=vj.Run(dt=4e-4))
    assert int(ok.status) == 0 and int(ok.failed_step) == -1
    assert ok.check() is ok
    bad = vj.simulate(BOGIE, BRIDGE, WILD, speed=SPEED, run=vj.Run(dt=1e-4, duration=0.05))
    k = int(bad.failed_step)
    assert int(bad.status) in (1, 2) and 0 < k < 100
    stroke = np.abs(np.asarray(bad.point_disp - bad.wheel_disp))
    # before the flagged step the run was finite and within bounds; at it, it was not
    assert np.all(np.isfinite(stroke[:k])) and stroke[:k].max() <= MAX_STROKE
    assert not (np.isfinite(stroke[k]).all() and stroke[k].max() <= 1.0)
    with pytest.raises(vj.DivergedError, match=rf"at step {k} \(t = "):
        vj.simulate(BOGIE, BRIDGE, WILD, speed=SPEED, run=vj.Run(dt=1e-4, duration=0.05), check=True)
    with pytest.raises(vj.DivergedError):
        bad.check()


def test_sweep_reports_failed_entries_only():
    gains = vj.batch([vj.paper_pid(), WILD])
    for histories in (False, True):
        res = vj.sweep(BOGIE, BRIDGE, gains, SPEED, run=vj.Run(dt=1e-4, duration=0.05), histories=histories, progress=False)
        assert res.status[0] == 0 and res.failed_step[0] == -1 and res.status[1] > 0
        assert res.failures() == [f"entry 1 (300 km/h): {vj.STATUS[res.status[1]]} at step {res.failed_step[1]} "
                                  f"(t = {res.failed_step[1] * 1e-4:.6g} s)"]


def test_cli_reports_divergence_and_writes_strict_json(tmp_path, capsys):
    out = tmp_path / "wild"
    rc = main(["simulate", "--controller", "pid", "--kp", "1e9", "--kd", "1e9", "--duration", "0.05",
               "--out", str(out)])
    assert rc == 1
    err = capsys.readouterr().err
    assert "diverged" in err and "at step" in err and "Traceback" not in err
    text = (out / "peaks.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    peaks = json.loads(text)["peaks"]
    assert "at step" in peaks["status"]


def test_tuning_treats_an_out_of_bounds_start_as_infeasible():
    # Finite but unphysical (metres of stroke) counts as infeasible: the start is backed off until it is not.
    r = tuning.tune(BOGIE, BRIDGE, vj.PID(1e9, 1.0, 1e9, vj.Actuator(math.inf)), speeds=SPEED,
                    run=vj.Run(dt=1e-4, duration=0.05), optimizer=tuning.Optimizer(max_steps=2))
    assert r.backoffs > 0 and np.isfinite(r.metrics["after"]["cost"])
    tr = vj.simulate(BOGIE, BRIDGE, r.controller, speed=SPEED, run=vj.Run(dt=1e-4, duration=0.05))
    assert int(tr.status) == 0


def test_json_and_npz_results_are_strict_and_pickle_free(tmp_path):
    p = io.write_json(tmp_path / "a.json", {"x": float("nan"), "y": [1.0, float("inf")], "z": np.float32(2.5),
                                            "n": np.arange(3)})
    assert json.loads(p.read_text()) == {"x": None, "y": [1.0, None], "z": 2.5, "n": [0, 1, 2]}
    q = io.write_npz(tmp_path / "b.npz", a=np.ones(3), s=np.asarray("text"))
    back = io.read_npz(q)
    assert back["a"].tolist() == [1.0, 1.0, 1.0] and str(back["s"]) == "text"
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    os.replace(tmp_path / "obj.npy", tmp_path / "obj.npz")
    with pytest.raises(Exception):
        io.read_npz(tmp_path / "obj.npz")
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]  # no temporary left behind


PID = vj.paper_pid(vj.Actuator(force_limit=1000.0, tau=5e-3))
KW = dict(speeds=SPEED, run=vj.Run(dt=4e-4), optimizer=tuning.Optimizer(max_steps=8))


def test_an_interrupted_tuning_resumes_to_the_same_gains(tmp_path, monkeypatch):
    full = tuning.tune(BOGIE, BRIDGE, PID, **KW)
    ckpt = tmp_path / "ckpt.npz"

    def interrupt(self, it, *args):
        if it == 3:
            raise KeyboardInterrupt
    with monkeypatch.context() as m:
        m.setattr(loop.Progress, "__call__", interrupt)
        with pytest.raises(KeyboardInterrupt):
            tuning.tune(BOGIE, BRIDGE, PID, checkpoint=tuning.Checkpoint(ckpt, every=1), **KW)
    assert int(io.read_npz(ckpt)["iteration"]) == 2
    resumed = tuning.tune(BOGIE, BRIDGE, PID, checkpoint=tuning.Checkpoint(ckpt, resume=True), **KW)
    # the step is a pure function of the saved state: the same iterations, bit for bit
    assert resumed.gains() == full.gains()
    assert resumed.evaluations == full.evaluations and resumed.status == full.status
    np.testing.assert_array_equal(resumed.history["cost"], full.history["cost"])
    with pytest.raises(ValueError, match="different tuning problem"):
        tuning.tune(BOGIE, BRIDGE, vj.paper_pid(vj.Actuator(force_limit=900.0, tau=5e-3)),
                    checkpoint=tuning.Checkpoint(ckpt, resume=True), **KW)
    (tmp_path / "junk.npz").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot be read"):
        tuning.tune(BOGIE, BRIDGE, PID, checkpoint=tuning.Checkpoint(tmp_path / "junk.npz", resume=True), **KW)
    with pytest.raises(ValueError, match="Checkpoint.path must be a file path"):
        tuning.tune(BOGIE, BRIDGE, PID, checkpoint=tuning.Checkpoint(None, resume=True), **KW)


def test_a_killed_tuning_resumes_to_the_uninterrupted_gains(tmp_path):
    # The CLI in a subprocess, SIGKILLed once its checkpoint holds two iterations; every file seen on the
    # way is complete (atomic writes); `--resume` then ends with the gains of an uninterrupted run.
    args = ["tune", "--speed-kmh", "300", "--dt", "4e-4", "--actuator-tau", "0.005", "--optimizer", "adam",
            "--max-steps", "40", "--rtol", "0", "--checkpoint-every", "1", "--quiet"]
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "vbi_app", *args, "--out", str(killed)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ckpt = killed / "checkpoint.npz"
    deadline = time.time() + 300
    seen = 0
    try:
        while time.time() < deadline and proc.poll() is None:
            if ckpt.exists():
                seen = int(io.read_npz(ckpt)["iteration"])  # always a whole file, never a partial one
                if seen >= 2:
                    break
            time.sleep(0.01)
        assert proc.poll() is None, "the tuning finished before it could be killed: " + proc.stderr.read().decode()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert seen >= 2 and not (killed / "tune.json").exists()
    assert int(io.read_npz(ckpt)["iteration"]) >= 2
    assert main([*args, "--out", str(killed), "--resume"]) == 0
    fresh = tmp_path / "fresh"
    assert main([*args, "--out", str(fresh)]) == 0
    a = json.loads((killed / "tune.json").read_text())
    b = json.loads((fresh / "tune.json").read_text())
    assert a["tuned_gains"] == b["tuned_gains"] and a["evaluations"] == b["evaluations"]
    assert main(["tune", "--speed-kmh", "300", "--out", str(tmp_path / "none"), "--resume"]) == 2


def test_every_results_file_is_written_through_the_atomic_writers():
    # Results leave the packages only through vbi_jax.io (temporary name + rename); a direct savefig,
    # np.save, json.dump or open(..., "w") elsewhere would bypass it.
    import pathlib
    import re

    root = pathlib.Path(__file__).resolve().parents[1]
    direct = re.compile(r"\.savefig\(|np\.save[z]?\(|json\.dump\(|open\([^)]*['\"][wa]b?['\"]")
    offenders = [f"{p.relative_to(root)}:{i}" for pkg in ("vbi_jax", "tuning", "vbi_app") for p in (root / pkg).rglob("*.py")
                 if p.name != "io.py" for i, line in enumerate(p.read_text().splitlines(), 1) if direct.search(line)]
    assert offenders == []


def test_a_checkpoint_of_another_problem_is_refused(tmp_path):
    # Same settings and start, different bridge or duration: the checkpoint's digest of the problem differs.
    ckpt = tmp_path / "c.npz"
    one = dict(KW, optimizer=tuning.Optimizer(max_steps=1))
    tuning.tune(BOGIE, BRIDGE, PID, checkpoint=tuning.Checkpoint(ckpt), **one)
    other = vj.Bridge(L=30.0, E=BRIDGE.E, I=BRIDGE.I, mu=BRIDGE.mu, c=BRIDGE.c)
    for bridge, run in ((other, KW["run"]), (BRIDGE, vj.Run(dt=4e-4, duration=0.5))):
        with pytest.raises(ValueError, match="different tuning problem"):
            tuning.tune(BOGIE, bridge, PID, checkpoint=tuning.Checkpoint(ckpt, resume=True), **dict(one, run=run))
