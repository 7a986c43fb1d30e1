"""Tuning objectives: weighted sums of the simulator's metrics, reduced over the tuning entries.

Every term is a metric of :data:`vbi_jax.metrics.METRICS` taken as one number
(:func:`vbi_jax.metrics.pooled`: the largest peak or the RMS over every actuator or car), over the
problem's window.  The metrics are accumulated inside the time loop (the
:class:`~vbi_jax.Metrics` reducer), so evaluating an objective stores no time history.  Terms are
in SI units; weights carry the units that make the sum consistent
(``"rms_body_acc+1e-5*rms_force"`` trades 1 N of RMS force for 10 µm/s² of RMS acceleration, an
LQR-style weighting).

An :class:`Objective` is what the tuner minimises: the weighted sum ``J_e`` of each entry (a crossing
at one speed, on one scenario and track), penalised as ``J_e·(1 + penalty·force_excess_e)`` (the
smooth measure of how far the raw demand exceeds the force limit), and reduced over the entries by
their ``mean`` or a soft maximum (``softmax`` with a ``temperature`` in log units).

>>> obj = parse("rms_body_acc+1e-5*rms_force")
>>> obj.terms
(('rms_body_acc', 1.0), ('rms_force', 1e-05))
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from vbi_jax.metrics import METRICS, SUMMARY, pooled

TERMS = SUMMARY
"""The metrics an objective can weigh (every metric but the penalty, ``force_excess``)."""

REDUCTIONS = ("mean", "softmax")

DEFAULT = "rms_body_acc"
"""The default objective: RMS body acceleration, the paper's comfort metric (minimised subject to a
peak-force limit that the plant enforces by saturation)."""


def units(name: str) -> str:
    """The unit of term ``name``."""
    return METRICS[name].units


class Objective(NamedTuple):
    """``J = Σ w_i · pooled(metric_i)`` per entry, penalised and reduced over the entries.

    ``terms``: ``((name, weight), ...)``; ``penalty``: weight of the force-excess penalty (≥ 0);
    ``reduction``: ``"mean"`` or ``"softmax"``; ``temperature``: the soft maximum's (> 0, log units:
    0.1 ≈ 10 %).  Hashable: a static, compile-time choice."""

    terms: tuple[tuple[str, float], ...]
    penalty: float = 0.0
    reduction: str = "mean"
    temperature: float = 0.1

    def __call__(self, metrics: dict):
        """``J`` of one entry from its metrics (a dict of :class:`~vbi_jax.Metrics`' result), unpenalised."""
        return sum(weight * pooled(name, metrics[name]) for name, weight in self.terms)

    @property
    def names(self) -> tuple[str, ...]:
        """The metrics the objective needs (its terms and the penalty's ``force_excess``)."""
        return tuple(dict.fromkeys([n for n, _ in self.terms] + ["force_excess"]))

    @property
    def units(self) -> str:
        """The units of ``J`` when it has a single unit-weight term, else ``"weighted"``."""
        if len(self.terms) == 1 and self.terms[0][1] == 1.0:
            return units(self.terms[0][0])
        return "weighted"

    def describe(self) -> str:
        return "+".join(name if w == 1.0 else f"{w:g}*{name}" for name, w in self.terms)


def weighted(weights: dict[str, float], **options) -> Objective:
    """An :class:`Objective` from ``{name: weight}`` (weights finite and ≥ 0, at least one > 0);
    ``options``: ``penalty``, ``reduction``, ``temperature``."""
    if not isinstance(weights, dict) or not weights:
        raise ValueError(f"objective weights must be a non-empty dict {{term: weight}}, got {weights!r}")
    terms = []
    for name, w in weights.items():
        if name not in TERMS:
            raise ValueError(f"objective term {name!r} is unknown; choose from {', '.join(TERMS)}")
        if isinstance(w, (bool, np.bool_)) or not isinstance(w, (int, float, np.integer, np.floating)):
            raise ValueError(f"objective weight of {name!r} must be a number (int or float), got {w!r}")
        if not (math.isfinite(float(w)) and float(w) >= 0):
            raise ValueError(f"objective weight of {name!r} must be finite and >= 0, got {float(w)!r}")
        terms.append((name, float(w)))
    if not any(w > 0 for _, w in terms):
        raise ValueError("objective needs at least one term with a weight > 0")
    if not math.isfinite(sum(w for _, w in terms)):
        raise ValueError(f"objective weights must sum to a finite number, got {dict(terms)} (scale them down: only "
                         "their ratios matter to the optimum)")
    return _checked(Objective(tuple(terms), **options))


def _checked(objective: Objective) -> Objective:
    p, tau = objective.penalty, objective.temperature
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not (math.isfinite(p) and p >= 0):
        raise ValueError(f"Objective.penalty must be a finite number >= 0, got {p!r}")
    if objective.reduction not in REDUCTIONS:
        raise ValueError(f"Objective.reduction must be one of {', '.join(REDUCTIONS)}, got {objective.reduction!r}")
    if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not (math.isfinite(tau) and tau > 0):
        raise ValueError(f"Objective.temperature must be a finite number > 0, got {tau!r}")
    return objective._replace(penalty=float(p), temperature=float(tau))


def parse(spec, **options) -> Objective:
    """An :class:`Objective` from a name (``"rms_body_acc"``), a sum such as
    ``"rms_body_acc+1e-5*rms_force"``, a ``{name: weight}`` dict, or an :class:`Objective` (checked
    again); ``options`` (``penalty``, ``reduction``, ``temperature``) set those fields (over an
    Objective's own)."""
    if isinstance(spec, Objective):
        given = {"penalty": spec.penalty, "reduction": spec.reduction, "temperature": spec.temperature}
        return weighted(dict(spec.terms), **{**given, **options})
    if isinstance(spec, dict):
        return weighted(spec, **options)
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"objective must be a term name, a weighted sum string or a dict; got {spec!r} "
                         f"(terms: {', '.join(TERMS)})")
    weights: dict[str, float] = {}
    for part in spec.replace(" ", "").split("+"):
        weight, _, name = part.rpartition("*")
        try:
            w = float(weight) if weight else 1.0
        except ValueError:
            raise ValueError(f"objective weight {weight!r} in {spec!r} is not a number") from None
        if name not in TERMS:
            raise ValueError(f"objective term {name!r} is unknown; choose from {', '.join(TERMS)}")
        weights[name] = weights.get(name, 0.0) + w
    return weighted(weights, **options)
