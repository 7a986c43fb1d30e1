"""Every metric of a crossing, defined once: a signal, a reduction over a time window, a unit.

A *signal* is a per-sample quantity of a :class:`~vbi_jax.Trajectory` (:data:`SIGNALS`: the body's
displacement and acceleration, the midspan deflection, the actuator forces, every car's
acceleration, the deck acceleration, the suspension strokes, the wheels' dynamic load ΔQ/Q and
unloading, the actuators' power, the force limit's excess).  A *metric*
(:data:`METRICS`) reduces one over a window ``(t0, t1)`` [s] (samples ``t0 <= t_k <= t1``):

* ``peak`` — ``max |x|`` and its first instant ``t_<name>`` (the kinds: :data:`KINDS`);
* ``rms`` — root mean square, optionally after a comfort weighting (:mod:`vbi_jax.comfort`; the
  filter runs from the record's start, then the window is applied), optionally scaled (Sperling's
  index, EN 12299's ``6 ×``);
* ``mean`` — the mean of ``x`` (the power an actuator draws);
* ``mean_square`` — the mean of ``x²`` (the force-excess penalty);
* ``integral`` — ``Σ x·dt`` over the window (the time spent on a bump stop).

:class:`Metrics` is the reducer (:mod:`vbi_jax.reduce`) that computes any set of them inside the time
loop, chunk by chunk, so memory does not grow with the number of steps.  Everything else is a view of
it: :func:`summary` (plain floats of one trajectory), ``sweep``'s :class:`~vbi_jax.SweepResult` and the
tuner's objective terms (:func:`pooled`: one number per metric, over actuators or cars too).

>>> METRICS["sperling_wz"].units, METRICS["max_force"].kind
('-', 'peak')
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from . import comfort
from .bridge import deflection
from .pytree import pytree_dataclass, static_field
from .reduce import Context, reduce_trajectory
from .trajectory import Status, Trajectory

DECK_POINTS = tuple(i / 8 for i in range(1, 8))
"""Where the deck acceleration is checked, as fractions of the span (L/8 … 7L/8: every mode up to
the fourth has an antinode within L/16 of one of them)."""


def deck_points(bridge, dtype):
    """:data:`DECK_POINTS` on ``bridge`` (P,) [m]."""
    return jnp.asarray(DECK_POINTS, dtype) * bridge.L


class Signal(NamedTuple):
    """A per-sample quantity: ``of(samples, ctx)`` → (B,) or (B, k) from a Trajectory of B samples."""

    unit: str
    of: Callable
    doc: str


def _deck_acc(b: Trajectory, ctx: Context):
    return jnp.max(jnp.abs(deflection(b.bridge, b.modal_acc, deck_points(b.bridge, b.t.dtype))), axis=1)


def _stroke(b: Trajectory, ctx: Context):
    if b.vehicle_disp.shape[1] == 0:  # no body, no suspension: nothing strokes
        return jnp.zeros_like(b.primary_deflection)
    return jnp.concatenate([b.primary_deflection, b.secondary_deflection], axis=1)


def _bump_contact(b: Trajectory, ctx: Context):
    stop = ctx.actuator.bump_stop
    if stop is None:
        return jnp.zeros_like(b.actuator_stroke)
    return stop.in_contact(b.actuator_stroke)


def _force_excess(b: Trajectory, ctx: Context):
    limit = ctx.actuator.force_limit
    if limit is None:
        return jnp.zeros_like(b.raw_demand)
    return jnp.maximum(jnp.abs(b.raw_demand) - limit, 0.0) / limit


SIGNALS = {
    "body_disp": Signal("m", lambda b, ctx: b.body_disp, "body bounce r₁ (the front vehicle's passenger body)"),
    "body_acc": Signal("m/s²", lambda b, ctx: b.body_acc, "body bounce acceleration r̈₁"),
    "midspan": Signal("m", lambda b, ctx: b.midspan, "midspan deflection w(L/2)"),
    "force": Signal("N", lambda b, ctx: b.force, "applied force of each actuator"),
    "car_acc": Signal("m/s²", lambda b, ctx: b.car_acc, "every vehicle's passenger-body bounce acceleration"),
    "deck_acc": Signal("m/s²", _deck_acc, "largest |ẅ| over the deck points (DECK_POINTS, the modes simulated)"),
    "stroke": Signal("m", _stroke, "suspension deflections about equilibrium: primaries b_j − z_j, then secondaries"),
    "wheel_load": Signal("-", lambda b, ctx: b.wheel_load_ratio,
                         "dynamic wheel load ΔQ/Q = (R_j − P_j)/P_j of each wheel"),
    "wheel_unloading": Signal("-", lambda b, ctx: jnp.maximum(-b.wheel_load_ratio, 0.0),
                              "wheel unloading (P_j − R_j)₊/P_j of each wheel (1: no load left on it)"),
    "power": Signal("W", lambda b, ctx: b.actuator_power, "power U_j·v_j each actuator delivers (< 0: absorbs)"),
    "power_drawn": Signal("W", lambda b, ctx: jnp.maximum(b.actuator_power, 0.0),
                          "(U_j·v_j)₊: the power an actuator that recovers none draws"),
    "bump_force": Signal("N", lambda b, ctx: b.bump_force, "the bump stop's force along each actuator's line"),
    "bump_contact": Signal("s/s", _bump_contact, "1 while an actuator's stroke is beyond its bump stop's clearance"),
    "force_excess": Signal("-", _force_excess, "(|D_j| − U_max)₊ / U_max of each actuator's raw demand D_j"),
}
"""The signals metrics are made of, by name."""

KINDS = ("peak", "rms", "mean", "mean_square", "integral")
"""How a metric reduces its signal over the window."""


class Metric(NamedTuple):
    """``kind`` (:data:`KINDS`) of reduction of ``signal`` over the window, after ``weighting`` (rms only),
    then ``scale``; ``unit`` (default the signal's)."""

    signal: str
    kind: str
    weighting: str | None = None
    scale: Callable | None = None
    unit: str | None = None
    doc: str = ""

    @property
    def units(self) -> str:
        return self.unit or SIGNALS[self.signal].unit


METRICS = {
    "max_body_disp": Metric("body_disp", "peak", doc="peak |r₁|"),
    "max_body_acc": Metric("body_acc", "peak", doc="peak |r̈₁|"),
    "max_midspan": Metric("midspan", "peak", doc="peak midspan deflection"),
    "max_force": Metric("force", "peak", doc="peak |U_j| per actuator"),
    "max_car_acc": Metric("car_acc", "peak", doc="peak car-body acceleration per vehicle"),
    "max_deck_acc": Metric("deck_acc", "peak", doc="peak deck acceleration (EN 1990 A2: ≤ 3.5 m/s² ballasted)"),
    "max_stroke": Metric("stroke", "peak", doc="peak suspension stroke per suspension element"),
    "max_wheel_load": Metric("wheel_load", "peak", doc="peak |ΔQ/Q| per wheel"),
    "max_wheel_unloading": Metric("wheel_unloading", "peak",
                                  doc="peak wheel unloading (P − R)₊/P per wheel (EN 14363-type limits: 0.6–0.8)"),
    "max_power": Metric("power", "peak", doc="peak |U_j·v_j| per actuator"),
    "rms_body_disp": Metric("body_disp", "rms", doc="RMS r₁"),
    "rms_body_acc": Metric("body_acc", "rms", doc="RMS r̈₁, the paper's comfort metric"),
    "rms_body_acc_wk": Metric("body_acc", "rms", "Wk", doc="RMS of r̈₁ weighted by ISO 2631-1 Wk"),
    "rms_body_acc_wb": Metric("body_acc", "rms", "Wb", doc="RMS of r̈₁ weighted by EN 12299 Wb"),
    "sperling_wz": Metric("body_acc", "rms", "Wz", comfort.sperling_from_rms, "-", "Sperling's ride index Wz of r̈₁"),
    "en12299_nz": Metric("body_acc", "rms", "Wb", lambda a: 6.0 * a, "-",
                         "EN 12299's vertical mean-comfort term 6·a^Wb over the window as one block"),
    "rms_force": Metric("force", "rms", doc="RMS force per actuator"),
    "rms_stroke": Metric("stroke", "rms", doc="RMS suspension stroke per suspension element"),
    "mean_power": Metric("power_drawn", "mean", doc="mean power drawn (U_j·v_j)₊ per actuator (no recovery)"),
    "max_bump_force": Metric("bump_force", "peak", doc="peak bump-stop force per actuator"),
    "bump_contact_time": Metric("bump_contact", "integral", unit="s",
                                doc="time each actuator's stroke spends beyond its bump stop's clearance"),
    "rms_car_acc": Metric("car_acc", "rms", doc="RMS car-body acceleration per vehicle"),
    "rms_car_acc_wk": Metric("car_acc", "rms", "Wk", doc="RMS Wk-weighted car-body acceleration per vehicle"),
    "force_excess": Metric("force_excess", "mean_square",
                           doc="mean ((|D_j| − U_max)₊/U_max)²: how far the raw demand exceeds the limit"),
}
"""Every metric by name (see the module docstring)."""

PEAKS = tuple(name for name, m in METRICS.items() if m.kind == "peak")
SUMMARY = tuple(name for name in METRICS if name != "force_excess")
"""The metrics of :func:`summary` and sweeps (``force_excess`` needs the force limit: a tuning penalty)."""


def pooled(name: str, value):
    """Metric ``name``'s value as one number over its columns (actuators, cars, suspension elements):
    the largest peak and integral, the RMS over every column together, the mean of means and of mean
    squares."""
    m = METRICS[name]
    value = jnp.asarray(value)
    if value.ndim == 0:
        return value
    if m.kind == "peak":
        return jnp.max(value)
    if m.kind in ("mean", "mean_square"):
        return jnp.mean(value)
    if m.kind == "integral":
        return jnp.max(value)
    if m.scale is not None:
        raise ValueError(f"metric {name!r} is scaled per column and has no pooled value")
    return jnp.sqrt(jnp.mean(value**2))


def masked_peak(values, t, mask):
    """``(max |values|, its first instant)`` over the samples where ``mask`` (T,); ``values`` (T,) or
    (T, k) → per column; ``-inf`` where none is selected."""
    mask = mask if values.ndim == 1 else mask[:, None]
    a = jnp.where(mask, jnp.abs(values), -jnp.inf)
    return jnp.max(a, axis=0), t[jnp.argmax(a, axis=0)]


def masked_sum(values, mask):
    """``Σ values`` over the samples where ``mask`` (T,) (per column)."""
    mask = mask if values.ndim == 1 else mask[:, None]
    return jnp.sum(jnp.where(mask, values, 0.0), axis=0)


def masked_sum_squares(values, mask):
    """``Σ values²`` over the samples where ``mask`` (T,) (per column); a non-finite value outside the
    mask does not reach the sum."""
    return masked_sum(values**2, mask)


def _window_mask(t, window):
    return jnp.ones(t.shape, bool) if window is None else (t >= window[0]) & (t <= window[1])


@jax.jit  # one compiled function, not a dozen eager operations each compiled on first use
def peak(values, t, window=None, mask=None):
    """``(max |values|, time of it)`` over ``window`` ``(t0, t1)`` [s] (``None``: every sample) and
    the samples where ``mask`` (T,) is true; ``values`` (T,) or (T, k) → per column."""
    t = jnp.asarray(t)
    inside = _window_mask(t, window)
    return masked_peak(jnp.asarray(values), t, inside if mask is None else inside & mask)


@jax.jit
def rms(values, t, window=None):
    """Root mean square of ``values`` (T,) or (T, k) over the samples in ``window`` (per column)."""
    inside = _window_mask(jnp.asarray(t), window)
    return jnp.sqrt(masked_sum_squares(jnp.asarray(values), inside) / jnp.sum(inside))


class State(NamedTuple):
    """:class:`Metrics`' running values: per signal ``peaks`` (value, time); per ``signal/weighting``
    ``sums`` of squares and comfort ``filters``; per signal ``means``' sums (means and integrals);
    ``count`` of samples in the window."""

    peaks: dict
    sums: dict
    filters: dict
    means: dict
    count: Any


def _key(m: Metric) -> str:
    return f"{m.signal}/{m.weighting or ''}"


@pytree_dataclass
class Metrics:
    """The reducer of metrics ``names`` (of :data:`METRICS`) over ``window`` ``(t0, t1)`` [s] (a leaf:
    one per entry of a batch; ``None``: every sample; :func:`vbi_jax.window_interval` turns a
    :class:`~vbi_jax.Run` window into one).  Its result is a dict: each metric's value ((), or (k,) per
    column), ``t_<name>`` [s] for peaks, ``rms_window`` (2,) the interval actually covered [s], ``status``
    and ``failed_step`` (as :class:`~vbi_jax.Trajectory`'s)."""

    window: Any = None
    names: tuple = static_field(default=SUMMARY)

    def __post_init__(self) -> None:
        if isinstance(self.names, str):
            raise ValueError(f"Metrics.names must be a sequence of metric names, got {self.names!r}")
        object.__setattr__(self, "names", tuple(self.names))
        unknown = [n for n in self.names if n not in METRICS]
        if unknown or not self.names:
            raise ValueError(f"metric names must be among {', '.join(METRICS)}; got {list(self.names)}")
        if isinstance(self.window, str):
            raise ValueError(f"Metrics.window is an interval (t0, t1) [s] or None, got {self.window!r}; "
                             "vbi_jax.window_interval turns a Run window into one")

    def _metrics(self):
        return [METRICS[n] for n in self.names]

    def init(self, ctx: Context) -> State:
        shape = {m.signal: jax.eval_shape(lambda s, f=SIGNALS[m.signal].of: f(s, ctx), ctx.sample).shape[1:]
                 for m in self._metrics()}
        peaks = {m.signal: (jnp.full(shape[m.signal], -jnp.inf, ctx.dtype), jnp.zeros(shape[m.signal], ctx.dtype))
                 for m in self._metrics() if m.kind == "peak"}
        sums = {_key(m): jnp.zeros(shape[m.signal], ctx.dtype) for m in self._metrics()
                if m.kind in ("rms", "mean_square")}
        means = {m.signal: jnp.zeros(shape[m.signal], ctx.dtype) for m in self._metrics()
                 if m.kind in ("mean", "integral")}
        filters = {_key(m): jnp.zeros((len(comfort.analog_sections(m.weighting)), 2) + shape[m.signal], ctx.dtype)
                   for m in self._metrics() if m.weighting}
        return State(peaks, sums, filters, means, jnp.zeros((), ctx.dtype))

    def update(self, state: State, samples: Trajectory, valid, ctx: Context):
        t = samples.t
        lo, hi = (0.0, jnp.inf) if self.window is None else self.window
        inside = valid & (t >= lo) & (t <= hi)
        values = {m.signal: SIGNALS[m.signal].of(samples, ctx) for m in self._metrics()}
        weighted = {_key(m): (m.weighting, values[m.signal]) for m in self._metrics() if m.weighting}
        filtered, filters = comfort.run_filters({k: (comfort.digital_sections(w, ctx.dt), v)
                                                 for k, (w, v) in weighted.items()}, state.filters)
        peaks = {}
        for signal, (value, when) in state.peaks.items():
            cand, at = masked_peak(values[signal], t, inside)
            better = cand > value  # strict: the first instant of a peak is kept across blocks
            peaks[signal] = (jnp.where(better, cand, value), jnp.where(better, at, when))
        sums = {k: s + masked_sum_squares(filtered[k] if k in filtered else values[k.split("/")[0]], inside)
                for k, s in state.sums.items()}
        means = {k: s + masked_sum(values[k], inside) for k, s in state.means.items()}
        return State(peaks, sums, filters, means, state.count + jnp.sum(inside.astype(ctx.dtype))), None

    def finalize(self, state: State, outs, status: Status, ctx: Context) -> dict:
        out = {}
        for name, m in zip(self.names, self._metrics()):
            if m.kind == "peak":
                out[name], out[f"t_{name}"] = state.peaks[m.signal]
                continue
            if m.kind == "mean":
                out[name] = state.means[m.signal] / state.count
                continue
            if m.kind == "integral":
                out[name] = state.means[m.signal] * ctx.dt
                continue
            mean_square = state.sums[_key(m)] / state.count
            value = jnp.sqrt(mean_square) if m.kind == "rms" else mean_square
            out[name] = value if m.scale is None else m.scale(value)
        lo, hi = (0.0, jnp.inf) if self.window is None else self.window
        t_last = (jnp.asarray(ctx.n_valid, ctx.dtype) - 1) * ctx.dt
        out["rms_window"] = jnp.stack([jnp.maximum(lo, 0.0), jnp.minimum(hi, t_last)]).astype(ctx.dtype)
        out["status"], out["failed_step"] = status.code, status.failed_step()
        return out


_reduced = jax.jit(reduce_trajectory)
"""reduce_trajectory compiled as one function (eagerly, each of its operations compiles on first use)."""


def summary(traj: Trajectory, window=None) -> dict[str, Any]:
    """Every metric of :data:`SUMMARY` of a trajectory over ``window`` ``(t0, t1)`` [s] (``None``: the
    whole record) as plain floats (lists per actuator or car): the values, ``t_<name>`` [s] of the
    peaks and ``rms_window`` [s], the interval covered.  Units: :data:`METRICS`."""
    values = _reduced(Metrics(window=None if window is None else jnp.asarray(window, traj.t.dtype)), traj)
    out: dict[str, Any] = {}
    for name, value in values.items():
        if name in ("status", "failed_step"):
            continue
        value = jnp.asarray(value)
        out[name] = float(value) if value.ndim == 0 else [float(v) for v in value]
    return out


def weighted_rms(traj: Trajectory, name: str = "Wk", window=None, signal: str = "body_acc"):
    """RMS of the trajectory's ``signal`` (default r̈₁ [m/s²]) after comfort weighting ``name`` (the
    filter from the record's start), over ``window`` (``None``: the whole record; ``(t0, t1)`` [s])."""
    t = jnp.asarray(traj.t)
    return rms(comfort.weight(getattr(traj, signal), t[1] - t[0], name), t, window)


def sperling(traj: Trajectory, window=None, signal: str = "body_acc"):
    """Sperling's ride index ``Wz`` (dimensionless) of the trajectory's vertical ``signal`` [m/s²] over
    ``window``; differentiable."""
    return comfort.sperling_from_rms(weighted_rms(traj, "Wz", window, signal))


def en12299_vertical(traj: Trajectory, window=None, block: float = 5.0, signal: str = "body_acc"):
    """EN 12299 mean comfort from the vertical term alone, ``N_z = 6 · a_ZP95^Wb`` [-]: the 95th
    percentile of the RMS values of the ``Wb``-weighted acceleration [m/s²] over consecutive ``block``
    [s] blocks (5 s in the standard) within ``window``.  A window shorter than one block (a bridge
    crossing) is one block: ``N_z = 6 ×`` its Wb RMS (the metric ``en12299_nz``).  The standard's full
    index adds the lateral and longitudinal terms, absent from a vertical model."""
    if not (block > 0):
        raise ValueError(f"block must be > 0 [s], got {block!r}")
    t = jnp.asarray(traj.t)
    y = comfort.weight(getattr(traj, signal), t[1] - t[0], "Wb")
    t0 = float(t[0]) if window is None else float(window[0])
    t1 = float(t[-1]) if window is None else min(float(window[1]), float(t[-1]))
    n_blocks = max(1, int((t1 - t0) // block))
    length = min(block, t1 - t0)  # whole blocks; a window shorter than one block is one block
    values = jnp.stack([rms(y, t, (t0 + i * length, t0 + (i + 1) * length)) for i in range(n_blocks)])
    return 6.0 * jnp.percentile(values, 95.0)
