"""Vmapped sweeps: equal to single simulations, chunk- and shard-invariant, and the paper's Figs. 10–11."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import vbi_jax as vj
from vbi_jax.metrics import PEAKS, SUMMARY
from vbi_jax.sweep import METRIC_FIELDS, SweepResult

KMH = 1 / 3.6
COMFORT = ("rms_body_acc_wk", "rms_body_acc_wb", "sperling_wz")
FIELDS = ["max_body_disp", "t_max_body_disp", "max_body_acc", "t_max_body_acc", "max_midspan", "t_max_midspan",
          "rms_body_disp", "rms_body_acc", "rms_body_acc_wk", "rms_body_acc_wb", "sperling_wz"]


def test_sweep_result_carries_every_summary_metric():
    # SweepResult's metric fields are the metrics reducer's: one definition (vbi_jax.metrics.METRICS)
    assert set(METRIC_FIELDS) == set(SUMMARY) | {f"t_{n}" for n in PEAKS}
    assert set(METRIC_FIELDS) | {"speed", "n_steps", "dt", "status", "failed_step", "rms_window",
                                 "histories"} == set(SweepResult._fields)


def test_sweep_equals_single_simulations():
    speeds = np.array([60.0, 150.0, 300.0, 450.0]) * KMH
    res = vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), speeds)
    for i, v in enumerate(speeds):
        s = vj.summary(vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), speed=v))
        for f in FIELDS:
            # The comfort filters' 0.4 Hz high pass has poles 2.5e-4 from z = 1 at dt = 1e-4: it amplifies
            # the rounding difference between the chunked in-loop filter and the whole-record one to ~1e-9.
            rel = 1e-8 if f in COMFORT else 1e-10
            assert getattr(res, f)[i] == pytest.approx(s[f], rel=rel), (f, v)
        np.testing.assert_allclose(res.max_force[i], s["max_force"], rtol=1e-10)
        np.testing.assert_allclose(res.rms_window[i], s["rms_window"], rtol=1e-12)
    assert res.n_steps.tolist() == [int(round(((60 + 2.5) / v + 1) / 1e-4)) for v in speeds]


def test_chunked_grouped_and_unchunked_sweeps_are_equal():
    speeds = np.linspace(100, 400, 6) * KMH
    run = vj.Run(duration=0.8)
    a = vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.Passive(), speeds, run=run)
    b = vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.Passive(), speeds, run=run, batch_size=4)
    c = vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.Passive(), speeds[::-1], run=run, groups=3)
    for f in METRIC_FIELDS:
        np.testing.assert_allclose(getattr(b, f), getattr(a, f), rtol=1e-12, err_msg=f)
        np.testing.assert_allclose(getattr(c, f)[::-1], getattr(a, f), rtol=1e-12, err_msg=f)


def test_equal_groups_are_sorted_groups_of_one_size_and_as_few_as_nearly_pay():
    from vbi_jax.sweep import equal_groups

    lengths = np.array([9000, 12600, 10500, 12600, 9000, 10500, 9000, 12600, 10500, 9000, 12600, 10500])
    groups = equal_groups(lengths, 4)
    assert [len(g) for g in groups] == [4, 4, 4]  # three lengths: three groups, no padded step
    assert [set(lengths[g]) for g in groups] == [{9000}, {10500}, {12600}]
    assert sorted(np.concatenate(groups).tolist()) == list(range(lengths.size))
    assert [len(g) for g in equal_groups(np.full(64, 5000), 8)] == [64]  # one length: one group
    spread = equal_groups(np.arange(143), 8)
    assert [len(g) for g in spread] == [18] * 7 + [17] and all(a.max() < b.min() for a, b in zip(spread, spread[1:]))


def test_length_groups_share_one_compilation_and_change_nothing(caplog):
    import jax
    import logging

    speeds = np.array([140.0, 190.0, 260.0, 330.0, 410.0, 470.0]) * KMH  # six different crossing lengths
    run = vj.Run(dt=2.5e-4)
    one = vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), speeds, run=run, groups=1)
    jax.config.update("jax_log_compiles", True)
    try:
        with caplog.at_level(logging.WARNING):
            three = vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), speeds[::-1], run=run, groups=3)
    finally:
        jax.config.update("jax_log_compiles", False)
    compiled = [r for r in caplog.records if "Finished XLA compilation of jit(_run_group)" in r.getMessage()]
    assert len(compiled) == 1, [r.getMessage() for r in compiled]  # three groups (of two), one program
    for f in METRIC_FIELDS:
        np.testing.assert_allclose(getattr(three, f)[::-1], getattr(one, f), rtol=1e-12, err_msg=f)


def test_a_traced_step_count_skips_chunks_and_keeps_values_and_gradients():
    import jax

    from vbi_jax.pytree import replace

    c = vj.plan(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), speed=300 * KMH, run=vj.Run(dt=2e-4))
    longer = replace(c, n_steps=c.n_steps + 3000)  # 3000 padded steps the loop need not run

    def rms(kp, crossing, n_run=None):
        pid = replace(crossing.controller, kp=kp)
        crossing = replace(crossing, controller=pid, n_valid=c.n_steps, n_run=n_run)
        return vj.rollout(crossing, vj.Metrics(names=("rms_body_acc",)), vj.Executor(block=1, chunk=1000))["rms_body_acc"]

    ref = [float(v) for v in jax.value_and_grad(rms)(11989.0, c)]
    skipped = [float(v) for v in jax.value_and_grad(rms)(11989.0, longer, c.n_steps)]  # reverse mode, chunks skipped
    assert skipped[0] == pytest.approx(ref[0], rel=1e-13) and skipped[1] == pytest.approx(ref[1], rel=1e-10)
    assert float(jax.jvp(lambda kp: rms(kp, longer, c.n_steps), (11989.0,), (1.0,))[1]) == pytest.approx(ref[1], rel=1e-10)


def test_parameter_batches_and_histories():
    base = vj.paper_bridge()
    Es = base.E * np.array([0.8, 1.0, 1.2])
    bridges = [vj.Bridge(L=base.L, E=E, I=base.I, mu=base.mu, c=base.c) for E in Es]
    res = vj.sweep(vj.paper_bogie(), vj.batch(bridges), vj.paper_pid(), 300 * KMH, histories=True)
    for i, br in enumerate(bridges):
        tr = vj.simulate(vj.paper_bogie(), br, vj.paper_pid(), speed=300 * KMH)
        assert res.max_midspan[i] == pytest.approx(float(np.max(np.abs(tr.midspan))), rel=1e-10)
        np.testing.assert_allclose(res.histories.body_acc[i, :len(tr.t)], tr.body_acc, rtol=1e-10, atol=1e-14)
    assert res.max_midspan[0] > res.max_midspan[2]  # a stiffer span deflects less
    plain = vj.sweep(vj.paper_bogie(), vj.batch(bridges), vj.paper_pid(), 300 * KMH)  # in-loop metrics
    for f in FIELDS + ["max_force", "t_max_force", "rms_window"]:
        np.testing.assert_allclose(getattr(res, f), getattr(plain, f), rtol=1e-12, err_msg=f)
    gains = vj.batch([vj.PID(kp, 42264.0, 20765.0) for kp in (6000.0, 11989.0, 24000.0)])
    by_gain = vj.sweep(vj.paper_bogie(), vj.paper_bridge(), gains, 300 * KMH, run=vj.Run(window="crossing"))
    assert by_gain.rms_window[0, 1] == pytest.approx(62.5 / (300 * KMH))
    assert np.all(np.diff(by_gain.max_body_disp) < 0)  # stiffer PID, less body motion


def test_bad_sweep_input():
    with pytest.raises(ValueError, match="speeds"):
        vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.Passive(), [])
    with pytest.raises(ValueError, match="speeds"):
        vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.Passive(), [80.0, -1.0])
    with pytest.raises(ValueError, match="batch length"):
        vj.sweep(vj.paper_bogie(), vj.batch([vj.paper_bridge()] * 2), vj.Passive(), [80.0, 90.0, 100.0])
    with pytest.raises(ValueError, match="batch_size"):
        vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.Passive(), [80.0], batch_size=0)
    with pytest.raises(ValueError, match="Run.window"):
        vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.Passive(), [80.0], run=vj.Run(window="all"))
    with pytest.raises(ValueError, match="run must be a vbi_jax.Run"):
        vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.Passive(), [80.0], run={"dt": 1e-4})


SHARD_SCRIPT = textwrap.dedent("""
    import json, jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np, vbi_jax as vj
    assert jax.device_count() == 2, jax.devices()
    speeds = np.linspace(150, 350, 5) / 3.6
    args = (vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), speeds)
    a = vj.sweep(*args, run=vj.Run(duration=0.8))
    b = vj.sweep(*args, run=vj.Run(duration=0.8), devices=jax.devices()[:1])
    print(json.dumps({"sharded": a.max_body_acc.tolist(), "single": b.max_body_acc.tolist(),
                      "mid_a": a.max_midspan.tolist(), "mid_b": b.max_midspan.tolist()}))
