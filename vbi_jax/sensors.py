"""Sensors: what a controller measures, between the plant and its command.

Without sensors (``sensors=None`` on a controller: the paper's measurement) a controller reads the
exact kinematics (:class:`~vbi_jax.Kinematics`: the body's absolute displacement and velocity).  With a
:class:`Sensors` set it reads a :class:`Measurement` built as real active suspensions build it:

* **channels**, one per actuator each: an accelerometer on the body at the actuator's measured point
  (above the axle, or above the bogie for secondary actuators) [m/s²], a deflection sensor across the
  actuator (its stroke, :func:`vbi_jax.coupled.actuator_extension`) [m], and the actuator's load cell
  (its force) [N];
* per channel (:class:`Channel`): a bias, band-limited white noise of a one-sided amplitude spectral
  density ``S`` [unit/√Hz] (at the simulation rate ``1/dt``, the variance per step is ``S²/(2·dt)``:
  flat over 0 … 1/(2dt)), an anti-aliasing low-pass (Butterworth, first or second order, by the
  bilinear transform with the corner pre-warped) running at the simulation rate;
* sampling at ``sample_rate`` (a whole fraction of ``1/dt``), quantisation to the channel's step (its
  gradient passed straight through: the step's derivative is zero almost everywhere), and a ``delay``
  of whole samples; the conversion itself takes one time step (a sample of ``t_k`` reaches the
  controller at ``t_{k+1}`` at the earliest);
* the absolute-velocity estimate skyhook and PID controllers use: the measured acceleration through
  a leaky integrator ``V̂(s) = A(s)/(s + ω_c)`` (an integrator above the corner ``f_c = ω_c/2π``, a
  high-pass that rejects the accelerometer's bias below it), discretised exactly for an input held over
  each sample; the displacement estimate is a second such integration of it.

The noise is a fixed sequence drawn from ``seed`` (counter-based: steps ``1024·b … 1024·b + 1023`` use
``fold_in(key(seed), b)``, whatever the loop's layout), so a rollout is deterministic and
differentiable, the same seed is the same realisation in every entry point, and seeds are a
sweep / Monte Carlo axis (:func:`noise_seeds`) like track profiles.

The defaults (:class:`Sensors`'s) are a realistic set, with sources in the field docstrings.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .pytree import pytree_dataclass, static_field
from .validate import (NONNEGATIVE, POSITIVE, REAL, check_int, check_positive, check_ranges, check_scalar,
                       is_concrete, whole_number)

STANDARD_GRAVITY = 9.80665
MICRO_G = 1e-6 * STANDARD_GRAVITY
"""1 µg in m/s² (noise densities are often given in µg/√Hz)."""

AA_ORDERS = (0, 1, 2)
NOISE_BLOCK = 1024
"""Steps of sensor noise drawn per key (:meth:`Chain.inputs`)."""
CHANNELS = ("accelerometer", "deflection")
"""The noisy channels of a :class:`Sensors` set by name (the load cell is ideal)."""


@pytree_dataclass
class Channel:
    """One sensor's imperfections (SI units of the quantity it measures).

    Attributes:
      noise_density: one-sided amplitude spectral density of its white noise [unit/√Hz], ≥ 0.
      bias: a constant offset [unit].
      quantum: the quantisation step [unit], ≥ 0 (0: none).
    """

    noise_density: Any = 0.0
    bias: Any = 0.0
    quantum: Any = 0.0

    RANGES = {"noise_density": NONNEGATIVE, "bias": REAL, "quantum": NONNEGATIVE}

    def validate(self, name: str) -> None:
        check_ranges(self, name)
        for field in ("noise_density", "bias", "quantum"):
            check_scalar(f"{name}.{field}", getattr(self, field), "one value for every actuator")


ACCELEROMETER = Channel(noise_density=100 * MICRO_G, bias=0.01, quantum=4 * STANDARD_GRAVITY / 2**16)
"""A body accelerometer: 100 µg/√Hz (industrial MEMS: Analog Devices' ADXL355/357 datasheets give
22.5–80 µg/√Hz; the rest is an allowance for mounting and cabling on a bogie), 0.01 m/s² (≈ 1 mg) of
residual zero-g offset after calibration, a 16-bit converter over ±2 g."""

DEFLECTION = Channel(noise_density=5e-6, bias=5e-4, quantum=0.1 / 2**12)
"""A suspension-deflection sensor (LVDT or draw-wire): 5 µm/√Hz, 0.5 mm of offset (the equilibrium's
drift with load), a 12-bit converter over ±50 mm."""


@pytree_dataclass
class Sensors:
    """A sensor set and its signal chain (see the module docstring).

    Attributes:
      accelerometer: the body accelerometers' :class:`Channel` [m/s²] (default :data:`ACCELEROMETER`).
      deflection: the deflection sensors' :class:`Channel` [m] (default :data:`DEFLECTION`).
      integrator_hz: the leaky integrators' corner ``f_c`` [Hz], > 0 and below the Nyquist frequency
        (default 0.2 Hz: well below the bodies' 1–2 Hz bounce, as filtered integrations of
        acceleration in railway active suspension are set, e.g. Goodall & Kortüm 2002).
      anti_alias_hz: the anti-aliasing low-pass' corner [Hz] (default 250 Hz, a quarter of the
        sample rate), in (0, 1/(2·dt)); ignored with ``anti_alias_order = 0``.
      seed: the noise realisation (an integer ≥ 0; a leaf, so a batch of seeds vmaps).
      sample_rate: samples per second [Hz] (static), ``1/dt`` divided by a whole number (default
        1 kHz, the rate of railway active-suspension controllers).
      anti_alias_order: 0 (none), 1 or 2 (Butterworth; static, default 2).
      delay: whole samples between a sample and the controller reading it (static, default 1: the
        controller computes on the previous sample).
    """

    accelerometer: Channel = ACCELEROMETER
    deflection: Channel = DEFLECTION
    integrator_hz: Any = 0.2
    anti_alias_hz: Any = 250.0
    seed: Any = 0
    sample_rate: float = static_field(default=1000.0)
    anti_alias_order: int = static_field(default=2)
    delay: int = static_field(default=1)

    RANGES = {"integrator_hz": POSITIVE, "anti_alias_hz": POSITIVE}

    def __post_init__(self) -> None:
        for name in CHANNELS:
            channel = getattr(self, name)
            if not isinstance(channel, Channel):
                raise ValueError(f"Sensors.{name} must be a vbi_jax.sensors.Channel, got {type(channel).__name__}")
            channel.validate(f"Sensors.{name}")
        check_ranges(self)
        for field in ("integrator_hz", "anti_alias_hz", "seed"):
            check_scalar(f"Sensors.{field}", getattr(self, field))
        if is_concrete(self.seed):
            seed = np.asarray(self.seed)
            if not (np.issubdtype(seed.dtype, np.integer) and 0 <= int(seed) < 2**32):
                raise ValueError(f"Sensors.seed must be an integer in [0, 2**32), got {self.seed!r}")
            object.__setattr__(self, "seed", np.uint32(int(seed)))
        if isinstance(self.sample_rate, bool) or not isinstance(self.sample_rate, (int, float, np.number)):
            raise ValueError(f"Sensors.sample_rate must be a number of samples per second [Hz], got {self.sample_rate!r}")
        check_positive("Sensors.sample_rate", self.sample_rate)
        if self.anti_alias_order not in AA_ORDERS or isinstance(self.anti_alias_order, bool):
            raise ValueError(f"Sensors.anti_alias_order must be 0, 1 or 2, got {self.anti_alias_order!r}")
        object.__setattr__(self, "delay", check_int("Sensors.delay", self.delay, lower=0, upper=1000))
        if is_concrete(self.integrator_hz) and not float(self.integrator_hz) < 0.5 * float(self.sample_rate):
            raise ValueError(f"Sensors.integrator_hz must be in (0, {0.5 * float(self.sample_rate):g}) Hz (below the "
                             f"Nyquist frequency of the {float(self.sample_rate):g} Hz sample rate), "
                             f"got {float(self.integrator_hz):g}")

    def replace(self, **changes) -> "Sensors":
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)

    def check_rate(self, dt) -> int:
        """The sample period in time steps (``dt`` [s] concrete), refusing a sample rate that is not
        ``1/dt`` divided by a whole number, and an anti-aliasing corner at or above ``1/(2dt)``."""
        ratio = 1.0 / (float(self.sample_rate) * float(dt))
        n = whole_number(ratio)
        if n is None:
            raise ValueError(f"Sensors.sample_rate must be 1/dt = {1 / float(dt):g} Hz divided by a whole number, "
                             f"got {float(self.sample_rate):g} Hz ({ratio:g} steps per sample)")
        nyquist = 0.5 / float(dt)
        if self.anti_alias_order and is_concrete(self.anti_alias_hz) and not float(self.anti_alias_hz) < nyquist:
            raise ValueError(f"Sensors.anti_alias_hz must be in (0, {nyquist:g}) Hz (below the simulation's Nyquist "
                             f"frequency 1/(2dt)), got {float(self.anti_alias_hz):g}")
        return n


def sensors_of(controller):
    """The controller's :class:`Sensors`, or ``None`` (the exact kinematics)."""
    return getattr(controller, "sensors", None)


