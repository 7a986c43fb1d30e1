"""``tune``: gain optimisation by gradients through the rollout, with a physical actuator.

The plant enforces the actuator's limits — saturation at ``force_limit`` (with the controller's
anti-windup), first-order lag ``tau``, control ``period`` — so the tuned gains are ones that actuator
can deliver.  Without a limit, lag or sampling, gradient descent drives Kp towards 10⁷–10⁸ N/m and
"wins" by holding the body rigid: a force no actuator has.  ``tune`` therefore requires the
controller's :class:`~vbi_jax.Actuator` to have a force limit (``math.inf`` opts out explicitly).

>>> import vbi_jax as vj, tuning
>>> pid = vj.paper_pid(actuator=vj.Actuator(force_limit=1000.0))
>>> r = tuning.tune(vj.paper_bogie(), vj.paper_bridge(), pid, speeds=300 / 3.6,
...                 run=vj.Run(duration=0.3), optimizer=tuning.Optimizer(max_steps=3))   # doctest: +SKIP
>>> r.controller          # a PID (with its actuator) ready for vj.simulate           # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

import vbi_jax as vj
from vbi_jax.derivatives import FORWARD_MAX_PARAMETERS
from vbi_jax import io
from vbi_jax.io import plain
from vbi_jax.irregularity import Profile, TabulatedProfile
from vbi_jax.plan import VEHICLE_TYPES
from vbi_jax.rollout import FLAT
from vbi_jax.sweep import default_groups

from . import constraints as cons
from . import objectives as obj
from . import loop, optimize, problem
from .checkpoint import Checkpoint
from .gains import TUNABLE, Gains, GainSpace, gain_space
from .measure import memoised, per_entry
from .result import Settings, TuneResult


def _speeds(speeds) -> tuple[float, ...]:
    arr = np.atleast_1d(np.asarray(speeds, dtype=float)) if not isinstance(speeds, (str, bytes)) else None
    if arr is None or arr.ndim != 1:
        raise ValueError(f"speeds must be a speed [m/s] or a 1-D sequence of them, got {speeds!r}")
    if arr.size == 0:
        raise ValueError("speeds must not be empty: give at least one speed [m/s] > 0")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"speeds must all be finite and > 0 [m/s], got {arr.tolist()}")
    return tuple(float(v) for v in arr)


def _tracks(tracks):
    """``None``, one profile or a sequence of them → ``None`` or a non-empty list."""
    if tracks is None:
        return None
    if isinstance(tracks, (Profile, TabulatedProfile)):
        return [tracks]
    if isinstance(tracks, (list, tuple)) and tracks and all(isinstance(t, (Profile, TabulatedProfile)) for t in tracks):
        return list(tracks)
    raise ValueError("tracks must be None, a vbi_jax.irregularity.Profile or a non-empty list of them, "
                     f"got {type(tracks).__name__}")


def _scenarios(vehicle, bridge, scenarios) -> list:
    scenarios = [(vehicle, bridge)] if scenarios is None else list(scenarios)
    if not scenarios:
        raise ValueError("scenarios must not be empty: give (vehicle, bridge) pairs or None")
    for i, pair in enumerate(scenarios):
        if not isinstance(pair, tuple) or len(pair) != 2:
            raise ValueError(f"scenarios[{i}] must be a (vehicle, bridge) pair")
    return scenarios


def _template(controller):
    """The controller tuning starts from, its actuator checked: a force limit is required."""
    if not isinstance(controller, tuple(TUNABLE)):
        raise ValueError(f"controller must be a PID, SMC, Skyhook or ObserverFeedback to be tuned, got "
                         f"{type(controller).__name__}")
    if controller.actuator.force_limit is None:
        raise ValueError("controller.actuator.force_limit is required [N] (> 0): the tuned gains must respect an "
                         "actuator limit, e.g. vj.paper_pid(actuator=vj.Actuator(force_limit=1000.0)). "
                         "Actuator(force_limit=math.inf) tunes without one (the optimum then holds the body "
                         "rigidly with forces no actuator delivers)")
    a = controller.actuator
    real = {name: None if getattr(a, name) is None else float(getattr(a, name)) for name in ("force_limit", "rate_limit")}
    stop = a.bump_stop
    if stop is not None:
        stop = vj.BumpStop(float(stop.clearance), float(stop.stiffness), float(stop.damping))
    return dataclasses.replace(controller, actuator=dataclasses.replace(a, tau=float(a.tau), bump_stop=stop, **real))


class Prepared(NamedTuple):
    """A validated tuning problem, ready to optimise (shared by :func:`tune` and :func:`~tuning.pareto`)."""

    template: Any
    space: GainSpace
    data: problem.Data
    structure: problem.Structure
    method: optimize.Method
    entries: list
    order: list
    settings: Settings


def _seeds(seeds, template):
    """``None`` or a non-empty list of noise seeds (integers in [0, 2³²)), for a controller with sensors."""
    if seeds is None:
        return None
    values = list(np.atleast_1d(seeds)) if not isinstance(seeds, (str, bytes)) else None
    if not values or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and 0 <= int(v) < 2**32
                             for v in values):
        raise ValueError(f"seeds must be a non-empty list of integers in [0, 2**32) (sensor-noise seeds), got {seeds!r}")
    if vj.sensors.sensors_of(template) is None:
        raise ValueError("seeds: the controller has no sensors (sensors=None measures exactly, without noise)")
    return [int(v) for v in values]


class Holdout(NamedTuple):
    """A held-out validation set for :func:`tune`: other ``speeds`` [m/s], ``scenarios`` ((vehicle,
    bridge) pairs, e.g. ±10 % body mass), rail profiles ``tracks`` and sensor-noise ``seeds`` than the
    training set's (each ``None``: the training set's).  The tuned controller is measured on it, not
    tuned on it: ``TuneResult.metrics["validation"]``."""

    speeds: Any = None
    scenarios: Any = None
    tracks: Any = None
    seeds: Any = None


def prepare(vehicle, bridge, controller, *, speeds, run: vj.Run = vj.Run(), objective=obj.DEFAULT,
            gains: Gains = Gains(), optimizer: optimize.Optimizer = optimize.Optimizer(), scenarios=None,
            tracks=None, constraints=None, seeds=None) -> Prepared:
    """Validate every argument of :func:`tune` (``ValueError`` naming the parameter, before compiling)."""
    template = _template(controller)
    if not isinstance(run, vj.Run):
        raise ValueError(f"run must be a vbi_jax.Run, got {type(run).__name__}")
    if not isinstance(gains, Gains):
        raise ValueError(f"gains must be a tuning.Gains, got {type(gains).__name__}")
    if not isinstance(optimizer, optimize.Optimizer):
        raise ValueError(f"optimizer must be a tuning.Optimizer, got {type(optimizer).__name__}")
    objective = obj.parse(objective)
    constraints = cons.parse(constraints)
    speeds = _speeds(speeds)
    scenarios = _scenarios(vehicle, bridge, scenarios)
    n_actuators = scenarios[0][0].n_actuators if isinstance(scenarios[0][0], VEHICLE_TYPES) else 0
    tracks = _tracks(tracks)
    seeds = _seeds(seeds, template)
    entries, every = problem.make_entries(scenarios, template, speeds, run, tracks, seeds)
    space = gain_space(template, n_actuators, gains)
    if len({(jax.tree_util.tree_structure(e.vehicle), tuple(np.shape(x) for x in jax.tree_util.tree_leaves(e.vehicle)))
            for e in entries}) > 1:
        raise ValueError("scenarios must share one vehicle structure (kind, body DOFs, axle and vehicle counts)")
    grouped = problem.group_entries(entries, default_groups(len(entries)))
    optimizer = optimizer.resolved(space.size, FORWARD_MAX_PARAMETERS)
    # one flat loop, not unrolled, in either mode: faster to compile, and faster to run with sensors
    # (docs/performance.md, "The tuner's loop")
    executor = FLAT.replace(unroll=1, chunk=problem.CHUNK_STEPS)
    data, structure = problem.build(entries, grouped, template, space, objective, run, every, executor, constraints)
    settings = Settings(run=run, speeds=speeds, objective=objective, actuator=template.actuator, space=space,
                        per_actuator=bool(gains.per_actuator), optimizer=optimizer, n_scenarios=len(scenarios),
                        n_tracks=len(tracks) if tracks else 0, entries=len(entries), groups=len(grouped),
                        constraints=constraints, sensors=vj.sensors.sensors_of(template),
                        n_seeds=len(seeds) if seeds else 0)
    order = [e for group in grouped for e in group][:len(entries)]  # the entries in the order the cost sees them
    return Prepared(template, space, data, structure, optimizer.method_settings(), entries, order, settings)


def tune(vehicle, bridge, controller, *, speeds, run: vj.Run = vj.Run(), objective=obj.DEFAULT,
         gains: Gains = Gains(), optimizer: optimize.Optimizer = optimize.Optimizer(), scenarios=None,
         tracks=None, constraints=None, seeds=None, validation: Holdout | None = None,
         checkpoint: Checkpoint | None = None, progress: bool = False) -> TuneResult:
    """Tune ``controller``'s gains on ``vehicle`` crossing ``bridge`` at ``speeds``.

    Args:
      vehicle, bridge: the plant (see :mod:`vbi_jax.params`).
      controller: a ``PID`` (the paper's gains are the usual start, :func:`vbi_jax.paper_pid`), an
        ``SMC`` (``alpha``, ``k``, and ``phi`` with a ``tanh``/``sat`` boundary) or a ``Skyhook``; its
        gains are the starting point and must be > 0; its :class:`~vbi_jax.Actuator` (saturation
        enforced in the plant, lag, control period) must have a ``force_limit`` (``math.inf``: none).
      speeds: one speed [m/s] or several (robust tuning: the cost is reduced over them).
      run: a :class:`~vbi_jax.Run`: time step, duration, modes, approach and the window the objective
        is taken over (``"record"``: every sample, the crossing and 1 s after; ``"crossing"``: until
        the last axle leaves the span; ``(t0, t1)`` [s]).
      objective: a term of :data:`tuning.objectives.TERMS`, a weighted sum (``"a+0.1*b"``), a dict or
        an :class:`~tuning.objectives.Objective` (with its penalty and reduction over the entries);
        default RMS body acceleration [m/s²].
      gains: a :class:`~tuning.gains.Gains`: which gains (default all), their bounds, one per actuator.
      optimizer: an :class:`~tuning.optimize.Optimizer`: L-BFGS or Adam, iterations, tolerance, and how
        the gradient is computed (forward mode up to 16 coordinates by default).
      scenarios: (vehicle, bridge) pairs to tune over instead of the one given
        (:func:`tuning.problem.scenario_grid` for ±10 % body mass / EI corners).
      tracks: rail profiles (:mod:`vbi_jax.irregularity`; one Profile or a list): every (scenario,
        speed) entry runs on each, and the cost is reduced over them all — a sample average over fixed
        samples, so the cost stays deterministic.
      seeds: sensor-noise seeds (for a controller with :class:`~vbi_jax.Sensors`): every entry runs with
        each, like ``tracks``.
      validation: a :class:`Holdout` set the result is measured on (not tuned on): its costs before and
        after are ``metrics["validation"]``, and :meth:`TuneResult.generalisation` compares them with
        the training costs.
      constraints: upper limits ``{metric: limit}`` (metrics of :data:`tuning.objectives.TERMS`, SI
        units, e.g. ``{"max_stroke": 0.03, "max_wheel_unloading": 0.6, "max_force": 900.0}``) that must
        hold on every entry, or a :class:`~tuning.constraints.Constraints` (with its tolerance and
        rounds); enforced by an augmented Lagrangian (:mod:`tuning.constraints`).
      checkpoint: a :class:`~tuning.checkpoint.Checkpoint`: the optimiser's whole state and history are
        saved to its path (atomically) every ``every`` iterations and at the end; ``resume`` continues
        from it (it must have been written for the same problem) to the gains an uninterrupted run reaches.
        With constraints, round ``k`` > 0 of the augmented Lagrangian saves to ``<stem>.round<k><suffix>``.
      progress: print iteration, cost, gains and an ETA on stderr.

    Returns:
      A :class:`TuneResult`.

    Raises:
      ValueError: bad input, naming the parameter, before anything is compiled.
    """
    start = time.perf_counter()
    prep, held = _problems(vehicle, bridge, controller, validation, dict(
        speeds=speeds, run=run, objective=objective, gains=gains, optimizer=optimizer, scenarios=scenarios,
        tracks=tracks, constraints=constraints, seeds=seeds))
    checkpoint = _checkpoint(checkpoint)
    theta0 = prep.space.coordinates(prep.template)
    signature = json.dumps({"settings": plain(prep.settings.to_json()), "controller": type(controller).__name__,
                            "theta0": np.asarray(theta0).tolist(), "problem": problem_digest(prep),
                            "versions": [jax.__version__, optax.__version__]}, sort_keys=True)
    opt = prep.settings.optimizer
    reporter = loop.Progress(prep.space.names, prep.settings.objective.units, opt.max_steps,
                             lambda th: prep.space.values(jnp.asarray(th)), enabled=bool(progress))
    measure = memoised(prep, held)
    found = _optimise(prep, theta0, checkpoint, signature, reporter, measure)
    reporter.close()
    outs = found.outs
    tuned = concrete(prep.space.controller(prep.template, jnp.asarray(found.theta)))
    before, after = dict(measure(theta0)), dict(measure(found.theta))  # copies: keys are added below
    history = _history(prep, outs)
    status = _constrained(prep.settings.constraints, found, before, after, history) or outs[-1].status[0]
    metrics = {"before": before, "after": after}
    if held is not None:
        metrics["validation"] = validated(measure, held.settings.constraints, theta0, found)
    evaluations = int(history["evaluations"][-1])
    return TuneResult(controller=tuned, start=prep.template, history=history, metrics=metrics,
                      settings=prep.settings, status=status, evaluations=evaluations,
                      rollouts=evaluations * len(prep.entries), wall_time=time.perf_counter() - start,
                      compile_time=outs[0].compile_time, backoffs=int(outs[0].backoffs[0]), rounds=tuple(found.rounds))


def evaluate(vehicle, bridge, controller, *, speeds, run: vj.Run = vj.Run(), objective=obj.DEFAULT,
             gains: Gains = Gains(), optimizer: optimize.Optimizer = optimize.Optimizer(), scenarios=None,
             tracks=None, constraints=None, seeds=None, validation: Holdout | None = None) -> dict:
    """``controller`` measured as :func:`tune` measures its start, without tuning: ``{"training": report}``
    and, with ``validation``, ``"validation"``; each report ``{"cost", "entries", "mean"}``
    (:func:`tuning.measure.summary`: every entry's objective and :data:`~tuning.measure.METRIC_NAMES`).

    With the arguments of a :func:`tune` of a controller of the same kind and shapes (the same gains,
    optimizer, objective, constraints and sets; other values of the gains and of the controller's other
    parameters), it runs that tuning's compiled report program: measuring further designs (another skyhook
    gain, an LQG design of other weights) in the same process compiles nothing.  Raises ``ValueError`` as
    :func:`tune` does, before anything is compiled."""
    prep, held = _problems(vehicle, bridge, controller, validation, dict(
        speeds=speeds, run=run, objective=objective, gains=gains, optimizer=optimizer, scenarios=scenarios,
        tracks=tracks, constraints=constraints, seeds=seeds))
    measure = memoised(prep, held)
    theta = prep.space.coordinates(prep.template)
    return {"training": measure(theta), **({} if held is None else {"validation": measure(theta, True)})}


def _problems(vehicle, bridge, controller, validation, setup: dict) -> tuple[Prepared, Prepared | None]:
    """The training set's problem and the held-out set's (``None`` without ``validation``), every argument
    checked before anything is compiled; ``setup``: :func:`prepare`'s keyword arguments."""
    return (prepare(vehicle, bridge, controller, **setup),
            _holdout(validation, vehicle, bridge, controller, **setup))


def _checkpoint(checkpoint):
    """The checked :class:`~tuning.checkpoint.Checkpoint` (its folder made: every input is validated by now)."""
    if checkpoint is None:
        return None
    if not isinstance(checkpoint, Checkpoint):
        raise ValueError(f"checkpoint must be a tuning.Checkpoint or None, got {type(checkpoint).__name__}")
    checkpoint = checkpoint.checked()
    io.ensure_dir(Path(checkpoint.path).parent)
    return checkpoint


def _constrained(c: cons.Constraints, found: cons.Solution, before: dict, after: dict, history: dict):
    """With constraints: each iteration's round in ``history``, their report in ``before`` and ``after``,
    and ``"infeasible"`` if one is still violated at the end (else ``None``)."""
    if not c:
        return None
    history["round"] = np.concatenate([np.full(len(o.history["cost"]), i) for i, o in enumerate(found.outs)])
    after["constraints"] = cons.report(c, per_entry(after, c.names), found.multipliers)
    before["constraints"] = cons.report(c, per_entry(before, c.names), np.zeros(len(c.names)))
    return None if all(v["satisfied"] for v in after["constraints"].values()) else "infeasible"


def validated(measure, c: cons.Constraints, theta0, found: cons.Solution) -> dict:
    """The held-out set's reports (``measure(θ, held_out=True)``, :func:`tuning.measure.memoised`) at the
    start and at the tuned gains, with the constraints' report."""
    out = {"before": dict(measure(theta0, True)), "after": dict(measure(found.theta, True))}
    for key in out if c else ():
        m = out[key]
        m["constraints"] = cons.report(c, per_entry(m, c.names), found.multipliers if key == "after" else
                                       np.zeros(len(c.names)))
    return out


def _holdout(validation, vehicle, bridge, controller, speeds, run, objective, gains, optimizer, scenarios, tracks,
             constraints, seeds) -> Prepared | None:
    """The validation set's problem (checked with the training set's, before anything is compiled)."""
    if validation is None:
        return None
    if not isinstance(validation, Holdout):
        raise ValueError(f"validation must be a tuning.Holdout or None, got {type(validation).__name__}")

    def pick(field, default):
        value = getattr(validation, field)
        return default if value is None else value

    try:
        return prepare(vehicle, bridge, controller, speeds=pick("speeds", speeds), run=run, objective=objective,
                       gains=gains, optimizer=optimizer, scenarios=pick("scenarios", scenarios),
                       tracks=pick("tracks", tracks), constraints=constraints, seeds=pick("seeds", seeds))
    except ValueError as exc:
        raise ValueError(f"validation: {exc}") from None


def _history(prep: Prepared, outs) -> dict:
    """The iterations of every round of the loop, one after the other (evaluations cumulative)."""
    thetas = np.concatenate([o.history["theta"][:, 0] for o in outs])
    history = {key: np.concatenate([o.history[key][:, 0] for o in outs]) for key in ("cost", "grad_norm", "accepted")}
    done = np.cumsum([0] + [int(o.history["evaluations"][-1, 0]) for o in outs])
    history["evaluations"] = np.concatenate([o.history["evaluations"][:, 0] + done[i] for i, o in enumerate(outs)])
    history["gains"] = {name: np.stack([np.asarray(prep.space.values(jnp.asarray(th))[name]) for th in thetas])
                        for name in prep.space.names}
    return history


def _round_checkpoint(checkpoint: Checkpoint | None, k: int) -> Checkpoint | None:
    if checkpoint is None or k == 0:
        return checkpoint
    path = Path(checkpoint.path)
    return checkpoint._replace(path=path.with_name(f"{path.stem}.round{k}{path.suffix}"))


def _optimise(prep: Prepared, theta0, checkpoint, signature: str, reporter, measure) -> cons.Solution:
    """One run of the loop without constraints; with them, the augmented Lagrangian's rounds
    (:func:`tuning.constraints.solve`), each a run of the loop with that round's multipliers and ρ
    (round ``k`` > 0 checkpointed beside the first).  ``measure(theta)``: the training set's report there."""
    opt, c = prep.settings.optimizer, prep.settings.constraints
    if not c:
        out = loop.run(theta0, prep.data, prep.structure, prep.method, stopping(opt), callback=reporter,
                       checkpoint=checkpoint, signature=signature)
        return cons.Solution([out], [], out.theta[0], np.zeros(0))

    def run_round(k, theta, multipliers, rho):
        data = prep.data._replace(multipliers=jnp.asarray(multipliers), rho=jnp.asarray(rho))
        sig = signature + json.dumps({"round": k, "multipliers": multipliers.tolist(), "rho": rho,
                                      "from": np.asarray(theta).tolist()})
        return loop.run(jnp.asarray(theta), data, prep.structure, prep.method, stopping(opt), callback=reporter,
                        checkpoint=_round_checkpoint(checkpoint, k), signature=sig)

    def assess(theta):
        m = measure(theta)
        return c.values(per_entry(m, c.names)), m["cost"]

    return cons.solve(c, theta0, run_round, assess)


def stopping(optimizer: optimize.Optimizer) -> loop.Stopping:
    """When the loop stops for ``optimizer`` (L-BFGS at the first calm step, Adam after five)."""
    return loop.Stopping(max_steps=optimizer.max_steps, rtol=optimizer.rtol,
                         patience=1 if optimizer.method == "lbfgs" else 5)


def problem_digest(prep: Prepared) -> str:
    """A SHA-256 of everything the compiled step sees: every array of the traced data (vehicles, bridges,
    speeds, windows, tracks, the controller template with its actuator, dt, …), its dtypes and shapes,
    and the static structure and method."""
    h = hashlib.sha256()
    leaves, treedef = jax.tree_util.tree_flatten(prep.data)
    h.update(repr(treedef).encode())
    for leaf in leaves:
        arr = np.asarray(leaf)
        h.update(f"{arr.dtype}{arr.shape}".encode())
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(repr((prep.structure, prep.method)).encode())
    return h.hexdigest()


def concrete(controller):
    """``controller`` with 0-d arrays as Python floats and others as numpy arrays (a clean, printable result)."""
    def conv(x):
        a = np.asarray(x)
        if a.ndim == 0 and np.issubdtype(a.dtype, np.integer):
            return a  # a noise seed keeps its integer type
        return float(a) if a.ndim == 0 else a
    leaves, treedef = jax.tree_util.tree_flatten(controller)
    return jax.tree_util.tree_unflatten(treedef, [conv(x) for x in leaves])

