"""Constraints on a tuning: upper limits on metrics, enforced by an augmented Lagrangian.

A constraint bounds one metric of :data:`tuning.objectives.TERMS` on *every* entry of the problem
(each crossing: speed, scenario, track): ``max_e m_e ≤ limit``, in the metric's SI unit
(``{"max_stroke": 0.03, "max_wheel_unloading": 0.6, "max_force": 900.0}``).  Its value is the
relative violation ``g = max_e m_e / limit − 1`` (dimensionless; ≤ 0 is feasible).

:func:`tuning.tune` minimises, round after round, the log-cost plus the Powell–Hestenes–Rockafellar
term of every constraint,

    ψ(g, λ, ρ) = (max(0, λ + ρ g)² − λ²) / (2ρ),

from the previous round's gains, then updates the multipliers ``λ ← max(0, λ + ρ g)`` and raises the
penalty ``ρ`` tenfold when the violation did not shrink fourfold.  It stops when every ``g ≤ tol``
and every constraint that keeps a positive multiplier is active (``|g| ≤ 10 tol``: complementarity,
so a KKT point of the constrained problem to that tolerance), or after
``max_rounds``; a result that still violates a constraint by more than ``tol`` has status
``"infeasible"``.  The log-cost makes ``ρ`` scale-free: ``ρ = 10`` charges a 10 % violation like a
5 % higher cost.

>>> c = parse({"max_force": 900.0})
>>> c.names, c.limits
(('max_force',), (900.0,))
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .objectives import TERMS, units

RHO0 = 10.0
"""The first round's penalty weight (on the log-cost, per unit relative violation squared)."""
GROWTH = 10.0
"""Factor by which ρ grows when a round did not cut the largest violation fourfold."""
RHO_MAX = 1e8
"""Largest penalty weight."""


class Constraints(NamedTuple):
    """Upper limits on metrics: ``names`` and ``limits`` (SI units, > 0, finite); ``tol`` the relative
    violation accepted as feasible (and, ×10, how near its limit a constraint whose multiplier stays
    positive must end: complementarity); ``max_rounds`` of the
    augmented Lagrangian (each a full inner optimisation)."""

    names: tuple = ()
    limits: tuple = ()
    tol: float = 1e-3
    max_rounds: int = 10

    def __bool__(self) -> bool:
        return bool(self.names)

    def largest(self, per_entry: dict) -> np.ndarray:
        """Each constrained metric's largest value over the entries (C,) from the per-entry values
        ``{name: (E,)}`` (host)."""
        return np.asarray([np.max(np.asarray(per_entry[n])) for n in self.names])

    def values(self, per_entry: dict) -> np.ndarray:
        """``g`` (C,): the relative violation of each constraint (host)."""
        return self.largest(per_entry) / np.asarray(self.limits) - 1.0


NONE = Constraints()


def parse(spec) -> Constraints:
    """:class:`Constraints` from ``None``, a ``{metric: limit}`` dict or a :class:`Constraints` (checked)."""
    if spec is None:
        return NONE
    if isinstance(spec, dict):
        spec = Constraints(tuple(spec), tuple(spec.values()))
    if not isinstance(spec, Constraints):
        raise ValueError(f"constraints must be None, a dict {{metric: upper limit}} or a tuning.Constraints, "
                         f"got {type(spec).__name__}")
    if len(spec.names) != len(spec.limits):
        raise ValueError("Constraints.names and Constraints.limits must have the same length")
    limits = []
    for name, limit in zip(spec.names, spec.limits):
        if name not in TERMS:
            raise ValueError(f"constraint {name!r} is unknown; choose from {', '.join(TERMS)}")
        if isinstance(limit, bool) or not isinstance(limit, (int, float, np.floating, np.integer)) \
                or not (math.isfinite(limit) and limit > 0):
            raise ValueError(f"constraint limit of {name!r} must be a finite number > 0 [{units(name)}], "
                             f"got {limit!r}")
        limits.append(float(limit))
    if len(set(spec.names)) != len(spec.names):
        raise ValueError(f"constraints name a metric twice: {list(spec.names)}")
    tol, rounds = spec.tol, spec.max_rounds
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (0 < tol < 1):
        raise ValueError(f"Constraints.tol must be a number in (0, 1), got {tol!r}")
    if isinstance(rounds, bool) or not isinstance(rounds, (int, np.integer)) or not 1 <= rounds <= 100:
        raise ValueError(f"Constraints.max_rounds must be an integer in [1, 100], got {rounds!r}")
    return Constraints(tuple(spec.names), tuple(limits), float(tol), int(rounds))