def check_sensors(owner: str, sensors) -> None:
    """``sensors`` must be a :class:`Sensors` or ``None`` (``owner`` names the controller)."""
    if sensors is not None and not isinstance(sensors, Sensors):
        raise ValueError(f"{owner}.sensors must be a vbi_jax.Sensors or None (the exact kinematics), "
                         f"got {type(sensors).__name__}")


def noise_seeds(controller, seeds):
    """The controllers ``controller`` with its sensors' seed set to each of ``seeds`` (a list, for
    :func:`vbi_jax.batch`: noise realisations as a sweep axis)."""
    sensors = sensors_of(controller)
    if sensors is None:
        raise ValueError("noise_seeds: the controller has no sensors (sensors=None measures exactly)")
    return [dataclasses.replace(controller, sensors=sensors.replace(seed=int(s))) for s in seeds]


class Measurement(NamedTuple):
    """What a controller with sensors reads (each (n_u,)): ``point_acc`` the measured acceleration at each actuator's point [m/s²]; ``stroke`` each actuator's
    measured extension [m]; ``force`` its load cell [N]; ``point_vel`` and ``point_disp`` the absolute
    velocity [m/s] and displacement [m] estimated by leaky integration of ``point_acc``."""

    point_acc: Any
    stroke: Any
    force: Any
    point_vel: Any
    point_disp: Any


