"""Monte Carlo over rough track: one crossing per profile sample, in one vmapped batch, with statistics.

``rough_track(vehicle, bridge, controller, speed, n_samples=16)`` draws ``n_samples`` seeded
profiles from a track spectrum (:func:`vbi_jax.irregularity.sample`), runs them as one
:func:`vbi_jax.sweep` (the samples are the batch axis, tabulated on one grid) and returns the
per-sample metrics with their mean, standard deviation, standard error of the mean and
percentiles.  The samples are reproducible: sample ``i`` uses seed ``seed + i``.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import NamedTuple

import numpy as np

from . import comfort
from . import irregularity as ir
from .metrics import METRICS, pooled
from .plan import Run
from .sweep import SweepResult, batch, sweep
from .validate import check_int

RUN_FIELDS = tuple(f.name for f in dataclasses.fields(Run))

SUMMARISED = ("max_body_disp", "max_body_acc", "max_midspan", "max_force", "rms_body_disp", "rms_body_acc",
              "rms_body_acc_wk", "rms_body_acc_wb", "sperling_wz", "en12299_nz")
"""The metrics :func:`rough_track` summarises (:data:`vbi_jax.metrics.METRICS`; ``max_force`` as one
number, the largest over the actuators)."""


class Ensemble(NamedTuple):
    """The outcome of :func:`rough_track`.

    ``samples``: ``{metric: (n_samples,)}``; ``stats``: ``{metric: {"mean", "std", "sem", "min",
    "max", "p<q>" for each percentile q}}``; ``seeds`` (n_samples,); ``sweep``: the underlying
    :class:`~vbi_jax.SweepResult` (with ``smooth``, its last entry is the smooth crossing); ``settings``:
    the spectrum, band, components, speed, approach, window and dt as run; ``smooth``: ``{metric:
    float}`` of the same crossing on smooth track, or None if it was not asked for.
    """

    samples: dict
    stats: dict
    seeds: np.ndarray
    sweep: SweepResult
    settings: dict
    smooth: dict | None = None

    def describe(self, metric: str) -> str:
        """``"mean ± std (p5–p95) unit"`` of one metric."""
        s = self.stats[metric]
        keys = [k for k in s if k.startswith("p")]
        lo, hi = keys[0], keys[-1]
        return f"{s['mean']:.4g} ± {s['std']:.2g} ({lo} {s[lo]:.4g} – {hi} {s[hi]:.4g}) {METRICS[metric].units}"


def statistics(values, percentiles=(5, 50, 95)) -> dict:
    """Mean, standard deviation (ddof 1), standard error of the mean, min, max and percentiles of ``values``."""
    v = np.asarray(values, dtype=float)
    n = v.size
    std = float(np.std(v, ddof=1)) if n > 1 else 0.0
    out = {"mean": float(np.mean(v)), "std": std, "sem": std / np.sqrt(n), "min": float(np.min(v)),
           "max": float(np.max(v))}
    out.update({f"p{q:g}": float(np.percentile(v, q)) for q in percentiles})
    return out


def samples_of(result: SweepResult) -> dict:
    """The :data:`SUMMARISED` metrics of every entry of a sweep as numpy arrays (entries in order), each
    one number per entry (:func:`vbi_jax.metrics.pooled` over actuators)."""
    return {name: np.asarray([float(pooled(name, v)) for v in np.asarray(getattr(result, name))])
            for name in SUMMARISED}


def check_spectrum_options(spectrum: str, options: dict) -> None:
    """``options`` must be keywords of :func:`vbi_jax.irregularity.sample` or of the spectrum's function
    (run options belong in a :class:`~vbi_jax.Run`)."""
    if spectrum not in ir.SPECTRA:
        raise ValueError(f"spectrum must be one of {sorted(ir.SPECTRA)}, got {spectrum!r}")
    accepted = {"band", "n_components"} | {p for p in inspect.signature(ir.SPECTRA[spectrum]).parameters if p != "omega"}
    unknown = sorted(set(options) - accepted)
    if unknown:
        hint = " (run options go in run=vbi_jax.Run(...))" if set(unknown) & set(RUN_FIELDS) else ""
        raise ValueError(f"rough_track: unknown option{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}{hint}; "
                         f"the {spectrum!r} spectrum takes {', '.join(sorted(accepted))}")


def profiles(spectrum: str = "german", n_samples: int = 16, seed: int = 0, **kwargs) -> list:
    """``n_samples`` seeded profiles (seeds ``seed … seed + n_samples − 1``) of :func:`vbi_jax.irregularity.sample`."""
    n_samples = check_int("n_samples", n_samples, lower=1, upper=100_000)
    return [ir.sample(spectrum, seed=seed + i, **kwargs) for i in range(n_samples)]


def rough_track(vehicle, bridge, controller=None, speed=None, *, spectrum: str = "german", n_samples: int = 16,
                seed: int = 0, run: Run = Run(approach=200.0, window="crossing"), percentiles=(5, 50, 95),
                progress: bool | None = None, smooth: bool = False, **spectrum_kwargs) -> Ensemble:
    """Run ``n_samples`` crossings at ``speed`` [m/s] on seeded samples of ``spectrum`` and summarise them.

    Args:
      vehicle, bridge, controller: as :func:`vbi_jax.simulate`.
      speed: [m/s] > 0, one for every sample.
      spectrum, spectrum_kwargs: :func:`vbi_jax.irregularity.sample`'s (e.g. ``level="low"``,
        ``n_components=256``, ``band=(Ω_min, Ω_max)``).
      n_samples, seed: samples ``seed … seed + n_samples − 1``.
      run: a :class:`~vbi_jax.Run` (default a 200 m approach, over which the profile fades in, and the
        crossing window).
      percentiles: of every metric, in [0, 100].
      smooth: also run the same crossing on smooth track, as one more entry of the same sweep (a
        profile of zero amplitudes: one compilation for both; :attr:`Ensemble.smooth`).

    Returns:
      An :class:`Ensemble`.
    """
    if speed is None:
        raise ValueError("speed must be given [m/s] > 0")
    if np.ndim(speed) != 0:
        raise ValueError(f"speed must be one number [m/s] (the samples are the batch), got shape {np.shape(speed)}")
    qs = tuple(float(q) for q in np.atleast_1d(percentiles))
    if not all(0.0 <= q <= 100.0 for q in qs):
        raise ValueError(f"percentiles must lie in [0, 100], got {list(qs)}")
    if not isinstance(run, Run):
        raise ValueError(f"run must be a vbi_jax.Run, got {type(run).__name__}")
    if not isinstance(smooth, bool):
        raise ValueError(f"smooth must be True or False, got {smooth!r}")
    check_spectrum_options(spectrum, spectrum_kwargs)
    tracks = profiles(spectrum, n_samples, seed, **spectrum_kwargs)
    flat = [ir.Profile(np.zeros_like(tracks[0].amplitude), tracks[0].wavenumber, tracks[0].phase)] if smooth else []
    result = sweep(vehicle, bridge, controller, np.full(len(tracks) + len(flat), float(speed)), run=run,
                   track=batch(tracks + flat), progress=progress)
    samples = samples_of(result)
    on_smooth = {name: float(v[-1]) for name, v in samples.items()} if smooth else None
    samples = {name: v[:len(tracks)] for name, v in samples.items()}
    stats = {name: statistics(v, qs) for name, v in samples.items()}
    window = run.window
    settings = {"spectrum": spectrum, **{k: (list(v) if isinstance(v, tuple) else v) for k, v in spectrum_kwargs.items()},
                "n_components": int(np.shape(tracks[0].amplitude)[0]), "n_samples": len(tracks), "seed": int(seed),
                "speed_m_s": float(speed), "speed_kmh": float(speed) * 3.6, "approach_m": run.approach,
                "window": window if isinstance(window, str) else list(window), "dt_s": run.dt,
                "n_modes": run.n_modes}
    return Ensemble(samples, stats, np.arange(seed, seed + len(tracks)), result, settings, on_smooth)


def comfort_labels(stats: dict) -> dict:
    """Scale readings of an ensemble's mean comfort figures: Sperling (comfort and ride quality),
    EN 12299 class, ISO 2631-1 reactions to the Wk-weighted RMS."""
    wz, nz, wk = stats["sperling_wz"]["mean"], stats["en12299_nz"]["mean"], stats["rms_body_acc_wk"]["mean"]
    return {"sperling_comfort": comfort.sperling_label(wz), "sperling_quality": comfort.sperling_label(wz, "quality"),
            "en12299_class": comfort.en12299_class(nz), "iso2631_reactions": comfort.iso2631_reactions(wk)}
