"""Which gains are tuned, and the unconstrained coordinates the optimiser works in.

Gains are optimised in log space, ``g = exp(θ)``, so they stay positive by construction
and a step changes them by a factor rather than an amount (their scales differ by
orders of magnitude: Kp ~ 10⁴ N/m, α ~ 10 1/s).  With bounds ``[lo, hi]`` the map is
``log g = log lo + (log hi − log lo)·sigmoid(θ)``: smooth, unconstrained, and never
outside the bounds.

A :class:`GainSpace` is hashable (a static, compile-time choice); the coordinates ``θ``
are one flat float array of ``n_gains × width`` entries (``width`` = 1 for gains shared by
all actuators, ``n_axles`` for per-actuator gains).

A state-feedback matrix (:class:`~vbi_jax.ObserverFeedback`'s ``K``) has entries of either sign: it
is tuned relative to its start, ``K_ij = K⁰_ij (1 + θ_ij)`` over its nonzero entries (``θ = 0`` is the
start, a step is a fraction of each entry; the zero entries, the observer's bias columns, stay zero).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import vbi_jax as vj

TUNABLE = {
    vj.PID: ("kp", "ki", "kd"),
    vj.SMC: ("alpha", "k", "phi"),
    vj.Skyhook: ("c_sky",),
    vj.ObserverFeedback: ("K",),
}
"""The gains each controller type can tune."""

UNITS = {"kp": "N/m", "ki": "N/(m·s)", "kd": "N·s/m", "alpha": "1/s", "k": "N", "phi": "m/s", "c_sky": "N·s/m",
         "K": "N per state unit"}

NAMES = {"pid": vj.PID, "smc": vj.SMC, "skyhook": vj.Skyhook}

MATRIX_GAINS = ("K",)
"""Gains tuned relative to their start over their nonzero entries (signed matrices)."""


class Gains(NamedTuple):
    """Which gains are tuned: ``names`` (default :func:`default_gains`; the others stay fixed),
    ``bounds`` ``{name: (lo, hi)}`` with ``0 < lo < hi`` (the start strictly inside), and
    ``per_actuator``: one gain per actuator instead of one shared by all."""

    names: tuple | None = None
    bounds: dict | None = None
    per_actuator: bool = False


def default_gains(controller) -> tuple[str, ...]:
    """The gains tuned by default: all of them (SMC's ``phi`` only with a ``sat``/``tanh`` boundary,
    since ``sign`` switching does not use it)."""
    names = TUNABLE[type(controller)]
    if isinstance(controller, vj.SMC) and controller.boundary == "sign":
        names = tuple(n for n in names if n != "phi")
    return names


class Matrix(NamedTuple):
    """A signed matrix gain tuned relative to its start: its ``shape``, the flat indices ``tuned`` of its
    nonzero entries and ``start`` (every entry, flattened; ``None`` in a compiled problem's structure:
    :meth:`GainSpace.structural`)."""

    shape: tuple[int, ...]
    tuned: tuple[int, ...]
    start: tuple[float, ...] | None

    def value(self, theta, base=None):
        """The matrix at ``θ``: ``base`` (an array of ``shape``; default ``start``) with its tuned entries
        scaled by ``1 + θ``."""
        base = jnp.ravel(jnp.asarray(self.start if base is None else base))
        idx = jnp.asarray(self.tuned)
        return jnp.reshape(base.at[idx].set(base[idx] * (1.0 + theta)), self.shape)

    def coordinates(self, value) -> np.ndarray:
        flat = np.ravel(np.asarray(value, dtype=float))
        start = np.asarray(self.start)[list(self.tuned)]
        return flat[list(self.tuned)] / start - 1.0


class GainSpace(NamedTuple):
    """``names``: the tuned gains; ``width``: 1 (shared) or the number of actuators (for a matrix gain,
    its tuned entries); ``bounds``: per name ``(lo, hi)`` or ``None`` (unbounded log map); ``matrix``:
    the :class:`Matrix` of a matrix gain (then ``names`` is that one name), else ``None``."""

    names: tuple[str, ...]
    width: int
    bounds: tuple[tuple[float, float] | None, ...]
    matrix: Matrix | None = None

    @property
    def size(self) -> int:
        return len(self.names) * self.width

    def _split(self, theta):
        return [theta[i * self.width:(i + 1) * self.width] for i in range(len(self.names))]

    def values(self, theta) -> dict:
        """``{name: gain}`` from the coordinates ``θ`` (scalars when shared, (width,) otherwise)."""
        if self.matrix is not None:
            return {self.names[0]: self.matrix.value(theta)}
        out = {}
        for name, part, bound in zip(self.names, self._split(theta), self.bounds):
            if bound is None:
                g = jnp.exp(part)
            else:
                lo, hi = math.log(bound[0]), math.log(bound[1])
                g = jnp.exp(lo + (hi - lo) * jax.nn.sigmoid(part))
            out[name] = g[0] if self.width == 1 else g
        return out

    def controller(self, template, theta):
        """``template`` with the tuned gains replaced by those of ``θ`` (works on traced ``θ``); a matrix gain
        is taken relative to the template's own (in a tuning, the start)."""
        if self.matrix is not None:
            name = self.names[0]
            return dataclasses.replace(template, **{name: self.matrix.value(theta, getattr(template, name))})
        return dataclasses.replace(template, **self.values(theta))

    def structural(self) -> "GainSpace":
        """The space as a compiled problem holds it (static: part of what a compilation is keyed on): a matrix
        gain's start left out, since :meth:`controller` takes it from the template, traced data, so that
        designs of one shape (LQG designs of other weights) share one compilation."""
        if self.matrix is None:
            return self
        return self._replace(matrix=self.matrix._replace(start=None))

    def coordinates(self, controller) -> np.ndarray:
        """The coordinates ``θ`` of ``controller``'s gains (inverse of :meth:`values`)."""
        if self.matrix is not None:
            return self.matrix.coordinates(getattr(controller, self.names[0]))
        parts = []
        for name, bound in zip(self.names, self.bounds):
            g = np.broadcast_to(np.asarray(getattr(controller, name), dtype=float), (self.width,))
            if bound is None:
                parts.append(np.log(g))
            else:
                lo, hi = math.log(bound[0]), math.log(bound[1])
                u = (np.log(g) - lo) / (hi - lo)
                parts.append(np.log(u) - np.log1p(-u))
        return np.concatenate(parts)


