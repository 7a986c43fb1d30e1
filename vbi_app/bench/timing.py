"""Timing: medians and minima of repeats after compilation, measured in alternation where they are compared."""

from __future__ import annotations

import time
from typing import Callable

import jax
import numpy as np


def stats(fn: Callable, repeats: int) -> dict:
    """Run ``fn`` (blocking on its result) ``repeats`` times: median, min, max [s]."""
    return interleaved({"fn": fn}, repeats)["fn"]


def interleaved(fns: dict, repeats: int) -> dict:
    """:func:`stats` of several functions measured in alternation (one run of each per round), so that a
    shared machine's drift reaches all of them alike: their ratios are then formed from one window."""
    ts: dict = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn())
            ts[k].append(time.perf_counter() - t0)
    return {k: {"median": float(np.median(v)), "min": float(min(v)), "max": float(max(v)), "repeats": repeats}
            for k, v in ts.items()}


def per_step(s: dict, steps: int) -> dict:
    """``stats`` converted to µs per step."""
    return {k: (v * 1e6 / steps if k != "repeats" else v) for k, v in s.items()}