""")


def test_sharded_sweep_equals_unsharded():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, "-c", SHARD_SCRIPT], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    np.testing.assert_allclose(out["sharded"], out["single"], rtol=1e-12)
    np.testing.assert_allclose(out["mid_a"], out["mid_b"], rtol=1e-12)


@pytest.fixture(scope="module")
def paper_sweeps():
    # The paper's grid, 28.8–540 km/h in 3.6 km/h steps (143 speeds).  dt = 2e-4 s halves the cost; at
    # ω4·dt = 0.012 the RK4 error is ~1e-9 relative, far below these tolerances (checked at one speed).
    speeds = np.arange(28.8, 540.0 + 1e-9, 3.6) * KMH
    run = lambda c: vj.sweep(vj.paper_bogie(), vj.paper_bridge(), c, speeds, run=vj.Run(dt=2e-4), groups=4)  # noqa: E731
    return speeds / KMH, run(vj.Passive()), run(vj.paper_pid())


def _local_peak(kmh, values, lo, hi):
    """The largest local maximum (above its left neighbour, not below its right one) in [lo, hi] km/h."""
    i = np.arange(1, len(values) - 1)
    is_max = (values[i] > values[i - 1]) & (values[i] >= values[i + 1]) & (kmh[i] >= lo) & (kmh[i] <= hi)
    assert is_max.any(), f"no local maximum in [{lo}, {hi}] km/h"
    j = i[is_max][np.argmax(values[i][is_max])]
    return values[j], kmh[j]


def test_paper_speed_sweep(paper_sweeps):
    kmh, passive, pid = paper_sweeps
    assert len(kmh) == 143
    peak, at = passive.max_body_disp.max(), kmh[np.argmax(passive.max_body_disp)]
    assert peak == pytest.approx(0.015, rel=0.10) and abs(at - 133.0) <= 12.0
    peak, at = pid.max_body_disp.max(), kmh[np.argmax(pid.max_body_disp)]
    assert peak == pytest.approx(0.0102, rel=0.15) and abs(at - 111.0) <= 8.0
    for res in (passive, pid):  # a local maximum near 40 km/h
        _, at = _local_peak(kmh, res.max_body_disp, 28.8, 80.0)
        assert abs(at - 40.0) <= 10.0
    _, at1 = _local_peak(kmh, passive.max_midspan, 28.8, 80.0)
    _, at2 = _local_peak(kmh, passive.max_midspan, 100.0, 200.0)
    assert abs(at1 - 40.0) <= 10.0 and abs(at2 - 149.0) <= 10.0
    one = vj.summary(vj.simulate(vj.paper_bogie(), vj.paper_bridge(), speed=133.2 * KMH))
    i = int(np.argmin(np.abs(kmh - 133.2)))
    assert passive.max_body_disp[i] == pytest.approx(one["max_body_disp"], rel=1e-4)
