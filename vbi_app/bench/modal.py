"""Computed modes against closed-form ones: the per-step cost of a rollout on a
:class:`~vbi_jax.ModalBridge` (the FE path, :func:`vbi_jax.fe_beam.modal_bridge`: tabulated shapes, slopes
and curvatures) against the same simply supported span on the analytic :class:`~vbi_jax.Bridge` (sines
from a recurrence), same modes, measured in alternation (issue 21: ≤ 1.2×)."""

from __future__ import annotations

import numpy as np

import vbi_jax as vj
from vbi_jax import fe_beam
from vbi_jax.params import paper_bogie, paper_bridge

from .case import DT, N_MODES, SPEED
from .timing import interleaved, per_step
from .train_floor import TRAIN_DT

CASES = (("paper bogie", paper_bogie, DT), ("8-car train", vj.zeng2014_train, TRAIN_DT))
"""(label, vehicle, dt [s]): the train at the step of the bench's other train figures."""


def computed_modes_section(repeats: int, steps: int = 5000) -> dict:
    """µs per step of each :data:`CASES` vehicle on both bridges, their ratio, and how far the two
    trajectories' body accelerations are apart (the FE frequencies and the tables' interpolation)."""
    analytic = paper_bridge()
    beam = fe_beam.Beam(spans=(float(analytic.L),), EI=float(analytic.E * analytic.I), mu=float(analytic.mu),
                        zeta=tuple(float(analytic.c) / (2 * float(analytic.mu) * w)
                                   for w in np.asarray(vj.natural_frequencies(analytic, N_MODES))))  # [rad/s]
    modal = fe_beam.modal_bridge(beam, n_modes=N_MODES)
    out = {"n_modes": N_MODES, "steps": steps}
    for label, make, dt in CASES:
        vehicle = make()
        run = vj.Run(dt=dt, duration=steps * dt, n_modes=N_MODES)
        fns = {name: (lambda b=b: vj.simulate(vehicle, b, vj.paper_pid(), speed=SPEED, run=run).body_acc)
               for name, b in (("analytic", analytic), ("computed", modal))}
        a, c = (np.asarray(fn()) for fn in fns.values())
        both = interleaved(fns, repeats)
        out[label] = {"analytic_us_per_step": per_step(both["analytic"], steps)["min"],
                      "computed_us_per_step": per_step(both["computed"], steps)["min"],
                      "ratio": both["computed"]["min"] / both["analytic"]["min"],
                      "body_acc_rel_diff": float(np.max(np.abs(a - c)) / np.max(np.abs(a)))}
    return out


def computed_modes_lines(section: dict) -> list[str]:
    """``bench.md``'s lines for computed against closed-form modes."""
    lines = []
    for label, _, dt in CASES:
        s = section[label]
        lines.append(f"- {label}, {section['n_modes']} modes, dt = {dt:g} s: {s['computed_us_per_step']:.3g} µs/step "
                     f"on computed modes against {s['analytic_us_per_step']:.3g} on the closed-form ones: "
                     f"{s['ratio']:.2f}× (body accelerations {s['body_acc_rel_diff']:.1e} apart).")
    return lines
