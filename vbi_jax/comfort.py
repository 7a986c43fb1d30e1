"""Ride comfort: the standard frequency weightings of vertical and lateral acceleration.

Each weighting is the product of analog sections in ``s = j·2πf`` (ISO 2631-1:1997 Annex A; the
same form in EN 12299:2009 and ISO 2631-4):

* band limiting, second-order Butterworth high pass at ``f1`` and low pass at ``f2``:
  ``Hh = s² / (s² + ω₁s/Q₁ + ω₁²)``, ``Hl = ω₂² / (s² + ω₂s/Q₁ + ω₂²)``, ``Q₁ = 1/√2``;
* acceleration–velocity transition: ``Ht = (1 + s/ω₃) / (1 + s/(Q₄ω₄) + s²/ω₄²)``;
* upward step: ``Hs = (s² + ω₅s/Q₅ + ω₅²) / (s² + ω₆s/Q₆ + ω₆²)`` (gain (f₅/f₆)² below f₅, 1 above f₆).

=========  =====================================================  ===============================
``Wk``     vertical, seated/standing/recumbent — ISO 2631-1         f₃ = f₄ = 12.5 Hz, step 2.37→3.35 Hz
``Wd``     horizontal (x, y) — ISO 2631-1                           f₃ = f₄ = 2 Hz, no step
``Wb``     vertical, railway passengers — EN 12299, ISO 2631-4      f₃ = f₄ = 16 Hz, step 2.5→4 Hz
``Wc``     seat back (x) — ISO 2631-1                               f₃ = f₄ = 8 Hz, no step
=========  =====================================================  ===============================

:func:`gain` evaluates the analog weighting exactly.  :func:`weight` runs it as a cascade of
digital biquads (bilinear transform, one ``lax.scan`` over the samples): pure, jit-able and
differentiable with respect to the signal and the step, so a weighted RMS can be a tuning
objective.  The bilinear transform compresses frequencies by ``tan(πf·dt)/(πf·dt)``: below 0.1 %
up to 80 Hz at the simulator's dt = 1e-4 s, below 1.5 % at dt = 4e-4 s.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .metrics import rms


class Weighting(NamedTuple):
    """Corner frequencies [Hz] and quality factors of one weighting (``inf``: no such section)."""

    f1: float
    f2: float
    f3: float
    f4: float
    q4: float
    f5: float = math.inf
    q5: float = 1.0
    f6: float = math.inf
    q6: float = 1.0
    source: str = ""


WEIGHTINGS = {
    "Wk": Weighting(0.4, 100.0, 12.5, 12.5, 0.63, 2.37, 0.91, 3.35, 0.91, "ISO 2631-1:1997 Table A.1"),
    "Wd": Weighting(0.4, 100.0, 2.0, 2.0, 0.63, source="ISO 2631-1:1997 Table A.1"),
    "Wc": Weighting(0.4, 100.0, 8.0, 8.0, 0.63, source="ISO 2631-1:1997 Table A.1"),
    "Wb": Weighting(0.4, 100.0, 16.0, 16.0, 0.55, 2.5, 0.9, 4.0, 0.95, "EN 12299:2009 Annex A; ISO 2631-4"),
}
"""The weightings by name."""

_Q1 = 1.0 / math.sqrt(2.0)


def weighting(name: str) -> Weighting:
    """The :class:`Weighting` called ``name`` (one of :data:`WEIGHTINGS`)."""
    if name not in WEIGHTINGS:
        raise ValueError(f"weighting must be one of {sorted(WEIGHTINGS)}, got {name!r}")
    return WEIGHTINGS[name]


def analog_sections(name: str) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """The weighting's analog sections ``((b2, b1, b0), (a2, a1, a0))``, each
    ``(b2 s² + b1 s + b0) / (a2 s² + a1 s + a0)`` with ``s`` in rad/s."""
    w = weighting(name)
    om = {k: 2 * math.pi * getattr(w, k) for k in ("f1", "f2", "f3", "f4", "f5", "f6")}
    sections = [((1.0, 0.0, 0.0), (1.0, om["f1"] / _Q1, om["f1"] ** 2)),
                ((0.0, 0.0, om["f2"] ** 2), (1.0, om["f2"] / _Q1, om["f2"] ** 2))]
    if math.isfinite(w.f4):
        num = (0.0, 1.0 / om["f3"], 1.0) if math.isfinite(w.f3) else (0.0, 0.0, 1.0)
        sections.append((num, (1.0 / om["f4"] ** 2, 1.0 / (w.q4 * om["f4"]), 1.0)))
    if math.isfinite(w.f5):
        sections.append(((1.0, om["f5"] / w.q5, om["f5"] ** 2), (1.0, om["f6"] / w.q6, om["f6"] ** 2)))
    return sections


def gain(name: str, f):
    """|W(j·2πf)| of the analog weighting at frequencies ``f`` [Hz] (any shape)."""
    s = 2j * np.pi * np.asarray(f, dtype=float)
    h = np.ones_like(s)
    for b, a in analog_sections(name):
        h = h * np.polyval(b, s) / np.polyval(a, s)
    return np.abs(h)


def digital_sections(name: str, dt):
    """Bilinear-transformed biquads, ``(b, a)`` arrays of shape (n_sections, 3) with ``a[:, 0] = 1``,
    for the step ``dt`` [s] (may be traced)."""
    k = 2.0 / jnp.asarray(dt)
    bs, as_ = [], []
    for b, a in analog_sections(name):
        rows = []
        for p2, p1, p0 in (b, a):
            rows.append(jnp.stack([p2 * k**2 + p1 * k + p0, 2.0 * (p0 - p2 * k**2), p2 * k**2 - p1 * k + p0]))
        bs.append(rows[0] / rows[1][0])
        as_.append(rows[1] / rows[1][0])
    return jnp.stack(bs), jnp.stack(as_)


def weight(values, dt, name: str = "Wk"):
    """``values`` (T,) or (T, k) sampled every ``dt`` [s], filtered by weighting ``name``.

    Starts from rest (zero filter state): a signal that starts at zero, as the simulator's
    accelerations do, has no start-up transient.  Same units as ``values``.
    """
    b, a = digital_sections(name, dt)
    x = jnp.asarray(values)
    shape = x.shape[1:]
    state0 = jnp.zeros((b.shape[0], 2) + shape, dtype=jnp.result_type(x, b))

    def step(state, xn):
        new = []
        for i in range(b.shape[0]):  # the cascade: each section's output feeds the next
            y = b[i, 0] * xn + state[i, 0]
            s1 = b[i, 1] * xn - a[i, 1] * y + state[i, 1]
            s2 = b[i, 2] * xn - a[i, 2] * y
            new.append(jnp.stack([s1, s2]))
            xn = y
        return jnp.stack(new), xn

    _, y = jax.lax.scan(step, state0, x)
    return y


def weighted_rms(traj, name: str = "Wk", window=None, signal: str = "body_acc"):
    """RMS of the trajectory's ``signal`` (default the body bounce acceleration [m/s²]) after
    weighting ``name``, over ``window`` (``None``: the whole record; ``(t0, t1)`` [s])."""
    t = traj.t
    dt = t[1] - t[0]
    return rms(weight(getattr(traj, signal), dt, name), t, window)
