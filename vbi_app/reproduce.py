"""``vbi-jax reproduce``: every study into ``results/``, one stage after another."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Iterator

from .studies import control, paper, rough_track, train, tuning_cases

STAGES = ("paper", "tuning", "rough_track", "control", "train")
"""The stages in the order they run (the later ones use the paper's constants, not its outputs)."""


def _paper(out, quick: bool):
    return paper.write(out, quick=quick, search=None if quick else paper.search_smc_gains())


WRITERS = {"paper": _paper, "tuning": tuning_cases.write, "rough_track": rough_track.write, "control": control.write,
           "train": train.write}


def run(stages, outs: dict, quick: bool = False) -> Iterator[tuple[str, list[Path]]]:
    """Run ``stages`` (names of :data:`STAGES`) into ``outs[stage]``; yields ``(stage, paths written)``
    after each, having printed its wall time."""
    for stage in stages:
        if stage not in WRITERS:
            raise ValueError(f"stage must be one of {', '.join(STAGES)}, got {stage!r}")
    for stage in stages:
        started = time.perf_counter()
        paths = WRITERS[stage](outs[stage], quick=quick)
        print(f"{stage}: {time.perf_counter() - started:.0f} s")
        yield stage, paths
