"""LQR and LQG baselines, designed with python-control on the linearised vehicle on rigid track.

:func:`linear_model` writes one vehicle (a Vehicle or a Car) on rigid track as a continuous-time
state-space model with its track input as states (the state of :mod:`vbi_jax.observer`):

    M r̈ = −K r − C ṙ + Tᵀ diag(k) z + Tᵀ diag(c) ż + Aᵀ u          (the suspension, rigid track)
    z̈_j = −(a_r + a_c) ż_j − a_r a_c z_j + w_j                      (each wheel's track input)

The track model is the German high-speed spectrum's exact shaping filter at speed ``v``: the
spectrum ``S(Ω) = A_v Ω_c² / ((Ω² + Ω_r²)(Ω² + Ω_c²))`` (one-sided in Ω, :mod:`vbi_jax.irregularity`)
is white noise through ``1/((s + a_r)(s + a_c))`` with ``a_r = v Ω_r``, ``a_c = v Ω_c`` and intensity
``W = π A_v Ω_c² v³`` (then the one-sided temporal spectrum ``W |H(jω)|²/π`` is ``S(ω/v)/v``).  The
wheels' inputs are taken as independent (the rear wheel's is the front's, delayed: an LQG that knew
it would do better; this is the textbook design).

The measurements are the sensors' (:mod:`vbi_jax.sensors`): the accelerations at the actuators'
points and their strokes; their noise variances per sample are the channels' densities over the
anti-aliasing filter's noise bandwidth plus the quantisation's ``q²/12``.

:func:`lqg` discretises the model over the control period ``T`` (python-control's ``sample_system``,
zero-order hold; the process noise's covariance by Van Loan's method), and returns an
:class:`~vbi_jax.observer.ObserverFeedback` with python-control's ``dlqr`` gain for the weights
(:class:`Weights`, Bryson's rule) and its ``dlqe`` Kalman predictor; :func:`lqr` the same gain on the
exact state.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import control
import numpy as np
import scipy.linalg

from . import assembly
from . import irregularity as ir
from .actuator import Actuator
from .observer import ObserverFeedback
from .sensors import Sensors
from .validate import check_positive


class Weights(NamedTuple):
    """The LQR cost by Bryson's rule: ``Σ (r̈₁/acceleration)² + Σ_j (stroke_j/stroke)² + Σ_j (u_j/force)²``
    over the control samples — the passenger body's bounce acceleration [m/s²], each actuator's stroke
    [m] and force [N] at which each term counts one."""

    acceleration: float = 0.05
    stroke: float = 0.01
    force: float = 1000.0


class TrackModel(NamedTuple):
    """The track spectrum the Kalman filter assumes: the German one's ``A_v`` [m·rad], ``Ω_c``, ``Ω_r``
    [rad/m] (default: low interference, :data:`vbi_jax.irregularity.GERMAN`)."""

    a_v: float = ir.GERMAN["low"]
    omega_c: float = ir.GERMAN_OMEGA_C
    omega_r: float = ir.GERMAN_OMEGA_R


class LinearModel(NamedTuple):
    """A continuous-time model ``ẋ = A x + B u + G w``, ``y = C x + D u`` (:mod:`vbi_jax.observer`'s state),
    ``w`` white with intensity ``W`` (m, m); ``perf`` (1, n) and ``perf_u`` (1, n_u): the passenger
    body's bounce acceleration ``r̈₁ = perf x + perf_u u``; ``stroke`` (n_u, n): the actuators'
    strokes."""

    A: np.ndarray
    B: np.ndarray
    G: np.ndarray
    W: np.ndarray
    C: np.ndarray
    D: np.ndarray
    perf: np.ndarray
    perf_u: np.ndarray
    stroke: np.ndarray


def linear_model(vehicle, speed: float, track: TrackModel = TrackModel()) -> LinearModel:
    """The vehicle on rigid track at ``speed`` [m/s] as a :class:`LinearModel` (see the module)."""
    check_positive("speed", speed)
    asm = vehicle.assemble(statics=False)
    if asm.n_vehicles != 1:
        raise ValueError(f"LQR/LQG are designed for one vehicle (a Vehicle or a Car), got {asm.n_vehicles} vehicles")
    if asm.n_body == 0:
        raise ValueError("LQR/LQG need a vehicle with a suspended body (not a moving force)")
    for name in ("a_v", "omega_c", "omega_r"):
        check_positive(f"TrackModel.{name}", getattr(track, name))
    mass = np.asarray(asm.mass[0], float)
    K, C = (np.asarray(a[0], float) for a in assembly.stiffness_matrices(asm))
    T = np.asarray(asm.axle_map[0], float)
    k, c = np.asarray(asm.k[0], float), np.asarray(asm.c[0], float)
    act = np.asarray(asm.actuator_map()[0], float)
    P = np.asarray(asm.sensor_map()[0], float)
    nb, m, nu = mass.size, T.shape[0], act.shape[0]
    minv = np.diag(1.0 / mass)
    # r̈ = R x + Q u
    R = minv @ np.hstack([-K, -C, T.T * k, T.T * c])
    Q = minv @ act.T
    a_r, a_c = speed * track.omega_r, speed * track.omega_c
    n = 2 * nb + 2 * m
    A = np.zeros((n, n))
    A[:nb, nb:2 * nb] = np.eye(nb)
    A[nb:2 * nb] = R
    A[2 * nb:2 * nb + m, 2 * nb + m:] = np.eye(m)
    A[2 * nb + m:, 2 * nb:2 * nb + m] = -a_r * a_c * np.eye(m)
    A[2 * nb + m:, 2 * nb + m:] = -(a_r + a_c) * np.eye(m)
    B = np.zeros((n, nu))
    B[nb:2 * nb] = Q
    G = np.zeros((n, m))
    G[2 * nb + m:] = np.eye(m)
    W = math.pi * track.a_v * track.omega_c**2 * speed**3 * np.eye(m)
    if asm.actuation == "primary":
        stroke = np.hstack([T, np.zeros((m, nb)), -np.eye(m), np.zeros((m, m))])
    else:
        stroke = np.hstack([np.asarray(asm.sec_map[0], float), np.zeros((nu, nb + 2 * m))])
    Cy = np.vstack([P @ R, stroke])
    Dy = np.vstack([P @ Q, np.zeros((nu, nu))])
    bounce = asm.slots[0]
    return LinearModel(A, B, G, W, Cy, Dy, R[bounce:bounce + 1], Q[bounce:bounce + 1], stroke)


def noise_bandwidth(sensors: Sensors, dt: float) -> float:
    """The noise-equivalent bandwidth [Hz] of the sensors' anti-aliasing filter (order 1: ``π f_c/2``;
    order 2: ``π f_c/(2√2)``); without one, the simulation's Nyquist band ``1/(2 dt)``."""
    fc = float(sensors.anti_alias_hz)
    return {0: 0.5 / dt, 1: 0.5 * math.pi * fc, 2: math.pi * fc / (2 * math.sqrt(2))}[sensors.anti_alias_order]


