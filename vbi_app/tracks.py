"""Rail profiles by name: what ``--track`` on the command line and ``track`` in a scenario file accept."""

from __future__ import annotations

import math
import os

from vbi_jax import irregularity as ir

TRACK_SAMPLES = {"german-low": ("german", {"level": "low"}), "german-high": ("german", {"level": "high"}),
                 **{f"fra-{c}": ("fra", {"track_class": c}) for c in range(1, 7)},
                 **{f"iso8608-{c}": ("iso8608", {"road_class": c}) for c in "ABCDEFGH"}}
"""Names of seeded spectral samples → (spectrum, options) of :func:`vbi_jax.irregularity.sample`."""


def track_from_spec(spec: str, seed: int = 0, name: str = "--track"):
    """The rail profile ``spec`` names — ``smooth`` (None), a sample of :data:`TRACK_SAMPLES` (``seed``),
    ``sine:AMPLITUDE_M:WAVELENGTH_M``, ``csv:PATH`` (a measured record, x [m], r [m]) or
    ``csv:PATH:SHORTEST_M`` (the record low-passed to wavelengths ≥ SHORTEST_M [m],
    :func:`vbi_jax.irregularity.from_samples`) — or a ValueError naming ``name``."""
    if spec == "smooth":
        return None
    if spec in TRACK_SAMPLES:
        spectrum, options = TRACK_SAMPLES[spec]
        return ir.sample(spectrum, seed=seed, **options)
    if spec.startswith("sine:"):
        try:
            amplitude, wavelength = (float(v) for v in spec.split(":")[1:])
        except ValueError:
            raise ValueError(f"{name} sine:AMPLITUDE_M:WAVELENGTH_M needs two numbers, got {spec!r}") from None
        return ir.sine(amplitude, wavelength)
    if spec.startswith("csv:"):
        path, shortest = spec[4:], None
        head, _, tail = path.rpartition(":")
        if not os.path.isfile(path) and head:
            try:
                shortest = float(tail)
            except ValueError:
                shortest = None
            else:
                path = head
                if not 0 < shortest < float("inf"):
                    raise ValueError(f"{name} csv:PATH:SHORTEST_M needs a wavelength > 0 [m], got {tail!r}")
        if not os.path.isfile(path):
            raise ValueError(f"{name} csv:PATH: no such file {path!r}")
        return ir.read_csv(path, max_wavenumber=None if shortest is None else 2 * math.pi / shortest)
    raise ValueError(f"{name} must be smooth, {', '.join(TRACK_SAMPLES)}, sine:A:L, csv:PATH or csv:PATH:SHORTEST_M; "
                     f"got {spec!r}")