class SensorState(NamedTuple):
    """The signal chain's state: ``filter`` (order, 3·n_u) the anti-aliasing filters' (transposed
    direct form II); ``held`` (delay + 1, 3·n_u) the last samples, newest first; ``integ`` (2, n_u) the
    velocity and displacement estimates.  The time loop carries
    it packed in one vector (:meth:`Chain.pack`), after the actuator's state in the same buffer, so that one
    kernel writes both per step."""

    filter: Any
    held: Any
    integ: Any


def butterworth(order: int, corner_hz, dt):
    """``(b, a)`` of the digital Butterworth low-pass of ``order`` (1 or 2) with its −3 dB corner at
    ``corner_hz`` [Hz] for samples every ``dt`` [s]: the bilinear transform with the corner pre-warped
    (``K = tan(π f_c dt)``); ``b`` (order + 1,), ``a`` (order,) the denominator past its leading 1."""
    K = jnp.tan(jnp.pi * corner_hz * dt)
    if order == 1:
        norm = 1.0 / (1.0 + K)
        return jnp.stack([K * norm, K * norm]), jnp.stack([(K - 1.0) * norm])
    r2 = math.sqrt(2.0)
    norm = 1.0 / (1.0 + r2 * K + K * K)
    b0 = K * K * norm
    return jnp.stack([b0, 2.0 * b0, b0]), jnp.stack([2.0 * (K * K - 1.0) * norm, (1.0 - r2 * K + K * K) * norm])


def leaky_coefficients(corner_hz, period):
    """``(α, β)`` of the leaky integrator ``V̂ = A/(s + ω_c)`` for an input held over each ``period``
    [s]: ``v̂_n = α v̂_{n−1} + β a_n`` with ``α = e^{−ω_c T}``, ``β = (1 − α)/ω_c`` (exact for the held
    input; DC gain ``1/ω_c``)."""
    omega = 2.0 * jnp.pi * corner_hz
    alpha = jnp.exp(-omega * period)
    return alpha, -jnp.expm1(-omega * period) / omega


