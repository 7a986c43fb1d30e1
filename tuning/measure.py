"""What a tuning reports: every entry's objective and metrics at given gains, for the training set and a
held-out set.

Where the two sets can share one problem (:func:`union`: the same vehicle and bridge structure, rough
track on both or on neither, noise seeds on both or on neither), their entries are stacked into one
problem, the held-out ones after the training ones, and one compiled program measures both: a tuning
with a held-out set compiles its report once, not once per set.  Each entry keeps its own rail table
(the sets' tables are padded to one length with their last node, which no axle reaches: the run is
refused where one would leave its table), so every entry's figures are those of its own set's problem.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vbi_jax.sweep import default_groups, equal_groups

from . import objectives as obj
from . import problem

METRIC_NAMES = obj.TERMS
"""The metrics a report holds for every entry (besides its objective and force excess)."""

_entry_values = jax.jit(problem.entry_values, static_argnames=("structure", "names"))


def entry_rows(order: list, data: problem.Data, structure: problem.Structure, theta) -> list[dict]:
    """One row per entry of ``order`` (the entries in the order the problem's groups hold them): its
    scenario, speed, track and seed, objective, force excess and :data:`METRIC_NAMES` at ``θ``."""
    j, excess, terms = _entry_values(jnp.asarray(theta), data, structure, METRIC_NAMES)
    rows = []
    for i, e in enumerate(order):
        row = {"scenario": e.scenario, "speed_m_s": e.speed, "speed_kmh": e.speed * 3.6, "track": e.track_index,
               **({} if e.seed is None else {"seed": e.seed}), "objective": float(j[i]), "force_excess": float(excess[i])}
        row.update({n: float(terms[n][i]) for n in METRIC_NAMES})
        rows.append(row)
    return rows


def summary(rows: list[dict], objective: obj.Objective) -> dict:
    """A set's report from its rows: ``{"cost", "entries" (sorted by scenario, speed, track, seed),
    "mean" (per metric)}``; the cost is the objective's reduction over the entries."""
    entries = sorted(rows, key=lambda r: (r["scenario"], r["speed_m_s"], -1 if r["track"] is None else r["track"],
                                          r.get("seed", -1)))
    jj = np.asarray([r["objective"] for r in rows]) * (1 + objective.penalty * np.asarray([r["force_excess"] for r in rows]))
    if objective.reduction == "mean":
        cost = float(np.mean(jj))
    else:
        tau = objective.temperature
        logs = np.log(jj) / tau
        cost = float(np.exp(tau * (np.log(np.mean(np.exp(logs - logs.max()))) + logs.max())))
    mean = {n: float(np.mean([r[n] for r in entries])) for n in ("objective",) + METRIC_NAMES}
    return {"cost": cost, "entries": entries, "mean": mean}


def metrics_at(prepared, theta) -> dict:
    """A prepared problem's (:class:`tuning.tuner.Prepared`) report at coordinates ``θ`` (one forward
    pass, jit-compiled)."""
    rows = entry_rows(prepared.order, prepared.data, prepared.structure, theta)
    return summary(rows, prepared.settings.objective)


def per_entry(metrics: dict, names) -> dict:
    """``{name: [value per entry]}`` from :func:`metrics_at`'s result."""
    return {n: [row[n] for row in metrics["entries"]] for n in names}


class Union(NamedTuple):
    """Two sets as one problem: its ``data`` and ``structure`` and the sets' entries in the order its
    groups hold them."""

    data: problem.Data
    structure: problem.Structure
    order: list


def _layout(e) -> tuple:
    """What two entries must share to be stacked: the trees and shapes of the vehicle and bridge, and the
    trees of the track and the seed (none, or one of a kind; a table's length may differ: :func:`_padded`)."""
    leaves, tree = jax.tree_util.tree_flatten((e.vehicle, e.bridge))
    return tree, tuple(np.shape(x) for x in leaves), jax.tree_util.tree_structure((e.track, e.seed))


def _padded(track, rows: int):
    """A rail table with ``rows`` nodes: its own, then its last node repeated (beyond its reach)."""
    if track is None or np.shape(track.values)[0] == rows:
        return track
    values = jnp.asarray(track.values)
    return track._replace(values=jnp.concatenate([values, jnp.repeat(values[-1:], rows - values.shape[0], axis=0)]))


def union(training, held) -> Union | None:
    """The prepared training and held-out problems (:class:`tuning.tuner.Prepared`) as one problem for
    their reports, or None where their entries cannot be stacked."""
    entries = list(training.entries) + list(held.entries)
    if len({_layout(e) for e in entries}) != 1:
        return None
    stacked = entries
    if entries[0].track is not None:
        rows = max(np.shape(e.track.values)[0] for e in entries)
        stacked = [e._replace(track=_padded(e.track, rows)) for e in entries]
    best = equal_groups([e.n_steps for e in entries], default_groups(len(entries)))
    s, settings = training.structure, training.settings
    data, structure = problem.build(stacked, problem.pad_groups(stacked, best), training.template, training.space,
                                    settings.objective, settings.run, s.control_every, s.executor, settings.constraints)
    return Union(data, structure, [entries[i] for g in best for i in g])


def memoised(training, held=None):
    """``measure(θ, held_out=False)``: the training set's (or with ``held_out``, the ``held`` set's) report
    at ``θ``, each point evaluated once (the augmented Lagrangian's rounds assess the start and the end,
    which the result reports again); with a held-out set the two come from one program where
    :func:`union` can stack them."""
    joint = None if held is None else union(training, held)
    measured: dict = {}

    def measure(theta, held_out: bool = False) -> dict:
        key = (np.asarray(theta, float).tobytes(), held_out)
        if key not in measured:
            if joint is None:
                measured[key] = metrics_at(held if held_out else training, theta)
            else:
                rows = {id(e): r for e, r in zip(joint.order, entry_rows(joint.order, joint.data, joint.structure, theta))}
                for k, prep in enumerate((training, held)):  # each set's rows in its own problem's order
                    measured[key[0], bool(k)] = summary([rows[id(e)] for e in prep.order], prep.settings.objective)
        return measured[key]

    return measure
