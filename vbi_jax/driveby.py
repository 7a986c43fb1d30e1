"""Drive-by identification (issue 21, part 3): a bridge's stiffness — damage location, extent and severity,
EI per segment, support springs — estimated from the accelerations a vehicle records as it crosses.

**What is measured.** Axle-box accelerometers (``channel="axle"``: each wheelset's vertical acceleration
``z̈_j``, the sensor drive-by monitoring uses because it sees the deck's curvature at the contact point,
``v²·w''``, where a local stiffness loss shows) or the body accelerometer (``channel="body"``: ``r̈₁``,
filtered by the suspension), sampled at ``sample_rate`` with white noise of the accelerometer's density
(default :data:`vbi_jax.sensors.ACCELEROMETER`: 100 µg/√Hz, so ``σ = S·√(f_s/2)`` per sample behind an
anti-aliasing filter at the Nyquist frequency) and an unknown constant bias per sensor.

**The track.** On rough rail the wheels' accelerations carry ``v²·r''(ξ)``, an order of magnitude above
the bridge's share.  Two steps remove it:

* *differencing axles* (``Recording(difference=True)``): the leading axle's sample at ``t`` minus each
  following axle's at ``t + Δx_j/v``, when it is at the same point of the rail, cancels ``v²·r''``
  exactly (rigid wheel–rail contact; the speed must put each axle spacing a whole number of samples
  apart), while the bridge's deflection under the two load positions differs;
* *the rail from the leading axle* (:func:`rail`, :func:`on_rail`): differencing leaves the bridge's
  response to the rail's dynamic wheel forces, which a smooth-rail model does not have and which biases
  the estimate (the notebook measures it: more than doubling a 20 % loss).  The leading axle's own record,
  less the model's bridge share, is ``v²·r''``; integrated twice (band-limited) it is the rail, and the
  model run on it carries those forces.

Estimating the profile as free parameters instead would add one unknown per sample of rail to a problem
of a few; differencing needs no profile at all, and the leading axle gives the one the forces need.

**The estimator.** Levenberg–Marquardt on the whitened residual (``Σ = σ²·D·Dᵀ``, ``D`` the differencing
operator), with each sensor's bias eliminated as a linear nuisance parameter (the residual projected off
it), crossings at one speed averaged (their noise independent).  ``J`` comes from ``jax.jacfwd`` through
the rollout and the eigen-solve (:mod:`vbi_jax.beam_model`).  The covariance is the inverse Fisher
information ``(JᵀΣ⁻¹J)⁻¹`` at the estimate (Gauss–Newton); the identifiability is its eigen-structure on
the parameters scaled by their values: directions the data cannot resolve have small eigenvalues and
correlations near ±1.  The damage's location is multimodal (on a symmetric bridge every damage has a
mirror image that fits almost as well), so :func:`locate` first evaluates candidate centres
(:func:`scan`: the severity fitted at each) and runs :func:`identify` from the best few minima.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import beam_model
from .recording import (CHANNELS, RAIL_BAND, Recording, Records, Survey, Whitening, combine, on_rail, predict, rail,
                        record, survey, whitening)
from .validate import check_choice, check_int, check_positive, check_real

__all__ = ["CHANNELS", "RAIL_BAND", "Recording", "Records", "Survey", "survey", "record", "rail", "on_rail", "predict",
           "combine", "whitening", "Whitening", "PARAMETERS", "BOUNDS", "Estimate", "identify", "residual_and_jacobian", "Scan",
           "scan", "SCAN_STEPS", "locate"]
"""The measurement side (:mod:`vbi_jax.recording`) is re-exported here, so that one namespace holds a
survey from plan to estimate."""

PARAMETERS = ("segments", "center", "width", "fraction", "springs")
"""The :class:`~vbi_jax.beam_model.Stiffness` fields that can be estimated."""
BOUNDS = {"segments": (0.05, 20.0), "width": (1e-3, math.inf), "fraction": (0.0, 0.95), "springs": (0.0, math.inf)}
"""Where an estimate is kept (``center`` within the bridge, each region inside it)."""


class Estimate(NamedTuple):
    """What :func:`identify` found: ``params`` the :class:`~vbi_jax.beam_model.Stiffness`; ``names`` (p,)
    the estimated entries; ``values``, ``std`` (p,) their estimates and standard deviations (Gauss–Newton:
    the inverse Fisher information at the estimate); ``correlation`` (p, p); ``fisher_eigenvalues`` (p,)
    and ``fisher_vectors`` (p, p) of the information on the parameters relative to their values, weakest
    first; ``cost`` the final χ² per entry (≈ 1 when the model explains the data to the noise);
    ``costs`` per accepted iteration; ``iterations``; ``converged``."""

    params: beam_model.Stiffness
    names: tuple
    values: np.ndarray
    std: np.ndarray
    correlation: np.ndarray
    fisher_eigenvalues: np.ndarray
    fisher_vectors: np.ndarray
    cost: float
    costs: tuple
    iterations: int
    converged: bool

    def summary(self) -> str:
        lines = [f"{'parameter':<14}{'estimate':>12}{'± std':>12}"]
        lines += [f"{n:<14}{v:>12.5g}{s:>12.3g}" for n, v, s in zip(self.names, self.values, self.std)]
        lines.append(f"χ²/entry {self.cost:.3f} after {self.iterations} iterations"
                     f"{'' if self.converged else ' (not converged)'}")
        if len(self.names) > 1:
            lines.append("weakest combination (relative changes): " + self.weakest())
        return "\n".join(lines)

    def weakest(self) -> str:
        """The direction, in parameters relative to their values, the data resolve least, with its σ: a σ
        near or above 1 is a combination the record cannot separate."""
        vec, lam = self.fisher_vectors[:, 0], float(self.fisher_eigenvalues[0])
        vec = vec * np.sign(vec[np.argmax(np.abs(vec))])
        terms = " ".join(f"{c:+.2f}·{n}" for c, n in zip(vec, self.names) if abs(c) >= 0.05)
        return f"{terms}, σ = {1 / np.sqrt(max(lam, 1e-300)):.3g}"


def _layout(start: beam_model.Stiffness, free: Sequence[str]):
    """The names, sizes and unpacking of the estimated entries."""
    for name in free:
        check_choice("free", name, PARAMETERS)
    sizes = [int(np.size(getattr(start, n))) for n in free]
    if not sum(sizes):
        raise ValueError(f"free names no entries to estimate: {list(free)} are empty in the start")
    names = tuple(f"{n}[{i}]" for n, s in zip(free, sizes) for i in range(s))

    def unpack(theta):
        parts = jnp.split(theta, np.cumsum(sizes)[:-1])
        return dataclasses.replace(start, **{n: p for n, p in zip(free, parts)})

    def pack(params):
        return np.concatenate([np.ravel(np.asarray(getattr(params, n), float)) for n in free])

    return names, pack, unpack


def _check_records(sv: Survey, records: Records) -> None:
    shape = np.shape(records.signals)
    if len(shape) != 2 or shape[1] != sv.size or shape[0] != len(records.seeds) or shape[0] < 1:
        raise ValueError(f"records.signals must be (crossings ≥ 1, {sv.size}) for this survey, one row per seed "
                         f"({len(records.seeds)}), got {shape}")
    if not np.all(np.isfinite(records.signals)):
        raise ValueError("records.signals must be finite [m/s²]")


def _project(theta, names, fe: beam_model.Model, params):
    """``theta`` clipped into :data:`BOUNDS` (a damage centre: its region inside the bridge)."""
    out = np.array(theta, float)
    for i, name in enumerate(names):
        field, k = name[:name.index("[")], int(name[name.index("[") + 1:-1])
        if field == "center":
            half = float(np.asarray(params.width)[k]) / 2
            out[i] = np.clip(out[i], half, fe.L - half)
        else:
            out[i] = np.clip(out[i], *BOUNDS[field])
    return out


@partial(jax.jit, static_argnames=("sv", "free"))
def residual_and_jacobian(theta, start: beam_model.Stiffness, y, white: Whitening, crossing, fe, *, sv: Survey,
                          free: tuple):
    """The whitened residual (Q,) of the signal ``y`` (Q,) against the model at ``theta`` (p,) (the ``free``
    fields of ``start``), and its Jacobian (Q, p) (forward mode); compiled once per survey and ``free``."""
    unpack = _layout(start, free)[2]

    def signal(th):
        return predict(sv, unpack(th), crossing, fe)

    f, J = signal(theta), jax.jacfwd(signal)(theta)
    return white(y - f), -white(J)


def identify(sv: Survey, records: Records, start: beam_model.Stiffness, free: Sequence[str] = ("center", "fraction"),
             *, iterations: int = 30, tolerance: float = 1e-6, progress: bool = False,
             white: Whitening | None = None) -> Estimate:
    """Estimate the ``free`` fields of ``start`` from ``records`` by Levenberg–Marquardt on the whitened
    residual; converged when the linearised model promises, or a step achieves, less than ``tolerance``
    of the cost (relative), stopped after ``iterations``; ``progress`` prints each iteration; ``white``:
    the records' :func:`whitening` if already computed (it is a Cholesky factor of the signal's size)."""
    free = tuple(free)
    names, pack, unpack = _layout(start, free)
    _check_records(sv, records)
    white = whitening(sv, len(records.seeds)) if white is None else white
    y = jnp.asarray(np.mean(records.signals, axis=0))

    def evaluate(theta):
        r, J = residual_and_jacobian(jnp.asarray(theta), start, y, white, sv.crossing, sv.fe, sv=sv, free=free)
        return np.asarray(r), np.asarray(J)

    theta = _project(pack(start), names, sv.fe, start)
    r, J = evaluate(theta)
    cost, costs, damping, converged, it = float(r @ r), [], 1e-3, False, 0
    for it in range(1, check_int("iterations", iterations, lower=1) + 1):
        A, g = J.T @ J, -J.T @ r  # r(θ + δ) ≈ r + J δ: the step solves (JᵀJ + λ·diag) δ = −Jᵀ r
        scale = np.maximum(np.diag(A), 1e-12 * max(float(np.max(np.diag(A))), 1e-300))
        accepted = False
        while damping < 1e8:
            trial = _project(theta + np.linalg.solve(A + damping * np.diag(scale), g), names, sv.fe, start)
            step = trial - theta
            predicted = cost - float(np.sum((r + J @ step) ** 2))
            if predicted <= tolerance * cost:
                break  # the linearised model promises no more: converged
            r_t, J_t = evaluate(trial)
            cost_t = float(r_t @ r_t)
            if cost_t < cost:
                accepted = True
                break
            damping *= 4.0
        if not accepted:
            converged = True
            break
        change = (cost - cost_t) / cost
        theta, r, J, cost = trial, r_t, J_t, cost_t
        costs.append(cost / sv.size)
        damping = max(damping / 3.0, 1e-9)
        if progress:
            print(f"  identify: iteration {it}, χ²/entry {cost / sv.size:.4f}", flush=True)
        if change < tolerance:
            converged = True
            break
    return _estimate(theta, J, cost, costs, it, converged, names, unpack, sv.size)


def _estimate(theta, J, cost, costs, iterations, converged, names, unpack, size) -> Estimate:
    fisher = J.T @ J
    cov = np.linalg.pinv(fisher)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    corr = cov / np.maximum(np.outer(std, std), 1e-300)
    scale = np.where(np.abs(theta) > 0, np.abs(theta), 1.0)
    eig, vec = np.linalg.eigh(fisher * np.outer(scale, scale))
    return Estimate(unpack(jnp.asarray(theta)), names, np.asarray(theta), std, corr, eig, vec, cost / size,
                    tuple(costs), iterations, converged)


class Scan(NamedTuple):
    """:func:`scan`'s candidates: ``centers`` (K,) [m], the severity ``fraction`` (K,) solved at each, and
    the χ² per entry ``cost`` (K,) after it; ``best`` the index of the lowest."""

    centers: np.ndarray
    fraction: np.ndarray
    cost: np.ndarray

    @property
    def best(self) -> int:
        return int(np.argmin(self.cost))


SCAN_STEPS = 3
"""Gauss–Newton steps on the severity at each candidate centre of :func:`scan` (the signal is nearly
linear in it: three steps from 0.1 reach a 40 % loss)."""


@partial(jax.jit, static_argnames=("sv", "width"))
def _scan_costs(centers, fraction, y, white: Whitening, crossing, fe, *, sv: Survey, width: float):
    def one(center):
        def signal(frac):
            return predict(sv, beam_model.damaged(fe, center, width, frac), crossing, fe)

        def step(_, frac):
            f, df = jax.jvp(signal, (frac,), (jnp.ones_like(frac),))
            r, j = white(y - f), white(df)
            return jnp.clip(frac + jnp.vdot(j, r) / jnp.maximum(jnp.vdot(j, j), 1e-300), *BOUNDS["fraction"])

        frac = jax.lax.fori_loop(0, SCAN_STEPS, step, fraction)
        r = white(y - signal(frac))
        return frac, jnp.vdot(r, r) / sv.size

    return jax.lax.map(one, centers)


def scan(sv: Survey, records: Records, centers, width: float, fraction: float = 0.1,
         white: Whitening | None = None) -> Scan:
    """Candidate damage centres (K,) [m] of one region of ``width`` [m]: at each, the severity fitted by
    :data:`SCAN_STEPS` Gauss–Newton steps from ``fraction``, and the cost there (compiled once per survey
    and width); ``white`` as :func:`identify`."""
    centers = np.asarray(centers, float)
    check_positive("width", width)
    check_real("centers", centers, lower=width / 2, upper=sv.fe.L - width / 2)
    check_real("fraction", fraction, lower=0.0, upper=1.0, upper_open=True)
    _check_records(sv, records)
    white = whitening(sv, len(records.seeds)) if white is None else white
    y = jnp.asarray(np.mean(records.signals, axis=0))
    frac, cost = _scan_costs(jnp.asarray(centers), jnp.asarray(float(fraction)), y, white, sv.crossing, sv.fe, sv=sv,
                             width=float(width))
    return Scan(centers, np.asarray(frac), np.asarray(cost))


def locate(sv: Survey, records: Records, centers, width: float, *, starts: int = 3, **options) -> Estimate:
    """One damage region of ``width`` [m] located and sized: :func:`scan` over ``centers`` [m], then
    :func:`identify` of (centre, severity) from each of the ``starts`` lowest local minima of the scan's
    cost, keeping the estimate of least cost (a symmetric bridge has a mirror-image minimum for every
    damage, which the crossing's direction separates only weakly); ``options`` go to :func:`identify`."""
    check_int("starts", starts, lower=1)
    _check_records(sv, records)
    white = whitening(sv, len(records.seeds))  # once for the scan and every start
    found = scan(sv, records, centers, width, white=white)
    c = found.cost
    minima = [k for k in range(c.size) if (k == 0 or c[k] <= c[k - 1]) and (k == c.size - 1 or c[k] <= c[k + 1])]
    best = None
    for k in sorted(minima, key=lambda k: c[k])[:starts]:
        start = beam_model.damaged(sv.fe, found.centers[k], width, max(float(found.fraction[k]), 0.02))
        est = identify(sv, records, start, ("center", "fraction"), white=white, **options)
        best = est if best is None or est.cost < best.cost else best
    return best
