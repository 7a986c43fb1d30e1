"""Vertical track (or road) irregularity: target spectra and seeded profile samples.

Conventions.  Distance ``x`` [m]; wavenumber ``Ω = 2π/λ`` [rad/m]; every spectral density
here is **one-sided in Ω**, ``S(Ω)`` [m²/(rad/m)], so that the profile's variance is
``σ² = ∫₀^∞ S(Ω) dΩ``.  (A spectrum given per cycle/m, ``G(n)`` with ``n = Ω/2π``, converts as
``S(Ω) = G(Ω/2π)/2π``; a two-sided one doubles.)

Spectra:

* :func:`german` — the German high-speed spectra, ``S = A_v Ω_c² / ((Ω² + Ω_r²)(Ω² + Ω_c²))``,
  ``Ω_c = 0.8246``, ``Ω_r = 0.0206`` rad/m, ``A_v = 4.032e-7`` (low interference) and
  ``1.080e-6`` m·rad (high);
* :func:`fra` — the US FRA classes 1–6, ``S = k A_v Ω_c² / (Ω² (Ω² + Ω_c²))`` with ``k = 0.25``,
  ``Ω_c = 0.8245`` rad/m and ``A_v`` in cm²·rad/m (converted to SI here), defined for wavelengths
  1.524–304.8 m;
* :func:`iso8608` — ISO 8608 classes A–H, ``G(n) = G(n₀)(n/n₀)⁻²`` per cycle/m with ``n₀ = 0.1``
  cycle/m and ``G(n₀) = 16·4^k × 10⁻⁶`` m³ for class k = 0 (A) … 7 (H) (the classes' geometric means).

Samples (:func:`sample`) use the spectral representation ``r(x) = Σ_k a_k cos(Ω_k x + φ_k)`` with
``a_k = √(2 S(Ω_k) ΔΩ)`` on an even grid of wavenumbers over a band and seeded uniform phases: the
sample has the target variance exactly and its periodogram equals the target at the grid's
wavenumbers.  A :class:`Profile` (a pytree of the three arrays) evaluates ``r``, ``r'`` and ``r''``
in closed form at any ``x`` (:func:`rail_profile`), which is what a wheel following the rail at speed
``v`` needs (``ż ⊃ v r'``, ``z̈ ⊃ v² r''``).  Deterministic profiles — :func:`sine`, :func:`step`
and :func:`ramp` — are Profiles too.  A measured profile (:func:`from_samples`, from a CSV file
:func:`read_csv`) is a :class:`TabulatedProfile`: its heights and their spectral derivatives on a
grid, interpolated between nodes, so that a record of any length costs memory in proportion to its
samples (10 km at 1 cm: 10⁶ samples), never one cosine per sample.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .validate import check_positive, check_scalar, is_concrete

GERMAN = {"low": 4.032e-7, "high": 1.080e-6}
"""German high-speed spectra: ``A_v`` [m·rad] by interference level."""
GERMAN_OMEGA_C, GERMAN_OMEGA_R = 0.8246, 0.0206
FRA_AV_CM2 = {1: 1.2107, 2: 1.0181, 3: 0.6816, 4: 0.5376, 5: 0.2095, 6: 0.0339}
"""FRA classes: ``A_v`` [cm²·rad/m]."""
FRA_OMEGA_C, FRA_K = 0.8245, 0.25
ISO8608_CLASSES = "ABCDEFGH"
ISO8608_N0 = 0.1


def german(omega, level: str = "low"):
    """German high-speed spectrum, one-sided ``S(Ω)`` [m²/(rad/m)] at ``omega`` [rad/m]."""
    if level not in GERMAN:
        raise ValueError(f"level must be one of {sorted(GERMAN)}, got {level!r}")
    w2 = np.asarray(omega, dtype=float) ** 2
    return GERMAN[level] * GERMAN_OMEGA_C**2 / ((w2 + GERMAN_OMEGA_R**2) * (w2 + GERMAN_OMEGA_C**2))


def fra(omega, track_class: int = 6):
    """FRA class 1–6 spectrum, one-sided ``S(Ω)`` [m²/(rad/m)] at ``omega`` [rad/m] (> 0)."""
    if track_class not in FRA_AV_CM2:
        raise ValueError(f"track_class must be one of {sorted(FRA_AV_CM2)}, got {track_class!r}")
    w2 = np.asarray(omega, dtype=float) ** 2
    return 1e-4 * FRA_K * FRA_AV_CM2[track_class] * FRA_OMEGA_C**2 / (w2 * (w2 + FRA_OMEGA_C**2))


def iso8608(omega, road_class: str = "A"):
    """ISO 8608 class A–H spectrum, one-sided ``S(Ω)`` [m²/(rad/m)] at ``omega`` [rad/m] (> 0)."""
    if not (isinstance(road_class, str) and len(road_class) == 1 and road_class in ISO8608_CLASSES):
        raise ValueError(f"road_class must be one of {list(ISO8608_CLASSES)}, got {road_class!r}")
    g0 = 16e-6 * 4.0 ** ISO8608_CLASSES.index(road_class)
    n = np.asarray(omega, dtype=float) / (2 * math.pi)
    return g0 * (n / ISO8608_N0) ** -2 / (2 * math.pi)


SPECTRA = {"german": german, "fra": fra, "iso8608": iso8608}


class Profile(NamedTuple):
    """``r(x) = Σ_k amplitude_k cos(wavenumber_k x + phase_k)`` [m]; the three arrays (K,) are
    [m], [rad/m], [rad].  ``start``/``stop`` [m]: outside them the profile holds its end values
    (with zero slope and curvature).  A NamedTuple of arrays: a pytree, so batches vmap."""

    amplitude: np.ndarray
    wavenumber: np.ndarray
    phase: np.ndarray
    start: float = -math.inf
    stop: float = math.inf


def _sums(profile: Profile, x, orders):
    """``d^o r/dx^o`` for each ``o`` in ``orders`` at ``x`` (any shape), as stated by the cosine sum
    (no clipping)."""
    shape = (1,) * x.ndim + (-1,)
    a, k, ph = (jnp.reshape(jnp.asarray(v), shape) for v in (profile.amplitude, profile.wavenumber, profile.phase))
    arg = x[..., None] * k + ph
    c, s = jnp.cos(arg), jnp.sin(arg)
    # d^o/dx^o cos(kx + φ) = k^o cos(kx + φ + oπ/2): cos, −sin, −cos, sin
    basis = (c, -s, -c, s)
    return [jnp.sum(a * k**o * basis[o % 4], axis=-1) for o in orders]


def fade_in(x, start, length):
    """The quintic smoothstep ``w(u) = 10u³ − 15u⁴ + 6u⁵``, ``u = (x − start)/length`` clipped to [0, 1],
    and its derivatives ``(w, w', w'')`` [-, 1/m, 1/m²]: 0 before ``start``, 1 after ``start + length``,
    continuous to the second derivative (so the faded profile's ``r''`` is continuous).  ``length = 0``
    (no approach): ``w = 1`` everywhere."""
    x = jnp.asarray(x)
    length = jnp.asarray(length)
    some = length > 0
    safe = jnp.where(some, length, 1.0)
    u = jnp.where(some, jnp.clip((x - start) / safe, 0.0, 1.0), 1.0)
    w = u**3 * (10.0 + u * (-15.0 + 6.0 * u))
    d1 = 30.0 * u**2 * (1.0 - u) ** 2 / safe
    d2 = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / safe**2
    return w, d1, d2


def rail_profile(profile, x, fade=None):
    """``(r, r', r'')`` at ``x`` [m] (any shape): [m], [-], [1/m]; differentiable in ``x``.

    ``profile`` is a :class:`Profile` (summed in closed form) or a :class:`TabulatedProfile`
    (cubic Hermite interpolation between its nodes).  ``fade = (start, length)`` [m] multiplies the
    profile by :func:`fade_in` (derivatives by the product rule)."""
    if isinstance(profile, TabulatedProfile):
        r, d1, d2 = profile.interpolate(x)
    else:
        x = jnp.asarray(x)
        inside = (x >= profile.start) & (x <= profile.stop)
        xc = jnp.clip(x, profile.start, profile.stop)
        r, d1, d2 = _sums(profile, xc, (0, 1, 2))
        d1, d2 = jnp.where(inside, d1, 0.0), jnp.where(inside, d2, 0.0)
    if fade is None:
        return r, d1, d2
    w, w1, w2 = fade_in(x, *fade)
    return w * r, w1 * r + w * d1, w2 * r + 2.0 * w1 * d1 + w * d2


TABULATE_ABOVE = 16
"""Profiles with more cosines than this are tabulated by the simulator over the distance the axles
travel (:func:`tabulate`): the cost per step no longer grows with the number of components."""
TABLE_RESOLUTION = 0.25
"""Default table spacing × the profile's highest wavenumber: cubic Hermite interpolation of a cosine
of wavenumber Ω at spacing h errs by at most (hΩ)⁴/384 of its amplitude (1.0e-5 at 0.25), in r, r'
and r'' alike (each is interpolated with its own derivative)."""


class TabulatedProfile(NamedTuple):
    """A profile sampled on nodes ``x_i = origin + i·spacing`` [m].

    ``values`` (N, 4) holds ``r`` [m], ``r'`` [-], ``r''`` [1/m] and ``r'''`` [1/m²] at the nodes;
    between them ``r``, ``r'`` and ``r''`` are cubic Hermite interpolants, each from its own value and
    slope, so all three are continuous with continuous slopes.  Beyond the nodes the profile holds its
    end values with zero slope and curvature (as a :class:`Profile`'s ``start``/``stop``); the simulator
    refuses a run whose axles would leave the table (:meth:`covers`).  ``bandwidth`` [rad/m]: the
    highest wavenumber the table carries (the simulator checks that its time step resolves it at the
    speed); ``None``: not stated (no check).  A pytree: tables on one grid stack into a batch and vmap."""

    values: jnp.ndarray
    origin: float
    spacing: float
    bandwidth: float | None = None

    @property
    def stop(self):
        """The last node [m]."""
        return self.origin + (np.shape(self.values)[-2] - 1) * self.spacing

    def covers(self, lo: float, hi: float) -> bool:
        """Whether ``[lo, hi]`` [m] lies within the nodes (concrete tables only)."""
        return bool(np.all(np.asarray(self.origin) <= lo) and np.all(np.asarray(self.stop) >= hi))

    def window(self, lo: float, hi: float) -> "TabulatedProfile":
        """The nodes that cover ``[lo, hi]`` [m] (and one more on each side), as a smaller table (a
        concrete, unbatched table only); interpolation inside ``[lo, hi]`` is unchanged."""
        n = np.shape(self.values)[0]
        h, x0 = float(self.spacing), float(self.origin)
        first = max(0, int(math.floor((lo - x0) / h)) - 1)
        last = min(n - 1, int(math.ceil((hi - x0) / h)) + 1)
        if first == 0 and last == n - 1:
            return self
        return TabulatedProfile(self.values[first:last + 1], x0 + first * h, h, self.bandwidth)

    def interpolate(self, x):
        """``(r, r', r'')`` at ``x`` [m] (any shape)."""
        x = jnp.asarray(x)
        n = self.values.shape[-2]
        h = jnp.asarray(self.spacing, x.dtype)
        inside = (x >= self.origin) & (x <= self.origin + (n - 1) * h)
        u = jnp.clip((x - self.origin) / h, 0.0, n - 1.0)
        i = jnp.clip(jnp.floor(u), 0, n - 2)
        s = u - i
        i = i.astype(jnp.int32)
        v0, v1 = self.values[i], self.values[i + 1]  # (..., 4)
        s2, s3 = s * s, s * s * s
        h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
        r, d1, d2 = (h00 * v0[..., o] + h10 * h * v0[..., o + 1] + h01 * v1[..., o] + h11 * h * v1[..., o + 1]
                     for o in range(3))
        return r, jnp.where(inside, d1, 0.0), jnp.where(inside, d2, 0.0)


MAX_TABLE_SPACING = 0.05
"""The coarsest default table spacing [m]."""


def table_spacing(*wavenumbers) -> float:
    """The default spacing [m] of a table holding profiles with these wavenumbers [rad/m] (any arrays):
    :data:`TABLE_RESOLUTION` / the highest of them, at most :data:`MAX_TABLE_SPACING`."""
    k_max = max((float(np.max(np.abs(np.asarray(k)), initial=0.0)) for k in wavenumbers), default=0.0)
    return min(MAX_TABLE_SPACING, TABLE_RESOLUTION / k_max) if k_max > 0 else MAX_TABLE_SPACING


def tabulate(profile: Profile, start: float, stop: float, spacing: float | None = None) -> TabulatedProfile:
    """:class:`TabulatedProfile` of ``profile`` over ``[start, stop]`` [m] at ``spacing`` [m] (default
    :data:`TABLE_RESOLUTION` / the highest wavenumber, at most 0.05 m).  Traceable in the profile's
    arrays (gradients flow to the amplitudes and phases); the grid size is fixed by the concrete range."""
    if isinstance(profile, TabulatedProfile):
        return profile
    if not (math.isfinite(start) and math.isfinite(stop) and stop > start):
        raise ValueError(f"tabulate needs a finite range start < stop [m], got ({start!r}, {stop!r})")
    if spacing is None:
        spacing = table_spacing(profile.wavenumber)
    if not (spacing > 0 and math.isfinite(spacing)):
        raise ValueError(f"spacing must be > 0 [m], got {spacing!r}")
    n = int(math.ceil((stop - start) / spacing)) + 2
    x = start + spacing * jnp.arange(n, dtype=jnp.result_type(float))
    xc = jnp.clip(x, profile.start, profile.stop)
    inside = ((x >= profile.start) & (x <= profile.stop)).astype(x.dtype)
    r, d1, d2, d3 = _sums_in_blocks(profile, xc)
    bandwidth = None
    if is_concrete(profile.wavenumber):
        bandwidth = float(np.max(np.abs(np.asarray(profile.wavenumber)), initial=0.0))
    return TabulatedProfile(jnp.stack([r, inside * d1, inside * d2, inside * d3], axis=-1), float(start),
                            float(spacing), bandwidth)


SUM_BLOCK_ELEMENTS = 1 << 22
"""Nodes × cosines summed at once when tabulating (32 MiB per array in float64)."""


def _sums_in_blocks(profile: Profile, x):
    """``(r, r', r'', r''')`` at the nodes ``x`` (N,), summed over blocks of nodes so that the
    (nodes × cosines) arrays stay within :data:`SUM_BLOCK_ELEMENTS` whatever the profile's size."""
    n, k = x.shape[0], max(1, np.shape(profile.amplitude)[-1])
    per = max(1, SUM_BLOCK_ELEMENTS // k)
    if n <= per:
        return _sums(profile, x, (0, 1, 2, 3))
    blocks = -(-n // per)
    padded = jnp.concatenate([x, jnp.full((blocks * per - n,), x[-1], x.dtype)]).reshape(blocks, per)
    out = jax.lax.map(lambda xb: jnp.stack(_sums(profile, xb, (0, 1, 2, 3))), padded)  # (blocks, 4, per)
    return tuple(jnp.moveaxis(out, 1, 0).reshape(4, -1)[:, :n])


def _check_band(band):
    lo, hi = (float(b) for b in band)
    if not (0 < lo < hi < math.inf):
        raise ValueError(f"band must be (Ω_min, Ω_max) with 0 < Ω_min < Ω_max [rad/m], got {band!r}")
    return lo, hi


def sample(spectrum: str = "german", *, band=(2 * math.pi / 80.0, 2 * math.pi / 1.0), n_components: int = 256,
           seed: int = 0, **kwargs) -> Profile:
    """A seeded profile with the one-sided spectrum ``spectrum`` (``"german"``, ``"fra"``,
    ``"iso8608"``; its options in ``kwargs``, e.g. ``level="high"``, ``track_class=5``) over
    ``band = (Ω_min, Ω_max)`` [rad/m] (default wavelengths 80 m … 1 m), with ``n_components``
    cosines at ``Ω_k = Ω_min + (k + ½)ΔΩ``.  The sample is periodic with period ``2π/ΔΩ`` (253 m
    with the defaults).  Cost in a rollout: the profile is summed at every axle and RK4 stage,
    ~0.11 µs per component per step for the paper's bogie on this project's CPU (256 components:
    ~30 µs/step against ~1.8 µs/step on smooth track), so keep ``n_components`` to what the band needs."""
    if spectrum not in SPECTRA:
        raise ValueError(f"spectrum must be one of {sorted(SPECTRA)}, got {spectrum!r}")
    lo, hi = _check_band(band)
    if not (isinstance(n_components, int) and n_components >= 1):
        raise ValueError(f"n_components must be an integer >= 1, got {n_components!r}")
    d = (hi - lo) / n_components
    omega = lo + (np.arange(n_components) + 0.5) * d
    amp = np.sqrt(2.0 * SPECTRA[spectrum](omega, **kwargs) * d)
    phase = np.random.default_rng(seed).uniform(0.0, 2 * math.pi, n_components)
    return Profile(amp, omega, phase)


def sine(amplitude: float, wavelength: float, phase: float = 0.0) -> Profile:
    """``amplitude·cos(2πx/wavelength + phase)`` [m]."""
    if not (wavelength > 0 and math.isfinite(wavelength)):
        raise ValueError(f"wavelength must be > 0 [m], got {wavelength!r}")
    return Profile(np.array([float(amplitude)]), np.array([2 * math.pi / wavelength]), np.array([float(phase)]))


def step(height: float, at: float, length: float) -> Profile:
    """A smooth step of ``height`` [m] centred at ``at`` [m], rising over ``length`` [m] as a half cosine
    (continuous slope, bounded curvature ``±π²h/2ℓ²``), flat before and after."""
    if not (length > 0 and math.isfinite(length)):
        raise ValueError(f"length must be > 0 [m], got {length!r}")
    h = float(height) / 2
    # h − h·cos(π(x − x0)/ℓ) on [x0, x0 + ℓ]: a constant plus one cosine; the constant is a zero-wavenumber term.
    x0 = at - length / 2
    return Profile(np.array([h, -h]), np.array([0.0, math.pi / length]), np.array([0.0, -math.pi * x0 / length]),
                   start=x0, stop=x0 + length)


def ramp(rise: float, at: float, length: float) -> Profile:
    """A raised-cosine ramp: rises ``rise`` [m] over ``length`` [m] starting at ``at`` [m] (slope
    zero at both ends, ``πh/2ℓ`` in the middle), flat before and after; :func:`step` centred at the
    ramp's middle."""
    return step(rise, at + length / 2, length)


MAX_TABLE_NODES = 50_000_000
"""The most nodes :func:`from_samples` builds (1.6 GB of table in float64)."""


def from_samples(x, r, *, max_wavenumber: float | None = None) -> TabulatedProfile:
    """A measured profile: samples ``r`` [m] at increasing, evenly spaced ``x`` [m], as a
    :class:`TabulatedProfile` of ``r`` and its derivatives.

    The derivatives are spectral: the record less the straight line through its end samples (so that
    its periodic continuation has no jump) is expanded by FFT, truncated at ``max_wavenumber`` [rad/m]
    if given, differentiated term by term, and the line added back.  Without ``max_wavenumber`` the
    nodes are the samples, and the table passes through them; with it, the band-limited record is
    resampled (FFT zero-padding) onto a grid fine enough for the table's interpolation
    (:data:`TABLE_RESOLUTION` / ``max_wavenumber``, never coarser than the samples).  The table's
    ``bandwidth`` is the highest wavenumber kept, which the simulator checks against its time step at
    the speed (:data:`vbi_jax.plan.MIN_STEPS_PER_WAVELENGTH`): a record sampled at 1 cm carries
    wavelengths down to 2 cm, which a run at dt = 1e-4 s resolves only below 25 m/s, so pass the
    shortest wavelength the study needs, e.g. ``max_wavenumber = 2π/0.1`` for 10 cm.  Memory and time
    grow as the samples (n log n).  A run whose axles leave ``[x[0], x[-1]]`` is refused: place the
    record under the crossing (``x`` in the span's coordinate, 0 at the left support)."""
    x, r = np.asarray(x, dtype=float), np.asarray(r, dtype=float)
    if x.ndim != 1 or x.shape != r.shape or x.size < 4:
        raise ValueError("x and r must be 1-D arrays of the same length, at least 4 samples")
    dx = np.diff(x)
    if not (np.all(np.isfinite(x)) and np.all(dx > 0) and np.allclose(dx, dx[0], rtol=1e-6)):
        raise ValueError("x must be finite, increasing and evenly spaced [m]")
    if not np.all(np.isfinite(r)):
        raise ValueError("r must be finite [m]")
    n, h = x.size, (x[-1] - x[0]) / (x.size - 1)
    nyquist = math.pi / h
    if max_wavenumber is not None:
        check_positive("max_wavenumber", max_wavenumber)
        check_scalar("max_wavenumber", max_wavenumber)
    band = nyquist if max_wavenumber is None else min(float(max_wavenumber), nyquist)
    refine = 1 if max_wavenumber is None else max(1, math.ceil(h * band / TABLE_RESOLUTION))
    nodes = (n - 1) * refine + 1
    if nodes > MAX_TABLE_NODES:
        raise ValueError(f"from_samples: {n} samples at max_wavenumber = {band:g} rad/m need {nodes} table nodes, "
                         f"more than {MAX_TABLE_NODES}: pass a lower max_wavenumber or a shorter record")
    slope = (r[-1] - r[0]) / (x[-1] - x[0])
    coeffs = np.fft.rfft(r - (r[0] + slope * (x - x[0])))
    k = 2 * math.pi * np.fft.rfftfreq(n, d=h)
    coeffs[k > band] = 0.0
    if n % 2 == 0 and refine > 1:
        coeffs[-1] *= 0.5  # the Nyquist term, counted once in n samples, would count twice on the finer grid
    values = np.empty((nodes, 4))
    for order in range(4):
        values[:, order] = np.fft.irfft(coeffs * (1j * k) ** order, n * refine)[:nodes] * refine
    xs = x[0] + h / refine * np.arange(nodes)
    values[:, 0] += r[0] + slope * (xs - x[0])
    values[:, 1] += slope
    kept = k[np.abs(coeffs) > 0]
    return TabulatedProfile(values, float(x[0]), float(h / refine), float(np.max(kept, initial=0.0)))


def read_csv(path: str | Path, **kwargs) -> TabulatedProfile:
    """:func:`from_samples` of a two-column CSV file ``x [m], r [m]`` (a header line is skipped)."""
    rows = []
    with open(path, newline="") as fh:
        for row in csv.reader(fh):
            if not any(cell.strip() for cell in row):
                continue  # a blank line (a trailing newline, a spacer)
            try:
                rows.append((float(row[0]), float(row[1])))
            except (ValueError, IndexError):
                if rows:
                    raise ValueError(f"{path}: line {len(rows) + 2} is not two numbers x, r: {row!r}") from None
    if not rows:
        raise ValueError(f"{path}: no rows of two numbers x, r")
    x, r = np.array(rows).T
    return from_samples(x, r, **kwargs)