def augmented(g, multipliers, rho):
    """Σ_i ψ(g_i, λ_i, ρ) (traced; ``g``, ``multipliers`` (C,), ``rho`` a scalar)."""
    return jnp.sum((jnp.maximum(0.0, multipliers + rho * g) ** 2 - multipliers**2) / (2.0 * rho))


class Round(NamedTuple):
    """One round's outcome: the violations ``g`` at its end, the multipliers and ρ it ran with."""

    g: np.ndarray
    multipliers: np.ndarray
    rho: float


def next_round(c: Constraints, g, multipliers, rho: float, previous_violation: float):
    """``(multipliers, rho, done)`` after a round that ended at violations ``g``."""
    g = np.asarray(g, float)
    updated = np.maximum(0.0, multipliers + rho * g)
    violation = float(np.max(np.maximum(g, 0.0)))
    # complementarity: a constraint whose multiplier stays positive must be active (within 10 tol)
    complementary = np.all((updated == 0.0) | (np.abs(g) <= 10.0 * c.tol))
    done = violation <= c.tol and bool(complementary)
    if violation > c.tol and violation > 0.25 * previous_violation:
        rho = min(rho * GROWTH, RHO_MAX)
    return updated, rho, done


def report(c: Constraints, per_entry: dict, multipliers) -> dict:
    """``{name: {limit, value, ratio, multiplier, satisfied, binding}}``: ``value`` the largest over the
    entries [the metric's unit], ``ratio`` value/limit, ``satisfied`` ratio ≤ 1 + tol, ``binding`` the
    multiplier is positive and the constraint is within 1 % of its limit."""
    out = {}
    for name, limit, value, lam in zip(c.names, c.limits, c.largest(per_entry), multipliers):
        value, lam = float(value), float(lam)
        ratio = value / limit
        out[name] = {"limit": limit, "value": value, "units": units(name), "ratio": ratio, "multiplier": lam,
                     "satisfied": bool(ratio <= 1.0 + c.tol), "binding": bool(lam > 0 and ratio >= 0.99)}
    return out


class Solution(NamedTuple):
    """What :func:`solve` found: the inner runs' outcomes (one per round), the rounds, the coordinates
    it ends at, and the multipliers after the last round (the constraints' shadow prices)."""

    outs: list
    rounds: list
    theta: np.ndarray
    multipliers: np.ndarray


def solve(c: Constraints, theta0, run_round, assess) -> Solution:
    """The augmented Lagrangian's rounds from coordinates ``theta0``: ``run_round(k, theta, multipliers,
    rho)`` minimises the penalised log-cost from ``theta`` (an outcome of :func:`tuning.loop.run`);
    ``assess(theta)`` gives the violations ``g`` (C,) and the cost there.

    A round starts from the previous round's end, except after a round that left the violation within
    10 % of the round before's (stuck): then from the best feasible point met so far (the start, if it is
    feasible) — where the peak metrics plateau (a body held rigid), the penalty has no slope to pull an
    infeasible iterate back.  It ends at the last round's point, or at the best feasible one met if
    the rounds ran out with the last infeasible."""
    g0, cost0 = assess(theta0)
    previous = float(np.max(np.maximum(g0, 0.0)))
    feasible = (np.asarray(theta0), cost0) if previous <= c.tol else None
    lam, rho = np.zeros(len(c.names)), RHO0
    theta, outs, rounds = np.asarray(theta0), [], []
    for k in range(c.max_rounds):
        out = run_round(k, theta, lam, rho)
        outs.append(out)
        theta = np.asarray(out.theta[0])
        g, cost = assess(theta)
        rounds.append(Round(g, lam.copy(), rho))
        violation = float(np.max(np.maximum(g, 0.0)))
        if violation <= c.tol and (feasible is None or cost < feasible[1]):
            feasible = (theta, cost)
        stuck = k > 0 and violation > c.tol and violation >= 0.9 * previous
        lam, rho, done = next_round(c, g, lam, rho, previous)
        previous = violation
        if done:
            break
        if stuck and feasible is not None:
            theta = feasible[0]
    else:  # the rounds ran out: end at the best feasible point if the last round's is not
        if previous > c.tol and feasible is not None:
            return Solution(outs, rounds, feasible[0], lam)
    return Solution(outs, rounds, np.asarray(outs[-1].theta[0]), lam)
