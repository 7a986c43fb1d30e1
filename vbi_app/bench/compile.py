"""Compile time of each entry point, cold: every case runs in a fresh Python process with no
persistent compilation cache, calls its entry point twice and reports the first call, the second
(warm) call; the compile time is their difference (what a user waits for beyond the run itself), beside
the time jax's monitoring events attribute to tracing, lowering and XLA's compilation (nested traces count
in both the outer and the inner one, so that sum can exceed the difference).

The cases are the ones a user meets first: ``simulate`` of the paper case, of one car and of the
8-car train; ``sweep`` over the paper's 143 speeds and over speeds of the 8-car train; ``tune`` of the
paper PID at one speed.  :data:`GOALS` are issue 20's.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

PRELUDE = """
import json, time, jax, numpy as np
jax.config.update("jax_enable_x64", True)
import vbi_jax as vj, tuning
compiling = [0.0]
EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
          "/jax/core/compile/backend_compile_duration")
jax.monitoring.register_event_duration_secs_listener(
    lambda event, duration, **_: compiling.__setitem__(0, compiling[0] + duration) if event in EVENTS else None)
def timed(fn):
    t0 = time.perf_counter(); fn(); first = time.perf_counter() - t0; events = compiling[0]
    t0 = time.perf_counter(); fn(); warm = time.perf_counter() - t0
    print(json.dumps({"first_s": first, "warm_s": warm, "compile_s": first - warm, "events_s": events}))
TRAIN = vj.zeng2014_train("TMMTTMMT", "primary")
TRAIN_BRIDGE = vj.zeng2014_bridge(0.01)
"""

CASES = {
    "simulate, paper bogie": "timed(lambda: vj.simulate(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), "
                             "speed=300 / 3.6))",
    "simulate, one car (Zeng 2014 trailer)": "timed(lambda: vj.simulate(vj.zeng2014_trailer_car(), TRAIN_BRIDGE, "
                                             "speed=300 / 3.6))",
    "simulate, 8-car train": "timed(lambda: vj.simulate(TRAIN, TRAIN_BRIDGE, speed=300 / 3.6))",
    "sweep, paper bogie, 143 speeds": "timed(lambda: vj.sweep(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), "
                                      "np.arange(28.8, 540.0 + 1e-9, 3.6) / 3.6, progress=False))",
    "sweep, 8-car train, 8 speeds": "timed(lambda: vj.sweep(TRAIN, TRAIN_BRIDGE, None, "
                                    "np.linspace(250.0, 400.0, 8) / 3.6, progress=False))",
    "tune, paper PID at 300 km/h (3 iterations)": "timed(lambda: tuning.tune(vj.paper_bogie(), vj.paper_bridge(), "
                                                  "vj.paper_pid(vj.Actuator(force_limit=1000.0)), speeds=300 / 3.6, "
                                                  "optimizer=tuning.Optimizer(max_steps=3)))",
}
"""Each case's call (timed twice in its own process)."""

QUICK_CASES = ("simulate, paper bogie", "sweep, paper bogie, 143 speeds", "tune, paper PID at 300 km/h (3 iterations)")

GOALS = {"simulate, paper bogie": 2.0, "sweep, 8-car train, 8 speeds": 10.0}
"""Issue 20's compile-time goals [s]."""


def uncached_env() -> dict:
    """This process's environment with jax's persistent compilation cache turned off (a cache the caller's
    environment names by ``JAX_COMPILATION_CACHE_DIR`` would turn a cold compilation into a load)."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["JAX_ENABLE_COMPILATION_CACHE"] = "false"
    return env


def measure(case: str, timeout: float = 900.0) -> dict:
    """One case in a fresh process: ``{"first_s", "warm_s", "compile_s", "events_s"}`` or ``{"error": ...}``."""
    env = uncached_env()
    script = textwrap.dedent(PRELUDE) + CASES[case] + "\n"
    try:
        out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s"}
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"exit {out.returncode}"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def compile_section(full: bool) -> dict:
    """Every case of :data:`CASES` (``full``) or of :data:`QUICK_CASES`, cold, each in its own process."""
    return {case: {**measure(case), "goal_s": GOALS.get(case)} for case in (CASES if full else QUICK_CASES)}


def compile_lines(section: dict) -> list[str]:
    """The markdown table of :func:`compile_section`'s result."""
    lines = ["## Compile time of each entry point (cold: a fresh process, no cache)", "",
             "First call, warm call, compile time = their difference (the goals apply to it), and the time jax's "
             "events report for tracing, lowering and XLA compilation.", "",
             "| entry point | first call [s] | warm call [s] | compile [s] | jax's events [s] | goal [s] | met |",
             "|---|---|---|---|---|---|---|"]
    for case, r in section.items():
        if "error" in r:
            lines.append(f"| {case} | {r['error']} | | | | | |")
            continue
        goal = r.get("goal_s")
        met = "" if goal is None else ("yes" if r["compile_s"] <= goal else "no")
        lines.append(f"| {case} | {r['first_s']:.1f} | {r['warm_s']:.2f} | {r['compile_s']:.1f} | "
                     f"{r['events_s']:.1f} | {'' if goal is None else f'{goal:g}'} | {met} |")
    return lines