def measurement_noise(sensors: Sensors, n_u: int, dt: float) -> np.ndarray:
    """The covariance (2 n_u, 2 n_u) of one sample's noise: accelerometers, then deflection sensors."""
    band = noise_bandwidth(sensors, dt)
    var = [float(ch.noise_density) ** 2 * band + float(ch.quantum) ** 2 / 12 for ch in
           (sensors.accelerometer, sensors.deflection)]
    return np.diag(np.repeat(var, n_u))


def discretise(model: LinearModel, period: float):
    """``(Ad, Bd, Qd)``: the zero-order-hold transition and input matrices over ``period`` [s]
    (python-control's ``sample_system``) and the process noise's covariance over it (Van Loan)."""
    n = model.A.shape[0]
    sys = control.ss(model.A, model.B, np.eye(n), np.zeros((n, model.B.shape[1])))
    sysd = control.sample_system(sys, period, method="zoh")
    noise = model.G @ model.W @ model.G.T
    F = scipy.linalg.expm(np.block([[-model.A, noise], [np.zeros((n, n)), model.A.T]]) * period)
    Qd = F[n:, n:].T @ F[:n, n:]
    return np.asarray(sysd.A), np.asarray(sysd.B), 0.5 * (Qd + Qd.T)


def cost_matrices(model: LinearModel, weights: Weights):
    """``(Q, R, N)`` of the LQR cost (:class:`Weights`) on the model's state and input."""
    for name in Weights._fields:
        check_positive(f"Weights.{name}", getattr(weights, name))
    wa, ws, wu = (1.0 / getattr(weights, f) ** 2 for f in Weights._fields)
    Q = wa * model.perf.T @ model.perf + ws * model.stroke.T @ model.stroke
    N = wa * model.perf.T @ model.perf_u
    R = wa * model.perf_u.T @ model.perf_u + wu * np.eye(model.B.shape[1])
    return 0.5 * (Q + Q.T), 0.5 * (R + R.T), N


