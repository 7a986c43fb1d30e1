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
``Wz``     vertical, Sperling's ride index (railway, Sperling 1941)  ``B(f)`` below
=========  =====================================================  ===============================

Sperling's vertical weighting is not of that form; in the closed form used for time-domain
evaluation (``f`` in Hz, ``p = j f``)

    ``B(f) = 0.588 |(√1.911 p + 0.25 p²) / (1 + 1.563 p + 0.277 p² + 0.0368 p³)|``,

i.e. ``B² = 0.588² (1.911 f² + (0.25 f²)²) / ((1 − 0.277 f²)² + (1.563 f − 0.0368 f³)²)``, a smooth
fit of Sperling's piecewise frequency factor ``F(f)`` (``Wz = 0.896 (A³ F(f)/f)^0.1`` for a harmonic of
amplitude ``A`` [cm/s²]; ``F = 0.325 f²`` to 5.9 Hz, ``400/f²`` to 20 Hz, 1 above): the two agree
within 6 % in ``Wz`` over 0.5–20 Hz.  Here it is one biquad and one first-order section, and

    ``Wz = (2 · a_B,rms²)^0.15 = (√2 · a_B,rms)^0.3``,  ``a_B`` the ``B``-weighted acceleration in cm/s²

(for a harmonic, ``√2 a_rms`` is its amplitude: the classic formula).  :data:`SPERLING_COMFORT` and
:data:`SPERLING_RIDE_QUALITY` are its scales, :func:`sperling_label` reads them.

Comfort scales: :func:`en12299_class` (EN 12299 mean comfort; the index itself, from a trajectory,
is :func:`vbi_jax.metrics.en12299_vertical`); :func:`iso2631_reactions` (ISO 2631-1 Annex C, the
likely reactions to a weighted RMS in public transport).  Weighted RMS values of a trajectory are
metrics (:mod:`vbi_jax.metrics`: ``rms_body_acc_wk``, ``sperling_wz``, …).

