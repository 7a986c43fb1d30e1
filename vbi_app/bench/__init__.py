"""``vbi-jax bench``: performance against a compiled scalar floor and what users would write instead.

Every figure is the median (min–max) of several runs after compilation, and every ratio is formed
within the same run from the minima (the least disturbed run on a shared machine).  :func:`run_bench`
returns a dict; :func:`write_bench` puts it in ``bench.json`` and ``bench.md``.  Quick by default (a few
minutes on 2 CPU cores); ``full=True`` adds the larger sizes, the two-device sweep and Nelder–Mead.

The baselines are the same equations (MODEL.md, the paper case: 4 modes, PID, 300 km/h):
a plain numpy RK4 loop; ``scipy.integrate.solve_ivp`` (RK45) at the loosest tolerance whose error
against a fine reference is no larger than our RK4's at dt = 1e-4 s ("matched accuracy"); and, with
the optional ``bench`` extra, a scalar RK4 compiled by numba — the practical floor a CPU reaches for
this model (checked to reproduce our trajectory to rounding).
"""

from __future__ import annotations

import os
import platform
import time
from typing import Any, Callable

import jax

from .case import DT, N_MODES, STEPS
from .compile import compile_section
from .envelope import envelope_section
from .modal import computed_modes_section
from .train_floor import train_floor_section
from .profile import memory_section, profile_section
from .report import ratios, write_bench
from .sections import (baselines_section, gradient_section, hardware_section, precision_section, rollout_section,
                       scaling_section, sweep_section, tuning_section)

__all__ = ["run_bench", "write_bench"]


def run_bench(full: bool = False, repeats: int | None = None, log: Callable[[str], None] = print) -> dict:
    """Every measurement; ``full`` adds the large sizes, two devices and Nelder–Mead."""
    repeats = repeats or (5 if full else 3)
    started = time.perf_counter()
    res: dict[str, Any] = {"machine": {"platform": platform.platform(), "processor": platform.processor()
                                       or platform.machine(), "cpus": os.cpu_count(), "jax": jax.__version__,
                                       "backend": jax.devices()[0].platform, "devices": jax.device_count(),
                                       "dtype": "float64" if jax.config.jax_enable_x64 else "float32"},
                           "full": full, "case": f"paper bogie and bridge, PID, 300 km/h, {N_MODES} modes, "
                                                 f"dt = {DT} s, {STEPS} steps"}
    steps = [("rollout", lambda: rollout_section(repeats)),
             ("baselines", lambda: baselines_section(repeats, 3000 if full else 1000,
                                                     (1e-5, 1e-6, 1e-7, 1e-8, 1e-9) if full else (1e-6, 1e-8))),
             ("gradient", lambda: gradient_section(repeats)),
             ("hardware", lambda: hardware_section(repeats)),
             ("profile", lambda: profile_section(repeats)),
             ("sweep", lambda: sweep_section(repeats, devices_check=full)),
             ("scaling", lambda: scaling_section((4, 8, 16, 32, 64, 128) if full else (4, 16, 64),
                                                 (2, 8, 32) if full else (2, 8), repeats,
                                                 cars=(1, 2, 4, 8, 16) if full else (1, 4))),
             ("memory", lambda: memory_section((10_000, 100_000, 1_000_000) if full else (10_000, 100_000))),
             ("precision", lambda: precision_section(repeats)),
             ("tuning", lambda: tuning_section(full)),
             ("compile", lambda: compile_section(full)),
             ("train_floor", lambda: train_floor_section(repeats)),
             ("computed_modes", lambda: computed_modes_section(repeats)),
             ("envelope", lambda: envelope_section(repeats, full))]
    for name, fn in steps:
        t0 = time.perf_counter()
        res[name] = fn()
        log(f"bench: {name} done in {time.perf_counter() - t0:.1f} s")
    res["ratios"] = ratios(res)
    res["wall_time_s"] = time.perf_counter() - started
    return res
