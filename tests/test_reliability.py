"""Diverging runs reported, results written strictly and atomically, tuning that survives being killed."""

import json
import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
import zipfile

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


def _damaged(tmp_path, name, edit):
    """A copy of a real one-iteration checkpoint with ``edit(arrays)`` applied (a dict of its arrays)."""
    good = tmp_path / "good.npz"
    if not good.exists():
        tuning.tune(BOGIE, BRIDGE, PID, checkpoint=tuning.Checkpoint(good), **dict(KW, optimizer=tuning.Optimizer(max_steps=1)))
    arrays = io.read_npz(good)
    edit(arrays)
    path = tmp_path / name
    io.write_npz(path, **arrays)
    return path


def _set(key, value):
    return lambda a: a.__setitem__(key, value)


def _drop(key):
    return lambda a: a.pop(key)


@pytest.mark.parametrize("name, edit, message", [
    ("nan_state", lambda a: a.__setitem__("state_0", np.full_like(a["state_0"], np.nan)), "state leaf 0 is not finite"),
    ("huge_iteration", _set("iteration", np.asarray(10**12)), r"iteration must be a whole number in \[0, 1\]"),
    ("negative_iteration", _set("iteration", np.asarray(-1)), "iteration must be a whole number"),
    ("float_iteration", _set("iteration", np.asarray(0.5)), "iteration must be a whole number"),
    ("missing_state", _drop("state_0"), "'state_0' is missing"),
    ("missing_history", _drop("hist_cost"), "'hist_cost' is missing"),
    ("missing_bookkeeping", _drop("loop_best_theta"), "'loop_best_theta' is missing"),
    ("missing_iteration", _drop("iteration"), "iteration must be a whole number"),
    ("missing_version", _drop("version"), "not a vbi-jax tuning checkpoint"),
    ("wrong_shape", lambda a: a.__setitem__("state_0", np.zeros(np.shape(a["state_0"]) + (2,))), "has shape"),
    ("wrong_kind", lambda a: a.__setitem__("state_0", a["state_0"].astype(str)), "has dtype"),
    ("short_history", lambda a: a.__setitem__("hist_cost", a["hist_cost"][:1]), "rows, expected 2"),
    ("nan_best", lambda a: a.__setitem__("loop_best_theta", np.full_like(a["loop_best_theta"], np.nan)),
     "loop_best_theta must hold finite numbers"),
])
def test_a_checkpoint_is_checked_whole_on_resume(tmp_path, name, edit, message):
    # The right problem's digest is not enough: every array present with its shape and kind, the state
    # finite, the iteration within [0, max_steps]; one line naming the file, before any iteration runs.
    path = _damaged(tmp_path, f"{name}.npz", edit)
    one = dict(KW, optimizer=tuning.Optimizer(max_steps=1))
    with pytest.raises(ValueError, match=message) as err:
        tuning.tune(BOGIE, BRIDGE, PID, checkpoint=tuning.Checkpoint(path, resume=True), **one)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_a_truncated_or_corrupted_checkpoint_is_reported_as_damaged(tmp_path):
    path = _damaged(tmp_path, "copy.npz", lambda a: None)
    raw = path.read_bytes()
    one = dict(KW, optimizer=tuning.Optimizer(max_steps=1))
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(raw[: len(raw) // 2])
    member = zipfile.ZipFile(path).getinfo("state_0.npy")
    name_len, extra_len = struct.unpack("<HH", raw[member.header_offset + 26:member.header_offset + 30])
    last = member.header_offset + 30 + name_len + extra_len + member.compress_size - 1
    flipped = bytearray(raw)
    flipped[last] ^= 0xFF  # the first array's last stored byte: its CRC no longer matches
    corrupted = tmp_path / "corrupted.npz"
    corrupted.write_bytes(bytes(flipped))
    for bad in (truncated, corrupted):
        with pytest.raises(ValueError, match="damaged|cannot be read") as err:
            tuning.tune(BOGIE, BRIDGE, PID, checkpoint=tuning.Checkpoint(bad, resume=True), **one)
        assert str(bad) in str(err.value) and "Traceback" not in str(err.value)
    # the intact copy still resumes
    assert tuning.tune(BOGIE, BRIDGE, PID, checkpoint=tuning.Checkpoint(path, resume=True), **one).status


def test_ctrl_c_ends_the_command_line_with_status_130_and_one_line(tmp_path):
    # SIGINT in the middle of a long sweep: exit status 130 (never 0, never a traceback), one line saying so.
    out = tmp_path / "sweep"
    proc = subprocess.Popen([sys.executable, "-m", "vbi_app", "sweep", "--from-kmh", "100", "--to-kmh", "400",
                             "--step-kmh", "0.5", "--dt", "2e-4", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    seen = []
    reader = threading.Thread(target=lambda: seen.extend(iter(lambda: proc.stderr.read(1), b"")), daemon=True)
    reader.start()
    try:
        deadline = time.time() + 240
        while b"sweep [" not in bytes(b"".join(seen)) and time.time() < deadline and proc.poll() is None:
            time.sleep(0.1)  # until the sweep reports progress: the command is running, its handler set
        assert proc.poll() is None, "the sweep ended before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
        reader.join(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = b"".join(seen)
    lines = [line for line in err.decode().replace("\r", "\n").splitlines() if line.strip()]
    assert proc.returncode == 130, err.decode()[-2000:]
    assert lines[-1].startswith("vbi-jax: interrupted") and "Traceback" not in err.decode()


def _processes_naming(text: str) -> list[int]:
    """The pids of this machine's processes whose command line contains ``text``."""
    pids = []
    for entry in os.listdir("/proc"):
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                if entry.isdigit() and text.encode() in f.read():
                    pids.append(int(entry))
        except OSError:
            continue
    return pids


def _reproduce_with_running_lanes(args: list[str], out, **popen) -> subprocess.Popen:
    """``vbi-jax reproduce`` with ``args`` in a subprocess, once its parent and both lanes are running (their
    command lines name ``out``)."""
    proc = subprocess.Popen([sys.executable, "-m", "vbi_app", "reproduce", *args], **popen)
    deadline = time.time() + 120
    while len(_processes_naming(str(out))) < 3 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)
    if proc.poll() is not None or len(_processes_naming(str(out))) < 3:
        proc.kill()
        pytest.fail("the lanes did not start")
    return proc


def _lanes_left(out, within: float) -> list[int]:
    """The processes naming ``out`` still running after up to ``within`` seconds; killed, so that a failure
    leaves nothing running."""
    deadline = time.time() + within
    while _processes_naming(str(out)) and time.time() < deadline:
        time.sleep(0.2)
    left = _processes_naming(str(out))
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    return left


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc to find the lanes")
def test_sigterm_stops_reproduce_and_its_lanes(tmp_path):
    # `kill` (SIGTERM) of a parallel reproduce: it interrupts its lanes as Ctrl-C does instead of leaving them
    # running on their own, and exits with 143 (128 + 15) and the one line.
    out = tmp_path / "marker-sigterm-lanes"
    proc = _reproduce_with_running_lanes(["--quick", "--only", "paper,hslm", "--jobs", "2", "--out", str(out / "paper"),
                                          "--hslm-out", str(out / "hslm")], out,
                                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err.decode()[-2000:]
    assert "vbi-jax: interrupted" in err.decode()
    assert not _lanes_left(out, within=30), "a lane outlived reproduce"


def test_ctrl_c_inside_a_garbage_collector_callback_still_stops_the_command(tmp_path):
    # CPython discards an exception raised in a gc callback (jax registers one, and a SIGINT's handler often runs
    # in it while a program is traced): the command ran on to its end and wrote its files. Now the signal is
    # delivered again outside the callback, and the command stops before writing anything.
    out = tmp_path / "sim"
    code = f"""
import gc, os, signal, sys
from vbi_app import cli
armed = [True]
def interrupt_inside(phase, info):
    handler = signal.getsignal(signal.SIGINT)
    if armed and phase == "start" and callable(handler) and handler is not signal.default_int_handler:
        armed.clear()  # the command's handler is installed: Ctrl-C now, handled inside this callback
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(10000):
            pass
gc.callbacks.append(interrupt_inside)
sys.exit(cli.main(["simulate", "--speed-kmh", "300", "--dt", "4e-4", "--duration", "0.2", "--out", {str(out)!r}]))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 130, proc.stderr[-2000:]
    assert "vbi-jax: interrupted" in proc.stderr and "Exception ignored" not in proc.stderr, proc.stderr[-2000:]
    assert not (out / "time_history.csv").exists(), "the command ran on after Ctrl-C"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
@pytest.mark.parametrize("after", [1.0, 6.0])
def test_a_killed_reproduce_leaves_no_lane_running(tmp_path, after):
    # `kill -9` of a parallel reproduce, which no handler sees: the kernel stops its lanes (PR_SET_PDEATHSIG)
    # instead of leaving them running on their own; a lane whose parent died while it was starting (1 s: still
    # importing) stops on its own. The published stages (minutes each) are started so that without it both
    # lanes would outlive the deadline; with it they stop within seconds.
    out = tmp_path / "marker-sigkill-lanes"
    proc = _reproduce_with_running_lanes(["--only", "paper,tuning", "--jobs", "2", "--out", str(out / "paper"),
                                          "--tuning-out", str(out / "tuning")], out,
                                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(after)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert not _lanes_left(out, within=20), "a lane outlived a killed reproduce"


def test_a_result_set_is_checked_before_the_run_and_written_whole(tmp_path, capsys):
    # peaks.json is a directory: refused before the run, the previous time_history.csv untouched
    out = tmp_path / "sim"
    (out / "peaks.json").mkdir(parents=True)
    (out / "time_history.csv").write_text("previous run\n")
    args = ["simulate", "--speed-kmh", "300", "--dt", "4e-4", "--duration", "0.2", "--out"]
    assert main([*args, str(out)]) == 2
    assert "peaks.json" in capsys.readouterr().err and (out / "time_history.csv").read_text() == "previous run\n"
    # an --out below a file: refused, nothing created
    (tmp_path / "file").write_text("x")
    assert main([*args, str(tmp_path / "file" / "sim")]) == 2
    assert "is a file" in capsys.readouterr().err
    # a sweep that validation refuses (dt past RK4's limit for this vehicle) creates no folder
    assert main(["sweep", "--from-kmh", "100", "--to-kmh", "120", "--dt", "0.05", "--out", str(tmp_path / "sw")]) == 2
    assert not (tmp_path / "sw").exists()


def _signalling_after_the_first_file(monkeypatch, sig) -> list:
    """``io.write_bytes_atomic`` sending this process ``sig`` once its first file is written; the names
    written so far."""
    written = []
    real = io.write_bytes_atomic

    def write_and_signal(path, data):
        out = real(path, data)
        written.append(path.name)
        if len(written) == 1:
            os.kill(os.getpid(), sig)  # held back until the set is whole
        return out
    monkeypatch.setattr(io, "write_bytes_atomic", write_and_signal)
    return written


def test_sigint_while_a_result_set_is_written_arrives_after_its_last_file(tmp_path, monkeypatch):
    written = _signalling_after_the_first_file(monkeypatch, signal.SIGINT)
    files = {"a.csv": b"1\n", "b.json": b"{}\n", "c.png": b"\x89PNG"}
    # Python's own handler, whatever this process inherited (a worker restarted after a crash ignores
    # SIGINT, and write_set rightly keeps an ignored interrupt ignored)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            io.write_set(tmp_path / "set", files)
            time.sleep(1.0)  # (never reached if the interrupt arrives at once, as it should)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert written == list(files) and all((tmp_path / "set" / n).read_bytes() == d for n, d in files.items())


def test_sigterm_while_a_result_set_is_written_arrives_after_its_last_file(tmp_path, monkeypatch):
    # (through a handler of the test's: the default action would end the test's process)
    written, received = _signalling_after_the_first_file(monkeypatch, signal.SIGTERM), []
    files = {"a.csv": b"1\n", "b.json": b"{}\n"}
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: received.append(list(written)))
    try:
        io.write_set(tmp_path / "set", files)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert received == [list(files)]  # delivered once, after the last file
