"""`pytest -m bench`: a smoke run of `vbi-jax bench` (quick, one repeat), so the benchmark cannot rot.
Excluded from the default run (it takes minutes and measures nothing the other tests check)."""

import json

import pytest

from vbi_app.cli import main


@pytest.mark.bench
def test_bench_quick_writes_json_and_markdown(tmp_path, capsys):
    assert main(["bench", "--repeats", "1", "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "bench.json").read_text())
    for key in ("rollout_over_floor", "grad_over_forward", "sweep_over_floor", "scipy_over_rollout",
                "modes_exponent", "grad_memory_1e6_gb", "tuner_memory_growth"):
        assert key in res["ratios"]
    assert res["ratios"]["grad_over_forward"]["value"] > 1.0
    assert res["baselines"]["numpy_rk4"]["max_rel_diff_vs_rollout"] < 1e-12
    assert "provenance" in res
    assert set(res["memory"]["tuner"]) == {"10000", "100000"}  # the tuner's own cost, by forward mode
    md = (tmp_path / "bench.md").read_text()
    assert "## Goals" in md and "value_and_grad" in md and "per-kernel probe" in md
    assert res["compile"]["simulate, paper bogie"]["compile_s"] > 0  # cold, in a fresh process
    assert "## Compile time of each entry point" in md
    assert res["ratios"]["hslm_envelope_s"]["value"] > 0 and "## EN 1991-2 envelope" in md
    assert res["envelope"].get("numba_agreement", 0.0) < 1e-9  # the floor computes the same peaks
    assert res["train_floor"].get("max_rel_diff", 0.0) < 1e-12  # the train's floor, the same trajectory
    # the same span by FE and in closed form: the same crossing (the FE frequencies, the tables)
    assert res["computed_modes"]["8-car train"]["body_acc_rel_diff"] < 1e-4 and "## Computed modes" in md
    assert "value_and_grad (forward mode" in capsys.readouterr().out


def test_loop_kernel_count_reads_the_time_loop_of_compiled_hlo():
    # Not a benchmark (nothing is timed): the HLO parser behind bench.md's profile. A chain of k
    # reductions per scan step cannot fuse into fewer than k kernels; the trip count is the scan's.
    import jax
    import jax.numpy as jnp

    from vbi_app.bench.hlo import loop_kernels

    def run(k):
        def body(x, _):
            for _ in range(k):
                x = x * 0.5 + jnp.sum(x)
            return x, None
        return jax.jit(lambda x: jax.lax.scan(body, x, None, length=777)[0]).lower(jnp.ones(5)).compile().as_text()

    one, nine = loop_kernels(run(1)), loop_kernels(run(9))
    assert one["trip_count"] == nine["trip_count"] == 777
    assert 1 <= one["kernels"] < nine["kernels"] and nine["kernels"] >= 9
    assert loop_kernels("HloModule empty") == {"trip_count": 0, "kernels": 0, "opcodes": {}}

    # A blocked loop: 300 outer iterations of an inner scan of 3 steps; kernels per step count the inner
    # body's kernels 3 times per outer iteration, the nested loop itself not.
    from vbi_app.bench.hlo import kernels_per_step

    def inner(x, _):
        for _ in range(9):
            x = x * 0.5 + jnp.sum(x)
        return x, None

    blocked = jax.jit(lambda x: jax.lax.scan(lambda c, _: (jax.lax.scan(inner, c, None, length=3)[0], None), x, None,
                                             length=300)[0]).lower(jnp.ones(5)).compile().as_text()
    loop = loop_kernels(blocked)
    assert loop["trip_count"] == 300 and loop["inner"]["trip_count"] == 3 and loop["inner"]["kernels"] >= 9
    assert loop["kernels_per_iteration"] == loop["kernels"] - 1 + 3 * loop["inner"]["kernels"]
    assert kernels_per_step(loop, 900) == loop["kernels_per_iteration"] / 3
    assert one["inner"] is None and kernels_per_step(one, 777) == one["kernels"]