def gain_space(controller, n_axles: int, choice: Gains = Gains()) -> GainSpace:
    """Validate the tuning choices (a :class:`Gains`) for ``controller`` on ``n_axles`` actuators and
    build its :class:`GainSpace`."""
    gains, bounds, per_actuator = choice.names, choice.bounds, choice.per_actuator
    if not isinstance(per_actuator, bool):
        raise ValueError(f"Gains.per_actuator must be True or False, got {per_actuator!r}")
    kind = type(controller)
    if kind not in TUNABLE:
        raise ValueError(f"controller must be a PID, SMC, Skyhook or ObserverFeedback to be tuned, got "
                         f"{kind.__name__} (choose from {', '.join(NAMES)})")
    if kind is vj.ObserverFeedback:
        return _matrix_space(controller, choice)
    allowed = TUNABLE[kind]
    names = default_gains(controller) if gains is None else tuple(gains)
    if isinstance(gains, str):
        names = (gains,)
    if not names:
        raise ValueError(f"gains must name at least one of {', '.join(allowed)}")
    for name in names:
        if name not in allowed:
            raise ValueError(f"gains: {name!r} is not a tunable gain of {kind.__name__}; choose from "
                             f"{', '.join(allowed)}")
    if len(set(names)) != len(names):
        raise ValueError(f"gains must not repeat a name, got {names}")
    if isinstance(controller, vj.SMC) and controller.boundary == "sign" and "phi" in names:
        raise ValueError("gains: 'phi' has no effect with SMC(boundary='sign'); use boundary='tanh' or 'sat'")
    bounds = dict(bounds or {})
    for name in bounds:
        if name not in names:
            raise ValueError(f"bounds: {name!r} is not among the tuned gains {names}")
    width = n_axles if per_actuator else 1
    spec = []
    for name in names:
        value = np.asarray(getattr(controller, name), dtype=float)
        if value.ndim > 1 or (value.ndim == 1 and value.shape[0] not in (1, n_axles)):
            raise ValueError(f"{kind.__name__}.{name} must be a scalar or one value per actuator")
        if value.ndim == 1 and value.shape[0] > 1 and not per_actuator and not np.all(value == value[0]):
            raise ValueError(f"{kind.__name__}.{name} differs between actuators; tune with per_actuator=True")
        if not np.all(np.isfinite(value)) or np.any(value <= 0):
            raise ValueError(f"{kind.__name__}.{name} = {value.tolist()} must be > 0 to be tuned (gains are "
                             f"optimised in log space); fix a zero gain by leaving it out of gains=")
        bound = bounds.get(name)
        if bound is not None:
            try:
                lo, hi = (float(b) for b in bound)
            except (TypeError, ValueError):
                raise ValueError(f"bounds[{name!r}] must be a pair (lo, hi), got {bound!r}") from None
            if not (0 < lo < hi) or not math.isfinite(hi):
                raise ValueError(f"bounds[{name!r}] must satisfy 0 < lo < hi < inf, got ({lo:g}, {hi:g})")
            if np.any(value <= lo) or np.any(value >= hi):
                raise ValueError(f"{kind.__name__}.{name} = {value.tolist()} must lie strictly inside "
                                 f"bounds[{name!r}] = ({lo:g}, {hi:g})")
            bound = (lo, hi)
        spec.append(bound)
    return GainSpace(names, width, tuple(spec))


def _matrix_space(controller, choice: Gains) -> GainSpace:
    """The space of an :class:`~vbi_jax.ObserverFeedback`'s ``K``: its nonzero entries, relative."""
    if choice.names is not None and tuple([choice.names] if isinstance(choice.names, str) else choice.names) != ("K",):
        raise ValueError(f"gains: an ObserverFeedback tunes its state-feedback gain 'K' only, got {choice.names!r}")
    if choice.bounds or choice.per_actuator:
        raise ValueError("gains: an ObserverFeedback's K is tuned relative to its start, without bounds or "
                         "per_actuator")
    K = np.asarray(controller.K, dtype=float)
    if not np.all(np.isfinite(K)):
        raise ValueError("ObserverFeedback.K must be finite to be tuned")
    tuned = tuple(int(i) for i in np.flatnonzero(np.ravel(K)))
    if not tuned:
        raise ValueError("ObserverFeedback.K is all zeros: nothing to tune (start from vbi_jax.lqg.lqg)")
    return GainSpace(("K",), len(tuned), (None,), Matrix(K.shape, tuned, tuple(float(v) for v in np.ravel(K))))
