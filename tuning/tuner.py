"""``tune``: gain optimisation by gradients through the rollout, with a physical actuator.

The plant enforces the actuator's limits — saturation at ``force_limit`` (with the
controller's anti-windup), first-order lag ``tau``, control ``period`` — so the tuned gains
are ones a real actuator can deliver.  Without a limit, lag or sampling, gradient descent
drives Kp towards 10⁷–10⁸ N/m and "wins" by holding the body rigid: a force no actuator
has.  ``tune`` therefore requires a force limit (``math.inf`` opts out explicitly).

>>> import vbi_jax as vj, tuning
>>> r = tuning.tune(vj.paper_bogie(), vj.paper_bridge(), vj.paper_pid(), speeds=300 / 3.6,
...                 force_limit=1000.0, duration=0.3, max_steps=3)   # doctest: +SKIP
>>> r.controller          # a PID ready for vj.simulate                  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vbi_jax._validate import check_int, check_nonnegative, check_positive
from vbi_jax.derivatives import FORWARD_MAX_PARAMETERS
from vbi_jax.io import plain as _plain
from vbi_jax.simulate import MAX_MODES, VEHICLE_TYPES

from . import objectives as obj
from . import optimize, problem
from .gains import TUNABLE, GainSpace, gain_space
from .gains import UNITS as GAIN_UNITS

METRIC_NAMES = tuple(obj.TERMS)

NO_LIMIT = float(np.finfo(np.float64).max)
"""The internal stand-in for ``force_limit=math.inf`` (clipping at it changes nothing)."""


class TuneResult(NamedTuple):
    """The outcome of :func:`tune`.

    ``controller``: the tuned controller (best accepted iterate), ready for ``vj.simulate``;
    ``start``: the controller tuning started from (with the actuator settings applied);
    ``history``: per iteration ``cost`` [objective units], ``grad_norm`` (of the cost w.r.t. the
    log-gains), ``evaluations`` (cumulative cost-and-gradient evaluations), ``accepted``, and
    ``gains`` ``{name: (iterations,) or (iterations, width)}``;
    ``metrics``: ``{"before": ..., "after": ...}``, each ``{"cost", "entries": [per (scenario,
    speed): speed, scenario and every objective term], "mean": {term: mean over entries}}``;
    ``settings``: the problem as run (objective, window, speeds, force limit, lag, period and the
    resulting actuator bandwidth, optimiser, dt, …); ``status``: ``"converged"``, ``"max_steps"``
    or ``"stalled"``; ``evaluations``; ``rollouts`` = evaluations × entries (each forward and
    reverse); ``wall_time`` and ``compile_time`` [s]; ``backoffs``: gain halvings applied to make a
    destabilising start finite.
    """

    controller: Any
    start: Any
    history: dict
    metrics: dict
    settings: dict
    status: str
    evaluations: int
    rollouts: int
    wall_time: float
    compile_time: float
    backoffs: int

    def gains(self) -> dict:
        """The tuned gains ``{name: float or list}``."""
        return {n: _plain(getattr(self.controller, n)) for n in self.settings["gains"]}

    def to_json(self) -> dict:
        """Everything as plain JSON-ready values (non-finite numbers as ``None``)."""
        hist = {k: _plain(v) for k, v in self.history.items() if k != "gains"}
        hist["gains"] = {k: _plain(v) for k, v in self.history["gains"].items()}
        return {"controller": type(self.controller).__name__, "status": self.status,
                "start_gains": {n: _plain(getattr(self.start, n)) for n in self.settings["gains"]},
                "tuned_gains": self.gains(), "settings": _plain(self.settings), "metrics": _plain(self.metrics),
                "evaluations": self.evaluations, "rollouts": self.rollouts, "wall_time_s": self.wall_time,
                "compile_time_s": self.compile_time, "backoffs": self.backoffs, "history": hist}


def actuator_bandwidth(tau: float, period: float | None, dt: float) -> dict:
    """The actuator's bandwidth [Hz]: the lag's corner 1/(2πτ) (``None``: no lag), the control rate's
    Nyquist frequency 1/(2·period), and the smaller of the two (``bandwidth_hz``)."""
    corner = None if tau == 0 else 1.0 / (2 * math.pi * tau)
    nyquist = 1.0 / (2 * (period if period is not None else dt))
    return {"lag_corner_hz": corner, "control_nyquist_hz": nyquist,
            "bandwidth_hz": nyquist if corner is None else min(corner, nyquist)}


def default_groups(n_entries: int) -> int:
    """Compiled groups of entries when none is asked for: one up to 8 entries, else 4."""
    return 1 if n_entries <= 8 else 4


def _speeds(speeds) -> list[float]:
    arr = np.atleast_1d(np.asarray(speeds, dtype=float)) if not isinstance(speeds, (str, bytes)) else None
    if arr is None or arr.ndim != 1:
        raise ValueError(f"speeds must be a speed [m/s] or a 1-D sequence of them, got {speeds!r}")
    if arr.size == 0:
        raise ValueError("speeds must not be empty: give at least one speed [m/s] > 0")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"speeds must all be finite and > 0 [m/s], got {arr.tolist()}")
    return [float(v) for v in arr]


def _window(window):
    if isinstance(window, str):
        if window not in problem.WINDOWS:
            raise ValueError(f"window must be one of {', '.join(problem.WINDOWS)} or a pair (t0, t1) [s], "
                             f"got {window!r}")
        return window
    try:
        t0, t1 = (float(w) for w in window)
    except (TypeError, ValueError):
        raise ValueError(f"window must be 'record', 'crossing' or a pair (t0, t1) [s], got {window!r}") from None
    if not (math.isfinite(t0) and math.isfinite(t1) and 0 <= t0 < t1):
        raise ValueError(f"window (t0, t1) must satisfy 0 <= t0 < t1 [s], got ({t0:g}, {t1:g})")
    return (t0, t1)


def _tracks(tracks):
    """``None``, one profile or a sequence of them → ``None`` or a non-empty list."""
    from vbi_jax.irregularity import Profile, TabulatedProfile

    if tracks is None:
        return None
    if isinstance(tracks, (Profile, TabulatedProfile)):
        return [tracks]
    if isinstance(tracks, (list, tuple)) and tracks and all(isinstance(t, (Profile, TabulatedProfile)) for t in tracks):
        return list(tracks)
    raise ValueError("tracks must be None, a vbi_jax.irregularity.Profile or a non-empty list of them, "
                     f"got {type(tracks).__name__}")


class Prepared(NamedTuple):
    """A validated tuning problem, ready to optimise (shared by :func:`tune` and :func:`pareto`)."""

    template: Any
    space: GainSpace
    data: problem.Data
    structure: problem.Structure
    method: optimize.Method
    entries: list
    order: list
    settings: dict


def prepare(vehicle, bridge, controller, *, speeds, objective=obj.DEFAULT, window="record", force_limit=None,
            tau=None, period=None, gains=None, bounds=None, per_actuator=False, optimizer="lbfgs",
            max_steps=50, rtol=1e-4, reduction="mean", temperature=0.1, scenarios=None, penalty=0.0,
            dt=1e-4, duration=None, n_modes=4, groups=None, unroll=None, learning_rate=0.1, tracks=None,
            approach=0.0, gradient="auto") -> Prepared:
    """Validate every argument of :func:`tune` (``ValueError`` naming the parameter, before compiling)."""
    if not isinstance(controller, tuple(TUNABLE)):
        raise ValueError(f"controller must be a PID, SMC or Skyhook to be tuned, got {type(controller).__name__}")
    if optimizer not in optimize.METHODS:
        raise ValueError(f"optimizer must be one of {', '.join(optimize.METHODS)}, got {optimizer!r}")
    if gradient not in ("auto",) + optimize.GRADIENTS:
        raise ValueError(f"gradient must be one of auto, {', '.join(optimize.GRADIENTS)}, got {gradient!r}")
    if reduction not in problem.REDUCTIONS:
        raise ValueError(f"reduction must be one of {', '.join(problem.REDUCTIONS)}, got {reduction!r}")
    objective = obj.parse(objective)
    window = _window(window)
    speeds = _speeds(speeds)
    max_steps = check_int("max_steps", max_steps, lower=1, upper=100_000)
    check_nonnegative("rtol", rtol)
    check_positive("temperature", temperature)
    check_nonnegative("penalty", penalty)
    check_positive("learning_rate", learning_rate)
    n_modes = check_int("n_modes", n_modes, lower=1, upper=MAX_MODES)
    unroll = None if unroll is None else check_int("unroll", unroll, lower=1, upper=1024)
    if force_limit is None:
        force_limit = controller.force_limit
    if force_limit is None:
        raise ValueError("force_limit is required [N] (> 0): the tuned gains must respect an actuator limit. "
                         "Pass force_limit=math.inf to tune without one (the optimum then holds the body "
                         "rigidly with forces no actuator delivers)")
    if np.ndim(force_limit) != 0:
        raise ValueError(f"force_limit must be one scalar limit [N] for all actuators, got shape {np.shape(force_limit)}")
    unlimited = bool(np.isposinf(force_limit))
    if not unlimited:
        check_positive("force_limit", force_limit)
    tau = controller.tau if tau is None else tau
    check_nonnegative("tau", tau)
    period = controller.period if period is None else period
    # No limit keeps the structure of a limited actuator (one compilation for both): the largest float.
    template = dataclasses.replace(controller, force_limit=NO_LIMIT if unlimited else float(force_limit),
                                   tau=float(tau), period=period)
    scenarios = [(vehicle, bridge)] if scenarios is None else list(scenarios)
    if not scenarios:
        raise ValueError("scenarios must not be empty: give (vehicle, bridge) pairs or None")
    for i, pair in enumerate(scenarios):
        if not isinstance(pair, tuple) or len(pair) != 2:
            raise ValueError(f"scenarios[{i}] must be a (vehicle, bridge) pair")
    n_axles = scenarios[0][0].n_actuators if isinstance(scenarios[0][0], VEHICLE_TYPES) else 0
    tracks = _tracks(tracks)
    entries, m_period = problem.make_entries(scenarios, template, speeds, dt=dt, duration=duration,
                                             n_modes=n_modes, window=window, tracks=tracks, approach=approach)
    space = gain_space(template, n_axles, gains=gains, bounds=bounds, per_actuator=per_actuator)
    if len({(jax.tree_util.tree_structure(e.vehicle), tuple(np.shape(x) for x in jax.tree_util.tree_leaves(e.vehicle)))
            for e in entries}) > 1:
        raise ValueError("scenarios must share one vehicle structure (kind, body DOFs, axle and vehicle counts)")
    if groups is None:
        groups = default_groups(len(entries))
    groups = check_int("groups", groups, lower=1, upper=max(1, len(entries)))
    grouped = problem.group_entries(entries, groups)
    if gradient == "auto":
        gradient = "forward" if space.size <= FORWARD_MAX_PARAMETERS else "reverse"
    if unroll is None:  # measured fastest: 2 for forward mode (warm L-BFGS 0.59 s against 0.86 s), 1 for reverse
        unroll = 2 if gradient == "forward" else 1
    data, structure = problem.build(entries, grouped, template, space, objective, dt=dt, m_period=m_period,
                                    n_modes=n_modes, unroll=unroll, reduction=reduction, penalty=penalty,
                                    temperature=temperature, approach=float(approach))
    # Static settings the chosen optimiser does not use are left at their defaults, so that they do not
    # force a recompilation (L-BFGS runs of any length share one compiled step).
    method = (optimize.Method(name=optimizer, gradient=gradient, learning_rate=float(learning_rate),
                              decay_steps=max_steps)
              if optimizer == "adam" else optimize.Method(name=optimizer, gradient=gradient))
    settings = {"objective": objective.describe(), "objective_units": objective.units,
                "window": window if isinstance(window, str) else list(window),
                "speeds_m_s": speeds, "speeds_kmh": [v * 3.6 for v in speeds], "n_scenarios": len(scenarios),
                "reduction": reduction, "temperature": float(temperature) if reduction == "softmax" else None,
                "force_limit_N": None if unlimited else float(force_limit), "tau_s": float(tau), "period_s": period,
                **actuator_bandwidth(float(tau), period, float(dt)),
                "penalty": float(penalty), "gains": list(space.names), "gain_units": {n: GAIN_UNITS[n] for n in space.names},
                "per_actuator": bool(per_actuator),
                "bounds": {n: list(b) for n, b in zip(space.names, space.bounds) if b is not None},
                "optimizer": optimizer, "gradient": gradient, "max_steps": max_steps, "rtol": float(rtol),
                "learning_rate": float(learning_rate) if optimizer == "adam" else None,
                "dt_s": float(dt), "n_modes": n_modes, "groups": len(grouped), "entries": len(entries),
                "n_tracks": len(tracks) if tracks else 0, "approach_m": float(approach)}
    order = [e for group in grouped for e in group]  # the entries in the order the cost sees them
    return Prepared(template, space, data, structure, method, entries, order, settings)


_evaluate = jax.jit(problem.entry_values, static_argnames=("structure", "names"))


def evaluate(prepared: Prepared, theta) -> dict:
    """Per-entry objective and metric values at coordinates ``θ`` (one forward pass, jit-compiled)."""
    j, excess, terms = _evaluate(jnp.asarray(theta), prepared.data, prepared.structure, METRIC_NAMES)
    entries = []
    for i, e in enumerate(prepared.order):
        row = {"scenario": e.scenario, "speed_m_s": e.speed, "speed_kmh": e.speed * 3.6, "track": e.track_index,
               "objective": float(j[i]), "force_excess": float(excess[i])}
        row.update({n: float(terms[n][i]) for n in METRIC_NAMES})
        entries.append(row)
    entries.sort(key=lambda r: (r["scenario"], r["speed_m_s"], -1 if r["track"] is None else r["track"]))
    jj = np.asarray(j) * (1 + float(prepared.data.penalty) * np.asarray(excess))
    if prepared.structure.reduction == "mean":
        cost = float(np.mean(jj))
    else:
        tau = float(prepared.data.temperature)
        logs = np.log(jj) / tau
        cost = float(np.exp(tau * (np.log(np.mean(np.exp(logs - logs.max()))) + logs.max())))
    mean = {n: float(np.mean([r[n] for r in entries])) for n in ("objective",) + METRIC_NAMES}
    return {"cost": cost, "entries": entries, "mean": mean}


def tune(vehicle, bridge, controller, *, speeds, objective=obj.DEFAULT, window="record", force_limit=None,
         tau=None, period=None, gains=None, bounds=None, per_actuator=False, optimizer="lbfgs", max_steps=50,
         rtol=1e-4, reduction="mean", temperature=0.1, scenarios=None, penalty=0.0, dt=1e-4, duration=None,
         n_modes=4, groups=None, unroll=None, learning_rate=0.1, progress=False, tracks=None,
         approach=0.0, checkpoint=None, checkpoint_every: int = 5, resume: bool = False,
         gradient="auto") -> TuneResult:
    """Tune ``controller``'s gains on ``vehicle`` crossing ``bridge`` at ``speeds``.

    Args:
      vehicle, bridge: the plant (see :mod:`vbi_jax.params`).
      controller: a ``PID`` (the paper's gains are the usual start, :func:`vbi_jax.paper_pid`), an
        ``SMC`` (``alpha``, ``k``, and ``phi`` with a ``tanh``/``sat`` boundary) or a ``Skyhook``; its
        gains are the starting point and must be > 0.
      speeds: one speed [m/s] or several (robust tuning: the cost is reduced over them).
      objective: a term name of :data:`tuning.objectives.TERMS`, a weighted sum (``"a+0.1*b"``), a
        dict or an :class:`~tuning.objectives.Objective`; default RMS body acceleration [m/s²].
      window: ``"record"`` (every sample: the crossing and 1 s after, ``vj.simulate``'s default
        duration), ``"crossing"`` (until the last axle leaves the span) or ``(t0, t1)`` [s].
      force_limit: actuator saturation |U| ≤ U_max [N] enforced in the plant (default: the
        controller's own; one is required, ``math.inf`` for none).
      tau: actuator lag [s] ≥ 0; period: control period [s] (a multiple of ``dt``); default the
        controller's own.
      gains: names to tune (default all); bounds: ``{name: (lo, hi)}``; per_actuator: one gain per
        actuator instead of one shared.
      optimizer: ``"lbfgs"`` (zoom line search; deterministic few-parameter problems) or
        ``"adam"`` (cosine-decayed ``learning_rate`` in log-gain units).
      max_steps: iterations ≥ 1; rtol: stop when an accepted step improves the cost by less than
        this fraction.
      reduction: over entries, ``"mean"`` or ``"softmax"`` (``temperature`` relative to the cost).
      scenarios: (vehicle, bridge) pairs to tune over instead of the one given (see
        :func:`tuning.problem.scenario_grid` for ±10 % body mass / EI corners).
      penalty: weight of the smooth force-excess penalty, ``J·(1 + penalty·excess)`` (0: none).
      tracks: rail profiles (:mod:`vbi_jax.irregularity`; one Profile or a list): every (scenario,
        speed) entry runs on each, and the cost is reduced over them all — a sample average over fixed
        samples, so the cost stays deterministic (the samples are tabulated on one grid).
      approach: rigid track before the span [m] (as ``vj.simulate``; the crossing window starts after it).
      dt, duration, n_modes: as in ``vj.simulate``; groups: compiled groups of entries of similar
        length (default 1, or 4 above 8 entries); unroll: scan unroll (default: 2 with forward-mode
        gradients, 1 with reverse mode, each measured fastest here).
      gradient: how the cost's gradient is computed: ``"forward"`` (forward mode, one rollout carrying
        a tangent per tuned coordinate, memory independent of the rollout's length; 1.7–2.5× a forward
        rollout for three gains here), ``"reverse"`` (reverse mode through the rollout, 5.7–8.5×; its
        cost does not grow with the number of coordinates) or ``"auto"``: forward up to
        :data:`vbi_jax.derivatives.FORWARD_MAX_PARAMETERS` coordinates.  Both give the same gradient
        to rounding.
      progress: print iteration, cost and gains on stderr.
      checkpoint: a file path: the optimiser's whole state and history are saved there (atomically,
        ``.npz`` without pickles) after the start, every ``checkpoint_every`` iterations and at the end.
      resume: continue from ``checkpoint`` if it exists (it must have been written for the same
        problem: settings and start gains); the resumed run ends with the gains an uninterrupted run
        reaches.

    Returns:
      A :class:`TuneResult`.

    Raises:
      ValueError: bad input, naming the parameter, before anything is compiled.
    """
    start = time.perf_counter()
    prep = prepare(vehicle, bridge, controller, speeds=speeds, objective=objective, window=window,
                   force_limit=force_limit, tau=tau, period=period, gains=gains, bounds=bounds,
                   per_actuator=per_actuator, optimizer=optimizer, max_steps=max_steps, rtol=rtol,
                   reduction=reduction, temperature=temperature, scenarios=scenarios, penalty=penalty, dt=dt,
                   duration=duration, n_modes=n_modes, groups=groups, unroll=unroll, learning_rate=learning_rate,
                   tracks=tracks, approach=approach, gradient=gradient)
    theta0 = prep.space.coordinates(prep.template)
    checkpoint_every = check_int("checkpoint_every", checkpoint_every, lower=1)
    if resume and checkpoint is None:
        raise ValueError("resume=True needs checkpoint= (the file to resume from)")
    if checkpoint is not None:
        from vbi_jax import io

        io.ensure_dir(Path(checkpoint).parent)
    signature = json.dumps({"settings": _plain(prep.settings), "controller": type(controller).__name__,
                            "theta0": np.asarray(theta0).tolist(), "problem": problem_digest(prep),
                            "versions": [jax.__version__, optax_version()]}, sort_keys=True)
    reporter = optimize.Progress(prep.space.names, prep.settings["objective_units"],
                                 lambda th: prep.space.values(jnp.asarray(th)), enabled=bool(progress))
    out = optimize.run(theta0, prep.data, prep.structure, prep.method, max_steps=max_steps, rtol=rtol,
                       patience=1 if optimizer == "lbfgs" else 5, callback=reporter, checkpoint=checkpoint,
                       checkpoint_every=checkpoint_every, resume=resume, signature=signature)
    reporter.close()
    theta = out.theta[0]
    tuned = prep.space.controller(prep.template, jnp.asarray(theta))
    tuned = _concrete(tuned)
    if prep.settings["force_limit_N"] is None:
        tuned = dataclasses.replace(tuned, force_limit=None)
        prep = prep._replace(template=dataclasses.replace(prep.template, force_limit=None))
    before, after = evaluate(prep, theta0), evaluate(prep, theta)
    gains_hist = {}
    for name in prep.space.names:
        vals = np.stack([np.asarray(prep.space.values(jnp.asarray(th))[name]) for th in out.history["theta"][:, 0]])
        gains_hist[name] = vals
    history = {"cost": out.history["cost"][:, 0], "grad_norm": out.history["grad_norm"][:, 0],
               "evaluations": out.history["evaluations"][:, 0], "accepted": out.history["accepted"][:, 0],
               "gains": gains_hist}
    evaluations = int(out.history["evaluations"][-1, 0])
    return TuneResult(controller=tuned, start=prep.template, history=history,
                      metrics={"before": before, "after": after}, settings=prep.settings, status=out.status[0],
                      evaluations=evaluations, rollouts=evaluations * len(prep.entries),
                      wall_time=time.perf_counter() - start, compile_time=out.compile_time,
                      backoffs=int(out.backoffs[0]))


def problem_digest(prep: Prepared) -> str:
    """A SHA-256 of everything the compiled step sees: every array of the traced data (vehicles, bridges,
    speeds, windows, tracks, the controller template with its force limit and lag, dt, …), its
    dtypes and shapes, and the static structure and method."""
    import hashlib

    h = hashlib.sha256()
    leaves, treedef = jax.tree_util.tree_flatten(prep.data)
    h.update(repr(treedef).encode())
    for leaf in leaves:
        arr = np.asarray(leaf)
        h.update(f"{arr.dtype}{arr.shape}".encode())
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(repr((prep.structure, prep.method)).encode())
    return h.hexdigest()


def optax_version() -> str:
    import optax

    return optax.__version__


def _concrete(controller):
    """Replace traced-looking 0-d jax arrays by Python floats / numpy arrays (a clean, printable result)."""
    def conv(x):
        a = np.asarray(x)
        return float(a) if a.ndim == 0 else a
    leaves, treedef = jax.tree_util.tree_flatten(controller)
    return jax.tree_util.tree_unflatten(treedef, [conv(x) for x in leaves])
