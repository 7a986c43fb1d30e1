"""``simulate``: one fixed-step RK4 rollout in a single ``jax.lax.scan``.

Per step ``k`` (time ``t_k = k·dt``): the controller reads the measured
kinematics at ``t_k`` (every ``m``-th step, ``m = period/dt``), its demand is
saturated at the force limit, and the actuator force over the step is held
(zero-order hold) or follows the exact first-order-lag response
``U(h) = D + (U_k − D)·exp(−h/τ)``.  The recorded sample ``k`` is the state at
``t_k`` and the accelerations evaluated there with that step's force.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import comfort
from . import controllers as ctl
from ._validate import check_int, check_positive, check_real, is_concrete
from .bridge import deflection
from .coupled import build_system, evaluate, geometry_fast, observe, pack_geometry, unpack_geometry, vector_field
from .integrate import rk4
from .metrics import peak
from . import assembly
from .car import Car
from .params import Bridge, Vehicle
from .train import Train
from .train import geometry as vehicle_geometry

VEHICLE_TYPES = (Vehicle, Car, Train)
"""What ``simulate``, ``sweep`` and ``tune`` run: one rigid body on axles, a full car, or a train of either."""

STATUS = ("ok", "non-finite", "out of bounds")
"""Run status codes: a rollout that went non-finite, or left physical bounds (:data:`MAX_STROKE`,
:data:`MAX_DEFLECTION_RATIO`)."""
MAX_STROKE = 1.0
"""A suspension stroke ``|b_j − z_j|`` above this [m] is no longer a suspension: the run is out of bounds."""
MAX_DEFLECTION_RATIO = 0.1
"""A midspan deflection above this fraction of the span is outside the linear beam theory: out of bounds."""


class DivergedError(RuntimeError):
    """A rollout went non-finite or left physical bounds (raised by ``simulate(..., check=True)``)."""


def describe_status(status, failed_step, dt) -> str:
    """``"ok"`` or e.g. ``"non-finite at step 1234 (t = 0.1234 s)"``."""
    status, failed_step = int(status), int(failed_step)
    if status == 0:
        return "ok"
    return f"{STATUS[status]} at step {failed_step} (t = {failed_step * float(dt):.6g} s)"


def raise_if_failed(status, failed_step, dt) -> None:
    """:class:`DivergedError` naming the failure, the step and its time, if ``status`` is not 0."""
    if not is_concrete(status):
        raise ValueError("check=True needs a concrete run (not under jax.jit/grad/vmap)")
    if int(status) != 0:
        raise DivergedError(f"the rollout diverged: {describe_status(status, failed_step, dt)}; "
                            f"reduce dt, check the gains, or pass check=False to inspect the trajectory")


def failure_codes(system, xs, ev, midspan, span):
    """Per sample (T,): 0 ok, 1 non-finite state or output, 2 out of bounds (int32)."""
    finite = jnp.all(jnp.isfinite(xs), axis=1) & jnp.isfinite(ev.body_acc).all(axis=1) & jnp.isfinite(midspan)
    if system.n_body:
        stroke = jnp.max(jnp.abs(jnp.concatenate([ev.primary_deflection, ev.secondary_deflection], axis=1)), axis=1)
    else:
        stroke = jnp.zeros_like(midspan)
    out = (stroke > MAX_STROKE) | (jnp.abs(midspan) > MAX_DEFLECTION_RATIO * span)
    return jnp.where(~finite, 1, jnp.where(out, 2, 0)).astype(jnp.int32)


def first_failure(codes, ks, valid):
    """``(code, step)`` of the first failing valid sample of a block (``(0, big)`` if none)."""
    bad = (codes > 0) & valid
    i = jnp.argmax(bad)
    big = jnp.iinfo(jnp.int32).max
    return jnp.where(bad[i], codes[i], 0).astype(jnp.int32), jnp.where(bad[i], ks[i], big).astype(jnp.int32)


RK4_STABILITY_LIMIT = 2.78
"""ω·dt above which classical RK4 is unstable for an undamped oscillator (2√2 ≈ 2.83, with margin)."""

MAX_MODES = 4096

GEOMETRY_CHUNK_ELEMENTS = 1 << 22
"""Bound on the precomputed per-step geometry held at once (elements; 32 MiB in float64)."""


class Trajectory(NamedTuple):
    """Time histories of one rollout; ``T`` samples, ``m`` axles, ``n`` modes.

    All in SI units: ``t`` (T,) [s]; ``body_disp`` r1, ``body_pitch`` r2 [rad],
    ``body_vel``, ``body_acc`` r̈1, ``body_pitch_acc`` r̈2 (T,) (zeros for DOFs
    the vehicle lacks); ``point_disp`` b_j, ``point_vel`` ḃ_j (T, n_u): the points the actuators
    measure (the paper's: the body point above each axle, n_u = m);
    ``wheel_disp`` z_j, ``wheel_vel`` ż_j (T, m); ``axle_position`` ξ_j and
    ``on_span`` Ψ_j (T, m); ``contact_force`` R_j (T, m) [N], upward on the wheel;
    ``force`` applied actuator force, ``demand`` the controller's demand after
    saturation at the force limit and ``raw_demand`` before it (T, m) [N]; ``modal`` q and ``modal_vel`` q̇ (T, n); ``midspan``
    w(L/2, t) (T,) [m]; ``bridge`` the span, for :meth:`deflection`; ``status`` (int32):
    :data:`STATUS` code of the run (0 ``ok``, 1 ``non-finite``, 2 ``out of bounds``: a suspension
    stroke ``|b_j − z_j|`` above :data:`MAX_STROKE` or a midspan deflection above
    :data:`MAX_DEFLECTION_RATIO` × L) and ``failed_step`` (int32) the first sample where it happened
    (−1: none).  :meth:`check` raises :class:`DivergedError` if the run failed.

    Vehicles with several bodies (a :class:`~vbi_jax.Car`, a :class:`~vbi_jax.Train`): the ``body_*``
    fields are the passenger body of the front vehicle (a car's car body), ``point_*`` the points the
    actuators measure (n_u of them: above the axles, or above the bogies for secondary actuators) and
    ``force``/``demand`` are per actuator; ``vehicle_disp`` and ``vehicle_acc`` (T, n_b) hold every
    body DOF (vehicle by vehicle, in :mod:`vbi_jax.assembly`'s order), ``car_disp`` and ``car_acc``
    (T, V) each vehicle's passenger-body bounce [m, m/s²], ``primary_deflection`` (T, m) ``b_j − z_j``
    and ``secondary_deflection`` (T, V·ns) the secondary suspensions' [m]; ``modal_acc`` (T, n) q̈, so
    :meth:`deck_acceleration` gives ẅ(x, t); ``wheel_acc`` (T, m) z̈_j [m/s²].
    """

    t: jnp.ndarray
    body_disp: jnp.ndarray
    body_pitch: jnp.ndarray
    body_vel: jnp.ndarray
    body_acc: jnp.ndarray
    body_pitch_acc: jnp.ndarray
    point_disp: jnp.ndarray
    point_vel: jnp.ndarray
    wheel_disp: jnp.ndarray
    wheel_vel: jnp.ndarray
    axle_position: jnp.ndarray
    on_span: jnp.ndarray
    contact_force: jnp.ndarray
    force: jnp.ndarray
    demand: jnp.ndarray
    raw_demand: jnp.ndarray
    modal: jnp.ndarray
    modal_vel: jnp.ndarray
    midspan: jnp.ndarray
    bridge: Bridge
    status: Any = 0
    failed_step: Any = -1
    vehicle_disp: Any = None
    vehicle_acc: Any = None
    car_disp: Any = None
    car_acc: Any = None
    primary_deflection: Any = None
    secondary_deflection: Any = None
    modal_acc: Any = None
    wheel_acc: Any = None

    def check(self) -> "Trajectory":
        """``self`` if the run stayed finite and within physical bounds, else :class:`DivergedError`."""
        raise_if_failed(self.status, self.failed_step, self.t[1] - self.t[0] if self.t.shape[0] > 1 else 0.0)
        return self

    def deflection(self, x):
        """``w(x, t)`` (T, P) [m] at positions ``x`` (P,) [m] (a scalar gives (T,))."""
        w = deflection(self.bridge, self.modal, x)
        return w[..., 0] if jnp.ndim(x) == 0 else w

    def deck_acceleration(self, x):
        """``ẅ(x, t)`` (T, P) [m/s²] at positions ``x`` (P,) [m] (a scalar gives (T,))."""
        a = deflection(self.bridge, self.modal_acc, x)
        return a[..., 0] if jnp.ndim(x) == 0 else a


def default_duration(vehicle: Vehicle, bridge: Bridge, speed, approach: float = 0.0) -> float:
    """Until one second after the last axle leaves the span [s] (the front axle starting ``approach`` [m]
    before it)."""
    return float((float(approach) + bridge.L + float(vehicle.spread)) / speed + 1.0)


def crossing_window(vehicle: Vehicle, bridge: Bridge, speed, approach: float = 0.0) -> tuple[float, float]:
    """``(t0, t1)`` [s]: from the front axle's arrival at the span to the last axle's departure."""
    return float(approach) / speed, (float(approach) + float(bridge.L) + float(vehicle.spread)) / speed


def travelled_range(vehicle: Vehicle, speed, n_steps: int, dt, approach: float = 0.0) -> tuple[float, float]:
    """The stretch of rail ``[ξ_min, ξ_max]`` [m] under any axle during ``n_steps`` steps (every RK4 stage
    included), in the span's coordinate (0 at the left support)."""
    lo = -float(approach) - float(vehicle.spread)
    return lo, -float(approach) + float(speed) * (n_steps + 1) * float(dt)


def stability_frequency(vehicle, bridge: Bridge, n_modes: int) -> float:
    """An upper estimate of the fastest rate in the model [rad/s]: highest mode, the vehicle's stiffest
    and most damped motions on rigid track (:func:`vbi_jax.assembly.fastest_rate`), beam damping.

    Computed on concrete parameters (it runs before, and outside, any trace).
    """
    L, EI, mu = float(bridge.L), float(bridge.E) * float(bridge.I), float(bridge.mu)
    omega_n = (n_modes * np.pi / L) ** 2 * np.sqrt(EI / mu)
    vehicle_rate = assembly.fastest_rate(vehicle)
    rates = [omega_n, float(bridge.c) / mu + 2 * float(bridge.zeta) * omega_n, vehicle_rate]
    return max(rates)


def _control_multiple(period, dt) -> int:
    if period is None:
        return 1
    if not is_concrete((period, dt)):
        raise ValueError("controller period and dt must be concrete numbers (not traced) to set the control rate")
    ratio = float(period) / float(dt)
    m = round(ratio)
    if m < 1 or abs(ratio - m) > 1e-6 * max(1.0, ratio):
        raise ValueError(f"controller period must be a positive whole multiple of dt = {float(dt):g} s, "
                         f"got period = {float(period):g} s ({ratio:g} steps)")
    return m


SMC_CONDITION_LIMIT = 1e10
"""An SMC input matrix ``B`` with a larger condition number cannot be inverted reliably: refused."""


def check_controller(controller, vehicle) -> None:
    """Refuse a controller the simulator cannot run on ``vehicle``."""
    known = (ctl.Passive, ctl.PID, ctl.SMC, ctl.Skyhook)
    if not isinstance(controller, known) and not (hasattr(controller, "init") and hasattr(controller, "command")):
        raise ValueError(f"controller must be one of Passive, PID, SMC, Skyhook (or provide init/command), "
                         f"got {type(controller).__name__}")
    if isinstance(controller, ctl.SMC):
        model = controller.model if controller.model is not None else vehicle
        def layout(v):  # type, static structure and every leaf's shape: one block structure
            return (jax.tree_util.tree_structure(v), tuple(np.shape(x) for x in jax.tree_util.tree_leaves(v)))

        if layout(model) != layout(vehicle):
            raise ValueError(f"SMC.model must be the same kind of vehicle as the plant ({type(vehicle).__name__}, "
                             f"{vehicle.n_actuators} actuators, {vehicle.n_dofs} body DOFs), got "
                             f"{type(model).__name__} with {model.n_actuators} actuators, {model.n_dofs} DOFs")
        if model.n_dofs == 0 or model.n_actuators > model.n_dofs:
            raise ValueError("SMC needs at most one actuator per body DOF, so that every measured point can be "
                             f"steered (e.g. the half-car bogie, the sprung mass, a car); got {model.n_actuators} "
                             f"actuators on {model.n_dofs} body DOFs")
        if is_concrete(model):
            B = assembly.rigid_track_matrices(model)[3]
            cond = float(np.max(np.linalg.cond(B)))
            if not cond < SMC_CONDITION_LIMIT:
                raise ValueError(f"SMC: the input matrix B of the measured points is singular (condition number "
                                 f"{cond:.3g} >= {SMC_CONDITION_LIMIT:g}): its actuators cannot steer them apart")
    for name in ("kp", "ki", "kd", "c_sky", "k", "force_limit"):
        gain = getattr(controller, name, None)
        if gain is not None and is_concrete(gain) and np.ndim(gain) == 1 and (
                np.shape(gain)[0] != vehicle.n_actuators):
            raise ValueError(f"{type(controller).__name__}.{name} has {np.shape(gain)[0]} entries; "
                             f"the vehicle has {vehicle.n_actuators} actuators")


class RunPlan(NamedTuple):
    """What validation settles before compiling: steps, control multiple, initial body state."""

    n_steps: int
    m_period: int
    initial_body: tuple


def check_model(vehicle, bridge: Bridge, controller, dt, n_modes: int) -> int:
    """Checks that do not depend on the speed; returns the control multiple ``m = period/dt``."""
    if not isinstance(vehicle, VEHICLE_TYPES):
        raise ValueError(f"vehicle must be a vbi_jax.Vehicle, Car or Train, got {type(vehicle).__name__}")
    if not isinstance(bridge, Bridge):
        raise ValueError(f"bridge must be a vbi_jax.Bridge, got {type(bridge).__name__}")
    check_positive("dt", dt)
    check_controller(controller, vehicle)
    if is_concrete((vehicle, bridge, dt)):
        # Under an outer jax.jit the parameters are tracers and this check is skipped; it ran (or runs)
        # on the concrete values wherever simulate is called outside a transformation.
        w_max = stability_frequency(vehicle, bridge, n_modes)
        if w_max * float(dt) > RK4_STABILITY_LIMIT:
            raise ValueError(f"dt = {float(dt):g} s is above the RK4 stability limit {RK4_STABILITY_LIMIT}/ω_max = "
                             f"{RK4_STABILITY_LIMIT / w_max:.3g} s for this model (ω_max = {w_max:.4g} rad/s, "
                             f"n_modes = {n_modes}); use dt in (0, {RK4_STABILITY_LIMIT / w_max:.3g}]")
    return _control_multiple(ctl.actuator_settings(controller).period, dt)


def steps_for(duration, dt) -> int:
    """Number of steps for ``duration`` [s] at ``dt`` [s]: ``ceil(duration/dt)`` (exact ratios not rounded up)."""
    check_positive("duration", duration)
    if not is_concrete((duration, dt)):
        raise ValueError("duration and dt must be concrete numbers: they set the number of steps")
    ratio = float(duration) / float(dt)
    if ratio < 1.0 - 1e-9:
        raise ValueError(f"duration must be at least one time step dt = {float(dt):g} s, got {float(duration):g} s")
    return max(1, round(ratio)) if abs(ratio - round(ratio)) < 1e-6 * max(1.0, ratio) else math.ceil(ratio)


def check_initial_body(initial_body, vehicle) -> tuple:
    nb = vehicle.n_dofs
    if initial_body is None:
        return (np.zeros(nb), np.zeros(nb))
    if len(initial_body) != 2:
        raise ValueError("initial_body must be a pair (r0, rdot0) of arrays with one entry per body DOF")
    for name, value in zip(("initial_body[0] (displacement)", "initial_body[1] (velocity)"), initial_body):
        if is_concrete(value) and np.shape(value) != (nb,):
            raise ValueError(f"{name} must have shape ({nb},) for the vehicle's {nb} body DOFs, got {np.shape(value)}")
        check_real(name, value)
    return tuple(initial_body)


def check_approach(approach, name: str = "approach") -> float:
    """``approach`` [m] must be a finite number >= 0 (concrete: it sets the default duration)."""
    if not is_concrete(approach):
        raise ValueError(f"{name} must be a concrete number [m] (not traced)")
    check_real(name, approach)
    if np.ndim(approach) != 0 or not 0.0 <= float(approach) < math.inf:
        raise ValueError(f"{name} must be a finite length >= 0 [m], got {approach!r}")
    return float(approach)


def plan_run(vehicle: Vehicle, bridge: Bridge, controller, *, speed, dt, duration, n_modes: int,
             initial_body=None, approach: float = 0.0) -> RunPlan:
    """Validate one run (raising ``ValueError`` by name) and settle its static choices."""
    m_period = check_model(vehicle, bridge, controller, dt, n_modes)
    check_positive("speed", speed)
    approach = check_approach(approach)
    if duration is None:
        if not is_concrete((speed, bridge.L, vehicle_geometry(vehicle))):
            raise ValueError("duration must be given when speed, bridge.L or the axle positions are traced "
                             "(under jax.grad/vmap); the default depends on them")
        duration = default_duration(vehicle, bridge, speed, approach)
    return RunPlan(steps_for(duration, dt), m_period, check_initial_body(initial_body, vehicle))


def simulate(vehicle: Vehicle, bridge: Bridge, controller=None, *, speed, dt: float = 1e-4,
             duration: float | None = None, n_modes: int = 4, initial_body=None, dtype: Any = None,
             unroll: int = 2, track=None, approach: float = 0.0, check: bool = False,
             block: int | None = None) -> Trajectory:
    """Run one crossing at constant ``speed`` [m/s].

    Args:
      vehicle, bridge: parameter pytrees (see :mod:`vbi_jax.params`).
      controller: ``Passive()`` (default), ``PID``, ``SMC``, ``Skyhook``.
      speed: [m/s], > 0.  The front axle is ``approach`` metres before the left support at t = 0.
      dt: RK4 step [s], > 0 and below the RK4 stability limit of the model.
      duration: simulated time [s]; ``None`` = until 1 s after the last axle
        leaves the span.  ``ceil(duration/dt)`` steps are taken.
      approach: length of rigid track before the span [m], >= 0 (default 0, the paper's start).  On
        rough track the profile fades in over its first half (a C² smoothstep from zero at the front
        axle's start; the rear axle starts on level rail), so the run starts at rest in equilibrium
        and has the second half to settle before the bridge.  With no approach the wheels meet the
        profile at its full height at t = 0.
      check: raise :class:`DivergedError` (with the step and time) if the run goes non-finite or
        leaves physical bounds; either way the trajectory's ``status`` and ``failed_step`` say so.
      n_modes: number of beam modes (static: it sets shapes).
      initial_body: optional ``(r0, ṙ0)``, each (body_dofs,): the body's initial displacement
        [m, rad] and velocity from static equilibrium (default at rest); the beam starts at rest.
      dtype: cast every parameter to this floating dtype (e.g. ``jnp.float32``).
      unroll: ``lax.scan`` unroll factor of a flat time loop (static; performance only: 2 measured
        fastest on CPU for both the forward pass and reverse mode, see ``benchmarks/rollout.py``).
      block: steps per block of the time loop (static; performance only).  ``None`` (default): chosen
        by the model's size so that each block runs on XLA CPU's sequential executor (2 for the paper
        case, 1.25× faster than a flat loop; ``unroll`` then does not apply); 1: one flat loop, the
        faster under ``jax.vmap`` or forward-mode differentiation of ``simulate`` (the sweeps and the
        tuner use it).  Same arithmetic either way.
      track: the rail's vertical irregularity, a :class:`vbi_jax.irregularity.Profile` or
        ``TabulatedProfile`` ``r(x)`` [m] in the axles' coordinate ``ξ`` (0 at the left support): the
        wheels follow beam + profile on the span and the profile on the approach and exit track.
        A Profile of more than ``irregularity.TABULATE_ABOVE`` cosines is tabulated over the rail
        the axles travel (cubic Hermite, relative error ~1e-5; the cost per step then does not grow
        with the number of cosines).  ``None``: smooth rail.

    Returns:
      A :class:`Trajectory`.  Differentiable w.r.t. every numeric leaf of
      ``vehicle``, ``bridge``, ``controller`` and ``speed`` (``dt`` and ``duration`` set the
      number of steps and must be concrete; pass ``duration`` when ``speed`` or ``bridge.L`` is traced).

    Raises:
      ValueError: bad input, naming the parameter and the accepted range,
        before anything is compiled.
    """
    controller = ctl.Passive() if controller is None else controller
    n_modes = check_int("n_modes", n_modes, lower=1, upper=MAX_MODES)
    unroll = check_int("unroll", unroll, lower=1, upper=1024)
    block = None if block is None else check_int("block", block, lower=1, upper=64)
    plan = plan_run(vehicle, bridge, controller, speed=speed, dt=dt, duration=duration, n_modes=n_modes,
                    initial_body=initial_body, approach=approach)
    initial_body = plan.initial_body
    approach = float(approach)
    track = prepare_track(track, vehicle, speed, plan.n_steps, dt, approach)
    if dtype is not None:
        cast = partial(_cast_floats, dtype=jnp.dtype(dtype))
        vehicle, bridge, controller, speed, dt, initial_body, track = cast(
            (vehicle, bridge, controller, speed, dt, initial_body, track))
    traj = _rollout(vehicle, bridge, controller, speed, dt, plan.m_period, tuple(initial_body),
                    n_steps=plan.n_steps, n_modes=n_modes, unroll=unroll, track=track, approach=approach,
                    inner=block)
    if check:
        raise_if_failed(traj.status, traj.failed_step, dt)
    return traj


def check_track(track, batched: bool = False) -> None:
    """``track`` must be None, an :class:`~vbi_jax.irregularity.Profile` of three equal-length 1-D
    arrays or a ``TabulatedProfile`` of shape (N, 4), with finite values (checked where concrete);
    ``batched``: each leaf carries one more leading axis."""
    from .irregularity import Profile, TabulatedProfile

    if track is None:
        return
    extra = 1 if batched else 0
    if isinstance(track, TabulatedProfile):
        shape = np.shape(track.values)
        if len(shape) != 2 + extra or shape[-1] != 4 or shape[-2] < 2:
            raise ValueError(f"track.values of a TabulatedProfile must have shape (N >= 2, 4), got {shape}")
        if is_concrete(track.values) and not np.all(np.isfinite(np.asarray(track.values))):
            raise ValueError("track.values must be finite")
        if is_concrete(track.spacing) and not np.all(np.asarray(track.spacing) > 0):
            raise ValueError(f"track.spacing must be > 0 [m], got {track.spacing!r}")
        return
    if not isinstance(track, Profile):
        raise ValueError("track must be None, a vbi_jax.irregularity.Profile or TabulatedProfile, "
                         f"got {type(track).__name__}")
    shapes = {np.shape(track.amplitude), np.shape(track.wavenumber), np.shape(track.phase)}
    if len(shapes) != 1 or len(next(iter(shapes))) != 1 + extra:
        raise ValueError(f"track: amplitude, wavenumber and phase must be 1-D arrays of one length, got {shapes}")
    for name in ("amplitude", "wavenumber", "phase"):
        value = getattr(track, name)
        if is_concrete(value) and not np.all(np.isfinite(np.asarray(value))):
            raise ValueError(f"track.{name} must be finite")


def prepare_track(track, vehicle: Vehicle | None, speed, n_steps: int | None, dt, approach: float = 0.0,
                  batched: bool = False, span: tuple[float, float] | None = None):
    """Validate ``track`` and put it in the form the rollout uses: a Profile of many cosines is
    tabulated over :func:`travelled_range` of ``vehicle`` at ``speed`` for ``n_steps`` (where they are
    concrete), or over ``span = (lo, hi)`` [m] if given (a sweep: the union of its entries' travel);
    a table must cover that range."""
    from .irregularity import TABULATE_ABOVE, Profile, TabulatedProfile, tabulate

    check_track(track, batched)
    if track is None:
        return track
    if span is None:
        if not is_concrete((speed, dt, vehicle_geometry(vehicle))):
            return track
        span = travelled_range(vehicle, float(speed), n_steps, dt, approach)
    lo, hi = (float(x) for x in span)
    margin = 1e-9 * max(1.0, abs(lo), abs(hi))
    if isinstance(track, TabulatedProfile):
        if is_concrete((track.origin, track.spacing)) and not track.covers(lo - margin, hi + margin):
            raise ValueError(f"track: the table covers [{float(np.max(track.origin)):g}, "
                             f"{float(np.min(track.stop)):g}] m but the axles travel over [{lo:g}, {hi:g}] m; "
                             "tabulate it over that range")
        return track
    if (isinstance(track, Profile) and np.shape(track.amplitude)[-1] > TABULATE_ABOVE
            and is_concrete((track.wavenumber, track.start, track.stop))):  # the grid needs them concrete
        return _tabulate_batch(track, lo, hi) if batched else tabulate(track, lo, hi)
    return track


def _tabulate_batch(profiles, lo: float, hi: float):
    """Tabulate a batch of Profiles (every leaf with a leading axis) on one shared grid; the result's
    leaves all keep the leading axis (``origin`` and ``spacing`` repeated)."""
    from .irregularity import Profile, TabulatedProfile, table_spacing, tabulate

    spacing = table_spacing(profiles.wavenumber)
    n = np.shape(profiles.amplitude)[0]
    tables = [tabulate(Profile(*(jnp.broadcast_to(jnp.asarray(getattr(profiles, f)), (n,) + np.shape(
        getattr(profiles, f))[1:])[i] for f in Profile._fields)), lo, hi, spacing) for i in range(n)]
    return TabulatedProfile(jnp.stack([t.values for t in tables]), np.full(n, tables[0].origin),
                            np.full(n, tables[0].spacing))


def _cast_floats(tree, dtype):
    """Every floating or integer leaf of ``tree`` as ``dtype`` (integer gains such as ``kp=1`` become floats)."""
    def cast(leaf):
        arr = jnp.asarray(leaf)
        return arr.astype(dtype) if jnp.issubdtype(arr.dtype, jnp.floating) or jnp.issubdtype(arr.dtype, jnp.integer) else arr
    return jax.tree_util.tree_map(cast, tree)


class RunMetrics(NamedTuple):
    """Peaks and RMS values of one rollout, accumulated inside the loop (no histories kept).

    ``max_*`` are of absolute values, ``t_max_*`` their first instants [s]; ``max_force`` and
    ``t_max_force`` are (n_u,); ``rms_*`` over the samples in the window; ``rms_body_acc_wk`` and
    ``rms_body_acc_wb`` of r̈₁ weighted by ISO 2631-1 Wk and EN 12299 Wb [m/s²] and ``sperling_wz``
    Sperling's index of r̈₁ [-] (filters run from t = 0, the record's start); ``window`` (2,) [s];
    ``status``, ``failed_step``: as :class:`Trajectory`'s, over the samples ``k < n_valid``.  The body is
    the front vehicle's passenger body; ``max_car_acc``, ``rms_car_acc``, ``rms_car_acc_wk`` (V,) are
    every vehicle's [m/s²]; ``max_deck_acc`` [m/s²] is the largest |ẅ| at :data:`DECK_POINTS` (over the
    modes simulated) and ``t_max_deck_acc`` its instant.
    """

    max_body_disp: jnp.ndarray
    t_max_body_disp: jnp.ndarray
    max_body_acc: jnp.ndarray
    t_max_body_acc: jnp.ndarray
    max_midspan: jnp.ndarray
    t_max_midspan: jnp.ndarray
    max_force: jnp.ndarray
    t_max_force: jnp.ndarray
    rms_body_disp: jnp.ndarray
    rms_body_acc: jnp.ndarray
    rms_body_acc_wk: jnp.ndarray
    rms_body_acc_wb: jnp.ndarray
    sperling_wz: jnp.ndarray
    window: jnp.ndarray
    status: jnp.ndarray
    failed_step: jnp.ndarray
    max_car_acc: jnp.ndarray
    rms_car_acc: jnp.ndarray
    rms_car_acc_wk: jnp.ndarray
    max_deck_acc: jnp.ndarray
    t_max_deck_acc: jnp.ndarray


COMFORT_WEIGHTINGS = ("Wk", "Wb", "Wz")
"""The weightings whose RMS values of r̈₁ every :class:`RunMetrics` carries."""

DECK_POINTS = tuple(i / 8 for i in range(1, 8))
"""Where the deck acceleration is checked, as fractions of the span (L/8 … 7L/8: every mode up to
the fourth has an antinode within L/16 of one of them)."""


def car_signals(plant, vehicle_values):
    """Each vehicle's passenger-body bounce (..., V) from all body DOFs (..., V·nb) (zeros without a body)."""
    bounce = plant.slots[0]
    V, nb = plant.n_vehicles, plant.n_body
    if bounce < 0:
        return jnp.zeros(vehicle_values.shape[:-1] + (V,), vehicle_values.dtype)
    return jnp.reshape(vehicle_values, vehicle_values.shape[:-1] + (V, nb))[..., bounce]


def lead_body(plant, vehicle_values, slot: int):
    """The front vehicle's passenger-body DOF ``slot`` (0 bounce, 1 pitch) (...,), zeros if it has none."""
    i = plant.slots[slot]
    return vehicle_values[..., i] if i >= 0 else jnp.zeros(vehicle_values.shape[:-1], vehicle_values.dtype)


def deck_points(bridge, dtype):
    """:data:`DECK_POINTS` on ``bridge`` (P,) [m]."""
    return jnp.asarray(DECK_POINTS, dtype) * bridge.L


SEQUENTIAL_BUFFER_BYTES = 512
"""XLA's CPU runtime runs a loop body on its cheap sequential executor when every buffer its kernels
touch is at most this many bytes (or the body has at most 8 kernels); otherwise on its concurrent
executor, at about 87 ns per kernel on this project's CPU against 5 ns (``vbi-jax bench``'s profile)."""


def inner_steps(record_size: int, stage_size: int, itemsize: int) -> int:
    """Steps per inner block of the time loop: the largest power of two ≤ 4 for which the block's
    records (``record_size`` values per step) and each stage's geometry rows (``stage_size`` values
    per step) fit in :data:`SEQUENTIAL_BUFFER_BYTES`; 1 (a flat loop) when even two do not."""
    k = 4
    while k > 1 and k * max(record_size, stage_size) * itemsize > SEQUENTIAL_BUFFER_BYTES:
        k //= 2
    return k


def _rollout_core(vehicle, bridge, controller, speed, dt, m_period, initial_body, *, n_steps: int, n_modes: int,
                  unroll: int, window=None, geometry_chunk: int | None = None, track=None, approach=0.0,
                  remat: bool = True, inner: int | None = 1):
    """The rollout.  ``window is None``: returns the :class:`Trajectory`.  Otherwise ``window =
    (t0, t1, n_valid)`` and it returns :class:`RunMetrics` over the samples ``k < n_valid`` with
    ``t0 <= t_k <= t1``, accumulated chunk by chunk so that memory does not grow with ``n_steps``.
    ``remat`` (static): rematerialise each step in reverse mode (the default: only the carry is stored
    per step); ``False`` stores every step's intermediates — a benchmarking option (``vbi-jax bench``).
    ``inner`` (static): steps per inner block of the time loop (1: one flat loop; None: chosen by
    :func:`inner_steps`, which pays only for unbatched rollouts — under ``vmap`` or forward-mode
    tangents the blocks' buffers outgrow the sequential executor's limit, so the sweeps and the tuner
    keep 1).  Every choice computes the same arithmetic in the same order (in the paper case the
    results are bit-identical)."""
    # One floating dtype for everything (a float32 leaf among float64 ones would break the scan carry).
    floats = [x for x in jax.tree_util.tree_leaves((vehicle, bridge, controller, speed, dt, initial_body))
              if jnp.issubdtype(jnp.result_type(x), jnp.floating)]
    dtype = jnp.result_type(*floats)
    vehicle, bridge, controller, speed, dt, initial_body, track = _cast_floats(
        (vehicle, bridge, controller, speed, dt, initial_body, track), dtype)
    system = build_system(vehicle, bridge, speed, n_modes, track=track, approach=approach)
    plant = system.plant
    settings = ctl.actuator_settings(controller)
    ctx = ctl.ControlContext(vehicle=vehicle, dt=dt * m_period, plant=plant)
    step_rk4 = rk4(vector_field(system))
    m = plant.n_axles
    nu = plant.n_actuators
    r0, rd0 = (jnp.asarray(a, dtype) for a in initial_body)
    x0 = jnp.concatenate([r0, rd0, jnp.zeros((2 * n_modes,), dtype)])
    zero_force = jnp.zeros((nu,), dtype)
    tau = jnp.asarray(settings.tau, dtype)
    lagged = tau > 0
    safe_tau = jnp.where(lagged, tau, 1.0)

    stage_offsets = jnp.stack([jnp.zeros((), dtype), 0.5 * dt, dt])
    decay = jnp.where(lagged, jnp.exp(-stage_offsets / safe_tau), 0.0)
    nb = system.n_body
    ns = system.n_state

    def saturate(demand):
        if settings.force_limit is None:
            return demand
        return jnp.clip(demand, -settings.force_limit, settings.force_limit)

    # Time-only data (mode shapes at the axles, Woodbury weights) at the stage instants of every step
    # is computed outside the time loop, vectorised over a chunk of steps, one packed array per step;
    # chunks bound its memory.  Its derivatives are then vectorised too.  A step's last stage
    # (t + dt) is the next step's first, so only the mid and end stages are tabulated and the end
    # row is carried into the next step.
    def stage_rows(t):
        """Packed geometry rows at the instants ``t`` (any shape)."""
        flat = t.reshape(-1)
        rows = pack_geometry(jax.vmap(lambda tt: geometry_fast(system, tt))(flat))
        return jax.tree_util.tree_map(lambda a: a.reshape(t.shape + a.shape[1:]), rows)

    def step_rows(ks):
        return stage_rows(ks.astype(dtype)[:, None] * dt + stage_offsets[None, 1:])

    # per stage: m rows of phi | dphi | on [| rail], and the m × m Woodbury weights or the n × n inverse
    stage_size = m * (2 * n_modes + 1 + (0 if track is None else 3)) + (m * m if m <= n_modes else n_modes**2)
    row_size = 2 * stage_size
    chunk = geometry_chunk or max(1, min(n_steps, GEOMETRY_CHUNK_ELEMENTS // row_size))
    chunk = min(chunk, n_steps)
    record_size = ns + 2 * nu
    inner = inner_steps(record_size, stage_size, jnp.dtype(dtype).itemsize) if inner is None else inner
    # a chunk is whole blocks: rounded up (the few steps past n_steps are computed and dropped, as the
    # last of several chunks already is)
    chunk = -(-chunk // inner) * inner
    n_chunks = -(-n_steps // chunk)

    def body(carry, row):
        x, force0, demand, cstate, start, k = carry
        t = k.astype(dtype) * dt
        rail = track is not None
        if isinstance(row, list):  # [mid, end], each one stage's packed rows
            stage = row.__getitem__
        else:  # the stages along the leading axis
            stage = lambda i: jax.tree_util.tree_map(lambda a: a[i], row)  # noqa: E731
        g0 = unpack_geometry(start, t, n_modes, rail=rail)
        g_mid, g_end = (unpack_geometry(stage(i), t + stage_offsets[i + 1], n_modes, rail=rail) for i in range(2))
        kin = observe(system, x, g0)
        new_demand, new_cstate = controller.command(cstate, kin, ctx)
        new_demand = jnp.asarray(new_demand, dtype)
        update = (k % m_period) == 0
        demand = jnp.where(update, new_demand, demand)  # held between control updates, unsaturated
        cstate = jax.tree_util.tree_map(lambda new, old: jnp.where(update, new, old), new_cstate, cstate)
        applied = saturate(demand)
        # Actuator force at the stage offsets: U(h) = D + (U_k − D)·exp(−h/τ); U = D without lag.
        f0, f_mid, f_end = (applied + (force0 - applied) * decay[i] for i in range(3))
        x_next = step_rk4(x, dt, ((g0, f0), (g_mid, f_mid), (g_end, f_end)))
        # Record only the state, the force and the raw demand (one small write per step); everything
        # derived from them (the saturated demand included) is evaluated after the loop, vectorised.
        return (x_next, f_end, demand, cstate, stage(1), k + 1), jnp.concatenate([x, f0, demand])

    # Rematerialise each step in the backward pass: reverse mode then stores only the carry per
    # step instead of dozens of stacked intermediates (each a separate write and read per step).
    step = jax.checkpoint(body, prevent_cse=False) if remat else body

    def run_chunk(carry, c):
        ks = c * chunk + jnp.arange(chunk)
        # The barrier keeps XLA from sinking the vectorised geometry back into the loop body.
        rows = jax.lax.optimization_barrier(step_rows(ks))
        if inner == 1:
            return jax.lax.scan(step, carry, rows, unroll=unroll)
        # Blocks of ``inner`` steps, each an inner loop whose every buffer is at most 512 bytes: XLA's
        # CPU runtime then runs both loop bodies on its sequential executor (see inner_steps).
        stages = [jax.tree_util.tree_map(lambda a: a[:, i].reshape((chunk // inner, inner) + a.shape[2:]), rows)
                  for i in range(2)]

        def block(carry, xs):
            return jax.lax.scan(lambda c, r: step(c, list(r)), carry, tuple(xs))

        carry, records = jax.lax.scan(block, carry, stages)
        return carry, records.reshape((chunk,) + records.shape[2:])

    def derived(records, ks):
        """Per-sample outputs of a block of records (k = ks).  The step-start geometry is recomputed
        here rather than kept from the loop's rows: measured, keeping them was slower."""
        xs, force, raw = records[:, :ns], records[:, ns:ns + nu], records[:, ns + nu:]
        t = ks.astype(dtype) * dt
        geoms = jax.vmap(lambda tt: geometry_fast(system, tt))(t)
        ev = jax.vmap(lambda x, g, f: evaluate(system, x, g, f))(xs, geoms, force)
        q = xs[:, 2 * nb:2 * nb + n_modes]
        midspan = deflection(bridge, q, jnp.asarray([bridge.L / 2], dtype))[:, 0]
        return t, xs, force, raw, ev, midspan

    def modal_acc(ev):
        return ev.xdot[:, 2 * nb + n_modes:]

    carry0 = (x0, zero_force, zero_force, controller.init(ctx),
              jax.tree_util.tree_map(lambda a: a[0], stage_rows(jnp.zeros((1,), dtype))), jnp.zeros((), jnp.int32))

    if window is not None:
        t0, t1, n_valid = window
        cascades = tuple(comfort.digital_sections(name, dt) for name in COMFORT_WEIGHTINGS)
        V = plant.n_vehicles
        filters0 = tuple(jnp.zeros((c[0].shape[0], 2, V), dtype) for c in cascades)
        points = deck_points(bridge, dtype)

        def reduce_chunk(acc, c):
            carry, best, sums, filters, failed = acc
            ks = c * chunk + jnp.arange(chunk)
            carry, records = run_chunk(carry, c)
            t, xs, force, _, ev, midspan = derived(records, ks)
            code, at = first_failure(failure_codes(system, xs, ev, midspan, bridge.L), ks, ks < n_valid)
            failed = jax.tree_util.tree_map(lambda new, old: jnp.where(at < failed[1], new, old), (code, at), failed)
            valid = (ks < n_valid) & (t >= t0) & (t <= t1)
            body = lead_body(plant, xs[:, :nb], 0)
            cars = car_signals(plant, ev.body_acc)  # (chunk, V)
            acc_body = lead_body(plant, ev.body_acc, 0)
            weighted, filters = comfort.run_cascades(cascades, cars, filters)  # (chunk, 3, V)
            deck = jnp.max(jnp.abs(deflection(bridge, modal_acc(ev), points)), axis=1)
            new = []
            for (value, when), sig in zip(best, (body, acc_body, midspan, force, cars, deck)):
                cand, at = peak(sig, t, mask=valid)
                better = cand > value  # strict: the first instant of a peak is kept across chunks
                new.append((jnp.where(better, cand, value), jnp.where(better, at, when)))
            w = valid.astype(dtype)
            sums = sums + jnp.concatenate([
                jnp.stack([jnp.sum(w * body**2), jnp.sum(w * acc_body**2), jnp.sum(w)]),
                jnp.sum(w[:, None] * weighted[:, :, 0]**2, axis=0),
                jnp.sum(w[:, None] * cars**2, axis=0), jnp.sum(w[:, None] * weighted[:, 0, :]**2, axis=0)])
            return (carry, tuple(new), sums, filters, failed), None

        def unset(shape):
            return jnp.full(shape, -jnp.inf, dtype), jnp.zeros(shape, dtype)

        best0 = (unset(()), unset(()), unset(()), unset((nu,)), unset((V,)), unset(()))
        sums0 = jnp.zeros((3 + len(cascades) + 2 * V,), dtype)
        failed0 = (jnp.zeros((), jnp.int32), jnp.asarray(jnp.iinfo(jnp.int32).max, jnp.int32))
        (_, best, sums, _, failed), _ = jax.lax.scan(reduce_chunk, (carry0, best0, sums0, filters0, failed0),
                                                     jnp.arange(n_chunks))
        (md, tmd), (ma, tma), (mm, tmm), (mf, tmf), (mc, _), (mdk, tmdk) = best
        t_last = (jnp.asarray(n_valid, dtype) - 1) * dt
        root = jnp.sqrt(sums / sums[2])
        k0 = 3 + len(cascades)
        return RunMetrics(md, tmd, ma, tma, mm, tmm, mf, tmf, root[0], root[1], root[3], root[4],
                          comfort.sperling_from_rms(root[5]),
                          jnp.stack([jnp.maximum(t0, 0.0), jnp.minimum(t1, t_last)]), failed[0],
                          jnp.where(failed[0] > 0, failed[1], -1).astype(jnp.int32),
                          max_car_acc=mc, rms_car_acc=root[k0:k0 + V], rms_car_acc_wk=root[k0 + V:k0 + 2 * V],
                          max_deck_acc=mdk, t_max_deck_acc=tmdk)

    if n_chunks == 1:
        _, records = run_chunk(carry0, 0)
    else:
        _, records = jax.lax.scan(run_chunk, carry0, jnp.arange(n_chunks))
        records = records.reshape((n_chunks * chunk, records.shape[-1]))
    t, xs, force, raw, ev, midspan = derived(records[:n_steps], jnp.arange(n_steps))
    r, rd = xs[:, :nb], xs[:, nb:2 * nb]
    q, qd = xs[:, 2 * nb:2 * nb + n_modes], xs[:, 2 * nb + n_modes:]
    rdd, b, bd, z, zd = ev.body_acc, ev.kin.point_disp, ev.kin.point_vel, ev.kin.wheel_disp, ev.kin.wheel_vel
    on, contact = ev.on_span, ev.contact_force
    ks = jnp.arange(n_steps)
    code, at = first_failure(failure_codes(system, xs, ev, midspan, bridge.L), ks, ks >= 0)

    xi = speed * t[:, None] + system.lead[None, :]
    return Trajectory(t=t, body_disp=lead_body(plant, r, 0), body_pitch=lead_body(plant, r, 1),
                      body_vel=lead_body(plant, rd, 0), body_acc=lead_body(plant, rdd, 0),
                      body_pitch_acc=lead_body(plant, rdd, 1), point_disp=b, point_vel=bd, wheel_disp=z,
                      wheel_vel=zd, axle_position=xi, on_span=on, contact_force=contact, force=force,
                      demand=saturate(raw), raw_demand=raw, modal=q, modal_vel=qd, midspan=midspan, bridge=bridge,
                      status=code, failed_step=jnp.where(code > 0, at, -1).astype(jnp.int32), vehicle_disp=r,
                      vehicle_acc=rdd, car_disp=car_signals(plant, r), car_acc=car_signals(plant, rdd),
                      primary_deflection=ev.primary_deflection, secondary_deflection=ev.secondary_deflection,
                      modal_acc=modal_acc(ev), wheel_acc=ev.wheel_acc)


_rollout = jax.jit(_rollout_core, static_argnames=("n_steps", "n_modes", "unroll", "geometry_chunk", "remat",
                                                  "inner"))