def quantise(x, quantum):
    """``x`` rounded to multiples of ``quantum`` (0: unchanged), its gradient passed straight through."""
    q = jnp.where(quantum > 0, quantum, 1.0)
    rounded = jnp.where(quantum > 0, q * jnp.round(x / q), x)
    return x + jax.lax.stop_gradient(rounded - x)


class Chain(NamedTuple):
    """A :class:`Sensors` set lowered for one rollout (:func:`chain`), its coefficients computed once,
    outside the time loop: ``sensors``; ``n`` actuators (static); ``every`` the sample period in steps
    (an integer, possibly traced: :func:`sample_every`); ``dt`` [s]; per channel (3·n_u,) ``bias``,
    ``sigma`` the noise's standard deviation per step, ``quanta``; the anti-aliasing filter's ``b``,
    ``a`` (:func:`butterworth`; empty without one); the leaky integrators' ``alpha``, ``beta``."""

    sensors: Sensors
    n: int
    every: Any
    dt: Any
    bias: Any
    sigma: Any
    quanta: Any
    b: Any
    a: Any
    alpha: Any
    beta: Any

    @property
    def n_channels(self) -> int:
        return 3 * self.n

    @property
    def n_inputs(self) -> int:
        """Values per step of :meth:`inputs`."""
        return 2 * self.n + 1

    def pack(self, state: SensorState):
        """``state`` as one vector ``[filter, held, integ]``."""
        return jnp.concatenate([jnp.ravel(state.filter), jnp.ravel(state.held), jnp.ravel(state.integ)])

    def unpack(self, flat) -> SensorState:
        """The inverse of :meth:`pack`."""
        c, order, depth = self.n_channels, self.sensors.anti_alias_order, self.sensors.delay + 1
        i, j = order * c, (order + depth) * c
        return SensorState(jnp.reshape(flat[:i], (order, c)), jnp.reshape(flat[i:j], (depth, c)),
                           jnp.reshape(flat[j:j + 2 * self.n], (2, self.n)))

    def init(self, dtype) -> SensorState:
        """At the static equilibrium, every filter settled on the sensors' biases (the vehicle has been
        running before the record starts)."""
        held = jnp.broadcast_to(self.bias[None, :], (self.sensors.delay + 1, self.n_channels))
        filt = _steady_state(self.b, self.a, self.bias) if self.sensors.anti_alias_order else jnp.zeros(
            (0, self.n_channels), dtype)
        omega = 2.0 * jnp.pi * jnp.asarray(self.sensors.integrator_hz, dtype)
        v_hat = self.bias[:self.n] / omega  # the leaky integrators' response to the bias: 1/ω_c, then 1/ω_c²
        return SensorState(filt, held, jnp.stack([v_hat, v_hat / omega]))

    def inputs(self, index, length: int, dtype):
        """What the chain needs per step of chunk ``index`` of ``length`` steps, tabulated outside the
        loop (length, 2·n_u + 1): the accelerometers' and the deflection sensors' noise in their units
        (drawn in single precision: plenty for noise, and half the cost of double), then 1.0 at the
        steps after which a sample is taken (else 0.0).  The noise of step ``k`` depends on the seed and
        ``k`` only (drawn in blocks of :data:`NOISE_BLOCK` steps, block ``b`` from ``fold_in(key(seed),
        b)``), not on how the loop is chunked: a seed is one realisation in ``simulate``, ``sweep`` and the
        tuner alike."""
        start = index * length
        first = start // NOISE_BLOCK
        n_blocks = -(-length // NOISE_BLOCK) + 1  # static: enough blocks for any offset of the chunk
        key = jax.random.key(jnp.asarray(self.sensors.seed, jnp.uint32))
        blocks = jax.vmap(lambda b: jax.random.normal(jax.random.fold_in(key, b), (NOISE_BLOCK, 2 * self.n),
                                                      jnp.float32))(first + jnp.arange(n_blocks))
        unit = jax.lax.dynamic_slice_in_dim(blocks.reshape(n_blocks * NOISE_BLOCK, 2 * self.n),
                                            start - first * NOISE_BLOCK, length).astype(dtype)
        ks = start + jnp.arange(length)
        take = (((ks + 1) % self.every) == 0).astype(dtype)
        return jnp.concatenate([unit * self.sigma[None, :2 * self.n], take[:, None]], axis=1)

    def measurement(self, state: SensorState) -> Measurement:
        """What the controller reads now: the sample ``delay`` samples back and the estimates."""
        n = self.n
        latest = state.held[self.sensors.delay]
        return Measurement(point_acc=latest[:n], stroke=latest[n:2 * n], force=latest[2 * n:],
                           point_vel=state.integ[0], point_disp=state.integ[1])

    def step(self, flat, acc, stroke, force, inputs):
        """Feed the true signals at a step (each (n_u,)) and that step's row of :meth:`inputs` (its noise,
        and whether a sample is taken after it) to the packed state ``flat`` (:meth:`pack`); returns the
        packed state after it, as one concatenation of per-part updates (so that XLA writes it with one
        loop)."""
        state = self.unpack(flat)
        n, delay = self.n, self.sensors.delay
        noise, take = inputs[:2 * n], inputs[2 * n] > 0
        raw = jnp.concatenate([acc + noise[:n], stroke + noise[n:], force]) + self.bias
        if self.sensors.anti_alias_order:
            out, filt = _filter_step(self.b, self.a, state.filter, raw)
        else:
            out, filt = raw, state.filter
        sample = quantise(out, self.quanta)
        newest = [sample] + [state.held[i - 1] for i in range(1, delay + 1)]
        held = [jnp.where(take, new, old) for new, old in zip(newest, state.held)]
        read = newest[delay][:n]
        v_hat = self.alpha * state.integ[0] + self.beta * read
        y_hat = self.alpha * state.integ[1] + self.beta * v_hat
        return jnp.concatenate([jnp.ravel(filt)] + held + [jnp.where(take, v_hat, state.integ[0]),
                                                            jnp.where(take, y_hat, state.integ[1])])


def _filter_step(b, a, z, x):
    """One step of the transposed direct form II filter ``(b, a)`` on every channel: ``z`` (order, C) its
    state, ``x`` (C,) the input; returns ``(y, z')``."""
    y = b[0] * x + z[0]
    if a.shape[0] == 1:
        return y, jnp.stack([b[1] * x - a[0] * y])
    return y, jnp.stack([b[1] * x - a[0] * y + z[1], b[2] * x - a[1] * y])


def _steady_state(b, a, x):
    """The filter state at rest under a constant input ``x`` (C,) (the output equals ``x``: unit DC gain)."""
    if a.shape[0] == 1:
        return jnp.stack([(b[1] - a[0]) * x])
    z1 = (b[2] - a[1]) * x
    return jnp.stack([(b[1] - a[0]) * x + z1, z1])


def sample_every(sensors: Sensors, dt):
    """The sample period in time steps (int32; ``dt`` [s] may be traced: :meth:`Sensors.check_rate`
    checked it, concrete, when the crossing was planned)."""
    ratio = 1.0 / (float(sensors.sample_rate) * dt)
    return jnp.maximum(jnp.round(ratio), 1).astype(jnp.int32)


def chain(sensors: Sensors, n_actuators: int, dt) -> Chain:
    """Lower ``sensors`` for a rollout of ``n_actuators`` at time step ``dt`` [s]."""
    dtype = jnp.result_type(dt, float)
    n = n_actuators

    def per_channel(acc, defl, cell=0.0):
        return jnp.concatenate([jnp.full((n,), acc, dtype), jnp.full((n,), defl, dtype), jnp.full((n,), cell, dtype)])

    s = sensors
    every = sample_every(s, dt)
    sigma = jnp.sqrt(0.5 / jnp.asarray(dt, dtype)) * per_channel(s.accelerometer.noise_density,
                                                                  s.deflection.noise_density)
    if s.anti_alias_order:
        b, a = butterworth(s.anti_alias_order, jnp.asarray(s.anti_alias_hz, dtype), dt)
    else:
        b, a = jnp.zeros((0,), dtype), jnp.zeros((0,), dtype)
    alpha, beta = leaky_coefficients(jnp.asarray(s.integrator_hz, dtype), every.astype(dtype) * dt)
    return Chain(s, n, every, dt, per_channel(s.accelerometer.bias, s.deflection.bias), sigma,
                 per_channel(s.accelerometer.quantum, s.deflection.quantum), b, a, alpha, beta)