:func:`gain` evaluates the analog weighting exactly.  :func:`weight` runs it as a cascade of
digital biquads (bilinear transform, one ``lax.scan`` over the samples): pure, jit-able and
differentiable with respect to the signal and the step, so a weighted RMS can be a tuning
objective; :func:`run_filters` runs several cascades over several signals in one scan, from a saved
state, so a long signal can be filtered block by block (what the simulator's metrics do).  The bilinear transform compresses frequencies by ``tan(πf·dt)/(πf·dt)``: below 0.1 %
up to 80 Hz at the simulator's dt = 1e-4 s, below 1.5 % at dt = 4e-4 s.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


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

NAMES = tuple(WEIGHTINGS) + ("Wz",)
"""Every weighting :func:`gain` and :func:`weight` accept (``Wz``: Sperling's ``B(f)``)."""

SPERLING_GAIN = 0.588
SPERLING_NUMERATOR = (0.25, math.sqrt(1.911), 0.0)
"""``B(f)``'s numerator in ``p = j f`` (highest power first)."""
SPERLING_DENOMINATOR = (0.0368, 0.277, 1.563, 1.0)
"""``B(f)``'s denominator in ``p = j f`` (highest power first)."""

SPERLING_COMFORT = ((1.0, "just noticeable"), (2.0, "clearly noticeable"),
                    (2.5, "more pronounced but not unpleasant"), (3.0, "strong, irregular, but still tolerable"),
                    (3.25, "very irregular"),
                    (3.5, "extremely irregular, unpleasant, annoying; prolonged exposure intolerable"),
                    (4.0, "extremely unpleasant; prolonged exposure harmful"))
"""Sperling's ride-comfort scale: ``(Wz, how the vibration is felt)``."""
SPERLING_RIDE_QUALITY = ((1.0, "very good"), (2.0, "good"), (3.0, "satisfactory"), (4.0, "acceptable for running"),
                         (4.5, "not acceptable for running"), (5.0, "dangerous"))
"""Sperling's ride-quality scale for the vehicle: ``(Wz, verdict)``."""

EN12299_CLASSES = ((1.0, "very comfortable"), (2.0, "comfortable"), (4.0, "medium"), (5.0, "uncomfortable"),
                   (math.inf, "very uncomfortable"))
"""EN 12299 mean-comfort scale: ``N`` below the bound → the class."""
ISO2631_REACTIONS = ((0.0, 0.315, "not uncomfortable"), (0.315, 0.63, "a little uncomfortable"),
                     (0.5, 1.0, "fairly uncomfortable"), (0.8, 1.6, "uncomfortable"),
                     (1.25, 2.5, "very uncomfortable"), (2.0, math.inf, "extremely uncomfortable"))
"""ISO 2631-1:1997 Annex C.2.3: overlapping bands of weighted RMS acceleration [m/s²] and the likely
reaction of passengers in public transport."""

_Q1 = 1.0 / math.sqrt(2.0)


def weighting(name: str) -> Weighting:
    """The :class:`Weighting` called ``name`` (one of :data:`WEIGHTINGS`; Sperling's ``Wz`` has none)."""
    if name not in WEIGHTINGS:
        raise ValueError(f"weighting must be one of {sorted(WEIGHTINGS)}, got {name!r}")
    return WEIGHTINGS[name]


def _check_name(name: str) -> None:
    if name not in NAMES:
        raise ValueError(f"weighting must be one of {list(NAMES)}, got {name!r}")


def _sperling_sections():
    """``B`` as a biquad (numerator over the complex pole pair) and a first-order section (the real pole),
    converted from ``p = s/2π`` to ``s``."""
    roots = np.roots(SPERLING_DENOMINATOR)
    real = float(np.real(roots[np.argmin(np.abs(np.imag(roots)))]))
    pair = np.real(np.poly(roots[np.abs(np.imag(roots)) > 1e-12]))  # p² + α p + β
    w = 2 * math.pi
    n2, n1, _ = SPERLING_NUMERATOR
    lead = SPERLING_DENOMINATOR[0]
    return [((n2, n1 * w, 0.0), (1.0, pair[1] * w, pair[2] * w * w)),
            ((0.0, 0.0, SPERLING_GAIN * w / lead), (0.0, 1.0, -real * w))]


def analog_sections(name: str) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """The weighting's analog sections ``((b2, b1, b0), (a2, a1, a0))``, each
    ``(b2 s² + b1 s + b0) / (a2 s² + a1 s + a0)`` with ``s`` in rad/s (``a2 = b2 = 0``: first order)."""
    _check_name(name)
    if name == "Wz":
        return _sperling_sections()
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
        first_order = b[0] == 0.0 and a[0] == 0.0
        for p2, p1, p0 in ((float(c) for c in b), (float(c) for c in a)):  # Python floats: weak types
            if first_order:  # s = k(1 − z⁻¹)/(1 + z⁻¹) on a first-order section: no pole at z = −1
                rows.append(jnp.stack([p1 * k + p0, p0 - p1 * k, jnp.zeros_like(k)]))
            else:
                rows.append(jnp.stack([p2 * k**2 + p1 * k + p0, 2.0 * (p0 - p2 * k**2),
                                       p2 * k**2 - p1 * k + p0]))
        bs.append(rows[0] / rows[1][0])
        as_.append(rows[1] / rows[1][0])
    return jnp.stack(bs), jnp.stack(as_)


def _cascade_step(sections, state, xn):
    """One sample through one cascade (transposed direct form II): ``(new state, output)``."""
    b, a = sections
    new = []
    for i in range(b.shape[0]):  # each section's output feeds the next
        y = b[i, 0] * xn + state[i, 0]
        s1 = b[i, 1] * xn - a[i, 1] * y + state[i, 1]
        s2 = b[i, 2] * xn - a[i, 2] * y
        new.append(jnp.stack([s1, s2]))
        xn = y
    return jnp.stack(new), xn


def run_sections(sections, values, state):
    """Run the digital cascade ``sections = (b, a)`` (from :func:`digital_sections`) over ``values``
    (T, ...) from ``state``; returns ``(filtered (T, ...), final state)`` so a long signal can be
    filtered block by block."""
    state, y = jax.lax.scan(lambda st, xn: _cascade_step(sections, st, xn), state, values)
    return y, state


def run_filters(jobs: dict, states: dict):
    """Several cascades over several signals in one pass over the samples: ``jobs`` is
    ``{key: (sections, values (T, ...))}`` (every ``values`` with the same T), ``states`` the cascades'
    states by the same keys ((n_sections, 2, ...) each); returns ``(outputs {key: (T, ...)}, final
    states)``.  No jobs: ``({}, states)``.

    The signals run side by side as the channels of one cascade: each job's elements are channels with
    its coefficients, and a job of fewer sections passes through identity sections (``b = a = (1, 0, 0)``:
    its output and state unchanged, bit for bit), so that each sample is one step of one cascade (one
    fused kernel in the loop, not one per job)."""
    if not jobs:
        return {}, states
    keys = sorted(jobs)
    n = max(jobs[k][0][0].shape[0] for k in keys)
    identity = jnp.asarray([1.0, 0.0, 0.0])
    shapes = {k: jnp.shape(jobs[k][1])[1:] for k in keys}
    widths = [math.prod(shapes[k]) for k in keys]

    def channels(k, c):  # (n, 3) coefficients of job k, padded to n sections, on its c channels
        pad = jnp.broadcast_to(identity.astype(c.dtype), (n - c.shape[0], 3))
        return jnp.broadcast_to(jnp.concatenate([c, pad])[:, :, None], (n, 3, widths[keys.index(k)]))

    b = jnp.concatenate([channels(k, jobs[k][0][0]) for k in keys], axis=-1)
    a = jnp.concatenate([channels(k, jobs[k][0][1]) for k in keys], axis=-1)
    values = jnp.concatenate([jnp.reshape(jobs[k][1], (-1, w)) for k, w in zip(keys, widths)], axis=-1)
    state = jnp.concatenate([jnp.concatenate([jnp.reshape(states[k], (-1, 2, w)),
                                              jnp.zeros((n - jnp.shape(states[k])[0], 2, w), values.dtype)])
                             for k, w in zip(keys, widths)], axis=-1)
    final, ys = jax.lax.scan(lambda st, xn: _cascade_step((b, a), st, xn), state, values)
    cuts = np.cumsum([0] + widths)
    outputs = {k: jnp.reshape(ys[:, lo:hi], (-1,) + shapes[k]) for k, lo, hi in zip(keys, cuts, cuts[1:])}
    finals = {k: jnp.reshape(final[:jnp.shape(states[k])[0], :, lo:hi], jnp.shape(states[k]))
              for k, lo, hi in zip(keys, cuts, cuts[1:])}
    return outputs, finals


def weight(values, dt, name: str = "Wk"):
    """``values`` (T,) or (T, k) sampled every ``dt`` [s], filtered by weighting ``name``.

    Starts from rest (zero filter state): a signal that starts at zero, as the simulator's
    accelerations do, has no start-up transient.  Same units as ``values``.
    """
    _check_name(name)
    sections = digital_sections(name, dt)
    x = jnp.asarray(values)
    state0 = jnp.zeros((sections[0].shape[0], 2) + x.shape[1:], dtype=jnp.result_type(x, sections[0]))
    return run_sections(sections, x, state0)[0]


def sperling_from_rms(rms_b):
    """Sperling's ``Wz`` from the RMS of the ``B``-weighted acceleration [m/s²]: ``(√2 · 100 · a)^0.3``
    (the formula is in cm/s²)."""
    return (2.0 * (100.0 * jnp.asarray(rms_b)) ** 2) ** 0.15


def _label(value, scale, below: str):
    value = float(value)
    label = below
    for bound, text in scale:
        if value >= bound:
            label = text
    return label


def sperling_label(wz, scale: str = "comfort") -> str:
    """The description of ``Wz`` on Sperling's ``"comfort"`` scale (:data:`SPERLING_COMFORT`) or
    ``"quality"`` scale (:data:`SPERLING_RIDE_QUALITY`): the text of the highest point not above ``Wz``."""
    if scale == "comfort":
        return _label(wz, SPERLING_COMFORT, "below just noticeable")
    if scale == "quality":
        return _label(wz, SPERLING_RIDE_QUALITY, "better than very good")
    raise ValueError(f"scale must be 'comfort' or 'quality', got {scale!r}")


def en12299_class(n) -> str:
    """The EN 12299 comfort class of a mean-comfort index ``N`` (:data:`EN12299_CLASSES`)."""
    n = float(n)
    if not n >= 0:
        raise ValueError(f"N must be >= 0, got {n!r}")
    return next(text for bound, text in EN12299_CLASSES if n < bound)


def iso2631_reactions(a_w) -> list[str]:
    """The likely passenger reactions to a weighted RMS acceleration ``a_w`` [m/s²] (ISO 2631-1 Annex C;
    the bands overlap, so one or two apply)."""
    a_w = float(a_w)
    if not a_w >= 0:
        raise ValueError(f"a_w must be >= 0 [m/s²], got {a_w!r}")
    return [text for lo, hi, text in ISO2631_REACTIONS if lo <= a_w < hi]