def _period(actuator: Actuator, sensors: Sensors | None) -> float:
    if actuator.period is None:
        raise ValueError("LQR/LQG: the actuator's period (the control period) must be given, e.g. "
                         "Actuator(period=1e-3)")
    period = float(actuator.period)
    if sensors is not None and abs(period * float(sensors.sample_rate) - 1) > 1e-9:
        raise ValueError(f"LQG: the control period ({period:g} s) must be the sensors' sample period "
                         f"(1/{float(sensors.sample_rate):g} Hz)")
    return period


def _regulator(vehicle, speed: float, period: float, weights: Weights, track: TrackModel):
    """``(model, Ad, Bd, Qd, K)``: the model, its zero-order-hold discretisation over ``period`` [s] with
    the process noise's covariance, and python-control's ``dlqr`` gain for the weights."""
    model = linear_model(vehicle, speed, track)
    Ad, Bd, Qd = discretise(model, period)
    Q, R, N = cost_matrices(model, weights)
    K, _, _ = control.dlqr(Ad, Bd, Q, R, N)
    return model, Ad, Bd, Qd, np.asarray(K)


def lqr(vehicle, speed: float, actuator: Actuator, weights: Weights = Weights(),
        track: TrackModel = TrackModel()) -> ObserverFeedback:
    """python-control's ``dlqr`` gain for the weights, on the exact state (``sensors=None``), over the
    actuator's control period."""
    model, Ad, Bd, _, K = _regulator(vehicle, speed, _period(actuator, None), weights, track)
    return ObserverFeedback(Ad, Bd, model.C, model.D, np.zeros((Ad.shape[0], model.C.shape[0])), K,
                            actuator=actuator)


def lqg(vehicle, speed: float, actuator: Actuator, sensors: Sensors, dt: float, weights: Weights = Weights(),
        track: TrackModel = TrackModel(), bias_time: float = 1.0) -> ObserverFeedback:
    """The LQG controller: python-control's ``dlqr`` gain and ``dlqe`` Kalman predictor for the model at
    ``speed`` [m/s], the sensors' noise (at time step ``dt`` [s]) and the track spectrum, over the
    control period (the sensors' sample period).  The filter also estimates each channel's bias, as a
    random walk that moves by the sensor's stated bias in ``bias_time`` [s] (the observer's state is
    the model's, then one bias per measurement; the gain on the biases is zero)."""
    check_positive("bias_time", bias_time)
    if not isinstance(sensors, Sensors):
        raise ValueError(f"lqg needs the vbi_jax.Sensors the controller reads, got {type(sensors).__name__}")
    period = _period(actuator, sensors)
    model, Ad, Bd, Qd, K = _regulator(vehicle, speed, period, weights, track)
    # the sensors' biases as random-walk states of the filter, y = C x + D f + b (regulated: no gain on them)
    n, p, nu = Ad.shape[0], model.C.shape[0], model.B.shape[1]
    Aa = np.block([[Ad, np.zeros((n, p))], [np.zeros((p, n)), np.eye(p)]])
    Ba = np.vstack([Bd, np.zeros((p, nu))])
    Ca = np.hstack([model.C, np.eye(p)])
    drift = np.repeat([float(sensors.accelerometer.bias), float(sensors.deflection.bias)], nu) ** 2 * period / bias_time
    Qa = scipy.linalg.block_diag(Qd, np.diag(np.maximum(drift, 1e-30)))
    L, _, _ = control.dlqe(Aa, np.eye(n + p), Ca, Qa, measurement_noise(sensors, nu, dt))
    Ka = np.hstack([K, np.zeros((nu, p))])
    return ObserverFeedback(Aa, Ba, Ca, model.D, np.asarray(L), Ka, actuator=actuator, sensors=sensors)
