"""What an instrumented vehicle records crossing a modelled bridge, and the model of that record
(:mod:`vbi_jax.driveby` identifies the bridge from it; its docstring says why the signal is what it is).

A :class:`Survey` is one vehicle at one speed over a :class:`~vbi_jax.beam_model.Model`'s bridge with a
:class:`Recording` (which accelerometers, differenced or not, the sample rate, block averaging, the
noise).  :func:`predict` is the model's signal for :class:`~vbi_jax.beam_model.Stiffness` parameters
(differentiable), :func:`record` simulates records of a given bridge with the sensors' noise and biases,
:func:`rail` estimates the rail from the leading axle and :func:`on_rail` runs the model on it, and
:func:`whitening` turns residuals into noise units with the biases projected off.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.sparse

from . import beam_model
from .irregularity import TabulatedProfile
from .plan import Run, plan
from .reduce import History
from .rollout import FLAT, rollout
from .sensors import ACCELEROMETER
from .validate import check_choice, check_int, check_positive, check_real, whole_number

CHANNELS = ("axle", "body")


@dataclasses.dataclass(frozen=True)
class Recording:
    """How the vehicle records (SI units; validated on construction).

    Attributes:
      channel: ``"axle"`` (an axle-box accelerometer per axle) or ``"body"`` (the body's).
      difference: each following axle minus the leading one at the same point of the rail (``"axle"``).
      sample_rate: [Hz], ``1/dt`` divided by a whole number.
      average: samples per block: each entry of the signal is the mean of this many consecutive samples
        (a low-pass at about ``sample_rate / (2·average)`` whose noise stays independent between blocks).
      noise_density: the accelerometers' white noise [m/s²/√Hz] (default :data:`~vbi_jax.sensors.ACCELEROMETER`'s).
    """

    channel: str = "axle"
    difference: bool = False
    sample_rate: float = 1000.0
    average: int = 1
    noise_density: float = ACCELEROMETER.noise_density

    def __post_init__(self) -> None:
        check_choice("Recording.channel", self.channel, CHANNELS)
        if not isinstance(self.difference, bool):
            raise ValueError(f"Recording.difference must be True or False, got {self.difference!r}")
        if self.difference and self.channel != "axle":
            raise ValueError("Recording.difference needs channel='axle': only the axles see the rail at one point")
        check_positive("Recording.sample_rate", self.sample_rate)
        object.__setattr__(self, "average", check_int("Recording.average", self.average, lower=1, upper=10**6))
        check_real("Recording.noise_density", self.noise_density, lower=0.0)

    @property
    def sigma(self) -> float:
        """The noise of one raw sample [m/s²]: ``S·√(f_s/2)`` (white up to the Nyquist frequency)."""
        return float(self.noise_density) * math.sqrt(float(self.sample_rate) / 2)


@dataclasses.dataclass(frozen=True, eq=False)
class Survey:
    """One instrumented vehicle crossing a modelled bridge at one speed (build it with :func:`survey`;
    hashed by the identity of its signal's layout, so that the functions compiled for it are reused
    across calls and by copies that change only the noise, ``dataclasses.replace(sv, recording=...)``).

    ``fe`` the :class:`~vbi_jax.beam_model.Model`; ``crossing`` the planned crossing on the as-built
    bridge (smooth rail, or :func:`on_rail`'s), ``run`` its :class:`~vbi_jax.Run`; ``recording`` the
    :class:`Recording`; ``rows``/``axles`` (Q, K) the raw samples and sensors whose accelerations make
    each entry of the signal and ``weights`` (K,) how they combine (a mean of ``average`` samples, of
    differences when ``difference``); ``sample_every`` steps per sample; ``n_sensors``: the axles, or 1
    (the body)."""

    fe: beam_model.Model
    crossing: Any
    run: Run
    recording: Recording
    rows: np.ndarray
    axles: np.ndarray
    weights: np.ndarray
    sample_every: int
    n_sensors: int

    def _key(self) -> tuple:
        # What the compiled functions read from the survey itself (its crossing, model and whitening are
        # their arguments): surveys that differ only in noise share a compilation.
        return id(self.rows), id(self.axles), id(self.weights), self.sample_every, self.recording.channel

    def __hash__(self) -> int:
        return hash(self._key())

    def __eq__(self, other) -> bool:
        return isinstance(other, Survey) and self._key() == other._key()

    @property
    def size(self) -> int:
        """Entries Q of one crossing's signal."""
        return int(self.rows.shape[0])

    @property
    def n_samples(self) -> int:
        return int((self.crossing.n_steps - 1) // self.sample_every + 1)  # samples 0, every, … < n_steps

    @property
    def sigma(self) -> float:
        return self.recording.sigma

    def operator(self) -> scipy.sparse.csr_matrix:
        """``D`` (Q, samples × sensors), sparse: the signal from the raw sensor samples (row-major: sample,
        sensor)."""
        cols = self.rows * self.n_sensors + self.axles
        data = np.broadcast_to(self.weights[None, :], cols.shape)
        rows = np.broadcast_to(np.arange(self.size)[:, None], cols.shape)
        return scipy.sparse.csr_matrix((data.ravel(), (rows.ravel(), cols.ravel())),
                                       shape=(self.size, self.n_samples * self.n_sensors))


def survey(vehicle, fe: beam_model.Model, speed: float, recording: Recording = Recording(), *, dt: float = 2.5e-4,
           approach: float = 5.0) -> Survey:
    """Plan a survey: ``vehicle`` (a Vehicle or Car) at ``speed`` [m/s] over ``fe``'s bridge, recorded as
    ``recording`` says, simulated at ``dt`` [s] with ``approach`` [m] of rigid track before the bridge.
    Only samples with the measured axle (both axles of a difference at the same point) on the deck are
    kept; a body channel keeps those with any axle on it."""
    if not isinstance(recording, Recording):
        raise ValueError(f"recording must be a vbi_jax.driveby.Recording, got {type(recording).__name__}")
    check_positive("speed", speed)
    every = whole_number(1.0 / (float(recording.sample_rate) * float(dt)))
    if every is None:
        raise ValueError(f"Recording.sample_rate must be 1/dt = {1 / dt:g} Hz divided by a whole number, got "
                         f"{recording.sample_rate:g} Hz")
    lead = np.ravel(np.asarray(vehicle.assemble().lead, float))  # (m,) ≤ 0: each axle behind the front one [m]
    duration = (approach + fe.L - lead.min()) / float(speed)
    run = Run(dt=dt, duration=duration, n_modes=fe.n_modes, approach=approach)
    crossing = plan(vehicle, beam_model.modal_bridge(fe, beam_model.as_built(fe)), speed=float(speed), run=run)
    t = np.arange((crossing.n_steps - 1) // every + 1) * every * dt  # the samples a[::every] of n_steps
    on = (float(speed) * t[:, None] - approach + lead[None, :] >= 0.0) & \
        (float(speed) * t[:, None] - approach + lead[None, :] <= fe.L)  # (samples, m): axle j on the deck
    if recording.channel == "body":
        channels = [(np.flatnonzero(on.any(axis=1))[:, None], np.zeros((int(on.any(axis=1).sum()), 1), int))]
        weights, n_sensors = np.ones(1), 1
    elif not recording.difference:
        channels = [(np.flatnonzero(on[:, j])[:, None], np.full((int(on[:, j].sum()), 1), j)) for j in range(lead.size)]
        weights, n_sensors = np.ones(1), lead.size
    else:
        if lead.size < 2:
            raise ValueError("Recording.difference needs a vehicle with two or more axles")
        channels = _pairs(lead, float(speed) * every * dt, on)
        weights, n_sensors = np.array([1.0, -1.0]), lead.size
    k = recording.average
    blocks = [(r[:r.shape[0] // k * k].reshape(-1, k * r.shape[1]), a[:a.shape[0] // k * k].reshape(-1, k * a.shape[1]))
              for r, a in channels]
    rows, axles = (np.concatenate(parts) for parts in zip(*blocks))
    if rows.shape[0] == 0:
        raise ValueError(f"Recording.average = {k} samples per block is longer than the record on the deck")
    return Survey(fe, crossing, run, recording, rows, axles, np.tile(weights, k) / k, every, n_sensors)


def _pairs(lead: np.ndarray, step: float, on: np.ndarray):
    """Per following axle: rows and axles (n, 2) of the leading axle's samples and that axle's at the same
    point of the rail."""
    pairs = []
    first = int(np.argmax(lead))
    for j in range(lead.size):
        if j == first:
            continue
        lag = whole_number((lead[first] - lead[j]) / step)
        if lag is None:
            raise ValueError(f"speed: axle {j} is {lead[first] - lead[j]:g} m behind the leading axle, "
                             f"{(lead[first] - lead[j]) / step:g} samples at this speed and sample rate; differencing "
                             "needs a whole number (choose the speed so that spacing / (speed / sample_rate) is whole)")
        i = np.flatnonzero(on[:, first])
        i = i[i + lag < on.shape[0]]
        pairs.append((np.stack([i, i + lag], axis=1), np.broadcast_to(np.array([first, j]), (i.size, 2))))
    return pairs


def raw_signals(sv: Survey, traj) -> jnp.ndarray:
    """The raw sensor samples (samples, sensors) of a trajectory: axle or body accelerations [m/s²]."""
    a = traj.wheel_acc if sv.recording.channel == "axle" else traj.body_acc[:, None]
    return a[::sv.sample_every]


def combine(sv: Survey, raw) -> jnp.ndarray:
    """The signal (Q,) from raw sensor samples (samples, sensors)."""
    return jnp.sum(jnp.asarray(sv.weights)[None, :] * raw[sv.rows, sv.axles], axis=1)


def _model_raw(sv: Survey, params: beam_model.Stiffness, crossing, fe: beam_model.Model) -> jnp.ndarray:
    """The model's raw sensor samples (samples, sensors) on ``crossing`` for ``params``."""
    traj = rollout(dataclasses.replace(crossing, bridge=beam_model.modal_bridge(fe, params)), History(), FLAT)
    return raw_signals(sv, traj)


_compiled_model_raw = jax.jit(_model_raw, static_argnames=("sv",))
""":func:`_model_raw` compiled once per survey layout (``crossing`` and ``fe`` arguments, not constants)."""


def predict(sv: Survey, params: beam_model.Stiffness, crossing=None, fe: beam_model.Model | None = None) -> jnp.ndarray:
    """The noise-free signal (Q,) [m/s²] on the smooth rail for the bridge ``params`` (differentiable; pass
    ``crossing`` and ``fe`` as arguments of your jitted function, default ``sv.crossing`` and ``sv.fe``)."""
    return combine(sv, _model_raw(sv, params, sv.crossing if crossing is None else crossing,
                                  sv.fe if fe is None else fe))


class Records(NamedTuple):
    """Crossings recorded at a survey's speed: ``raw`` (C, samples, sensors) the sensors' samples and
    ``signals`` (C, Q) the survey's signal of each [m/s²]; ``seeds`` (C,) their noise."""

    raw: np.ndarray
    signals: np.ndarray
    seeds: tuple


def record(sv: Survey, bridge, *, seeds: Sequence[int] = (0,), track=None, bias: float = ACCELEROMETER.bias) -> Records:
    """Synthetic records of ``bridge`` (a :class:`~vbi_jax.ModalBridge` or :class:`~vbi_jax.Bridge`, e.g. a
    finer model than ``sv.fe``), one crossing per noise seed, on ``track`` (a rail profile, or smooth): the
    raw sensors' white noise (σ = ``sv.sigma``) and a bias per sensor drawn in ±``bias`` [m/s²]."""
    crossing = plan(sv.crossing.vehicle, bridge, speed=sv.crossing.speed, track=track, run=sv.run)
    clean = np.asarray(raw_signals(sv, rollout(crossing, History(), FLAT)))
    raw = []
    for seed in seeds:
        rng = np.random.default_rng(check_int("seed", seed, lower=0))
        raw.append(clean + sv.sigma * rng.standard_normal(clean.shape) + rng.uniform(-bias, bias, clean.shape[1]))
    raw = np.stack(raw)
    return Records(raw, np.stack([np.asarray(combine(sv, jnp.asarray(r))) for r in raw]), tuple(int(s) for s in seeds))


RAIL_BAND = (2 * math.pi / 80.0, 2 * math.pi / 0.5)
"""The wavenumbers [rad/m] :func:`rail` keeps: wavelengths 80 m … 0.5 m (the track spectra's band, whose
longest waves the double integration would otherwise fill with the noise's random walk)."""


def rail(sv: Survey, records: Records, params: beam_model.Stiffness | None = None, band=RAIL_BAND):
    """The rail's profile as the leading axle saw it, for :func:`on_rail`: its recorded acceleration
    (mean over the crossings) less the model's on smooth rail for ``params`` (default as built) and less
    its mean (the sensor's bias) is ``v²·r''(ξ)``; integrated twice in the wavenumber domain over ``band`` [rad/m] (zero-padded, so the
    record is not taken as periodic), and level rail before the record.  Returns a
    :class:`~vbi_jax.irregularity.TabulatedProfile` on the samples' spacing ``v/f_s``."""
    if sv.recording.channel != "axle":
        raise ValueError("rail needs channel='axle': the body does not see the rail directly")
    lo, hi = (float(b) for b in band)
    check_real("band", np.array([lo, hi]), lower=0.0, lower_open=True)
    lead = int(np.argmax(np.ravel(np.asarray(sv.crossing.vehicle.assemble().lead, float))))
    params = beam_model.as_built(sv.fe) if params is None else params
    model = _compiled_model_raw(sv, params, sv.crossing, sv.fe)
    curvature = (np.mean(records.raw, axis=0)[:, lead] - np.asarray(model)[:, lead]) / float(sv.crossing.speed) ** 2
    # less its mean: the sensor's bias (a level rail's curvature averages to nearly zero over the record),
    # which integrated twice would be a rail error of b/v²·(λ_max/2π)², millimetres at the band's long end
    curvature = curvature - np.mean(curvature)
    h = float(sv.crossing.speed) * sv.sample_every * float(sv.crossing.dt)  # [m] between samples
    pad = int(math.ceil(float(sv.crossing.vehicle.spread) / h)) + 8  # level rail under the following axles
    n = pad + curvature.size + 8  # and a few samples past the end, where RK4's last stages reach
    spectrum = np.fft.rfft(np.concatenate([np.zeros(pad), curvature, np.zeros(8)]), 2 * n)
    k = 2 * math.pi * np.fft.rfftfreq(2 * n, d=h)
    keep = (k >= lo) & (k <= hi)
    values = np.stack([np.fft.irfft(np.where(keep, spectrum * (1j * np.where(keep, k, 1.0)) ** (order - 2), 0.0),
                                    2 * n)[:n] for order in range(4)], axis=1)
    start = -float(sv.crossing.approach) - pad * h
    return TabulatedProfile(values, start, h, float(np.max(k[keep], initial=0.0)))


def on_rail(sv: Survey, track) -> Survey:
    """``sv`` with its model crossing on ``track`` (e.g. :func:`rail`'s estimate) instead of smooth rail:
    the model then carries the rail's dynamic wheel forces, which differencing alone leaves in the
    signal (a new survey: compiled once more)."""
    crossing = plan(sv.crossing.vehicle, sv.crossing.bridge, speed=sv.crossing.speed, track=track, run=sv.run)
    return dataclasses.replace(sv, crossing=crossing)


class Whitening(NamedTuple):
    """The residual in noise units: ``L⁻¹ r`` with ``L`` (Q, Q) the Cholesky factor of the averaged
    signal's noise covariance ``σ²·D·Dᵀ/C``, then projected off the sensors' biases, ``basis`` (Q, b)
    orthonormal (each bias a constant on its sensor's raw samples, a linear nuisance parameter)."""

    chol: Any
    basis: Any

    def __call__(self, r):
        """``r`` (Q, ...) → whitened and projected (Q, ...)."""
        z = jax.scipy.linalg.solve_triangular(self.chol, r, lower=True)
        return z - self.basis @ (self.basis.T @ z)


def whitening(sv: Survey, n_crossings: int) -> Whitening:
    """The :class:`Whitening` of ``n_crossings`` averaged crossings."""
    D = sv.operator()
    cov = sv.sigma**2 / check_int("crossings", n_crossings, lower=1) * (D @ D.T).toarray()
    chol = scipy.linalg.cholesky(cov, lower=True)
    bias = np.zeros((sv.size, sv.n_sensors))  # a unit bias on each sensor's raw samples, in the signal
    for k, w in enumerate(sv.weights):
        np.add.at(bias, (np.arange(sv.size), sv.axles[:, k]), w)
    B = scipy.linalg.solve_triangular(chol, bias, lower=True)
    B = B[:, np.linalg.norm(B, axis=0) > 0]
    basis = np.linalg.qr(B)[0] if B.size else np.zeros((sv.size, 0))
    return Whitening(jnp.asarray(chol), jnp.asarray(basis))
